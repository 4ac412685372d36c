//! Shapes, bounds checks and blocking constants shared by the kernels.

use core::fmt;

/// `k` depth of one packed block in the portable `gemm_nn` (a `NN_KC × NR` micro-panel of `B`
/// stays in L1).
pub(crate) const NN_KC: usize = 256;

/// The shape of one product: `C` is `m × n`, the inner dimension is `k`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GemmDims {
    /// Rows of `A` and `C`.
    pub m: usize,
    /// Columns of `C`.
    pub n: usize,
    /// The inner (reduction) dimension.
    pub k: usize,
}

/// Why a product was refused (nothing was written).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatmulError {
    /// A row stride is shorter than the row.
    Stride {
        /// Which operand (`"A"`, `"W"`, `"B"`, `"C"`).
        operand: &'static str,
        /// The row length.
        cols: usize,
        /// The stride given.
        stride: usize,
    },
    /// A slice is shorter than `(rows - 1) * stride + cols`.
    Len {
        /// Which operand.
        operand: &'static str,
        /// Floats needed.
        needed: usize,
        /// Floats given.
        given: usize,
    },
    /// The scratch buffer is too short.
    Scratch {
        /// Floats needed.
        needed: usize,
        /// Floats given.
        given: usize,
    },
}

impl fmt::Display for MatmulError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Stride { operand, cols, stride } => {
                write!(f, "matrix {operand}: row stride {stride} is shorter than the row ({cols})")
            }
            Self::Len { operand, needed, given } => {
                write!(f, "matrix {operand}: needs {needed} floats, got {given}")
            }
            Self::Scratch { needed, given } => write!(f, "matmul scratch: needs {needed} floats, got {given}"),
        }
    }
}

impl core::error::Error for MatmulError {}

impl GemmDims {
    /// `C[m×n]`, inner dimension `k`.
    #[must_use]
    pub const fn new(m: usize, n: usize, k: usize) -> Self {
        Self { m, n, k }
    }

    pub(crate) const fn is_empty(self) -> bool {
        self.m == 0 || self.n == 0 || self.k == 0
    }

    fn needed(operand: &'static str, rows: usize, cols: usize, stride: usize) -> Result<usize, MatmulError> {
        if stride < cols {
            return Err(MatmulError::Stride { operand, cols, stride });
        }
        if rows == 0 || cols == 0 {
            return Ok(0);
        }
        (rows - 1).checked_mul(stride).and_then(|x| x.checked_add(cols)).ok_or(MatmulError::Len {
            operand,
            needed: usize::MAX,
            given: 0,
        })
    }

    #[allow(clippy::unused_self)] // a method so call sites read `dims.check(...)`
    pub(crate) fn check(
        self,
        operand: &'static str,
        s: &[f32],
        rows: usize,
        cols: usize,
        stride: usize,
    ) -> Result<(), MatmulError> {
        let needed = Self::needed(operand, rows, cols, stride)?;
        if s.len() < needed {
            return Err(MatmulError::Len { operand, needed, given: s.len() });
        }
        Ok(())
    }

    /// Checks the three operands of `C[m×n] += A[m×k] · R`, where the right factor `R` is stored
    /// as `rhs = (name, slice, rows, cols, stride)` (`[n×k]` for `gemm_nt`, `[k×n]` for `gemm_nn`).
    pub(crate) fn check_product(
        self,
        a: &[f32],
        lda: usize,
        rhs: (&'static str, &[f32], usize, usize, usize),
        c: &[f32],
        ldc: usize,
    ) -> Result<(), MatmulError> {
        let (name, r, rows, cols, stride) = rhs;
        self.check("A", a, self.m, self.k, lda)?;
        self.check(name, r, rows, cols, stride)?;
        self.check("C", c, self.m, self.n, ldc)
    }
}

/// The part of `s` that starts on a 64-byte boundary (drops at most 15 floats).
pub(crate) fn align64(s: &mut [f32]) -> &mut [f32] {
    let off = s.as_ptr().align_offset(64).min(s.len());
    &mut s[off..]
}
