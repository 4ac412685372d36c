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
//! Fewer than [`engine::MIN_ROWS`] rows would leave most of a 6-row tile idle; those products read the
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
use super::engine::{self, Engine, Left, MR, NR};

/// The AVX2 + FMA kernels of the shared engine ([`engine`]).
pub(super) struct Avx2;

/// This machine's blocks for the engine (16-column panels, 6-row tiles).
pub(super) fn blocking() -> Blocking {
    Blocking::for_machine(NR, MR)
}

engine::impl_engine!(Avx2, "avx2,fma");

/// One right-hand panel of `Wᵀ` (`W` is `[n×k]`, stride `ld`): columns `j .. j + nr` (`nr <= 16`),
/// `k` range `kb .. kb + kc`, `bp[q 16 + s] = W[j + s][kb + q]`, zero for `s >= nr` (the layout of
/// [`engine`]'s `B` panels).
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

/// `[Σ v[0], Σ v[1], Σ v[2], Σ v[3]]`, each `Σ` the sum of the 8 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsum4(v: &[__m256]) -> __m128 {
    // Per 128-bit half: [Σ v0, Σ v1, Σ v2, Σ v3] over that half's four lanes.
    let t = _mm256_hadd_ps(_mm256_hadd_ps(v[0], v[1]), _mm256_hadd_ps(v[2], v[3]));
    _mm_add_ps(_mm256_castps256_ps128(t), _mm256_extractf128_ps::<1>(t))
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
