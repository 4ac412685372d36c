//! Every kernel path, forced, against the naive product on shapes that cross every block edge of
//! this machine's blocking (several `k` blocks, row blocks and panels, ragged edges, padded
//! strides); that no path the CPU has goes untested; the cache sizes `cpuid` gives against the
//! kernel's own report in sysfs; the blocking formulas.
#![allow(clippy::cast_precision_loss, clippy::many_single_char_names)]

use vla_corrector_core::Matmul;
use vla_corrector_core::kernels::{
    Blocked, Blocking, CacheSizes, GemmDims, KernelChoice, SimdLevel, cache_sizes, simd_level,
};

struct Rng(u64);
impl Rng {
    fn vec(&mut self, n: usize) -> Vec<f32> {
        (0..n)
            .map(|_| {
                self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                (self.0 >> 40) as f32 / (1u64 << 24) as f32 - 0.5
            })
            .collect()
    }
}

/// The forced kernels this CPU runs, by name.
fn paths() -> Vec<(&'static str, Blocked)> {
    [
        ("portable", KernelChoice::Portable),
        ("avx2", KernelChoice::Avx2),
        ("avx512", KernelChoice::Avx512),
        ("neon", KernelChoice::Neon),
    ]
    .into_iter()
    .filter_map(|(name, c)| Blocked::with_choice(c).ok().map(|k| (name, k)))
    .collect()
}

/// `|got - want| <= 1e-5 (1 + Σ|a b|)` per entry, against the f64 product.
fn check(kern: Blocked, name: &str, m: usize, n: usize, k: usize) {
    let mut rng = Rng((m * 7919 + n * 104_729 + k) as u64);
    let (lda, ldw, ldb, ldc) = (k + 3, k + 1, n + 2, n + 5);
    let a = rng.vec(m * lda);
    let w = rng.vec(n * ldw);
    let b = rng.vec(k * ldb);
    let c0 = rng.vec(m * ldc);
    let mut s = vec![0.0f32; kern.scratch_len(m, n, k)];
    let dims = GemmDims::new(m, n, k);
    for (what, right) in [("nt", true), ("nn", false)] {
        let mut c = c0.clone();
        if right {
            kern.gemm_nt(dims, &a, lda, &w, ldw, &mut c, ldc, &mut s).unwrap();
        } else {
            kern.gemm_nn(dims, &a, lda, &b, ldb, &mut c, ldc, &mut s).unwrap();
        }
        for i in 0..m {
            for j in 0..n {
                let (mut want, mut mag) = (f64::from(c0[i * ldc + j]), 1.0);
                for p in 0..k {
                    let r = if right { w[j * ldw + p] } else { b[p * ldb + j] };
                    let t = f64::from(a[i * lda + p]) * f64::from(r);
                    want += t;
                    mag += t.abs();
                }
                let got = f64::from(c[i * ldc + j]);
                assert!((got - want).abs() <= 1e-5 * mag, "{name} {what} {m}x{n}x{k} at ({i}, {j}): {got} vs {want}");
                // Padding past the row is never written.
                if j + 1 == n {
                    for pad in n..ldc.min(c.len() - i * ldc) {
                        assert_eq!(c[i * ldc + pad], c0[i * ldc + pad], "{name} {what} wrote past row {i}");
                    }
                }
            }
        }
    }
}

#[test]
fn every_forced_path_matches_the_naive_product_across_blocks() {
    // k past two of the largest k block any path uses (the AVX-512 dot kernel's: 6 rows in three
    // quarters of L1d, at least the packed engines' 1024); m past the AVX2 row block and n past
    // its column block (this machine's, a few thousand each); every tile remainder (for the few-row dot kernels: fewer
    // columns than one tile, k below one vector; for AVX2's `Cᵀ = W·Aᵀ`: n a multiple of 6, below
    // 6, the rows around 16, several panels with a ragged last one, and the rows around its limit).
    let k_big = 2 * (cache_sizes().l1d * 3 / 16 / 6 / 16 * 16).clamp(1024, 4096) + 37;
    let avx2 = Blocking::new(cache_sizes(), 16, 6);
    let shapes = [
        (1, 300, k_big),
        (1, 7, 5),
        (2, 3, 7),
        (3, 21, 50),
        (4, 8, 16),
        (5, 40, 70),
        (6, 16, 1),
        (7, 33, k_big),
        (13, 70, 300),
        (16, 12, 300),
        (9, 5, 40),
        (16, 256, 256),
        (17, 30, 90),
        (40, 13, 300),
        (avx2.transposed_rows, 50, 600),
        (avx2.transposed_rows + 1, 9, 70),
        (50, 97, k_big),
        (300, 21, 600),
        (64, 64, 256),
        (avx2.mc + 7, 19, 40),
        (2 * avx2.mc + 1, 3, 1100),
        (13, avx2.nc + 21, 40),
        (7, 2 * avx2.nc + 3, 1100),
    ];
    for (name, kern) in paths() {
        for &(m, n, k) in &shapes {
            check(kern, name, m, n, k);
        }
    }
}

#[test]
fn every_kernel_path_is_tested_here() {
    let names: Vec<&str> = paths().into_iter().map(|(n, _)| n).collect();
    assert!(names.contains(&"portable"));
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma");
        assert_eq!(names.contains(&"avx2"), avx2, "AVX2 + FMA detected by std: {avx2}, paths {names:?}");
        let avx512 = std::is_x86_feature_detected!("avx512f") && std::is_x86_feature_detected!("fma");
        assert_eq!(names.contains(&"avx512"), avx512, "AVX-512 F detected by std: {avx512}, paths {names:?}");
        let best = if avx512 {
            SimdLevel::Avx512
        } else if avx2 {
            SimdLevel::Avx2
        } else {
            SimdLevel::Portable
        };
        assert_eq!(simd_level(), best);
        assert!(Blocked::with_choice(KernelChoice::Neon).is_err(), "NEON is refused on x86_64");
    }
    // NEON is the aarch64 baseline: always there, the best path, and the x86 paths are refused.
    #[cfg(target_arch = "aarch64")]
    {
        assert!(names.contains(&"neon"), "paths {names:?}");
        assert_eq!(simd_level(), SimdLevel::Neon);
        assert!(!names.contains(&"avx2") && !names.contains(&"avx512"), "paths {names:?}");
    }
    let refused = Blocked::with_choice(KernelChoice::Avx512);
    if simd_level() < SimdLevel::Avx512 {
        assert!(refused.is_err(), "a kernel the CPU lacks must be refused");
    }
}

/// `index*/level` + `index*/type` + `index*/size` of cpu0 in sysfs, as (L1d, L2) bytes.
fn sysfs_caches() -> Option<(usize, usize, usize)> {
    let (mut l1d, mut l2, mut l3) = (None, None, None);
    for i in 0..8 {
        let dir = format!("/sys/devices/system/cpu/cpu0/cache/index{i}");
        let read = |f: &str| std::fs::read_to_string(format!("{dir}/{f}")).ok().map(|s| s.trim().to_owned());
        let (Some(level), Some(kind), Some(size)) = (read("level"), read("type"), read("size")) else { break };
        let bytes = size.strip_suffix('K')?.parse::<usize>().ok()? * 1024;
        match (level.as_str(), kind.as_str()) {
            ("1", "Data") => l1d = Some(bytes),
            ("2", "Data" | "Unified") => l2 = Some(bytes),
            ("3", "Data" | "Unified") => l3 = Some(bytes),
            _ => {}
        }
    }
    Some((l1d?, l2?, l3?))
}

#[test]
fn cache_sizes_agree_with_the_kernels_report() {
    let c = cache_sizes();
    assert!(c.l1d >= 4096 && c.l2 >= c.l1d && c.l3 >= c.l2, "{c:?}");
    // Where Linux reports the caches (x86_64 here), cpuid must give the same sizes.
    if cfg!(target_arch = "x86_64")
        && let Some((l1d, l2, l3)) = sysfs_caches()
    {
        assert_eq!((c.l1d, c.l2, c.l3), (l1d, l2, l3), "cpuid vs /sys/devices/system/cpu/cpu0/cache");
    }
}

#[test]
fn blocking_follows_the_caches() {
    // The Skylake-SP values the constants were tuned to, measured, before they were derived.
    let skx = Blocking::new(CacheSizes { l1d: 32 * 1024, l2: 1024 * 1024, l3: 1 << 25 }, 32, 12);
    assert_eq!((skx.kc, skx.c_budget, skx.ct_budget_few), (256, 192 * 1024, 64 * 1024));
    // An AVX2 Zen core (32 KiB L1d, 512 KiB L2, a 32 MiB L3): a 4092-row packed block of A (8 MiB,
    // a quarter of L3), so every corrector product packs its right-hand panels once per k block.
    let zen = Blocking::new(CacheSizes { l1d: 32 * 1024, l2: 512 * 1024, l3: 32 << 20 }, 16, 6);
    assert_eq!((zen.kc, zen.mc, zen.nc), (512, 4092, 4096));
    assert_eq!((zen.row_block(256, 6), zen.row_block(64, 6), zen.row_block(16, 6)), (258, 66, 18));
    // Its transposed gemm_nt takes up to 128 rows: 128 x 512 floats of panels, half of L2.
    assert_eq!(zen.transposed_rows, 128);
    // Larger caches, larger blocks; kc stays a multiple of 16 in [64, 1024].
    let spr = Blocking::new(CacheSizes { l1d: 48 * 1024, l2: 2 * 1024 * 1024, l3: 1 << 25 }, 32, 12);
    assert_eq!((spr.kc, spr.c_budget), (384, 384 * 1024));
    for l1d in [1usize, 4096, 48 * 1024, 1 << 22] {
        let b = Blocking::new(CacheSizes { l1d, l2: 1 << 20, l3: 1 << 23 }, 32, 12);
        assert!(b.kc.is_multiple_of(16) && (64..=1024).contains(&b.kc), "{b:?}");
        assert!(b.mc >= 12 && b.mc.is_multiple_of(12) && b.nc >= 32 && b.nc.is_multiple_of(32), "{b:?}");
    }
}
