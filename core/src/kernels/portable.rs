//! Portable kernels: the same blocking as the SIMD paths, with register tiles held in fixed-size
//! arrays so that LLVM vectorizes the lane loops for whatever the compile-time target offers.
//!
//! No `unsafe` and no panic: every row, panel and tile is cut with `get` (a slice too short is a
//! [`MatmulError`], which the callers' bounds checks rule out), and the loops over them are zips of
//! iterators or run over fixed-size arrays, so that no bounds check is left in them.
//!
//! `#[inline(always)]` is deliberate: the AVX2 path re-compiles these functions inside
//! `#[target_feature]` wrappers, which only works when they are inlined there.
#![allow(clippy::inline_always)]

use super::dims::{GemmDims, MatmulError, NN_KC};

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

/// `len` floats of `s` from `start`, or the [`MatmulError`] of an operand too short for them.
#[inline(always)]
fn span<'s>(operand: &'static str, s: &'s [f32], start: usize, len: usize) -> Result<&'s [f32], MatmulError> {
    let short = || MatmulError::Len { operand, needed: start.saturating_add(len), given: s.len() };
    s.get(start..).and_then(|t| t.get(..len)).ok_or_else(short)
}

/// Rows `r0 .. r0 + count` (`count <= R`) of the row-major `s` (stride `ld`), `len` floats each from
/// column `col`; the entries from `count` on are empty.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rows_of<'s, const R: usize>(
    operand: &'static str,
    s: &'s [f32],
    r0: usize,
    count: usize,
    ld: usize,
    col: usize,
    len: usize,
) -> Result<[&'s [f32]; R], MatmulError> {
    let mut rows: [&[f32]; R] = [&[]; R];
    for (i, row) in rows.iter_mut().enumerate().take(count) {
        *row = span(operand, s, (r0 + i) * ld + col, len)?;
    }
    Ok(rows)
}

/// `C[i + r][j + s] += tile[r][s]` for `r < mr`, `s < nr` (`C` row-major, stride `ldc`).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn add_tile<const R: usize, const S: usize>(
    tile: &[[f32; S]; R],
    mr: usize,
    nr: usize,
    c: &mut [f32],
    i: usize,
    j: usize,
    ldc: usize,
) -> Result<(), MatmulError> {
    for (r, sums) in tile.iter().enumerate().take(mr) {
        let start = (i + r) * ldc + j;
        let given = c.len();
        let short = || MatmulError::Len { operand: "C", needed: start.saturating_add(nr), given };
        let row = c.get_mut(start..).and_then(|t| t.get_mut(..nr)).ok_or_else(short)?;
        for (v, s) in row.iter_mut().zip(sums) {
            *v += *s;
        }
    }
    Ok(())
}

/// One `NT_MR × NT_NR` tile of `A Wᵀ` over one `k` block: the dot products of the rows `rows_a` of
/// `A` with the rows `rows_w` of `W` (all one length).
#[inline(always)]
fn nt_tile(rows_a: [&[f32]; NT_MR], rows_w: [&[f32]; NT_NR]) -> [[f32; NT_NR]; NT_MR] {
    let [a0, a1, a2, a3] = rows_a.map(|r| r.as_chunks::<LANES>().0);
    let [w0, w1, w2, w3] = rows_w.map(|r| r.as_chunks::<LANES>().0);
    let mut acc = [[[0.0f32; LANES]; NT_NR]; NT_MR];
    let chunks = a0.iter().zip(a1).zip(a2).zip(a3).zip(w0.iter().zip(w1).zip(w2).zip(w3));
    for ((((x0, x1), x2), x3), (((y0, y1), y2), y3)) in chunks {
        let (xs, ys) = ([x0, x1, x2, x3], [y0, y1, y2, y3]);
        for i in 0..NT_MR {
            let x = xs[i];
            for j in 0..NT_NR {
                let y = ys[j];
                for l in 0..LANES {
                    acc[i][j][l] += x[l] * y[l];
                }
            }
        }
    }
    let mut tile = [[0.0f32; NT_NR]; NT_MR];
    for ((out, acc), ra) in tile.iter_mut().zip(&acc).zip(rows_a) {
        for ((o, acc), rw) in out.iter_mut().zip(acc).zip(rows_w) {
            let mut s = lane_sum(acc);
            for (x, y) in ra.as_chunks::<LANES>().1.iter().zip(rw.as_chunks::<LANES>().1) {
                s += x * y;
            }
            *o = s;
        }
    }
    tile
}

/// `C[i + r][j + s] += A[i + r] · W[j + s]` for an edge tile of `r < mr`, `s < nr` (at most
/// `NT_MR × NT_NR`), over columns `kb .. kb + kc`, as [`nt_tile`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn nt_edge(
    (mr, nr, kb, kc): (usize, usize, usize, usize),
    a: &[f32],
    i: usize,
    lda: usize,
    w: &[f32],
    j: usize,
    ldw: usize,
    c: &mut [f32],
    ldc: usize,
) -> Result<(), MatmulError> {
    for r in 0..mr {
        let ra = span("A", a, (i + r) * lda + kb, kc)?;
        let start = (i + r) * ldc + j;
        let given = c.len();
        let short = || MatmulError::Len { operand: "C", needed: start.saturating_add(nr), given };
        let row = c.get_mut(start..).and_then(|t| t.get_mut(..nr)).ok_or_else(short)?;
        for (s, cv) in row.iter_mut().enumerate() {
            let rw = span("W", w, (j + s) * ldw + kb, kc)?;
            let mut acc = [0.0f32; LANES];
            let (xa, ta) = ra.as_chunks::<LANES>();
            let (xw, tw) = rw.as_chunks::<LANES>();
            for (x, y) in xa.iter().zip(xw) {
                for l in 0..LANES {
                    acc[l] += x[l] * y[l];
                }
            }
            let mut sum = lane_sum(&acc);
            for (x, y) in ta.iter().zip(tw) {
                sum += x * y;
            }
            *cv += sum;
        }
    }
    Ok(())
}

/// `C[m×n] += A[m×k] Wᵀ`.
///
/// # Errors
/// A slice too short for its shape and stride, which the caller's bounds check rules out (`C` may
/// then be partly written).
#[inline(always)]
pub(super) fn gemm_nt(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    w: &[f32],
    ldw: usize,
    c: &mut [f32],
    ldc: usize,
) -> Result<(), MatmulError> {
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
                    if mr == NT_MR && nr == NT_NR {
                        let rows_a = rows_of::<NT_MR>("A", a, i, mr, lda, kb, kc)?;
                        let rows_w = rows_of::<NT_NR>("W", w, j, nr, ldw, kb, kc)?;
                        add_tile(&nt_tile(rows_a, rows_w), mr, nr, c, i, j, ldc)?;
                    } else {
                        nt_edge((mr, nr, kb, kc), a, i, lda, w, j, ldw, c, ldc)?;
                    }
                    j += nr;
                }
                i += mr;
            }
            nb = ne;
        }
        kb += kc;
    }
    Ok(())
}

/// Packs rows `[0, m)`, columns `[kb, kb + kc)` of `A` into `MR`-row micro-panels
/// (`ap[(p * kc + q) * MR + r] = A[p * MR + r][kb + q]`, zero past row `m`, and for a row past the
/// end of `a`, which the callers' bounds checks rule out). Packs the panels that fit in `ap`.
#[inline(always)]
pub(super) fn pack_a<const MR: usize>(m: usize, kb: usize, kc: usize, a: &[f32], lda: usize, ap: &mut [f32]) {
    let panels = ap.chunks_exact_mut((kc * MR).max(1)).take(m.div_ceil(MR));
    for (p, panel) in panels.enumerate() {
        let dst = panel.as_chunks_mut::<MR>().0;
        for r in 0..MR {
            let row = p * MR + r;
            let src = if row < m { a.get(row * lda + kb..).and_then(|s| s.get(..kc)) } else { None };
            if let Some(src) = src {
                for (d, v) in dst.iter_mut().zip(src) {
                    d[r] = *v;
                }
            } else {
                for d in dst.iter_mut() {
                    d[r] = 0.0;
                }
            }
        }
    }
}

/// Packs rows `[kb, kb + kc)`, columns `[jb, jb + nr)` of `B` into one `NR`-wide micro-panel
/// (`bp[q * NR + s] = B[kb + q][jb + s]`, zero past column `jb + nr`, and for a row past the end of
/// `b`, which the callers' bounds checks rule out). Packs the rows that fit in `bp`.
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
    for (q, dst) in bp.as_chunks_mut::<NR>().0.iter_mut().take(kc).enumerate() {
        let src = b.get((kb + q) * ldb + jb..).and_then(|s| s.get(..nr)).unwrap_or_default();
        if let Some(s) = src.first_chunk::<NR>() {
            // A fixed-size copy (`nr == NR`): inlined as vector moves, not a call to memmove.
            *dst = *s;
        } else {
            let (copied, rest) = dst.split_at_mut(src.len().min(NR));
            for (d, s) in copied.iter_mut().zip(src) {
                *d = *s;
            }
            rest.fill(0.0);
        }
    }
}

/// One `NN_MR × NN_NR` micro-tile of `P Q` over packed panels: `ap` holds `kc` columns of `P`, `bp`
/// `kc` rows of `Q`.
#[inline(always)]
fn nn_tile(ap: &[[f32; NN_MR]], bp: &[[f32; NN_NR]]) -> [[f32; NN_NR]; NN_MR] {
    let mut acc = [[0.0f32; NN_NR]; NN_MR];
    for (x, y) in ap.iter().zip(bp) {
        for i in 0..NN_MR {
            for s in 0..NN_NR {
                acc[i][s] += x[i] * y[s];
            }
        }
    }
    acc
}

/// `C[m×n] += A[m×k] B` over packed panels in `scratch`.
///
/// # Errors
/// A slice too short for its shape and stride, or `scratch` too short, which the caller's checks
/// rule out (`C` may then be partly written).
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
) -> Result<(), MatmulError> {
    let GemmDims { m, n, k } = dims;
    let m_pad = m.div_ceil(NN_MR) * NN_MR;
    let short = MatmulError::Scratch { needed: (m_pad + NN_NR) * NN_KC, given: scratch.len() };
    let (ap, rest) = scratch.split_at_mut_checked(m_pad * NN_KC).ok_or(short)?;
    let bp = rest.get_mut(..NN_KC * NN_NR).ok_or(short)?;
    let mut kb = 0;
    while kb < k {
        let kc = NN_KC.min(k - kb);
        pack_a::<NN_MR>(m, kb, kc, a, lda, ap);
        let mut jb = 0;
        while jb < n {
            let nr = NN_NR.min(n - jb);
            pack_b::<NN_NR>(kb, kc, jb, nr, b, ldb, bp);
            let panel_b = bp.as_chunks::<NN_NR>().0.get(..kc).ok_or(short)?;
            let mut i = 0;
            while i < m {
                let mr = NN_MR.min(m - i);
                let p = i / NN_MR;
                let panel_a = ap.as_chunks::<NN_MR>().0.get(p * kc..).and_then(|s| s.get(..kc)).ok_or(short)?;
                add_tile(&nn_tile(panel_a, panel_b), mr, nr, c, i, jb, ldc)?;
                i += mr;
            }
            jb += nr;
        }
        kb += kc;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::{GemmDims, MatmulError, NN_KC, NN_NR, gemm_nn, gemm_nt, pack_a, pack_b};

    fn bits<const N: usize>(v: [f32; N]) -> [u32; N] {
        v.map(f32::to_bits)
    }

    /// Slices shorter than their shapes (which `Blocked` refuses before calling here) give the
    /// error of the operand, not a panic.
    #[test]
    #[allow(clippy::large_stack_arrays, reason = "the packing scratch of a 3-row product, 20 KiB")]
    fn short_operands_are_errors() {
        let (a, w, mut c) = ([1.0f32; 12], [1.0f32; 12], [0.0f32; 9]);
        let dims = GemmDims::new(3, 3, 4);
        assert_eq!(gemm_nt(dims, &a, 4, &w, 4, &mut c, 3), Ok(()));
        assert_eq!(bits(c), bits([4.0; 9]));
        let short_a = gemm_nt(dims, &a[..11], 4, &w, 4, &mut c, 3);
        assert!(matches!(short_a, Err(MatmulError::Len { operand: "A", .. })), "{short_a:?}");
        let short_w = gemm_nt(dims, &a, 4, &w[..7], 4, &mut c, 3);
        assert!(matches!(short_w, Err(MatmulError::Len { operand: "W", .. })), "{short_w:?}");
        let short_c = gemm_nt(dims, &a, 4, &w, 4, &mut c[..8], 3);
        assert!(matches!(short_c, Err(MatmulError::Len { operand: "C", .. })), "{short_c:?}");

        let mut scratch = [0.0f32; 4 * NN_KC + NN_KC * NN_NR];
        let (b, mut c) = ([1.0f32; 12], [0.0f32; 9]);
        assert_eq!(gemm_nn(GemmDims::new(3, 3, 4), &a, 4, &b, 3, &mut c, 3, &mut scratch), Ok(()));
        assert_eq!(bits(c), bits([4.0; 9]));
        let short = gemm_nn(GemmDims::new(3, 3, 4), &a, 4, &b, 3, &mut c, 3, &mut scratch[..NN_KC]);
        assert!(matches!(short, Err(MatmulError::Scratch { .. })), "{short:?}");
        let short_c = gemm_nn(GemmDims::new(3, 3, 4), &a, 4, &b, 3, &mut c[..8], 3, &mut scratch);
        assert!(matches!(short_c, Err(MatmulError::Len { operand: "C", .. })), "{short_c:?}");
    }

    /// Rows past the end of the source pack as zeros, like the padding past `m` (or past `nr`).
    #[test]
    fn packing_past_the_source_gives_zeros() {
        let a: [f32; 6] = core::array::from_fn(|i| i as f32 + 1.0);
        let mut ap = [9.0f32; 2 * 4];
        // Rows 0 and 1 of a 3 x 2 matrix held in 4 floats: row 2 is missing, row 3 is padding.
        pack_a::<4>(3, 0, 2, &a[..4], 2, &mut ap);
        assert_eq!(bits(ap), bits([1.0, 3.0, 0.0, 0.0, 2.0, 4.0, 0.0, 0.0]));
        let mut bp = [9.0f32; 3 * 4];
        // Three rows of 3 columns wanted, two present; columns past nr = 3 are zero.
        pack_b::<4>(0, 3, 0, 3, &a, 3, &mut bp);
        assert_eq!(bits(bp), bits([1.0, 2.0, 3.0, 0.0, 4.0, 5.0, 6.0, 0.0, 0.0, 0.0, 0.0, 0.0]));
    }
}
