//! AVX2 + FMA path (8 `f32` lanes, 16 vector registers), for CPUs without AVX-512.
//!
//! Both products run on one packed outer-product engine, in the manner of BLIS's Haswell kernels:
//! a 6 × 16 register tile (12 accumulators, 2 right-hand vectors, 1 broadcast: 15 of the 16
//! registers), the left operand packed into 6-row micro-panels interleaved along `k`
//! (`ap[q * 6 + r]`, so a `k` step's six broadcasts read consecutive floats), the right operand into
//! 16-column panels (`bp[q * 16 + s]`, one panel stays in L1 while the tiles of a row block use it):
//! for `gemm_nn` a whole column block of them copied row by row from `B` (each row read once, in
//! order), for `gemm_nt` one panel at a time, transposed 8 × 8 from `W` just before its tiles use it
//! (so it is still in L1; the rows of `W` are read in order either way). Loop order: `k` blocks of
//! `kc`, column blocks of `nc`, row blocks (packed once per column block), panels, 6-row tiles;
//! `kc`, `nc` and `mc` come from the caches ([`Blocking`]), and for the corrector's products (at
//! most a few thousand rows and columns) each `k` block packs both operands once. The interleaved
//! A/B runs that chose this (`products` bench, AMD EPYC, AVX2, 5 rounds): the `B` block against
//! panels packed one at a time from `B`, forward + gradient passes 1.08x (256x2048) and 1.19x
//! (64x960) faster; the same block for `Wᵀ` too, forward passes 0.95x and 0.93x.
//!
//! Products with few rows (the corrector's tokens) run the engine the other way round, `Cᵀ = W · Aᵀ`
//! (`gemm_nt`, up to [`Blocking::transposed_rows`] rows: 128 on a 512 KiB L2) or `Cᵀ = Bᵀ · Aᵀ`
//! (`gemm_nn`, up to 16 rows) ([`transposed`]): `Aᵀ` is packed into 16-column panels, and the rows
//! of `W` (columns of `B`) are the left operand read in place, so the weights are read once and
//! never packed per call. Interleaved A/B (`fixtures/bench_ab_products.py`, this EPYC): 16x256
//! forward 1.22x and forward + gradient 1.21x faster at 16 rows; `gemm_nt` up to 128 rows, 64x960
//! forward 1.10x; `gemm_nn` up to 64 rows, 64x960 forward + gradient 0.88x (the columns of `B`
//! sit `ldb` floats apart, and the strips' cache lines collide in L1), so it stops at one panel. A
//! tile of `Cᵀ` reaches `C` through two 8 × 8 register transposes (six floats per row of `C`);
//! stored a float at a time it took a fifth of the tile's time.
//!
//! Fewer than [`MIN_ROWS`] rows would leave most of a 6-row tile idle; those products read the
//! weights once instead: `gemm_nt` as dot products (one row of `A` against eight rows of `W`, or two
//! against four: eight accumulator chains either way, enough for 2 FMA ports × 4 cycles of latency),
//! `gemm_nn` by streaming four rows of `B` at a time into every row of `C`. Those rows are `n / 8`
//! (`k / 4`) apart, not adjacent, so that each of the eight (four) memory streams runs through
//! consecutive rows instead of ending after one: these products are bound by memory bandwidth, and a
//! core gets far more of it from several long streams. A/B (`fixtures/bench_ab_products.py`, 15
//! rounds, this EPYC): 1x512 forward 1.24x, forward + gradient 1.38x faster.

use core::arch::x86_64::{
    __m128, __m128i, __m256, _mm_add_ps, _mm_castps_si128, _mm_castsi128_ps, _mm_loadl_epi64, _mm_loadu_ps,
    _mm_storel_epi64, _mm_storeu_ps, _mm256_add_ps, _mm256_broadcast_ss, _mm256_castps256_ps128, _mm256_extractf128_ps,
    _mm256_fmadd_ps, _mm256_hadd_ps, _mm256_loadu_ps, _mm256_permute2f128_ps, _mm256_set1_ps, _mm256_setzero_ps,
    _mm256_shuffle_ps, _mm256_storeu_ps, _mm256_unpackhi_ps, _mm256_unpacklo_ps,
};

use super::blocking::{Blocking, spread_groups};
use super::dims::GemmDims;
use super::portable;

/// Rows of the register tile.
const MR: usize = 6;
/// Columns of the register tile (two vectors).
const NR: usize = 16;
/// Products with fewer rows of `A` run the portable kernels (see the module documentation).
pub(super) const MIN_ROWS: usize = MR;

/// This machine's blocks for the engine (16-column panels, 6-row tiles).
pub(super) fn blocking() -> Blocking {
    Blocking::for_machine(NR, MR)
}

/// Floats of scratch the engine needs for at most `m` rows and `n` columns (any `k`) with blocks
/// `bl`: one packed row block (at most `min(m, mc)` rows rounded up to whole tiles, the most that
/// [`Blocking::row_block`] gives for any row count up to `m`) and one packed column block (at most
/// `min(n, nc)` columns in whole panels). Monotone in `m` and `n`.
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

/// One right-hand panel of `Wᵀ` (`W` is `[n×k]`, stride `ld`): columns `j .. j + nr` (`nr <= 16`),
/// `k` range `kb .. kb + kc`, `bp[q 16 + s] = W[j + s][kb + q]`, zero for `s >= nr` (the layout of
/// [`pack_b_block`]'s panels).
fn pack_bt(src: &[f32], ld: usize, j: usize, nr: usize, kb: usize, kc: usize, bp: &mut [f32]) {
    let bp = &mut bp[..kc * NR];
    if nr < NR {
        bp.fill(0.0);
    }
    // Whole 8 × 8 blocks by in-register transposes, the ragged rest by scalar copies.
    let (s8, q8) = (nr / 8 * 8, kc / 8 * 8);
    for s0 in (0..s8).step_by(8) {
        for q0 in (0..q8).step_by(8) {
            // SAFETY: rows j + s0 .. j + s0 + 8 <= j + nr of the right operand, columns
            // kb + q0 .. kb + q0 + 8 <= kb + kc, each inside `src` (the caller checked the
            // operand for these rows and columns); 8 rows of `bp` from (q0, s0), inside its
            // `16 kc` floats. AVX2 is present (this engine's precondition).
            unsafe { transpose8(src.as_ptr().add((j + s0) * ld + kb + q0), ld, bp.as_mut_ptr().add(q0 * NR + s0)) };
        }
    }
    for s in 0..nr {
        let row = &src[(j + s) * ld + kb..][..kc];
        let from = if s < s8 { q8 } else { 0 };
        for (q, v) in row.iter().enumerate().skip(from) {
            bp[q * NR + s] = *v;
        }
    }
}

/// `dst[u * 16 + t] = src[t * ld + u]` for `t, u < 8`: one 8 × 8 block into a right-hand panel.
///
/// # Safety
/// AVX2; `src` has 8 rows (stride `ld`) of 8 readable floats, `dst` 8 rows (stride 16) of 8
/// writable floats.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn transpose8(src: *const f32, ld: usize, dst: *mut f32) {
    // SAFETY: rows t < 8 of src, 8 floats each (contract).
    let r: [__m256; 8] = core::array::from_fn(|t| unsafe { _mm256_loadu_ps(src.add(t * ld)) });
    for (u, v) in transpose8x8(r).iter().enumerate() {
        // SAFETY: row u < 8 of dst, 8 floats (contract).
        unsafe { _mm256_storeu_ps(dst.add(u * NR), *v) };
    }
}

/// The 8 × 8 transpose in registers: lane `t` of output `u` is lane `u` of input `t`.
#[inline]
#[target_feature(enable = "avx2")]
fn transpose8x8(r: [__m256; 8]) -> [__m256; 8] {
    // Pairs of rows interleaved, then quadruples, then the 128-bit halves swapped into place.
    let t0 = _mm256_unpacklo_ps(r[0], r[1]);
    let t1 = _mm256_unpackhi_ps(r[0], r[1]);
    let t2 = _mm256_unpacklo_ps(r[2], r[3]);
    let t3 = _mm256_unpackhi_ps(r[2], r[3]);
    let t4 = _mm256_unpacklo_ps(r[4], r[5]);
    let t5 = _mm256_unpackhi_ps(r[4], r[5]);
    let t6 = _mm256_unpacklo_ps(r[6], r[7]);
    let t7 = _mm256_unpackhi_ps(r[6], r[7]);
    let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
    let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
    let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
    let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
    let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
    let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
    let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
    let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
    [
        _mm256_permute2f128_ps::<0x20>(u0, u4),
        _mm256_permute2f128_ps::<0x20>(u1, u5),
        _mm256_permute2f128_ps::<0x20>(u2, u6),
        _mm256_permute2f128_ps::<0x20>(u3, u7),
        _mm256_permute2f128_ps::<0x31>(u0, u4),
        _mm256_permute2f128_ps::<0x31>(u1, u5),
        _mm256_permute2f128_ps::<0x31>(u2, u6),
        _mm256_permute2f128_ps::<0x31>(u3, u7),
    ]
}

/// `dst[0..6] += v[0..6]`: four floats and two, so that the seventh and eighth are not touched.
///
/// # Safety
/// AVX2; `dst` has 6 writable floats.
#[inline]
#[target_feature(enable = "avx2")]
unsafe fn add6(dst: *mut f32, v: __m256) {
    // SAFETY: floats 0 .. 4 and 4 .. 6 of dst (contract); the 64-bit moves need no alignment.
    unsafe {
        _mm_storeu_ps(dst, _mm_add_ps(_mm_loadu_ps(dst), _mm256_castps256_ps128(v)));
        // `movq` has no alignment requirement, whatever the pointer type says.
        #[allow(clippy::cast_ptr_alignment)]
        let tail = dst.add(4).cast::<__m128i>();
        let sum = _mm_add_ps(_mm_castsi128_ps(_mm_loadl_epi64(tail)), _mm256_extractf128_ps::<1>(v));
        _mm_storel_epi64(tail, _mm_castps_si128(sum));
    }
}

/// Where a tile's left operand `P[6×kc]` lives: `P[i][q] = ap[Self::at(i, q, ld)]`.
trait Left {
    /// The offset of `P[i][q]` from the operand's start, for a matrix of stride `ld`.
    fn at(i: usize, q: usize, ld: usize) -> usize;
}

/// A packed micro-panel, `ap[q 6 + i]` (`ld` unused).
struct Packed;
/// Six rows of a row-major matrix, read in place: `ap[i ld + q]` (`W` of `Cᵀ = W · Aᵀ`).
struct Rows;
/// Six columns of a row-major matrix, read in place: `ap[q ld + i]` (`Bᵀ` of `Cᵀ = Bᵀ · Aᵀ`).
struct Cols;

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

/// `T[mr×nr] += P[6×kc] · Q[kc×16]` restricted to its first `mr` rows and `nr` columns, `Q` the
/// packed panel `bp`, `P` at `ap` laid out as `L` says (stride `lda`). The tile `T` is `C`
/// (`c[i ldc + s]`) or, with `TC`, `Cᵀ` (`c[s ldc + i]`).
///
/// # Safety
/// AVX2 and FMA are available; `bp` has `16 kc` readable floats and `ap` every `P[i][q]`, `i < 6`,
/// `q < kc` (a packed panel holds its zero padding; read in place, `mr = 6`); `c` has `mr <= 6`
/// rows (stride `ldc`) of `nr <= 16` writable floats, or with `TC` `nr` rows of `mr`.
#[inline(never)] // its own function: LLVM then keeps the 12 accumulators in registers
#[target_feature(enable = "avx2,fma")]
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
) {
    let mut acc = [[_mm256_setzero_ps(); 2]; MR];
    let step = |acc: &mut [[__m256; 2]; MR], q: usize| {
        // SAFETY: q < kc: inside both panels (contract).
        let (b0, b1) = unsafe { (_mm256_loadu_ps(bp.add(q * NR)), _mm256_loadu_ps(bp.add(q * NR + 8))) };
        for (i, row) in acc.iter_mut().enumerate() {
            // SAFETY: P[i][q] with i < 6, q < kc (contract).
            let x = unsafe { _mm256_broadcast_ss(&*ap.add(L::at(i, q, lda))) };
            row[0] = _mm256_fmadd_ps(x, b0, row[0]);
            row[1] = _mm256_fmadd_ps(x, b1, row[1]);
        }
    };
    // Four `k` steps per loop trip: the loop's own instructions then cost little of the front end.
    let quads = kc / 4;
    for g in 0..quads {
        for u in 0..4 {
            step(&mut acc, 4 * g + u);
        }
    }
    for q in 4 * quads..kc {
        step(&mut acc, q);
    }
    if !TC && mr == MR && nr == NR {
        for (i, row) in acc.iter().enumerate() {
            // SAFETY: row i < 6 of C has 16 writable floats (contract, full tile).
            unsafe {
                let ci = c.add(i * ldc);
                _mm256_storeu_ps(ci, _mm256_add_ps(_mm256_loadu_ps(ci), row[0]));
                _mm256_storeu_ps(ci.add(8), _mm256_add_ps(_mm256_loadu_ps(ci.add(8)), row[1]));
            }
        }
        return;
    }
    if TC && mr == MR {
        // Cᵀ: each of the tile's columns is 6 consecutive floats of a row of C. Two 8 × 8
        // transposes (rows 6 and 7 zero) turn the 12 accumulators into those columns.
        let zero = _mm256_setzero_ps();
        for half in [0, 1] {
            let cols = transpose8x8([
                acc[0][half],
                acc[1][half],
                acc[2][half],
                acc[3][half],
                acc[4][half],
                acc[5][half],
                zero,
                zero,
            ]);
            for (u, v) in cols.iter().enumerate().take(nr.saturating_sub(8 * half)) {
                // SAFETY: row 8 half + u < nr of Cᵀ's tile holds 6 floats of C (contract).
                unsafe { add6(c.add((8 * half + u) * ldc), *v) };
            }
        }
        return;
    }
    let mut tile = [[0.0f32; NR]; MR];
    for (t, row) in tile.iter_mut().zip(&acc) {
        // SAFETY: 16 floats of a local row.
        unsafe {
            _mm256_storeu_ps(t.as_mut_ptr(), row[0]);
            _mm256_storeu_ps(t.as_mut_ptr().add(8), row[1]);
        }
    }
    for (i, t) in tile.iter().enumerate().take(mr) {
        for (s, v) in t.iter().enumerate().take(nr) {
            let at = if TC { s * ldc + i } else { i * ldc + s };
            // SAFETY: row i < mr, column s < nr of the tile, inside C or Cᵀ (contract).
            unsafe { *c.add(at) += *v };
        }
    }
}

/// `C[m×n] += A[m×k] · R` on the engine, `R = B` or (`TRANS`) `Wᵀ`, for `m >= MIN_ROWS`.
///
/// # Safety
/// AVX2 and FMA are available; the slices hold the shapes with their strides (checked by the
/// caller); `scratch` has [`scratch_len`] floats.
#[target_feature(enable = "avx2,fma")]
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
    let GemmDims { m, n, k } = dims;
    let bl = blocking();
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
                        pack_bt(r, ldr, j, nr, kb, kc, bp);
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
                        unsafe { micro::<Packed, false>(kc, pa, 0, panel.as_ptr(), pcij, ldc, mr, nr) };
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
/// `Aᵀ` is `⌈m / 16⌉` 16-column panels per `k` block ([`pack_bt`] of `A`), and `Rᵀ` is the left
/// operand six rows at a time, read in place and kept in L1 across the panels: rows of `W`
/// ([`Rows`]) or columns of `B` ([`Cols`]); the last `n % 6` are packed, zero-padded. `R` is read
/// once and never packed, where [`packed`] would copy (for `W`: transpose) all of it for every
/// call. The tiles add into `C` through transposed stores.
///
/// # Safety
/// AVX2 and FMA are available; the slices hold the shapes with their strides (checked by the
/// caller); `m <= transposed_rows` of [`blocking`]; `scratch` has [`scratch_len`] floats for `m`
/// rows.
#[target_feature(enable = "avx2,fma")]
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
    let GemmDims { m, n, k } = dims;
    let kc_max = blocking().kc;
    let (ap, bp) = scratch.split_at_mut(MR * kc_max);
    let pc = c.as_mut_ptr();
    let full = n / MR * MR;
    let panels = m.div_ceil(NR);
    let mut kb = 0;
    while kb < k {
        let kc = kc_max.min(k - kb);
        for p in 0..panels {
            pack_bt(a, lda, p * NR, NR.min(m - p * NR), kb, kc, &mut bp[p * kc * NR..]);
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
                        micro::<Rows, true>(kc, r.as_ptr().add(i * ldr + kb), ldr, panel, pcp, ldc, MR, nr);
                    } else {
                        micro::<Cols, true>(kc, r.as_ptr().add(kb * ldr + i), ldr, panel, pcp, ldc, MR, nr);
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
                unsafe { micro::<Packed, true>(kc, ap.as_ptr(), 0, panel, pc.add(p * NR * ldc + full), ldc, rest, nr) };
            }
        }
        kb += kc;
    }
}

/// `C[m×n] += A[m×k] Rᵀ` (`TRANS`: `gemm_nt`, `R = W` is `[n×k]`) or `C += A R` (`gemm_nn`, `R = B`
/// is `[k×n]`), bounds and scratch checked by the caller, AVX2 and FMA present: on the packed engine
/// from [`MIN_ROWS`] rows (as [`transposed`] up to `transposed_rows` rows for `gemm_nt`, 16 for
/// `gemm_nn`), else a few rows at a time reading `R` once per group ([`dot_rows`] for two rows,
/// [`nn_stream`] for four).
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
    let GemmDims { m, n, k } = dims;
    // `Bᵀ`'s columns read in place are `ldb` floats apart: past one panel of rows the strips'
    // cache lines collide in L1 (A/B: 64x960 forward + gradient 0.88x), so `gemm_nn` stops at 16.
    if m >= MIN_ROWS && (m <= NR || TRANS && m <= blocking().transposed_rows) {
        // SAFETY: as below; m <= transposed_rows (the scratch holds that many rows of panels).
        unsafe { transposed::<TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        return;
    }
    if m >= MIN_ROWS {
        // SAFETY: this path is only chosen when AVX2 and FMA are present; slices and scratch
        // checked by the caller.
        unsafe { packed::<TRANS>(dims, a, lda, r, ldr, c, ldc, scratch) };
        return;
    }
    let (pa, pr, pc) = (a.as_ptr(), r.as_ptr(), c.as_mut_ptr());
    let group = if TRANS { 2 } else { 4 };
    let mut i = 0;
    while i < m {
        // SAFETY: AVX2 and FMA present (this path's precondition); rows i .. min(i + group, m) of
        // A and C and all of R lie in the checked slices.
        unsafe {
            let (pa, pc) = (pa.add(i * lda), pc.add(i * ldc));
            match (TRANS, m - i) {
                (true, 1) => dot_rows::<1, 8>(n, k, pa, lda, pr, ldr, pc, ldc),
                (true, _) => dot_rows::<2, 4>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, 1) => nn_stream::<1>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, 2) => nn_stream::<2>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, 3) => nn_stream::<3>(n, k, pa, lda, pr, ldr, pc, ldc),
                (false, _) => nn_stream::<4>(n, k, pa, lda, pr, ldr, pc, ldc),
            }
        }
        i += group;
    }
}

/// `[Σ v[0], Σ v[1], Σ v[2], Σ v[3]]`, each `Σ` the sum of the 8 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsum4(v: &[__m256]) -> __m128 {
    // Per 128-bit half: [Σ v0, Σ v1, Σ v2, Σ v3] over that half's four lanes.
    let t = _mm256_hadd_ps(_mm256_hadd_ps(v[0], v[1]), _mm256_hadd_ps(v[2], v[3]));
    _mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps::<1>(t))
}

/// `C[R×n] += A[R×k] Wᵀ` for `R <= 2` rows: `NW` rows of `W` at a time (`NW` a multiple of 4), each
/// read once for all `R` rows, and the last `n % NW` rows of `W` one by one.
///
/// # Safety
/// AVX2 and FMA; `a` has `R` rows (stride `lda`) and `w` `n` rows (stride `ldw`) of `k` readable
/// floats; `c` has `R` rows (stride `ldc`) of `n` writable floats.
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn dot_rows<const R: usize, const NW: usize>(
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
        unsafe { dot_tile::<R, NW>(k, a, lda, w.add(t * ldw), step * ldw, c.add(t), ldc, step) };
    }
    for j in NW * step..n {
        // SAFETY: row j < n of W, column j of C.
        unsafe { dot_tile::<R, 1>(k, a, lda, w.add(j * ldw), ldw, c.add(j), ldc, 1) };
    }
}

/// `C[R×NW] += A[R×k] W[NW×k]ᵀ`: `R·NW` dot products, 8 lanes at a time, the last `k % 8` terms
/// scalar. `NW` is 1 or a multiple of 4. Column `jj` of the tile is `c[i ldc + jj cs]`.
///
/// # Safety
/// AVX2 and FMA; rows `0..R` of `a` (stride `lda`) and `0..NW` of `w` (stride `ldw`) have `k`
/// readable floats; `c` has `R` rows (stride `ldc`) with `NW` writable floats `cs` apart.
#[inline]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx2,fma")]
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
    let mut acc = [[_mm256_setzero_ps(); NW]; R];
    let k8 = k / 8 * 8;
    let mut q = 0;
    while q < k8 {
        let mut x = [_mm256_setzero_ps(); R];
        for (i, xi) in x.iter_mut().enumerate() {
            // SAFETY: row i < R of A, columns q .. q + 8 <= k.
            *xi = unsafe { _mm256_loadu_ps(a.add(i * lda + q)) };
        }
        for jj in 0..NW {
            // SAFETY: row jj < NW of W, columns q .. q + 8 <= k.
            let wv = unsafe { _mm256_loadu_ps(w.add(jj * ldw + q)) };
            for (acc_i, xi) in acc.iter_mut().zip(&x) {
                acc_i[jj] = _mm256_fmadd_ps(*xi, wv, acc_i[jj]);
            }
        }
        q += 8;
    }
    for (i, acc_i) in acc.iter().enumerate() {
        let mut sums = [0.0f32; NW];
        if NW == 1 {
            let mut lanes = [0.0f32; 4];
            // SAFETY: `lanes` holds 4 floats. (The other three accumulators are zero vectors.)
            unsafe {
                _mm_storeu_ps(
                    lanes.as_mut_ptr(),
                    hsum4(&[acc_i[0], _mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps()]),
                );
            }
            sums[0] = lanes[0];
        } else {
            for (group, out) in acc_i.chunks_exact(4).zip(sums.chunks_exact_mut(4)) {
                // SAFETY: `out` holds 4 floats.
                unsafe { _mm_storeu_ps(out.as_mut_ptr(), hsum4(group)) };
            }
        }
        for (jj, s) in sums.iter_mut().enumerate() {
            for q in k8..k {
                // SAFETY: row i < R of A, row jj < NW of W, column q < k.
                *s += unsafe { *a.add(i * lda + q) * *w.add(jj * ldw + q) };
            }
            // SAFETY: row i < R, column jj cs of C.
            unsafe { *c.add(i * ldc + jj * cs) += *s };
        }
    }
}

/// `C[R×n] += A[R×k] B` for `R <= 4` rows: four rows of `B` at a time, `k / 4` apart, each read
/// once and multiplied into every row of `C` (which stays in L1); the last `n % 8` columns scalar.
///
/// # Safety
/// AVX2 and FMA; `a` has `R` rows (stride `lda`) of `k` floats, `b` `k` rows (stride `ldb`) of `n`,
/// `c` `R` rows (stride `ldc`) of `n` writable floats.
#[target_feature(enable = "avx2,fma")]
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
) {
    const U: usize = 4;
    let n8 = n / 8 * 8;
    // Adds `Σ_t A[i][rows[t]] B[rows[t]]` (t < u) into every row `i` of C.
    let group = |rows: [usize; U], u: usize| {
        // x[i][t] = A[i][rows[t]] broadcast (zero past u, so no row of B past k is ever read).
        let mut x = [[_mm256_setzero_ps(); U]; R];
        for (i, xi) in x.iter_mut().enumerate() {
            for (t, xt) in xi.iter_mut().enumerate().take(u) {
                // SAFETY: row i < R of A, column rows[t] < k.
                *xt = _mm256_set1_ps(unsafe { *a.add(i * lda + rows[t]) });
            }
        }
        let mut j = 0;
        while j < n8 {
            let mut bv = [_mm256_setzero_ps(); U];
            for (t, bt) in bv.iter_mut().enumerate().take(u) {
                // SAFETY: row rows[t] < k of B, columns j .. j + 8 <= n.
                *bt = unsafe { _mm256_loadu_ps(b.add(rows[t] * ldb + j)) };
            }
            for (i, xi) in x.iter().enumerate() {
                // SAFETY: row i < R of C, columns j .. j + 8 <= n.
                unsafe {
                    let p = c.add(i * ldc + j);
                    let mut v = _mm256_loadu_ps(p);
                    for (xt, bt) in xi.iter().zip(&bv) {
                        v = _mm256_fmadd_ps(*xt, *bt, v);
                    }
                    _mm256_storeu_ps(p, v);
                }
            }
            j += 8;
        }
        for jj in n8..n {
            for i in 0..R {
                // SAFETY: row i < R, column jj < n of C; rows rows[t] < k of B and columns of A.
                unsafe {
                    let mut acc = *c.add(i * ldc + jj);
                    for &q in &rows[..u] {
                        acc += *a.add(i * lda + q) * *b.add(q * ldb + jj);
                    }
                    *c.add(i * ldc + jj) = acc;
                }
            }
        }
    };
    spread_groups::<U>(k, group);
}
