//! Which SIMD path the CPU supports, found once with `cpuid` / `xgetbv` (no `std` needed).

use core::sync::atomic::{AtomicU8, Ordering};

/// The instruction sets the kernels can use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    /// Portable code (whatever the compile-time target gives LLVM to vectorize with).
    Portable,
    /// AVX2 and FMA (256-bit).
    Avx2,
    /// AVX-512 F (512-bit).
    Avx512,
}

static LEVEL: AtomicU8 = AtomicU8::new(0);

/// The fastest [`SimdLevel`] of this CPU and OS (cached after the first call).
#[must_use]
pub fn simd_level() -> SimdLevel {
    match LEVEL.load(Ordering::Relaxed) {
        1 => SimdLevel::Portable,
        2 => SimdLevel::Avx2,
        3 => SimdLevel::Avx512,
        _ => {
            let level = detect();
            let code = match level {
                SimdLevel::Portable => 1,
                SimdLevel::Avx2 => 2,
                SimdLevel::Avx512 => 3,
            };
            LEVEL.store(code, Ordering::Relaxed);
            level
        }
    }
}

#[cfg(target_arch = "x86_64")]
fn detect() -> SimdLevel {
    if cfg!(all(target_feature = "avx512f", target_feature = "fma")) {
        return SimdLevel::Avx512;
    }
    if cfg!(all(target_feature = "avx2", target_feature = "fma")) && !cfg!(target_feature = "avx512f") {
        // Compiled for AVX2 at least; AVX-512 may still be there at run time.
        return runtime().max(SimdLevel::Avx2);
    }
    runtime()
}

#[cfg(target_arch = "x86_64")]
fn runtime() -> SimdLevel {
    use core::arch::x86_64::{__cpuid, __cpuid_count};
    let leaf0 = __cpuid(0);
    if leaf0.eax < 7 {
        return SimdLevel::Portable;
    }
    let leaf1 = __cpuid(1);
    let fma = leaf1.ecx & (1 << 12) != 0;
    let osxsave = leaf1.ecx & (1 << 27) != 0;
    let avx = leaf1.ecx & (1 << 28) != 0;
    if !(fma && osxsave && avx) {
        return SimdLevel::Portable;
    }
    let xcr0 = xcr0();
    let leaf7 = __cpuid_count(7, 0);
    let avx2 = leaf7.ebx & (1 << 5) != 0;
    let avx512f = leaf7.ebx & (1 << 16) != 0;
    // XMM | YMM state enabled by the OS; opmask | ZMM_Hi256 | Hi16_ZMM for AVX-512.
    let os_avx = xcr0 & 0b110 == 0b110;
    let os_avx512 = xcr0 & 0b1110_0110 == 0b1110_0110;
    if avx512f && os_avx && os_avx512 {
        SimdLevel::Avx512
    } else if avx2 && os_avx {
        SimdLevel::Avx2
    } else {
        SimdLevel::Portable
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
fn xcr0() -> u64 {
    #[target_feature(enable = "xsave")]
    fn read() -> u64 {
        // SAFETY: `xgetbv` with ECX = 0 is valid whenever CPUID.1:ECX.OSXSAVE is set, which the
        // only caller checked.
        unsafe { core::arch::x86_64::_xgetbv(0) }
    }
    // SAFETY: OSXSAVE (checked by the caller) implies XSAVE support, the feature `read` enables.
    unsafe { read() }
}

#[cfg(not(target_arch = "x86_64"))]
fn detect() -> SimdLevel {
    SimdLevel::Portable
}
