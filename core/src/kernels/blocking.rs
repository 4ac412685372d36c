//! Block sizes derived at run time from the data cache sizes ([`cache_sizes`]), the way BLIS and
//! faer size theirs: the packed right-hand panel a micro-kernel re-reads on every `k` step lives in
//! L1, the packed left-hand block and the column block of `C` it updates share L2.
//!
//! On a 32 KiB L1d / 1 MiB L2 core (the Skylake-SP the constants were first tuned on) the formulas
//! give exactly those tuned values: `kc = 256` for the 32-column AVX-512 panels, a 192 Ki-float `C`
//! block, a 64 Ki-float `Cᵀ` block for few rows.
//!
//! The register tiles are fixed per instruction set, not derived: hiding the FMA latency (4 cycles)
//! on every FMA port (at most 2 on current x86 cores) needs `ports × latency = 8` independent
//! accumulators, and every tile here has at least 12 (AVX2: 6 × 2) or 24 (AVX-512: 12 × 2).

use super::detect::{CacheSizes, cache_sizes};

/// Block sizes for one instruction set's packed engine, in floats (see [`Blocking::new`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Blocking {
    /// `k` depth of one packed block: `kc × nr` floats of the right-hand panel fill L1d,
    /// `kc = L1d / (4 nr)`, rounded down to a multiple of 16 and kept in `[64, 1024]`.
    pub kc: usize,
    /// Floats of `C` one column block spans: three quarters of L2 (the rest holds the packed
    /// panels streaming through).
    pub c_budget: usize,
    /// The same for the `Cᵀ` block of the transposed AVX-512 `gemm_nt` with at most 128 rows, which
    /// shares L2 with the stream of weight rows: a quarter of L2.
    pub ct_budget_few: usize,
    /// Rows of the left-hand operand per packed block (AVX2 engine): `mc · kc` floats fill half of
    /// L2, `mc` a multiple of the tile height `mr`, at least `mr`.
    pub mc: usize,
}

impl Blocking {
    /// The blocks for caches `caches`, right-hand panels `nr` floats wide and tiles `mr` rows high.
    #[must_use]
    pub const fn new(caches: CacheSizes, nr: usize, mr: usize) -> Self {
        let (l1, l2) = (caches.l1d / 4, caches.l2 / 4); // in floats
        let kc = l1 / nr / 16 * 16;
        let kc = if kc < 64 {
            64
        } else if kc > 1024 {
            1024
        } else {
            kc
        };
        let mc = l2 / 2 / kc / mr * mr;
        let mc = if mc < mr { mr } else { mc };
        if cfg!(test) {
            // Unit tests shrink the L2 blocks so that their small products cross block edges.
            return Self { kc, c_budget: 2048, ct_budget_few: 2048, mc: mr * 2 };
        }
        Self { kc, c_budget: l2 * 3 / 4, ct_budget_few: l2 / 4, mc }
    }

    /// The blocks for this machine's caches ([`cache_sizes`]).
    #[must_use]
    pub fn for_machine(nr: usize, mr: usize) -> Self {
        Self::new(cache_sizes(), nr, mr)
    }
}

#[cfg(test)]
mod tests {
    use super::{Blocking, CacheSizes};

    #[test]
    fn the_tuned_skylake_constants_follow_from_its_caches() {
        let b = Blocking::new(CacheSizes { l1d: 32 * 1024, l2: 1024 * 1024 }, 32, 12);
        assert_eq!(b.kc, 256);
        // (The L2 budgets are shrunk in unit tests; the formulas are checked in tests/kernels.rs.)
        let big = Blocking::new(CacheSizes { l1d: 48 * 1024, l2: 2 * 1024 * 1024 }, 32, 12);
        assert_eq!(big.kc, 384);
        let tiny = Blocking::new(CacheSizes { l1d: 4 * 1024, l2: 64 * 1024 }, 32, 12);
        assert_eq!((tiny.kc, tiny.mc % 12), (64, 0));
        let huge = Blocking::new(CacheSizes { l1d: 1 << 20, l2: 1 << 24 }, 16, 6);
        assert_eq!(huge.kc, 1024);
    }
}
