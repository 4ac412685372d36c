//! AVX2 + FMA path: for now the portable kernels compiled with AVX2 enabled (LLVM vectorizes their
//! lane loops to 256-bit registers; the products and sums stay separate instructions, because
//! `core` has no fused multiply-add for scalars).

use super::dims::GemmDims;
use super::portable;

/// `C[m×n] += A[m×k] Wᵀ` (bounds checked by the caller).
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm_nt(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    fn imp(dims: GemmDims, a: &[f32], lda: usize, w: &[f32], ldw: usize, c: &mut [f32], ldc: usize) {
        portable::gemm_nt(dims, a, lda, w, ldw, c, ldc);
    }
    // SAFETY: this path is only chosen when AVX2 and FMA are present.
    #[allow(unsafe_code)]
    unsafe {
        imp(dims, a, lda, w, ldw, c, ldc);
    }
}

/// `C[m×n] += A[m×k] B` (bounds and scratch checked by the caller).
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
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    fn imp(
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
        scratch: &mut [f32],
    ) {
        portable::gemm_nn(dims, a, lda, b, ldb, c, ldc, scratch);
    }
    // SAFETY: this path is only chosen when AVX2 and FMA are present.
    unsafe {
        imp(dims, a, lda, b, ldb, c, ldc, scratch);
    }
}
