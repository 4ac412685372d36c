//! AVX-512 F micro-kernels (16 `f32` lanes, 32 vector registers, FMA on every lane).
//!
//! Entry points are safe: they are only reached after [`super::simd_level`] reported AVX-512 (or
//! the crate was compiled with it) and after the caller checked every slice against the shape, so
//! the raw-pointer arithmetic below stays inside the slices.

use core::arch::x86_64::{
    __m128, __m512, __mmask16, _mm_add_ps, _mm_loadu_ps, _mm_storeu_ps, _mm512_add_ps, _mm512_castps512_ps128,
    _mm512_fmadd_ps, _mm512_loadu_ps, _mm512_mask_storeu_ps, _mm512_maskz_loadu_ps, _mm512_permute_ps,
    _mm512_permutexvar_ps, _mm512_reduce_add_ps, _mm512_set1_ps, _mm512_setr_epi32, _mm512_setzero_ps,
    _mm512_shuffle_f32x4, _mm512_storeu_ps, _mm512_mask_i32gather_ps, _mm512_mullo_epi32, _mm512_set1_epi32,
};

use super::dims::{GemmDims, NN_KC};
use super::portable::{pack_a, pack_b};

const NT_MR: usize = 6;
const NT_NR: usize = 4;
/// `k` block of `gemm_nt`: a 6-row `A` tile of `NT_KC` floats (24 KiB) stays in L1.
const NT_KC: usize = 1024;
/// Rows of `W` per block (`NT_NB × NT_KC` floats, 512 KiB, stay in L2).
const NT_NB: usize = 128;
const NN_MR: usize = 8;
const NN_NR: usize = 32;

/// `[s(v0), s(v1), s(v2), s(v3)]`, each `s` the sum of the 16 lanes.
#[inline]
#[target_feature(enable = "avx512f")]
fn hsum4(v0: __m512, v1: __m512, v2: __m512, v3: __m512) -> __m128 {
    let s01 = _mm512_add_ps(_mm512_shuffle_f32x4(v0, v1, 0x44), _mm512_shuffle_f32x4(v0, v1, 0xEE));
    let s23 = _mm512_add_ps(_mm512_shuffle_f32x4(v2, v3, 0x44), _mm512_shuffle_f32x4(v2, v3, 0xEE));
    // 128-bit quarter q now holds 4 partial sums of v_q.
    let s = _mm512_add_ps(_mm512_shuffle_f32x4(s01, s23, 0x88), _mm512_shuffle_f32x4(s01, s23, 0xDD));
    let s = _mm512_add_ps(s, _mm512_permute_ps(s, 0x4E));
    let s = _mm512_add_ps(s, _mm512_permute_ps(s, 0xB1));
    let idx = _mm512_setr_epi32(0, 4, 8, 12, 0, 4, 8, 12, 0, 4, 8, 12, 0, 4, 8, 12);
    _mm512_castps512_ps128(_mm512_permutexvar_ps(idx, s))
}

/// `C[MR×NR] += A[MR×kc] W[NR×kc]ᵀ` for one register tile.
///
/// # Safety
/// AVX-512 F is available; rows `0..MR` of `a` (stride `lda`) and `0..NR` of `w` (stride `ldw`)
/// have `kc` readable floats; `c` has `MR` rows (stride `ldc`) of `NR` writable floats.
#[inline(never)] // its own function: LLVM then allocates the 29 vector registers without spills
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nt_tile<const MR: usize, const NR: usize>(
    kc: usize,
    a: *const f32,
    lda: usize,
    w: *const f32,
    ldw: usize,
    c: *mut f32,
    ldc: usize,
) {
    let mut acc = [[_mm512_setzero_ps(); NR]; MR];
    let full = kc / 16;
    let rem = kc % 16;
    for q in 0..full {
        let off = q * 16;
        // The NR rows of W in registers, each row of A loaded once (24 + 4 + 1 registers).
        let mut y = [_mm512_setzero_ps(); NR];
        for (j, yj) in y.iter_mut().enumerate() {
            // SAFETY: off + 16 <= kc floats of row j of w (contract).
            *yj = unsafe { _mm512_loadu_ps(w.add(j * ldw + off)) };
        }
        for (i, row) in acc.iter_mut().enumerate() {
            // SAFETY: as above for row i of a.
            let x = unsafe { _mm512_loadu_ps(a.add(i * lda + off)) };
            for (r, yj) in row.iter_mut().zip(&y) {
                *r = _mm512_fmadd_ps(x, *yj, *r);
            }
        }
    }
    if rem > 0 {
        let off = full * 16;
        let mask: __mmask16 = (1u16 << rem) - 1;
        let mut x = [_mm512_setzero_ps(); MR];
        for (i, xi) in x.iter_mut().enumerate() {
            // SAFETY: the masked load touches only the `rem` floats left in row i.
            *xi = unsafe { _mm512_maskz_loadu_ps(mask, a.add(i * lda + off)) };
        }
        for j in 0..NR {
            // SAFETY: as above.
            let y = unsafe { _mm512_maskz_loadu_ps(mask, w.add(j * ldw + off)) };
            for (row, xi) in acc.iter_mut().zip(&x) {
                row[j] = _mm512_fmadd_ps(*xi, y, row[j]);
            }
        }
    }
    for (i, row) in acc.iter().enumerate() {
        // SAFETY: row i of c has NR writable floats (contract).
        let ci = unsafe { c.add(i * ldc) };
        if NR == 4 {
            let s = hsum4(row[0], row[1], row[2], row[3]);
            // SAFETY: 4 = NR floats.
            unsafe { _mm_storeu_ps(ci, _mm_add_ps(_mm_loadu_ps(ci), s)) };
        } else {
            for (j, v) in row.iter().enumerate() {
                // SAFETY: j < NR.
                unsafe { *ci.add(j) += _mm512_reduce_add_ps(*v) };
            }
        }
    }
}

/// Runs the `(mr, nr)` instantiation of [`nt_tile`].
///
/// # Safety
/// As [`nt_tile`] with `MR = mr`, `NR = nr`, `1 <= mr <= 6`, `1 <= nr <= 8`.
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn nt_dispatch(mr: usize, nr: usize, kc: usize, a: *const f32, lda: usize, w: *const f32, ldw: usize, c: *mut f32, ldc: usize) {
    macro_rules! go {
        ($($m:literal, $n:literal);* $(;)?) => {
            match (mr, nr) {
                // SAFETY: forwarded contract.
                $(($m, $n) => unsafe { nt_tile::<$m, $n>(kc, a, lda, w, ldw, c, ldc) },)*
                _ => {}
            }
        };
    }
    go!(6,4; 6,3; 6,2; 6,1; 5,4; 5,3; 5,2; 5,1; 4,4; 4,3; 4,2; 4,1; 3,4; 3,3; 3,2; 3,1; 2,4; 2,3; 2,2; 2,1;
        1,8; 1,7; 1,6; 1,5; 1,4; 1,3; 1,2; 1,1);
}

/// `C[m×n] += A[m×k] Wᵀ` (bounds checked by the caller).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nt(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    // SAFETY: this path is only chosen when AVX-512 F is present.
    unsafe { gemm_nt_impl(dims, a, lda, w, ldw, c, ldc) }
}

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_nt_impl(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    let GemmDims { m, n, k } = dims;
    // One row of A: a GEMV, 8 rows of W at a time to keep 8 FMA chains in flight.
    let (mr_full, nr_full) = if m == 1 { (1, 8) } else { (NT_MR, NT_NR) };
    // Split k into equal blocks of at most NT_KC (multiples of 16 but the last).
    let blocks = k.div_ceil(NT_KC);
    let kc_step = k.div_ceil(blocks).div_ceil(16) * 16;
    let (pa, pw, pc) = (a.as_ptr(), w.as_ptr(), c.as_mut_ptr());
    let mut kb = 0;
    while kb < k {
        let kc = kc_step.min(k - kb);
        let mut nb = 0;
        while nb < n {
            let ne = (nb + NT_NB).min(n);
            let mut i = 0;
            while i < m {
                let mr = mr_full.min(m - i);
                let mut j = nb;
                while j < ne {
                    let nr = nr_full.min(ne - j);
                    // SAFETY: i + mr <= m rows of A from column kb (kb + kc <= k <= lda), j + nr <= n
                    // rows of W likewise, and rows i..i+mr, columns j..j+nr of C: all inside the
                    // slices the caller checked against (m, n, k) and the strides.
                    unsafe {
                        nt_dispatch(
                            mr,
                            nr,
                            kc,
                            pa.add(i * lda + kb),
                            lda,
                            pw.add(j * ldw + kb),
                            ldw,
                            pc.add(i * ldc + j),
                            ldc,
                        );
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

/// `C[mr×nr] += Ap Bp` for one `NN_MR × NN_NR` micro-tile over packed panels (`NV = NN_NR / 16`
/// vectors per row).
///
/// # Safety
/// AVX-512 F is available; `ap` has `kc * NN_MR` and `bp` `kc * NN_NR` readable floats; `c` has
/// `mr <= NN_MR` rows (stride `ldc`) of `nr <= NN_NR` writable floats.
#[inline(never)]
#[target_feature(enable = "avx512f")]
unsafe fn nn_tile(kc: usize, ap: *const f32, bp: *const f32, c: *mut f32, ldc: usize, mr: usize, nr: usize) {
    const NV: usize = NN_NR / 16;
    let mut acc = [[_mm512_setzero_ps(); NV]; NN_MR];
    for q in 0..kc {
        let mut b = [_mm512_setzero_ps(); NV];
        for (h, bh) in b.iter_mut().enumerate() {
            // SAFETY: q < kc (contract).
            *bh = unsafe { _mm512_loadu_ps(bp.add(q * NN_NR + 16 * h)) };
        }
        for (i, row) in acc.iter_mut().enumerate() {
            // SAFETY: q * NN_MR + i < kc * NN_MR.
            let x = _mm512_set1_ps(unsafe { *ap.add(q * NN_MR + i) });
            for (r, bh) in row.iter_mut().zip(&b) {
                *r = _mm512_fmadd_ps(x, *bh, *r);
            }
        }
    }
    for (i, row) in acc.iter().enumerate().take(mr) {
        for (h, v) in row.iter().enumerate() {
            let cols = nr.saturating_sub(16 * h).min(16);
            if cols == 0 {
                continue;
            }
            // SAFETY: row i < mr, columns 16h .. 16h + cols <= nr (contract); the masked forms
            // touch only those columns.
            unsafe {
                let p = c.add(i * ldc + 16 * h);
                if cols == 16 {
                    _mm512_storeu_ps(p, _mm512_add_ps(_mm512_loadu_ps(p), *v));
                } else {
                    let mask: __mmask16 = (1u16 << cols) - 1;
                    _mm512_mask_storeu_ps(p, mask, _mm512_add_ps(_mm512_maskz_loadu_ps(mask, p), *v));
                }
            }
        }
    }
}

/// `C[m×n] += A[m×k] B` over packed panels (bounds and scratch checked by the caller).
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
    // SAFETY: this path is only chosen when AVX-512 F is present.
    unsafe { gemm_nn_impl(dims, a, lda, b, ldb, c, ldc, scratch) }
}

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_nn_impl(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    b: &[f32],
    ldb: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    // SAFETY: forwarded (AVX-512 present, slices checked).
    unsafe { packed_impl::<false>(dims, a, lda, b, ldb, c, ldc, scratch) }
}

/// `C[m×n] += A[m×k] Wᵀ` through the packed outer-product kernel, `W` transposed while packed
/// (for many rows of `A`, where the packing cost is spread over `m` products per element).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nt_packed(
    dims: GemmDims,
    a: &[f32],
    lda: usize,
    w: &[f32],
    ldw: usize,
    c: &mut [f32],
    ldc: usize,
    scratch: &mut [f32],
) {
    // SAFETY: this path is only chosen when AVX-512 F is present; slices checked by the caller.
    unsafe { packed_impl::<true>(dims, a, lda, w, ldw, c, ldc, scratch) }
}

/// Packs `bp[q * NN_NR + s] = W[jb + s][kb + q]` for `q < kc`, `s < nr` (zero for `s >= nr`) with
/// two masked gathers per `q`.
///
/// # Safety
/// AVX-512 F; rows `jb .. jb + nr` of `w` (stride `ldw`, `nr <= 32`) have columns `kb .. kb + kc`;
/// `bp` has `kc * NN_NR` floats; `ldw * 16` fits in `i32` (checked by the caller).
#[inline]
#[target_feature(enable = "avx512f")]
#[allow(clippy::cast_possible_truncation, clippy::cast_possible_wrap)]
unsafe fn pack_b_t(kb: usize, kc: usize, jb: usize, nr: usize, w: &[f32], ldw: usize, bp: &mut [f32]) {
    const NV: usize = NN_NR / 16;
    let lanes = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let idx = _mm512_mullo_epi32(lanes, _mm512_set1_epi32(ldw as i32));
    let masks: [__mmask16; NV] = core::array::from_fn(|h| {
        let cols = nr.saturating_sub(16 * h).min(16);
        if cols == 16 { 0xFFFF } else { (1u16 << cols) - 1 }
    });
    let base = w.as_ptr().wrapping_add(jb * ldw + kb);
    let dst = bp.as_mut_ptr();
    for q in 0..kc {
        for (h, &mask) in masks.iter().enumerate() {
            // SAFETY: lane s of gather h reads W[jb + 16h + s][kb + q] only where the mask has bit
            // s (16h + s < nr): inside the checked slice; the store writes 16 floats of row q of
            // the panel (kc * NN_NR floats).
            unsafe {
                let g = if mask == 0 {
                    _mm512_setzero_ps()
                } else {
                    _mm512_mask_i32gather_ps::<4>(_mm512_setzero_ps(), mask, idx, base.wrapping_add(16 * h * ldw + q))
                };
                _mm512_storeu_ps(dst.add(q * NN_NR + 16 * h), g);
            }
        }
    }
}

#[target_feature(enable = "avx512f")]
#[allow(clippy::too_many_arguments)]
unsafe fn packed_impl<const TRANS_B: bool>(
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
    let pc = c.as_mut_ptr();
    let mut kb = 0;
    while kb < k {
        let kc = NN_KC.min(k - kb);
        pack_a::<NN_MR>(m, kb, kc, a, lda, ap);
        let mut jb = 0;
        while jb < n {
            let nr = NN_NR.min(n - jb);
            if TRANS_B {
                // SAFETY: rows jb..jb+nr of W, columns kb..kb+kc lie in the checked slice.
                unsafe { pack_b_t(kb, kc, jb, nr, b, ldb, bp) };
            } else {
                pack_b::<NN_NR>(kb, kc, jb, nr, b, ldb, bp);
            }
            let mut i = 0;
            while i < m {
                let mr = NN_MR.min(m - i);
                // SAFETY: the panels hold kc * NN_MR and kc * NN_NR floats; rows i..i+mr and
                // columns jb..jb+nr of C lie inside the checked slice.
                unsafe { nn_tile(kc, ap.as_ptr().add((i / NN_MR) * kc * NN_MR), bp.as_ptr(), pc.add(i * ldc + jb), ldc, mr, nr) };
                i += mr;
            }
            jb += nr;
        }
        kb += kc;
    }
}
