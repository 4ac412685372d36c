//! Portable kernels: the same blocking as the SIMD paths, with register tiles held in fixed-size
//! arrays so that LLVM vectorizes the lane loops for whatever the compile-time target offers.
//!
//! No `unsafe`: the tiles index sub-slices whose lengths the blocking loops fix, which lets LLVM
//! drop most bounds checks.
//!
//! `#[inline(always)]` is deliberate: the AVX2 path re-compiles these functions inside
//! `#[target_feature]` wrappers, which only works when they are inlined there.
#![allow(clippy::inline_always)]

use super::dims::{GemmDims, NN_KC};

/// SIMD lanes of a dot-product accumulator (8 = one AVX register, two SSE registers).
const LANES: usize = 8;
/// `gemm_nt` register tile: `NT_MR` rows of `A` times `NT_NR` rows of `W`.
const NT_MR: usize = 4;
const NT_NR: usize = 4;
/// `gemm_nt` `k` block (floats of one row of a tile that stays in L1).
const NT_KC: usize = 1024;
/// `gemm_nt` rows of `W` per L2 block.
const NT_NB: usize = 128;
/// `gemm_nn` micro-tile: `NN_MR` rows times `NN_NR` columns.
const NN_MR: usize = 4;
const NN_NR: usize = 16;

/// Sum of a lane array, pairwise.
#[inline(always)]
fn lane_sum(v: &[f32; LANES]) -> f32 {
    let a = [v[0] + v[4], v[1] + v[5], v[2] + v[6], v[3] + v[7]];
    (a[0] + a[2]) + (a[1] + a[3])
}

/// One `MR × NR` tile of `C += A Wᵀ` over `kc` (`a`, `w`: row starts, strides `lda`, `ldw`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn nt_tile<const MR: usize, const NR: usize>(
    kc: usize,
    a: &[f32],
    lda: usize,
    w: &[f32],
    ldw: usize,
    c: &mut [f32],
    ldc: usize,
) {
    let rows_a: [&[f32]; MR] = core::array::from_fn(|i| &a[i * lda..i * lda + kc]);
    let rows_w: [&[f32]; NR] = core::array::from_fn(|j| &w[j * ldw..j * ldw + kc]);
    let nc = kc / LANES;
    let ca: [&[[f32; LANES]]; MR] = core::array::from_fn(|i| &rows_a[i].as_chunks::<LANES>().0[..nc]);
    let cw: [&[[f32; LANES]]; NR] = core::array::from_fn(|j| &rows_w[j].as_chunks::<LANES>().0[..nc]);
    let mut acc = [[[0.0f32; LANES]; NR]; MR];
    for q in 0..nc {
        for i in 0..MR {
            let x = &ca[i][q];
            for j in 0..NR {
                let y = &cw[j][q];
                for l in 0..LANES {
                    acc[i][j][l] += x[l] * y[l];
                }
            }
        }
    }
    for i in 0..MR {
        for j in 0..NR {
            let mut s = lane_sum(&acc[i][j]);
            for p in nc * LANES..kc {
                s += rows_a[i][p] * rows_w[j][p];
            }
            c[i * ldc + j] += s;
        }
    }
}

/// An edge tile of any size up to `NT_MR × NT_NR`.
#[allow(clippy::too_many_arguments)]
fn nt_edge(mr: usize, nr: usize, kc: usize, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    for i in 0..mr {
        let ra = &a[i * lda..i * lda + kc];
        for j in 0..nr {
            let rw = &w[j * ldw..j * ldw + kc];
            let mut acc = [0.0f32; LANES];
            let (xa, ta) = ra.as_chunks::<LANES>();
            let (xw, tw) = rw.as_chunks::<LANES>();
            for (x, y) in xa.iter().zip(xw) {
                for l in 0..LANES {
                    acc[l] += x[l] * y[l];
                }
            }
            let mut s = lane_sum(&acc);
            for (x, y) in ta.iter().zip(tw) {
                s += x * y;
            }
            c[i * ldc + j] += s;
        }
    }
}

/// `C[m×n] += A[m×k] Wᵀ` (bounds already checked by the caller).
#[inline(always)]
pub(super) fn gemm_nt(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    let GemmDims { m, n, k } = dims;
    let mut kb = 0;
    while kb < k {
        let kc = NT_KC.min(k - kb);
        let mut nb = 0;
        while nb < n {
            let ne = (nb + NT_NB).min(n);
            let mut i = 0;
            while i < m {
                let mr = NT_MR.min(m - i);
                let mut j = nb;
                while j < ne {
                    let nr = NT_NR.min(ne - j);
                    let at = &a[i * lda + kb..];
                    let wt = &w[j * ldw + kb..];
                    let ct = &mut c[i * ldc + j..];
                    if mr == NT_MR && nr == NT_NR {
                        nt_tile::<NT_MR, NT_NR>(kc, at, lda, wt, ldw, ct, ldc);
                    } else {
                        nt_edge(mr, nr, kc, at, lda, wt, ldw, ct, ldc);
                    }
                    j += nr;
                }
                i += mr;
            }
            nb = ne;
        }
        kb += kc;
    }
}

/// Packs rows `[0, m)`, columns `[kb, kb + kc)` of `A` into `MR`-row micro-panels
/// (`ap[(p * kc + q) * MR + r] = A[p * MR + r][kb + q]`, zero past row `m`).
#[inline(always)]
pub(super) fn pack_a<const MR: usize>(m: usize, kb: usize, kc: usize, a: &[f32], lda: usize, ap: &mut [f32]) {
    let panels = m.div_ceil(MR);
    for p in 0..panels {
        let dst = &mut ap[p * kc * MR..(p + 1) * kc * MR];
        for r in 0..MR {
            let row = p * MR + r;
            if row < m {
                let src = &a[row * lda + kb..row * lda + kb + kc];
                for (q, v) in src.iter().enumerate() {
                    dst[q * MR + r] = *v;
                }
            } else {
                for q in 0..kc {
                    dst[q * MR + r] = 0.0;
                }
            }
        }
    }
}

/// Packs rows `[kb, kb + kc)`, columns `[jb, jb + nr)` of `B` into one `NR`-wide micro-panel
/// (`bp[q * NR + s] = B[kb + q][jb + s]`, zero past column `jb + nr`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn pack_b<const NR: usize>(
    kb: usize,
    kc: usize,
    jb: usize,
    nr: usize,
    b: &[f32],
    ldb: usize,
    bp: &mut [f32],
) {
    for q in 0..kc {
        let dst = &mut bp[q * NR..(q + 1) * NR];
        let src = &b[(kb + q) * ldb + jb..(kb + q) * ldb + jb + nr];
        if nr == NR {
            // A fixed-size copy: inlined as vector moves, not a call to memmove.
            let (d, s) = (dst.first_chunk_mut::<NR>(), src.first_chunk::<NR>());
            if let (Some(d), Some(s)) = (d, s) {
                *d = *s;
            }
        } else {
            for (d, s) in dst.iter_mut().zip(src) {
                *d = *s;
            }
            dst[nr..].fill(0.0);
        }
    }
}

/// One `NN_MR × NN_NR` micro-tile over packed panels; writes the first `mr × nr` entries of `c`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn nn_tile(kc: usize, ap: &[f32], bp: &[f32], c: &mut [f32], ldc: usize, mr: usize, nr: usize) {
    let ap = &ap.as_chunks::<NN_MR>().0[..kc];
    let bp = &bp.as_chunks::<NN_NR>().0[..kc];
    let mut acc = [[0.0f32; NN_NR]; NN_MR];
    for (x, y) in ap.iter().zip(bp) {
        for i in 0..NN_MR {
            for s in 0..NN_NR {
                acc[i][s] += x[i] * y[s];
            }
        }
    }
    for (i, row) in acc.iter().enumerate().take(mr) {
        let dst = &mut c[i * ldc..i * ldc + nr];
        for (d, v) in dst.iter_mut().zip(row) {
            *d += *v;
        }
    }
}

/// `C[m×n] += A[m×k] B` over packed panels in `scratch` (bounds and scratch length checked by the
/// caller).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nn(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    let GemmDims { m, n, k } = dims;
    let m_pad = m.div_ceil(NN_MR) * NN_MR;
    let (ap, rest) = scratch.split_at_mut(m_pad * NN_KC);
    let bp = &mut rest[..NN_KC * NN_NR];
    let mut kb = 0;
    while kb < k {
        let kc = NN_KC.min(k - kb);
        pack_a::<NN_MR>(m, kb, kc, a, lda, ap);
        let mut jb = 0;
        while jb < n {
            let nr = NN_NR.min(n - jb);
            pack_b::<NN_NR>(kb, kc, jb, nr, b, ldb, bp);
            let mut i = 0;
            while i < m {
                let mr = NN_MR.min(m - i);
                let p = i / NN_MR;
                nn_tile(kc, &ap[p * kc * NN_MR..], bp, &mut c[i * ldc + jb..], ldc, mr, nr);
                i += mr;
            }
            jb += nr;
        }
        kb += kc;
    }
}
