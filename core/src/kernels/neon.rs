//! NEON path (`aarch64`: 4 `f32` lanes, 32 vector registers), the AVX2 engine's block structure on
//! 128-bit vectors. NEON is part of the `aarch64` baseline (every Cortex-A core a robot carries:
//! Jetson Orin's A78AE, Raspberry Pi 5's A76), so this path needs no run-time detection.
//!
//! Both products run on one packed outer-product engine with the AVX2 engine's 6 × 16 register tile,
//! here 24 accumulators of 4 lanes, 4 right-hand vectors and one broadcast: 29 of the 32 registers
//! (NEON has twice as many as AVX2, each half as wide, so the same tile fits). The packed layouts
//! are the AVX2 engine's: the left operand in 6-row micro-panels interleaved along `k`
//! (`ap[q * 6 + r]`), the right operand in 16-column panels (`bp[q * 16 + s]`), for `gemm_nn` a whole
//! column block copied row by row from `B`, for `gemm_nt` one panel at a time, transposed 4 × 4 from
//! `W` just before its tiles use it. Loop order: `k` blocks of `kc`, column blocks of `nc`, row
//! blocks, panels, 6-row tiles; `kc`, `nc` and `mc` come from [`Blocking`] on the caches that
//! [`cache_sizes`](super::cache_sizes) assumes for `aarch64` (no instruction tells user code the
//! sizes there).
//!
//! Products with few rows run the engine the other way round, `Cᵀ = W · Aᵀ` (`gemm_nt`, up to
//! [`Blocking::transposed_rows`] rows) or `Cᵀ = Bᵀ · Aᵀ` (`gemm_nn`, up to 16 rows), the weights
//! read in place as the left operand; a tile of `Cᵀ` reaches `C` through 4 × 4 register transposes
//! (rows 0 to 3 of the tile) and pairwise zips (rows 4 and 5). Fewer than [`engine::MIN_ROWS`] rows read the
//! weights once as long streams: `gemm_nt` as dot products (one row of `A` against eight rows of
//! `W`, or two against four: eight accumulator chains, enough for 2 FMA pipes × 4 cycles of latency
//! on a Cortex-A76 / A78), `gemm_nn` by streaming four rows of `B`, `k / 4` apart, into every row of
//! `C`.
//!
//! Every multiply-add is one fused `fmla` (as the x86 paths' `vfmadd`), so a product agrees with
//! the f64 product to within `1e-5 (1 + Σ |a b|)` per entry, the bound `tests/kernels.rs` checks
//! for every path; the order of the sums differs from the other paths', so the bits may too.

use core::arch::aarch64::{
    float32x4_t, vadd_f32, vaddq_f32, vaddvq_f32, vdupq_n_f32, vfmaq_f32, vget_high_f32, vget_low_f32, vld1_f32,
    vld1q_dup_f32, vld1q_f32, vpaddq_f32, vreinterpretq_f32_f64, vreinterpretq_f64_f32, vst1_f32, vst1q_f32,
    vtrn1q_f32, vtrn1q_f64, vtrn2q_f32, vtrn2q_f64, vzip1q_f32, vzip2q_f32,
};

use super::blocking::{Blocking, spread_groups};
use super::dims::GemmDims;
use super::engine::{self, Engine, Left, MR, NR};

/// Vectors per tile row.
const NV: usize = NR / 4;

/// The NEON kernels of the shared engine ([`engine`]).
pub(super) struct Neon;

/// This machine's blocks for the engine (16-column panels, 6-row tiles).
pub(super) fn blocking() -> Blocking {
    Blocking::for_machine(NR, MR)
}

engine::impl_engine!(Neon, "neon");

/// The 4 × 4 transpose in registers: lane `t` of output `u` is lane `u` of input `t`.
#[inline]
#[target_feature(enable = "neon")]
fn transpose4(r: [float32x4_t; 4]) -> [float32x4_t; 4] {
    // Pairs of rows interleaved (lanes 0, 2 and 1, 3), then the 64-bit halves swapped into place.
    let t0 = vreinterpretq_f64_f32(vtrn1q_f32(r[0], r[1]));
    let t1 = vreinterpretq_f64_f32(vtrn2q_f32(r[0], r[1]));
    let t2 = vreinterpretq_f64_f32(vtrn1q_f32(r[2], r[3]));
    let t3 = vreinterpretq_f64_f32(vtrn2q_f32(r[2], r[3]));
    [
        vreinterpretq_f32_f64(vtrn1q_f64(t0, t2)),
        vreinterpretq_f32_f64(vtrn1q_f64(t1, t3)),
        vreinterpretq_f32_f64(vtrn2q_f64(t0, t2)),
        vreinterpretq_f32_f64(vtrn2q_f64(t1, t3)),
    ]
}

/// One right-hand panel of `Wᵀ` (`W` is `[n×k]`, stride `ld`): columns `j .. j + nr` (`nr <= 16`),
/// `k` range `kb .. kb + kc`, `bp[q 16 + s] = W[j + s][kb + q]`, zero for `s >= nr` (the layout of
/// [`engine`]'s `B` panels).
#[target_feature(enable = "neon")]
fn pack_bt(src: &[f32], ld: usize, j: usize, nr: usize, kb: usize, kc: usize, bp: &mut [f32]) {
    let bp = &mut bp[..kc * NR];
    if nr < NR {
        bp.fill(0.0);
    }
    // Whole 4 × 4 blocks by in-register transposes, the ragged rest by scalar copies.
    let (s4, q4) = (nr / 4 * 4, kc / 4 * 4);
    for s0 in (0..s4).step_by(4) {
        for q0 in (0..q4).step_by(4) {
            let at = (j + s0) * ld + kb + q0;
            // SAFETY: rows j + s0 .. j + s0 + 4 <= j + nr of the right operand, columns
            // kb + q0 .. kb + q0 + 4 <= kb + kc, each inside `src` (the caller checked the operand
            // for these rows and columns).
            let r: [float32x4_t; 4] = core::array::from_fn(|t| unsafe { vld1q_f32(src.as_ptr().add(at + t * ld)) });
            for (u, v) in transpose4(r).iter().enumerate() {
                // SAFETY: floats (q0 + u) 16 + s0 .. + 4 of `bp`, inside its `16 kc`.
                unsafe { vst1q_f32(bp.as_mut_ptr().add((q0 + u) * NR + s0), *v) };
            }
        }
    }
    for s in 0..nr {
        let row = &src[(j + s) * ld + kb..][..kc];
        let from = if s < s4 { q4 } else { 0 };
        for (q, v) in row.iter().enumerate().skip(from) {
            bp[q * NR + s] = *v;
        }
    }
}

/// `dst[0..4] += v`.
///
/// # Safety
/// `dst` has 4 writable floats.
#[inline]
#[target_feature(enable = "neon")]
unsafe fn add4(dst: *mut f32, v: float32x4_t) {
    // SAFETY: 4 floats of dst (contract).
    unsafe { vst1q_f32(dst, vaddq_f32(vld1q_f32(dst), v)) };
}

/// `T[mr×nr] += P[6×kc] · Q[kc×16]` restricted to its first `mr` rows and `nr` columns, `Q` the
/// packed panel `bp`, `P` at `ap` laid out as `L` says (stride `lda`). The tile `T` is `C`
/// (`c[i ldc + s]`) or, with `TC`, `Cᵀ` (`c[s ldc + i]`).
///
/// # Safety
/// `bp` has `16 kc` readable floats and `ap` every `P[i][q]`, `i < 6`, `q < kc` (a packed panel
/// holds its zero padding; read in place, `mr = 6`); `c` has `mr <= 6` rows (stride `ldc`) of
/// `nr <= 16` writable floats, or with `TC` `nr` rows of `mr`.
#[inline(never)] // its own function: LLVM then keeps the 24 accumulators in registers
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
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
    let mut acc = [[vdupq_n_f32(0.0); NV]; MR];
    let step = |acc: &mut [[float32x4_t; NV]; MR], q: usize| {
        // SAFETY: q < kc: inside the panel (contract).
        let b: [float32x4_t; NV] = core::array::from_fn(|v| unsafe { vld1q_f32(bp.add(q * NR + 4 * v)) });
        for (i, row) in acc.iter_mut().enumerate() {
            // SAFETY: P[i][q] with i < 6, q < kc (contract).
            let x = unsafe { vld1q_dup_f32(ap.add(L::at(i, q, lda))) };
            for (r, bv) in row.iter_mut().zip(&b) {
                *r = vfmaq_f32(*r, x, *bv);
            }
        }
    };
    // Four `k` steps per loop trip, as in the AVX2 engine.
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
            for (v, r) in row.iter().enumerate() {
                // SAFETY: row i < 6 of C has 16 writable floats (contract, full tile).
                unsafe { add4(c.add(i * ldc + 4 * v), *r) };
            }
        }
        return;
    }
    if TC && mr == MR {
        // Cᵀ: column s of the tile is 6 consecutive floats of row s of C. Rows 0 to 3 of the tile
        // through 4 × 4 transposes, rows 4 and 5 zipped into pairs.
        #[allow(clippy::needless_range_loop)] // `v` picks the same vector of six rows
        for v in 0..NV {
            let cols = transpose4([acc[0][v], acc[1][v], acc[2][v], acc[3][v]]);
            let pairs = [vzip1q_f32(acc[4][v], acc[5][v]), vzip2q_f32(acc[4][v], acc[5][v])];
            for (u, col) in cols.iter().enumerate() {
                let s = 4 * v + u;
                if s >= nr {
                    return;
                }
                let pair = if u % 2 == 0 { vget_low_f32(pairs[u / 2]) } else { vget_high_f32(pairs[u / 2]) };
                // SAFETY: row s < nr of Cᵀ's tile holds 6 floats of C (contract).
                unsafe {
                    let cs = c.add(s * ldc);
                    add4(cs, *col);
                    vst1_f32(cs.add(4), vadd_f32(vld1_f32(cs.add(4)), pair));
                }
            }
        }
        return;
    }
    let mut tile = [[0.0f32; NR]; MR];
    for (t, row) in tile.iter_mut().zip(&acc) {
        for (v, r) in row.iter().enumerate() {
            // SAFETY: 4 floats of a local row of 16.
            unsafe { vst1q_f32(t.as_mut_ptr().add(4 * v), *r) };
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

/// `C[R×NW] += A[R×k] W[NW×k]ᵀ`: `R·NW` dot products, 4 lanes at a time, the last `k % 4` terms
/// scalar. `NW` is 1 or a multiple of 4. Column `jj` of the tile is `c[i ldc + jj cs]`.
///
/// # Safety
/// Rows `0..R` of `a` (stride `lda`) and `0..NW` of `w` (stride `ldw`) have `k` readable floats; `c`
/// has `R` rows (stride `ldc`) with `NW` writable floats `cs` apart.
#[inline]
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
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
    let mut acc = [[vdupq_n_f32(0.0); NW]; R];
    let k4 = k / 4 * 4;
    let mut q = 0;
    while q < k4 {
        // SAFETY: row i < R of A, columns q .. q + 4 <= k.
        let x: [float32x4_t; R] = core::array::from_fn(|i| unsafe { vld1q_f32(a.add(i * lda + q)) });
        for jj in 0..NW {
            // SAFETY: row jj < NW of W, columns q .. q + 4 <= k.
            let wv = unsafe { vld1q_f32(w.add(jj * ldw + q)) };
            for (acc_i, xi) in acc.iter_mut().zip(&x) {
                acc_i[jj] = vfmaq_f32(acc_i[jj], *xi, wv);
            }
        }
        q += 4;
    }
    for (i, acc_i) in acc.iter().enumerate() {
        let mut sums = [0.0f32; NW];
        if NW == 1 {
            sums[0] = vaddvq_f32(acc_i[0]);
        } else {
            for (group, out) in acc_i.chunks_exact(4).zip(sums.chunks_exact_mut(4)) {
                // [Σ v0, Σ v1, Σ v2, Σ v3] by two rounds of pairwise adds.
                let s = vpaddq_f32(vpaddq_f32(group[0], group[1]), vpaddq_f32(group[2], group[3]));
                // SAFETY: `out` holds 4 floats.
                unsafe { vst1q_f32(out.as_mut_ptr(), s) };
            }
        }
        for (jj, s) in sums.iter_mut().enumerate() {
            for q in k4..k {
                // SAFETY: row i < R of A, row jj < NW of W, column q < k.
                *s += unsafe { *a.add(i * lda + q) * *w.add(jj * ldw + q) };
            }
            // SAFETY: row i < R, column jj cs of C.
            unsafe { *c.add(i * ldc + jj * cs) += *s };
        }
    }
}

/// `C[R×n] += A[R×k] B` for `R <= 4` rows: four rows of `B` at a time, `k / 4` apart, each read
/// once and multiplied into every row of `C` (which stays in L1); the last `n % 4` columns scalar.
///
/// # Safety
/// `a` has `R` rows (stride `lda`) of `k` floats, `b` `k` rows (stride `ldb`) of `n`, `c` `R` rows
/// (stride `ldc`) of `n` writable floats.
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "neon")]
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
    let n4 = n / 4 * 4;
    // Adds `Σ_t A[i][rows[t]] B[rows[t]]` (t < u) into every row `i` of C.
    let group = |rows: [usize; U], u: usize| {
        // x[i][t] = A[i][rows[t]] broadcast (zero past u, so no row of B past k is ever read).
        let mut x = [[vdupq_n_f32(0.0); U]; R];
        for (i, xi) in x.iter_mut().enumerate() {
            for (t, xt) in xi.iter_mut().enumerate().take(u) {
                // SAFETY: row i < R of A, column rows[t] < k.
                *xt = vdupq_n_f32(unsafe { *a.add(i * lda + rows[t]) });
            }
        }
        let mut j = 0;
        while j < n4 {
            let mut bv = [vdupq_n_f32(0.0); U];
            for (t, bt) in bv.iter_mut().enumerate().take(u) {
                // SAFETY: row rows[t] < k of B, columns j .. j + 4 <= n.
                *bt = unsafe { vld1q_f32(b.add(rows[t] * ldb + j)) };
            }
            for (i, xi) in x.iter().enumerate() {
                // SAFETY: row i < R of C, columns j .. j + 4 <= n.
                unsafe {
                    let p = c.add(i * ldc + j);
                    let mut v = vld1q_f32(p);
                    for (xt, bt) in xi.iter().zip(&bv) {
                        v = vfmaq_f32(v, *xt, *bt);
                    }
                    vst1q_f32(p, v);
                }
            }
            j += 4;
        }
        for jj in n4..n {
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
