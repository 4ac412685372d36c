//! Matrix products for the corrector: a small [`Matmul`] trait, the default cache-blocked kernel
//! ([`Blocked`]: portable code plus AVX-512 / AVX2 paths chosen at run time on `x86_64`, a NEON
//! path on `aarch64`) and, with the `faer` feature, a backend on `faer`.
//!
//! Only the two shapes a torch `Linear` needs are exposed, both *accumulating* into `C`:
//!
//! * [`Matmul::gemm_nt`]: `C[m×n] += A[m×k] · Wᵀ` with `W` stored `[n×k]` row-major (the forward
//!   pass, `y = x Wᵀ`, torch's `[out, in]` layout);
//! * [`Matmul::gemm_nn`]: `C[m×n] += A[m×k] · B` with `B` stored `[k×n]` row-major (the input
//!   gradient, `dx = dy W`).
//!
//! Every matrix is a row-major `f32` slice with a row stride (leading dimension) of at least its
//! column count; the slices are checked once per call ([`MatmulError`]), so no call can read or
//! write out of bounds, whatever its arguments.
// Short names follow the formulas in the docs.
#![allow(clippy::many_single_char_names)]

#[cfg(target_arch = "x86_64")]
mod avx2;
#[cfg(target_arch = "x86_64")]
mod avx512;
mod blocking;
mod detect;
mod dims;
#[cfg(any(target_arch = "x86_64", all(target_arch = "aarch64", target_feature = "neon")))]
mod engine;
#[cfg(feature = "faer")]
mod faer_backend;
#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
mod neon;
#[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
pub(crate) mod neon_elementwise;
mod portable;

pub use blocking::Blocking;
pub use detect::{CacheSizes, SimdLevel, cache_sizes, simd_level};
pub use dims::{GemmDims, MatmulError};
#[cfg(feature = "faer")]
pub use faer_backend::Faer;

/// Matrix products behind the corrector (see the module documentation for the two shapes).
///
/// Implementations get a caller-provided scratch buffer of [`Matmul::scratch_len`] floats (packed
/// panels), so the default one never allocates.
pub trait Matmul {
    /// Floats of scratch that [`Matmul::gemm_nt`] and [`Matmul::gemm_nn`] need for products with at
    /// most `m` rows, `n` columns and inner dimension `k`.
    fn scratch_len(&self, m: usize, n: usize, k: usize) -> usize;

    /// `C[m×n] += A[m×k] · Wᵀ`, `W` stored `[n×k]` (row `j` of `W` is column `j` of the product's
    /// right factor). `lda`, `ldw`, `ldc` are the row strides.
    ///
    /// # Errors
    /// A slice too short for its shape and stride, a stride below the row length, or `scratch`
    /// shorter than [`Matmul::scratch_len`]. Nothing is written then.
    #[allow(clippy::too_many_arguments)]
    fn gemm_nt(
        &self,
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        w: &[f32],
        ldw: usize,
        c: &mut [f32],
        ldc: usize,
        scratch: &mut [f32],
    ) -> Result<(), MatmulError>;

    /// `C[m×n] += A[m×k] · B`, `B` stored `[k×n]`. `lda`, `ldb`, `ldc` are the row strides.
    ///
    /// # Errors
    /// As [`Matmul::gemm_nt`].
    #[allow(clippy::too_many_arguments)]
    fn gemm_nn(
        &self,
        dims: GemmDims,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
        scratch: &mut [f32],
    ) -> Result<(), MatmulError>;
}

impl<M: Matmul + ?Sized> Matmul for &M {
    fn scratch_len(&self, m: usize, n: usize, k: usize) -> usize {
        (**self).scratch_len(m, n, k)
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
        scratch: &mut [f32],
    ) -> Result<(), MatmulError> {
        (**self).gemm_nt(dims, a, lda, w, ldw, c, ldc, scratch)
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
        scratch: &mut [f32],
    ) -> Result<(), MatmulError> {
        (**self).gemm_nn(dims, a, lda, b, ldb, c, ldc, scratch)
    }
}

/// Which code [`Blocked`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum KernelChoice {
    /// The fastest path the CPU supports ([`simd_level`]).
    #[default]
    Auto,
    /// The AVX-512 F micro-kernels (refused where the CPU or OS lacks them).
    Avx512,
    /// The AVX2 + FMA micro-kernels (refused where the CPU or OS lacks them).
    Avx2,
    /// The NEON micro-kernels (`aarch64`; refused on every other architecture).
    Neon,
    /// The portable code only (what runs on CPUs without AVX2 or NEON).
    Portable,
}

/// A [`KernelChoice`] this CPU cannot run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelUnavailable {
    /// What was asked for.
    pub wanted: SimdLevel,
    /// The best this CPU and OS support.
    pub best: SimdLevel,
}

impl core::fmt::Display for KernelUnavailable {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "kernel {:?} is not available on this CPU (the best it runs is {:?})", self.wanted, self.best)
    }
}

impl core::error::Error for KernelUnavailable {}

/// The default, allocation-free kernel: cache-blocked, register-tiled, with explicit AVX-512 and
/// AVX2 + FMA micro-kernels on `x86_64` (detected at run time with `cpuid`, or fixed at compile time
/// when the crate is built with those target features) and a portable fallback written so that
/// LLVM vectorizes it. The SIMD paths take their block sizes from the data caches ([`Blocking`],
/// [`cache_sizes`]).
///
/// The portable `gemm_nt` is a dot-product kernel (both operands are contiguous along `k`, so
/// nothing is packed: a tile of `A` rows times a tile of `W` rows, reduced across SIMD lanes at the
/// end of each `k` block) and its `gemm_nn` an outer-product kernel over packed panels. The
/// AVX-512 path runs both products on one packed outer-product engine (12×32 register tiles, `B`
/// or `Wᵀ` packed into 32-column panels that stay in L1, the next panel prefetched while one is
/// used): `gemm_nn` directly, `gemm_nt` either as `C = A Wᵀ` with `W` transposed while packed or
/// as `Cᵀ = W Aᵀ` (for fewer rows than columns: only `A` and `C` are transposed), chosen by a cost
/// model; up to 4 rows of `A` use a dot-product (`gemm_nt`) or a row-streaming (`gemm_nn`) kernel
/// that reads the weights once as long streams, and 5 to 16 rows keep their output tile in
/// registers while reading the weights in place (`gemm_nt` as `Cᵀ = W Aᵀ` with `Aᵀ` packed, one
/// tile transposed into `C` at a time). The AVX2 path is the same kind of engine with 6×16 tiles
/// (`gemm_nt` transposing `W` while packing) and, for fewer than 6 rows, its own 8-lane dot-product
/// (`gemm_nt`) and row-streaming (`gemm_nn`) kernels. The NEON path on `aarch64` is the AVX2
/// engine's structure on 4-lane vectors: the same 6×16 tiles (24 of the 32 vector registers as
/// accumulators), the same transposed few-row engine and the same dot-product and row-streaming
/// kernels below 6 rows.
///
/// Invariant: the path it holds is one the CPU supports (checked when it is made).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Blocked {
    choice: KernelChoice,
}

impl Blocked {
    /// The fastest path this CPU supports.
    #[must_use]
    pub const fn new() -> Self {
        Self { choice: KernelChoice::Auto }
    }

    /// A kernel that runs the given path.
    ///
    /// # Errors
    /// [`KernelUnavailable`] when the CPU (or the OS) does not support that path.
    pub fn with_choice(choice: KernelChoice) -> Result<Self, KernelUnavailable> {
        let wanted = match choice {
            KernelChoice::Auto | KernelChoice::Portable => return Ok(Self { choice }),
            KernelChoice::Avx512 => SimdLevel::Avx512,
            KernelChoice::Avx2 => SimdLevel::Avx2,
            KernelChoice::Neon => SimdLevel::Neon,
        };
        let best = simd_level();
        // The x86 levels include the narrower ones; NEON is only ever the best of an aarch64 CPU.
        let runs = match wanted {
            SimdLevel::Neon => best == SimdLevel::Neon,
            _ => best != SimdLevel::Neon && wanted <= best,
        };
        if runs { Ok(Self { choice }) } else { Err(KernelUnavailable { wanted, best }) }
    }

    /// The path this kernel runs.
    #[must_use]
    pub fn path(self) -> SimdLevel {
        match self.choice {
            KernelChoice::Auto => simd_level(),
            KernelChoice::Avx512 => SimdLevel::Avx512,
            KernelChoice::Avx2 => SimdLevel::Avx2,
            KernelChoice::Neon => SimdLevel::Neon,
            KernelChoice::Portable => SimdLevel::Portable,
        }
    }
}

/// Floats of packing scratch for products of at most `m` rows and `n` columns (for every level:
/// the largest need of any path, with this machine's [`Blocking`]), plus slack to align the panels
/// to 64 bytes.
#[cfg_attr(not(any(target_arch = "x86_64", target_arch = "aarch64")), allow(unused_variables))]
fn scratch_floats(m: usize, n: usize) -> usize {
    // The portable gemm_nn: 4-row panels of A, one 16-column panel of B.
    let portable = m.div_ceil(4) * 4 * dims::NN_KC + dims::NN_KC * 16;
    #[cfg(target_arch = "x86_64")]
    let simd = avx512::packed_scratch_len(avx512::blocking(), m, n).max(engine::scratch_len(avx2::blocking(), m, n));
    #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
    let simd = engine::scratch_len(neon::blocking(), m, n);
    #[cfg(not(any(target_arch = "x86_64", all(target_arch = "aarch64", target_feature = "neon"))))]
    let simd = 0;
    portable.max(simd) + 32
}

/// The 64-byte aligned part of `scratch` for a product of `dims`, after checking its length; `None`
/// when the product is empty (nothing to do).
fn aligned_scratch(dims: GemmDims, scratch: &mut [f32]) -> Result<Option<&mut [f32]>, MatmulError> {
    let needed = scratch_floats(dims.m, dims.n);
    if scratch.len() < needed {
        return Err(MatmulError::Scratch { needed, given: scratch.len() });
    }
    Ok((!dims.is_empty()).then(|| dims::align64(scratch)))
}

impl Matmul for Blocked {
    fn scratch_len(&self, m: usize, n: usize, _k: usize) -> usize {
        scratch_floats(m, n)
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
        scratch: &mut [f32],
    ) -> Result<(), MatmulError> {
        dims.check_product(a, lda, ("W", w, dims.n, dims.k, ldw), c, ldc)?;
        // Checked on every target (the contract of `scratch_len`), packed into only by the SIMD paths.
        #[cfg_attr(
            not(any(target_arch = "x86_64", all(target_arch = "aarch64", target_feature = "neon"))),
            expect(unused_variables, reason = "only the SIMD paths pack here")
        )]
        let Some(scratch) = aligned_scratch(dims, scratch)? else { return Ok(()) };
        match self.path() {
            // The packed outer-product engine, or the dot-product kernel for few rows.
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx512 => {
                let path = avx512::nt_path(dims.m, dims.n, dims.k);
                avx512::gemm_nt_packed(path, dims, a, lda, w, ldw, c, ldc, scratch);
            }
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2 => avx2::gemm::<true>(dims, a, lda, w, ldw, c, ldc, scratch),
            #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
            SimdLevel::Neon => neon::gemm::<true>(dims, a, lda, w, ldw, c, ldc, scratch),
            _ => portable::gemm_nt(dims, a, lda, w, ldw, c, ldc)?,
        }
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
        scratch: &mut [f32],
    ) -> Result<(), MatmulError> {
        dims.check_product(a, lda, ("B", b, dims.k, dims.n, ldb), c, ldc)?;
        let Some(scratch) = aligned_scratch(dims, scratch)? else { return Ok(()) };
        match self.path() {
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx512 => avx512::gemm_nn(dims, a, lda, b, ldb, c, ldc, scratch),
            #[cfg(target_arch = "x86_64")]
            SimdLevel::Avx2 => avx2::gemm::<false>(dims, a, lda, b, ldb, c, ldc, scratch),
            #[cfg(all(target_arch = "aarch64", target_feature = "neon"))]
            SimdLevel::Neon => neon::gemm::<false>(dims, a, lda, b, ldb, c, ldc, scratch),
            _ => portable::gemm_nn(dims, a, lda, b, ldb, c, ldc, scratch)?,
        }
        Ok(())
    }
}
