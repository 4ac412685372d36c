//! Block sizes derived at run time from the data cache sizes ([`cache_sizes`]), the way BLIS and
//! faer size theirs: the packed right-hand panel a micro-kernel re-reads on every `k` step lives in
//! L1, the column block of `C` it updates shares L2; the AVX2 engine's packed left-hand block is as
//! tall as L3 allows ([`Blocking::mc`]), and its transposed `gemm_nt` takes as many rows as half of
//! L2 holds ([`Blocking::transposed_rows`]).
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
    /// Most rows of the left-hand operand per packed block (AVX2 engine): `mc · kc` floats fill a
    /// quarter of L3, `mc` a multiple of the tile height `mr`, at least `mr`. The block need not
    /// fit L2: the micro-kernel reads `A` at `4 mr` bytes per `mr · nr / 8` FMAs (4 bytes a cycle
    /// at two FMAs a cycle for the 6 × 16 tile), which L3 supplies, and taller blocks mean fewer
    /// of them, each of which re-reads every packed panel. [`Blocking::row_block`] splits `m`.
    pub mc: usize,
    /// Most columns of the right-hand operand per packed block (AVX2 engine): `nc · kc` floats
    /// fill a quarter of L3, `nc` a multiple of the panel width `nr`, at least `nr`. Each row
    /// block re-packs nothing of it.
    pub nc: usize,
    /// Most rows of a `gemm_nt` that the AVX2 engine runs the other way round, `Cᵀ = W · Aᵀ`:
    /// its packed `Aᵀ` panels (`rows · kc` floats) take at most half of L2, and `rows` is a
    /// multiple of `nr`, at least `nr`. Above it the panels would crowd out the weight rows
    /// streaming through L2.
    pub transposed_rows: usize,
}

impl Blocking {
    /// The blocks for caches `caches`, right-hand panels `nr` floats wide and tiles `mr` rows high.
    #[must_use]
    pub const fn new(caches: CacheSizes, nr: usize, mr: usize) -> Self {
        let (l1, l2, l3) = (caches.l1d / 4, caches.l2 / 4, caches.l3 / 4); // in floats
        let kc = l1 / nr / 16 * 16;
        let kc = if kc < 64 {
            64
        } else if kc > 1024 {
            1024
        } else {
            kc
        };
        let mc = l3 / 4 / kc / mr * mr;
        let mc = if mc < mr { mr } else { mc };
        let nc = l3 / 4 / kc / nr * nr;
        let nc = if nc < nr { nr } else { nc };
        let transposed_rows = l2 / 2 / kc / nr * nr;
        let transposed_rows = if transposed_rows < nr { nr } else { transposed_rows };
        if cfg!(test) {
            // Unit tests shrink the cache blocks so that their small products cross block edges.
            return Self { kc, c_budget: 2048, ct_budget_few: 2048, mc: mr * 2, nc: nr * 2, transposed_rows: nr * 2 };
        }
        Self { kc, c_budget: l2 * 3 / 4, ct_budget_few: l2 / 4, mc, nc, transposed_rows }
    }

    /// Rows per packed block for a product with `m` rows: `m` in `⌈m / mc⌉` blocks of equal height,
    /// rounded up to whole `mr`-row tiles (never above `mc`), so that no short last block re-packs
    /// every right-hand panel for a few rows.
    #[must_use]
    pub const fn row_block(&self, m: usize, mr: usize) -> usize {
        let blocks = if m == 0 { 1 } else { m.div_ceil(self.mc) };
        let rows = m.div_ceil(blocks).div_ceil(mr) * mr;
        if rows > self.mc { self.mc } else { rows }
    }

    /// The blocks for this machine's caches ([`cache_sizes`]).
    #[must_use]
    pub fn for_machine(nr: usize, mr: usize) -> Self {
        Self::new(cache_sizes(), nr, mr)
    }
}

/// Calls `group(rows, u)` on groups of `U` of the indices `0..k` in the order that reads `U` long
/// runs at once: group `q < s = k / U` is `[q, q + s, .., q + (U - 1) s]` (`u = U`), so a kernel that
/// reads row `rows[t]` of a matrix per group walks `U` runs of consecutive rows front to back, where
/// `U` adjacent rows per group would be `U` short streams. The last `k % U` indices come in one
/// group `[U s, U s + 1, ..]` with `u = k % U` (the entries from `u` on are not indices to use).
/// Every index of `0..k` is in exactly one group, at a position below its `u`.
#[cfg(any(target_arch = "x86_64", all(target_arch = "aarch64", target_feature = "neon")))] // the SIMD engines'
#[inline]
pub(super) fn spread_groups<const U: usize>(k: usize, mut group: impl FnMut([usize; U], usize)) {
    let s = k / U;
    for q in 0..s {
        group(core::array::from_fn(|t| q + t * s), U);
    }
    let rest = U * s;
    if rest < k {
        group(core::array::from_fn(|t| rest + t), k - rest);
    }
}

#[cfg(test)]
mod tests {
    use super::{Blocking, CacheSizes};

    #[test]
    fn the_tuned_skylake_constants_follow_from_its_caches() {
        let b = Blocking::new(CacheSizes { l1d: 32 * 1024, l2: 1024 * 1024, l3: 1 << 25 }, 32, 12);
        assert_eq!(b.kc, 256);
        // (The L2 budgets are shrunk in unit tests; the formulas are checked in tests/kernels.rs.)
        let big = Blocking::new(CacheSizes { l1d: 48 * 1024, l2: 2 * 1024 * 1024, l3: 1 << 25 }, 32, 12);
        assert_eq!(big.kc, 384);
        let tiny = Blocking::new(CacheSizes { l1d: 4 * 1024, l2: 64 * 1024, l3: 256 * 1024 }, 32, 12);
        assert_eq!((tiny.kc, tiny.mc % 12), (64, 0));
        let huge = Blocking::new(CacheSizes { l1d: 1 << 20, l2: 1 << 24, l3: 1 << 26 }, 16, 6);
        assert_eq!(huge.kc, 1024);
    }

    #[test]
    fn row_blocks_are_balanced_whole_tiles() {
        let b = Blocking { kc: 512, c_budget: 0, ct_budget_few: 0, mc: 60, nc: 64, transposed_rows: 16 };
        // 64 rows: two blocks of 32 (rounded up to 36), not 60 + 4.
        assert_eq!(b.row_block(64, 6), 36);
        assert_eq!(b.row_block(60, 6), 60);
        assert_eq!(b.row_block(7, 6), 12);
        assert_eq!(b.row_block(0, 6), 0);
        // Never above mc or the scratch bound min(m, mc) in whole tiles (for every smaller m too),
        // and every m is covered by ⌈m / mc⌉ blocks of that height.
        for m in 0..500usize {
            let rows = b.row_block(m, 6);
            assert!(rows <= m.min(60).div_ceil(6) * 6 && rows.is_multiple_of(6), "{m}: {rows}");
            assert!(m.div_ceil(60) * rows >= m, "{m}: {rows}");
        }
    }

    #[cfg(any(target_arch = "x86_64", all(target_arch = "aarch64", target_feature = "neon")))]
    #[test]
    fn spread_groups_cover_every_index_once_in_long_runs() {
        use super::spread_groups;
        for k in 0..40usize {
            let mut seen = [0u8; 40];
            let mut groups = 0;
            spread_groups::<4>(k, |rows, u| {
                groups += 1;
                for &r in &rows[..u] {
                    seen[r] += 1;
                }
                // Full groups take one index from each quarter of 0..4 (k / 4).
                if u == 4 {
                    assert_eq!(rows.map(|r| r / (k / 4)), [0, 1, 2, 3], "k {k}: {rows:?}");
                }
            });
            assert!(seen[..k].iter().all(|&n| n == 1), "k {k}: {seen:?}");
            assert_eq!(groups, k / 4 + usize::from(k % 4 != 0));
        }
    }
}
