//! Which SIMD path the CPU supports and how large its data caches are, found once with `cpuid` /
//! `xgetbv` on `x86_64` (no `std` needed); on `aarch64` NEON is part of the baseline and the cache
//! sizes are assumed ([`CacheSizes::CORTEX_A`]).

use core::sync::atomic::{AtomicU8, AtomicUsize, Ordering};

/// The instruction sets the kernels can use. The order is by vector width within an architecture
/// (`Portable < Avx2 < Avx512` on `x86_64`, `Portable < Neon` on `aarch64`); a CPU runs only its
/// own architecture's levels ([`crate::kernels::Blocked::with_choice`] refuses the others).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SimdLevel {
    /// Portable code (whatever the compile-time target gives LLVM to vectorize with).
    Portable,
    /// NEON (Advanced SIMD, 128-bit, with fused multiply-add), the `aarch64` baseline.
    Neon,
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
        4 => SimdLevel::Neon,
        _ => {
            let level = detect();
            let code = match level {
                SimdLevel::Portable => 1,
                SimdLevel::Avx2 => 2,
                SimdLevel::Avx512 => 3,
                SimdLevel::Neon => 4,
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
    if avx512f && avx2 && os_avx && os_avx512 {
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

/// NEON when the target has it (every `aarch64` Linux target does; a soft-float bare-metal one
/// does not): it is fixed at compile time, since no `aarch64` CPU that runs such a build lacks it.
#[cfg(target_arch = "aarch64")]
fn detect() -> SimdLevel {
    if cfg!(target_feature = "neon") { SimdLevel::Neon } else { SimdLevel::Portable }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn detect() -> SimdLevel {
    SimdLevel::Portable
}

/// The data cache sizes the kernels block for, in bytes: L1d and L2 per core, L3 as `cpuid`
/// reports it (its whole size, though other cores share it).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CacheSizes {
    /// Level-1 data cache.
    pub l1d: usize,
    /// Level-2 (data or unified) cache.
    pub l2: usize,
    /// Level-3 cache (unified; shared with the other cores of its complex).
    pub l3: usize,
}

impl CacheSizes {
    /// What the kernels assume when `cpuid` does not tell (32 KiB L1d, 1 MiB L2: a Skylake-SP core,
    /// the smallest of current x86 server cores; 8 MiB L3, below any current server part's).
    pub const FALLBACK: Self = Self { l1d: 32 * 1024, l2: 1024 * 1024, l3: 8 * 1024 * 1024 };

    /// What the kernels assume on `aarch64`, where user code has no instruction that reports the
    /// cache sizes: the Cortex-A78AE cores of a Jetson Orin (64 KiB L1d, 256 KiB L2 per core, a
    /// 2 MiB L3 per cluster of four), the smallest of the cores robots carry (a Raspberry Pi 5's
    /// Cortex-A76 has the same L1d and L3 and a 512 KiB L2).
    pub const CORTEX_A: Self = Self { l1d: 64 * 1024, l2: 256 * 1024, l3: 2 * 1024 * 1024 };
}

static L1D: AtomicUsize = AtomicUsize::new(0);
static L2: AtomicUsize = AtomicUsize::new(0);
static L3: AtomicUsize = AtomicUsize::new(0);

/// This CPU's [`CacheSizes`] (cached after the first call): `cpuid` leaf 4 (Intel) or `0x8000001D`
/// (AMD), size = ways · partitions · line size · sets of the level-1 data, level-2 and level-3
/// entries; [`CacheSizes::FALLBACK`] for what neither reports (and on other architectures but
/// `aarch64`, which takes [`CacheSizes::CORTEX_A`]).
#[must_use]
pub fn cache_sizes() -> CacheSizes {
    let (l1d, l2, l3) = (L1D.load(Ordering::Relaxed), L2.load(Ordering::Relaxed), L3.load(Ordering::Relaxed));
    if l1d != 0 && l2 != 0 && l3 != 0 {
        return CacheSizes { l1d, l2, l3 };
    }
    let found = detect_caches();
    L1D.store(found.l1d, Ordering::Relaxed);
    L2.store(found.l2, Ordering::Relaxed);
    L3.store(found.l3, Ordering::Relaxed);
    found
}

#[cfg(target_arch = "x86_64")]
fn detect_caches() -> CacheSizes {
    use core::arch::x86_64::__cpuid_count;
    /// Walks the deterministic cache parameters of `leaf` (4 or 0x8000001D, same format).
    fn walk(leaf: u32) -> [usize; 3] {
        let mut found = [0; 3]; // L1d, L2, L3
        for sub in 0..16 {
            let r = __cpuid_count(leaf, sub);
            let kind = r.eax & 0x1F; // 0: no more caches, 1: data, 2: instruction, 3: unified
            if kind == 0 {
                break;
            }
            let level = (r.eax >> 5) & 0x7;
            let ways = ((r.ebx >> 22) & 0x3FF) as usize + 1;
            let parts = ((r.ebx >> 12) & 0x3FF) as usize + 1;
            let line = (r.ebx & 0xFFF) as usize + 1;
            let sets = r.ecx as usize + 1;
            let size = ways * parts * line * sets;
            match (level, kind) {
                (1, 1 | 3) => found[0] = size,
                (2, 1 | 3) => found[1] = size,
                (3, 1 | 3) => found[2] = size,
                _ => {}
            }
        }
        found
    }
    let max_basic = core::arch::x86_64::__cpuid(0).eax;
    let mut found = if max_basic >= 4 { walk(4) } else { [0; 3] };
    if found.contains(&0) {
        let max_ext = core::arch::x86_64::__cpuid(0x8000_0000).eax;
        if max_ext >= 0x8000_001D {
            for (have, amd) in found.iter_mut().zip(walk(0x8000_001D)) {
                if *have == 0 {
                    *have = amd;
                }
            }
        }
    }
    let or = |size: usize, fallback: usize| if size == 0 { fallback } else { size };
    let f = CacheSizes::FALLBACK;
    CacheSizes { l1d: or(found[0], f.l1d), l2: or(found[1], f.l2), l3: or(found[2], f.l3) }
}

#[cfg(target_arch = "aarch64")]
fn detect_caches() -> CacheSizes {
    CacheSizes::CORTEX_A
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn detect_caches() -> CacheSizes {
    CacheSizes::FALLBACK
}
