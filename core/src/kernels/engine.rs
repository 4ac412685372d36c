//! The packed outer-product engine that the AVX2 and the NEON paths share: their 6 × 16 register
//! tiles, packed layouts, loop orders and choice of path are the same, only the micro-kernels and
//! the transposes differ ([`Engine`]). See `avx2.rs` for the design and the measurements behind it.
//!
//! Every function here is `#[inline(always)]` and runs inside an engine's own
//! `#[target_feature]` wrappers ([`Engine::packed`], [`Engine::transposed`]), so that it is compiled
//! for that instruction set (as the portable kernels are for the AVX2 path).
#![allow(clippy::inline_always)]

use super::blocking::Blocking;
use super::dims::GemmDims;
use super::portable;

/// Rows of the register tile.
pub(super) const MR: usize = 6;
/// Columns of the register tile.
pub(super) const NR: usize = 16;
/// Products with fewer rows of `A` run the few-row kernels ([`Engine::dot_tile`],
/// [`Engine::nn_stream`]).
pub(super) const MIN_ROWS: usize = MR;

/// One instruction set's kernels for the engine.
pub(super) trait Engine {
    /// This machine's blocks for the engine (16-column panels, 6-row tiles).
    fn blocking() -> Blocking;

    /// One right-hand panel of `Wᵀ` (`W` is `[n×k]`, stride `ld`): columns `j .. j + nr`
    /// (`nr <= 16`), `k` range `kb .. kb + kc`, `bp[q 16 + s] = W[j + s][kb + q]`, zero for
    /// `s >= nr` (the layout of [`pack_b_block`]'s panels).
    ///
    /// # Safety
    /// The instruction set is present; `src` holds those rows and columns, `bp` `16 kc` floats.
    unsafe fn pack_bt(src: &[f32], ld: usize, j: usize, nr: usize, kb: usize, kc: usize, bp: &mut [f32]);

    /// `T[mr×nr] += P[6×kc] · Q[kc×16]` restricted to its first `mr` rows and `nr` columns, `Q` the
    /// packed panel `bp`, `P` at `ap` laid out as `L` says (stride `lda`). The tile `T` is `C`
    /// (`c[i ldc + s]`) or, with `TC`, `Cᵀ` (`c[s ldc + i]`).
    ///
    /// # Safety
    /// The instruction set is present; `bp` has `16 kc` readable floats and `ap` every `P[i][q]`,
    /// `i < 6`, `q < kc` (a packed panel holds its zero padding; read in place, `mr = 6`); `c` has
    /// `mr <= 6` rows (stride `ldc`) of `nr <= 16` writable floats, or with `TC` `nr` rows of `mr`.
    #[allow(clippy::too_many_arguments)]
    unsafe fn micro<L: Left, const TC: bool>(
        kc: usize,
        ap: *const f32,
        lda: usize,
        bp: *const f32,
        c: *mut f32,
        ldc: usize,
        mr: usize,
        nr: usize,
    );

    /// [`packed`] compiled for the instruction set.
    ///
    /// # Safety
    /// As [`packed`].
    #[allow(clippy::too_many_arguments)]
    unsafe fn packed<const TRANS: bool>(
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        r: &[f32],
        ldr: usize,
        c: &mut [f32],
        ldc: usize,
        scratch: &mut [f32],
    );

    /// [`transposed`] compiled for the instruction set.
    ///
    /// # Safety
    /// As [`transposed`].
    #[allow(clippy::too_many_arguments)]
    unsafe fn transposed<const TRANS: bool>(
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        r: &[f32],
        ldr: usize,
        c: &mut [f32],
        ldc: usize,
        scratch: &mut [f32],
    );

    /// `C[R×NW] += A[R×k] W[NW×k]ᵀ`: `R·NW` dot products. `NW` is 1 or a multiple of 4. Column
    /// `jj` of the tile is `c[i ldc + jj cs]`.
    ///
    /// # Safety
    /// The instruction set is present; rows `0..R` of `a` (stride `lda`) and `0..NW` of `w`
    /// (stride `ldw`) have `k` readable floats; `c` has `R` rows (stride `ldc`) with `NW` writable
    /// floats `cs` apart.
    #[allow(clippy::too_many_arguments)]
    unsafe fn dot_tile<const R: usize, const NW: usize>(
        k: usize,
        a: *const f32,
        lda: usize,
        w: *const f32,
        ldw: usize,
        c: *mut f32,
        ldc: usize,
        cs: usize,
    );

    /// `C[R×n] += A[R×k] B` for `R <= 4` rows: four rows of `B` at a time, `k / 4` apart
    /// ([`super::blocking::spread_groups`]), each read once and multiplied into every row of `C`.
    ///
    /// # Safety
    /// The instruction set is present; `a` has `R` rows (stride `lda`) of `k` floats, `b` `k` rows
    /// (stride `ldb`) of `n`, `c` `R` rows (stride `ldc`) of `n` writable floats.
    #[allow(clippy::too_many_arguments)]
    unsafe fn nn_stream<const R: usize>(
        n: usize,
        k: usize,
        a: *const f32,
        lda: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
    );
}

/// The engine for one instruction set, in the module that invokes it: `pub(super) fn gemm` (the
/// entry point of [`Blocked`](super::Blocked)), [`packed`] and [`transposed`] compiled with the
/// target features `$features`, and [`Engine`] for `$ty` forwarding to that module's `blocking`,
/// `pack_bt`, `micro`, `dot_tile` and `nn_stream` (each with the trait method's contract).
/// `Blocked` runs `gemm` only where the features are present ([`super::simd_level`]; NEON is in
/// the baseline of every target its path is compiled for).
macro_rules! impl_engine {
    ($ty:ident, $features:literal) => {
        /// `C[m×n] += A[m×k] Rᵀ` (`TRANS`, `gemm_nt`) or `C += A R` (`gemm_nn`) on this path
        /// ([`engine::gemm`]), bounds and scratch checked by the caller.
        #[allow(clippy::too_many_arguments)]
        pub(super) fn gemm<const TRANS: bool>(
            dims: GemmDims,
            a: &[f32],
            lda: usize,
            r: &[f32],
            ldr: usize,
            c: &mut [f32],
            ldc: usize,
            scratch: &mut [f32],
        ) {
            // SAFETY: the features are present (`Blocked` checked); slices and scratch checked by the
            // caller.
            unsafe { engine::gemm::<$ty, TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        }

        /// [`engine::packed`] compiled for this path.
        ///
        /// # Safety
        /// As [`engine::packed`].
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        unsafe fn packed<const TRANS: bool>(
            dims: GemmDims,
            a: &[f32],
            lda: usize,
            r: &[f32],
            ldr: usize,
            c: &mut [f32],
            ldc: usize,
            scratch: &mut [f32],
        ) {
            // SAFETY: as this function's (the features are enabled here).
            unsafe { engine::packed::<$ty, TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        }

        /// [`engine::transposed`] compiled for this path.
        ///
        /// # Safety
        /// As [`engine::transposed`].
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        unsafe fn transposed<const TRANS: bool>(
            dims: GemmDims,
            a: &[f32],
            lda: usize,
            r: &[f32],
            ldr: usize,
            c: &mut [f32],
            ldc: usize,
            scratch: &mut [f32],
        ) {
            // SAFETY: as this function's (the features are enabled here).
            unsafe { engine::transposed::<$ty, TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        }

        // Forwarders, inlined into the `#[target_feature]` wrappers above.
        #[allow(clippy::inline_always, clippy::too_many_arguments)]
        impl Engine for $ty {
            fn blocking() -> Blocking {
                blocking()
            }

            #[inline(always)]
            unsafe fn pack_bt(src: &[f32], ld: usize, j: usize, nr: usize, kb: usize, kc: usize, bp: &mut [f32]) {
                // SAFETY: the trait method's contract.
                #[allow(unused_unsafe)] // a safe function on one path, a target-feature one on the other
                unsafe {
                    pack_bt(src, ld, j, nr, kb, kc, bp)
                };
            }

            #[inline(always)]
            unsafe fn micro<L: Left, const TC: bool>(
                kc: usize,
                ap: *const f32,
                lda: usize,
                bp: *const f32,
                c: *mut f32,
                ldc: usize,
                mr: usize,
                nr: usize,
            ) {
                // SAFETY: the trait method's contract is this function's.
                unsafe { micro::<L, TC>(kc, ap, lda, bp, c, ldc, mr, nr) };
            }

            #[inline(always)]
            unsafe fn packed<const TRANS: bool>(
                dims: GemmDims,
                a: &[f32],
                lda: usize,
                r: &[f32],
                ldr: usize,
                c: &mut [f32],
                ldc: usize,
                scratch: &mut [f32],
            ) {
                // SAFETY: the trait method's contract is this function's.
                unsafe { packed::<TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
            }

            #[inline(always)]
            unsafe fn transposed<const TRANS: bool>(
                dims: GemmDims,
                a: &[f32],
                lda: usize,
                r: &[f32],
                ldr: usize,
                c: &mut [f32],
                ldc: usize,
                scratch: &mut [f32],
            ) {
                // SAFETY: the trait method's contract is this function's.
                unsafe { transposed::<TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
            }

            #[inline(always)]
            unsafe fn dot_tile<const R: usize, const NW: usize>(
                k: usize,
                a: *const f32,
                lda: usize,
                w: *const f32,
                ldw: usize,
                c: *mut f32,
                ldc: usize,
                cs: usize,
            ) {
                // SAFETY: the trait method's contract is this function's.
                unsafe { dot_tile::<R, NW>(k, a, lda, w, ldw, c, ldc, cs) };
            }

            #[inline(always)]
            unsafe fn nn_stream<const R: usize>(
                n: usize,
                k: usize,
                a: *const f32,
                lda: usize,
                b: *const f32,
                ldb: usize,
                c: *mut f32,
                ldc: usize,
            ) {
                // SAFETY: the trait method's contract is this function's.
                unsafe { nn_stream::<R>(n, k, a, lda, b, ldb, c, ldc) };
            }
        }
    };
}
pub(super) use impl_engine;

/// Floats of scratch the engine needs for at most `m` rows and `n` columns (any `k`) with blocks
/// `bl`: one packed row block (at most `min(m, mc)` rows rounded up to whole tiles, the most that
/// [`Blocking::row_block`] gives for any row count up to `m`) and one packed column block (at most
/// `min(n, nc)` columns in whole panels), or for the transposed engine one micro-panel and the `Aᵀ`
/// panels of at most `transposed_rows` rows. Monotone in `m` and `n`.
pub(super) const fn scratch_len(bl: Blocking, m: usize, n: usize) -> usize {
    let rows = if m < bl.mc { m } else { bl.mc };
    let cols = if n < bl.nc { n } else { bl.nc };
    let engine = rows.div_ceil(MR) * MR * bl.kc + cols.div_ceil(NR) * NR * bl.kc;
    let tokens = if m < bl.transposed_rows { m } else { bl.transposed_rows };
    let transposed = MR * bl.kc + tokens.div_ceil(NR) * NR * bl.kc;
    if engine > transposed { engine } else { transposed }
}

/// Columns `jc .. jc + cols` of rows `kb .. kb + kc` of a row-major `B` (stride `ld`) as
/// `⌈cols / 16⌉` panels of `16 kc` floats: `bp[p 16 kc + q 16 + s] = B[kb + q][jc + 16 p + s]`, zero
/// past column `jc + cols`. Each row of `B` is read once, front to back (a panel at a time would
/// read 64 bytes from each of `kc` rows `ld` floats apart, which the caches and prefetchers serve
/// badly when `ld` is a multiple of 1024).
#[inline(always)]
fn pack_b_block(src: &[f32], ld: usize, jc: usize, cols: usize, kb: usize, kc: usize, bp: &mut [f32]) {
    let (full, rest) = (cols / NR, cols % NR);
    for q in 0..kc {
        let row = &src[(kb + q) * ld + jc..][..cols];
        for (p, chunk) in row.chunks_exact(NR).enumerate() {
            bp[p * kc * NR + q * NR..][..NR].copy_from_slice(chunk);
        }
        if rest != 0 {
            let dst = &mut bp[full * kc * NR + q * NR..][..NR];
            dst[..rest].copy_from_slice(&row[full * NR..]);
            dst[rest..].fill(0.0);
        }
    }
}

/// Where a tile's left operand `P[6×kc]` lives: `P[i][q] = ap[Self::at(i, q, ld)]`.
pub(super) trait Left {
    /// The offset of `P[i][q]` from the operand's start, for a matrix of stride `ld`.
    fn at(i: usize, q: usize, ld: usize) -> usize;
}

/// A packed micro-panel, `ap[q 6 + i]` (`ld` unused).
pub(super) struct Packed;
/// Six rows of a row-major matrix, read in place: `ap[i ld + q]` (`W` of `Cᵀ = W · Aᵀ`).
pub(super) struct Rows;
/// Six columns of a row-major matrix, read in place: `ap[q ld + i]` (`Bᵀ` of `Cᵀ = Bᵀ · Aᵀ`).
pub(super) struct Cols;

impl Left for Packed {
    #[inline]
    fn at(i: usize, q: usize, _: usize) -> usize {
        q * MR + i
    }
}

impl Left for Rows {
    #[inline]
    fn at(i: usize, q: usize, ld: usize) -> usize {
        i * ld + q
    }
}

impl Left for Cols {
    #[inline]
    fn at(i: usize, q: usize, ld: usize) -> usize {
        q * ld + i
    }
}

/// `C[m×n] += A[m×k] · R` on the engine, `R = B` or (`TRANS`) `Wᵀ`, for `m >= MIN_ROWS`. Loop
/// order: `k` blocks of `kc`, column blocks of `nc` (for `B` packed once per block), row blocks
/// (packed once per column block), panels (for `Wᵀ` transposed just before their tiles use them,
/// still in L1), 6-row tiles.
///
/// # Safety
/// The instruction set of `E` is present; the slices hold the shapes with their strides (checked
/// by the caller); `scratch` has [`scratch_len`] floats.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn packed<E: Engine, const TRANS: bool>(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    r: &[f32],
    ldr: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    let bl = E::blocking();
    let (mc, nc) = (bl.row_block(m, MR), bl.nc);
    let (ap, bp) = scratch.split_at_mut(mc * bl.kc);
    let pc = c.as_mut_ptr();
    let mut kb = 0;
    while kb < k {
        let kc = bl.kc.min(k - kb);
        let mut jc = 0;
        while jc < n {
            let cols = nc.min(n - jc);
            if !TRANS {
                pack_b_block(r, ldr, jc, cols, kb, kc, bp);
            }
            let mut ic = 0;
            while ic < m {
                let rows = mc.min(m - ic);
                portable::pack_a::<MR>(rows, kb, kc, &a[ic * lda..], lda, ap);
                for p in 0..cols.div_ceil(NR) {
                    let (j, nr) = (jc + p * NR, NR.min(cols - p * NR));
                    // `Wᵀ` panels are transposed just before their tiles use them (still in L1);
                    // `B`'s come from the block packed above.
                    let panel = if TRANS {
                        // SAFETY: the instruction set is present (contract); rows j .. j + nr <= n
                        // of W, columns kb .. kb + kc <= k; the scratch holds a panel.
                        unsafe { E::pack_bt(r, ldr, j, nr, kb, kc, bp) };
                        &bp[..kc * NR]
                    } else {
                        &bp[p * kc * NR..][..kc * NR]
                    };
                    let mut i = 0;
                    while i < rows {
                        let mr = MR.min(rows - i);
                        // SAFETY: micro-panel i / 6 of the packed row block (6 kc floats from i kc),
                        // one packed panel (16 kc floats), rows ic + i .. + mr <= m and columns
                        // j .. j + nr <= n of the checked C.
                        let (pa, pcij) = (ap[i * kc..].as_ptr(), pc.wrapping_add((ic + i) * ldc + j));
                        unsafe { E::micro::<Packed, false>(kc, pa, 0, panel.as_ptr(), pcij, ldc, mr, nr) };
                        i += MR;
                    }
                }
                ic += rows;
            }
            jc += cols;
        }
        kb += kc;
    }
}

/// `C[m×n] += A[m×k] · R` as `Cᵀ = Rᵀ · Aᵀ`, `R = Wᵀ` (`TRANS`, `W` is `[n×k]`) or `B` (`[k×n]`):
/// `Aᵀ` is `⌈m / 16⌉` 16-column panels per `k` block ([`Engine::pack_bt`] of `A`), and `Rᵀ` is the
/// left operand six rows at a time, read in place and kept in L1 across the panels: rows of `W`
/// ([`Rows`]) or columns of `B` ([`Cols`]); the last `n % 6` are packed, zero-padded. `R` is read
/// once and never packed, where [`packed`] would copy (for `W`: transpose) all of it for every
/// call. The tiles add into `C` through transposed stores.
///
/// # Safety
/// The instruction set of `E` is present; the slices hold the shapes with their strides (checked
/// by the caller); `m <= transposed_rows` of [`Engine::blocking`]; `scratch` has [`scratch_len`]
/// floats for `m` rows.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn transposed<E: Engine, const TRANS: bool>(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    r: &[f32],
    ldr: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    let kc_max = E::blocking().kc;
    let (ap, bp) = scratch.split_at_mut(MR * kc_max);
    let pc = c.as_mut_ptr();
    let full = n / MR * MR;
    let panels = m.div_ceil(NR);
    let mut kb = 0;
    while kb < k {
        let kc = kc_max.min(k - kb);
        for p in 0..panels {
            // SAFETY: the instruction set is present (contract); rows 16 p .. 16 p + 16 (at most m)
            // of A, columns kb .. kb + kc <= k; panel p of the scratch.
            unsafe { E::pack_bt(a, lda, p * NR, NR.min(m - p * NR), kb, kc, &mut bp[p * kc * NR..]) };
        }
        let mut i = 0;
        while i < full {
            for p in 0..panels {
                let (panel, nr) = (bp[p * kc * NR..].as_ptr(), NR.min(m - p * NR));
                // SAFETY: rows i .. i + 6 <= n of W from column kb (kc floats each), or rows kb .. kb + kc
                // of B from column i (6 floats each); packed panel p (16 kc floats); columns i .. i + 6
                // of rows 16 p .. 16 p + nr <= m of the checked C.
                unsafe {
                    let pcp = pc.add(p * NR * ldc + i);
                    if TRANS {
                        E::micro::<Rows, true>(kc, r.as_ptr().add(i * ldr + kb), ldr, panel, pcp, ldc, MR, nr);
                    } else {
                        E::micro::<Cols, true>(kc, r.as_ptr().add(kb * ldr + i), ldr, panel, pcp, ldc, MR, nr);
                    }
                }
            }
            i += MR;
        }
        if full < n {
            let rest = n - full;
            // The same micro-panel layout either way: rows of W interleaved, or B's columns as one
            // 6-wide panel (`ap[q 6 + i]`).
            if TRANS {
                portable::pack_a::<MR>(rest, kb, kc, &r[full * ldr..], ldr, ap);
            } else {
                portable::pack_b::<MR>(kb, kc, full, rest, r, ldr, ap);
            }
            for p in 0..panels {
                let (panel, nr) = (bp[p * kc * NR..].as_ptr(), NR.min(m - p * NR));
                // SAFETY: one packed micro-panel (6 kc floats), packed panel p, columns full .. n of
                // rows 16 p .. 16 p + nr <= m of the checked C.
                unsafe {
                    E::micro::<Packed, true>(kc, ap.as_ptr(), 0, panel, pc.add(p * NR * ldc + full), ldc, rest, nr);
                };
            }
        }
        kb += kc;
    }
}

/// `C[m×n] += A[m×k] Rᵀ` (`TRANS`: `gemm_nt`, `R = W` is `[n×k]`) or `C += A R` (`gemm_nn`, `R = B`
/// is `[k×n]`), bounds and scratch checked by the caller: on the packed engine from [`MIN_ROWS`]
/// rows (as [`transposed`] up to `transposed_rows` rows for `gemm_nt`, 16 for `gemm_nn`), else a
/// few rows at a time reading `R` once per group ([`dot_rows`] for two rows, [`Engine::nn_stream`]
/// for four).
///
/// # Safety
/// The instruction set of `E` is present; the slices hold the shapes with their strides and
/// `scratch` has [`scratch_len`] floats (checked by the caller).
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemm<E: Engine, const TRANS: bool>(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    r: &[f32],
    ldr: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    // `Bᵀ`'s columns read in place are `ldb` floats apart: past one panel of rows the strips'
    // cache lines collide in L1 (A/B on AVX2: 64x960 forward + gradient 0.88x), so `gemm_nn`
    // stops at 16.
    if m >= MIN_ROWS && (m <= NR || TRANS && m <= E::blocking().transposed_rows) {
        // SAFETY: as this function's; m <= transposed_rows (the scratch holds that many rows of
        // panels).
        unsafe { E::transposed::<TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        return;
    }
    if m >= MIN_ROWS {
        // SAFETY: as this function's.
        unsafe { E::packed::<TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        return;
    }
    let (pa, pr, pc) = (a.as_ptr(), r.as_ptr(), c.as_mut_ptr());
    let group = if TRANS { 2 } else { 4 };
    let mut i = 0;
    while i < m {
        // SAFETY: the instruction set is present (contract); rows i .. min(i + group, m) of A and C
        // and all of R lie in the checked slices.
        unsafe {
            let (pa, pc) = (pa.add(i * lda), pc.add(i * ldc));
            match (TRANS, m - i) {
                (true, 1) => dot_rows::<E, 1, 8>(n, k, pa, lda, pr, ldr, pc, ldc),
                (true, _) => dot_rows::<E, 2, 4>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, 1) => E::nn_stream::<1>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, 2) => E::nn_stream::<2>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, 3) => E::nn_stream::<3>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, _) => E::nn_stream::<4>(n, k, pa, lda, pr, ldr, pc, ldc),
            }
        }
        i += group;
    }
}

/// `C[R×n] += A[R×k] Wᵀ` for `R <= 2` rows: `NW` rows of `W` at a time (`NW` a multiple of 4), each
/// read once for all `R` rows, and the last `n % NW` rows of `W` one by one.
///
/// # Safety
/// The instruction set of `E` is present; `a` has `R` rows (stride `lda`) and `w` `n` rows (stride
/// `ldw`) of `k` readable floats; `c` has `R` rows (stride `ldc`) of `n` writable floats.
#[allow(clippy::too_many_arguments)]
unsafe fn dot_rows<E: Engine, const R: usize, const NW: usize>(
    n: usize,
    k: usize,
    a: *const f32,
    lda: usize,
    w: *const f32,
    ldw: usize,
    c: *mut f32,
    ldc: usize,
) {
    // Tile t takes rows t, t + step, .., t + (NW - 1) step: NW long runs of consecutive rows, each
    // read front to back, where NW adjacent rows would be NW short streams of one row each.
    let step = n / NW;
    for t in 0..step {
        // SAFETY: rows t + u step < NW step <= n of W and columns t + u step of C, u < NW (the
        // caller's bounds).
        unsafe { E::dot_tile::<R, NW>(k, a, lda, w.add(t * ldw), step * ldw, c.add(t), ldc, step) };
    }
    for j in NW * step..n {
        // SAFETY: row j < n of W, column j of C.
        unsafe { E::dot_tile::<R, 1>(k, a, lda, w.add(j * ldw), ldw, c.add(j), ldc, 1) };
    }
}
