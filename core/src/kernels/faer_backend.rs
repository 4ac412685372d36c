//! A [`Matmul`] on `faer` (feature `faer`: needs `std` and an allocator; `faer` packs into its
//! own buffers, so the scratch is unused and [`Matmul::scratch_len`] is 0).

use faer::{Accum, MatRef, Par};

use super::{GemmDims, Matmul, MatmulError};

/// Single-threaded `faer` matrix products (`Par::Seq`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Faer;

/// `c` as a row-major `rows × cols` view with row stride `ld`: the transpose of a column-major
/// `cols × rows` one. (faer 0.24.4's `MatMut::from_row_major_slice_with_stride_mut` swaps the two
/// strides, so it is not used.)
fn row_major_mut(c: &mut [f32], rows: usize, cols: usize, ld: usize) -> faer::MatMut<'_, f32> {
    let len = span(rows, cols, ld);
    faer::MatMut::from_column_major_slice_with_stride_mut(&mut c[..len], cols, rows, ld).transpose_mut()
}

/// The exact sub-slice a `rows × cols` matrix with row stride `ld` spans.
fn span(rows: usize, cols: usize, ld: usize) -> usize {
    if rows == 0 || cols == 0 { 0 } else { (rows - 1) * ld + cols }
}

impl Matmul for Faer {
    fn scratch_len(&self, _m: usize, _n: usize, _k: usize) -> usize {
        0
    }

    fn gemm_nt(
        &self,
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        w: &[f32],
        ldw: usize,
        c: &mut [f32],
        ldc: usize,
        _scratch: &mut [f32],
    ) -> Result<(), MatmulError> {
        let GemmDims { m, n, k } = dims;
        dims.check_product(a, lda, ("W", w, n, k, ldw), c, ldc)?;
        if dims.is_empty() {
            return Ok(());
        }
        let a = MatRef::from_row_major_slice_with_stride(&a[..span(m, k, lda)], m, k, lda);
        let wt = MatRef::from_row_major_slice_with_stride(&w[..span(n, k, ldw)], n, k, ldw).transpose();
        let cm = row_major_mut(c, m, n, ldc);
        faer::linalg::matmul::matmul(cm, Accum::Add, a, wt, 1.0f32, Par::Seq);
        Ok(())
    }

    fn gemm_nn(
        &self,
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
        _scratch: &mut [f32],
    ) -> Result<(), MatmulError> {
        let GemmDims { m, n, k } = dims;
        dims.check_product(a, lda, ("B", b, k, n, ldb), c, ldc)?;
        if dims.is_empty() {
            return Ok(());
        }
        let a = MatRef::from_row_major_slice_with_stride(&a[..span(m, k, lda)], m, k, lda);
        let b = MatRef::from_row_major_slice_with_stride(&b[..span(k, n, ldb)], k, n, ldb);
        let cm = row_major_mut(c, m, n, ldc);
        faer::linalg::matmul::matmul(cm, Accum::Add, a, b, 1.0f32, Par::Seq);
        Ok(())
    }
}
