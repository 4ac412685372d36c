//! Shared by the benchmarks: the benchmark shapes, a seeded random corrector, the FMA peak loops
//! and the read-bandwidth probe.
#![allow(dead_code, clippy::cast_precision_loss)] // each bench target uses a part

use std::collections::HashMap;
use std::time::Instant;

use vla_corrector_core::corrector::CorrectorConfig;
use vla_corrector_core::kernels::{Blocked, KernelChoice};

/// Action dimension `A`.
pub const A: usize = 4;
/// Action embedding width `Ea`.
pub const EA: usize = 256;
/// `(L, D, widths)`: the paper's size, a SmolVLA-size one, and two small ones.
pub const SHAPES: [(usize, usize, &[usize]); 4] =
    [(256, 2048, &[2048; 4]), (64, 960, &[2048; 4]), (16, 256, &[256; 3]), (1, 512, &[1024; 3])];

/// A seeded LCG (the same stream as the other benchmarks).
pub struct Rng(pub u64);
impl Rng {
    /// Uniform in [-1, 1).
    pub fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    /// `n` values `offset + scale * U(-1, 1)`.
    pub fn vec(&mut self, n: usize, scale: f32, offset: f32) -> Vec<f32> {
        (0..n).map(|_| offset + scale * self.uniform()).collect()
    }
}

/// Random weights for `config` (Linear `U(-sqrt(3/fan_in), ..)`, LayerNorm near identity).
pub fn random_model(config: &CorrectorConfig, rng: &mut Rng) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let (d, ea) = (config.token_dim(), config.action_embed_dim());
    let w = config.widths().to_vec();
    let mut m = HashMap::new();
    let lin = |m: &mut HashMap<_, _>, name: &str, out: usize, inp: usize, rng: &mut Rng| {
        let s = (3.0 / inp as f32).sqrt();
        m.insert(format!("{name}.weight"), (vec![out, inp], rng.vec(out * inp, s, 0.0)));
        m.insert(format!("{name}.bias"), (vec![out], rng.vec(out, 0.1, 0.0)));
    };
    let ln = |m: &mut HashMap<_, _>, name: &str, width: usize, rng: &mut Rng| {
        m.insert(format!("{name}.weight"), (vec![width], rng.vec(width, 0.1, 1.0)));
        m.insert(format!("{name}.bias"), (vec![width], rng.vec(width, 0.1, 0.0)));
    };
    lin(&mut m, "action_proj", ea, config.action_dim(), rng);
    lin(&mut m, "in_proj", w[0], d + ea, rng);
    for (i, &wi) in w.iter().enumerate() {
        ln(&mut m, &format!("blocks.{i}.norm"), wi, rng);
        lin(&mut m, &format!("blocks.{i}.fc1"), wi, wi, rng);
        lin(&mut m, &format!("blocks.{i}.fc2"), wi, wi, rng);
        if config.has_transition(i) {
            ln(&mut m, &format!("transitions.{i}.0"), wi, rng);
            lin(&mut m, &format!("transitions.{i}.1"), w[i + 1], wi, rng);
        }
    }
    let last = w[w.len() - 1];
    ln(&mut m, "out_norm", last, rng);
    lin(&mut m, "out_proj", d, last, rng);
    m
}

/// The kernel `VLA_KERNEL` names (`auto`, the default, `portable`, `avx2`, `avx512` or `neon`).
///
/// # Panics
/// For another name, or a path this CPU lacks.
#[must_use]
pub fn kernel_from_env() -> Blocked {
    let choice = match std::env::var("VLA_KERNEL").as_deref() {
        Ok("portable") => KernelChoice::Portable,
        Ok("avx2") => KernelChoice::Avx2,
        Ok("avx512") => KernelChoice::Avx512,
        Ok("neon") => KernelChoice::Neon,
        Ok("auto") | Err(_) => KernelChoice::Auto,
        Ok(other) => panic!("VLA_KERNEL={other}: expected auto, portable, avx2, avx512 or neon"),
    };
    Blocked::with_choice(choice).unwrap_or_else(|e| panic!("VLA_KERNEL: {e}"))
}

/// Iterations of the FMA loop per benchmark call; 12 independent chains of 16 lanes.
pub const FMA_ITERS: u64 = 1 << 20;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
pub fn fma_avx512(n: u64) -> f32 {
    use std::arch::x86_64::{_mm512_fmadd_ps, _mm512_reduce_add_ps, _mm512_set1_ps};
    let mut acc = [_mm512_set1_ps(0.0); 12];
    let (a, b) = (_mm512_set1_ps(0.999), _mm512_set1_ps(0.001));
    for _ in 0..n {
        for x in &mut acc {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    acc.iter().map(|x| _mm512_reduce_add_ps(*x)).sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub fn fma_avx2(n: u64) -> f32 {
    use std::arch::x86_64::{_mm256_fmadd_ps, _mm256_set1_ps, _mm256_storeu_ps};
    let mut acc = [_mm256_set1_ps(0.0); 12];
    let (a, b) = (_mm256_set1_ps(0.999), _mm256_set1_ps(0.001));
    for _ in 0..n {
        for x in &mut acc {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut out = [0.0f32; 8];
    let mut s = 0.0;
    for x in &acc {
        // SAFETY: 8 floats.
        unsafe { _mm256_storeu_ps(out.as_mut_ptr(), *x) };
        s += out.iter().sum::<f32>();
    }
    s
}

/// The measured f32 FMA peak of one core in GFLOP/s for 16-lane (`wide`) or 8-lane FMAs: the best
/// of a few runs of the 12-chain loop, or `None` without the instruction set.
#[must_use]
pub fn fma_peak_gflops(wide: bool) -> Option<f64> {
    #[cfg(target_arch = "x86_64")]
    {
        let ok = if wide {
            std::is_x86_feature_detected!("avx512f")
        } else {
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
        };
        if !ok {
            return None;
        }
        let lanes = if wide { 16.0 } else { 8.0 };
        let best = (0..5)
            .map(|_| {
                let t = Instant::now();
                // SAFETY: the instruction set was detected above.
                let s = unsafe { if wide { fma_avx512(FMA_ITERS) } else { fma_avx2(FMA_ITERS) } };
                std::hint::black_box(s);
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        Some(FMA_ITERS as f64 * 12.0 * lanes * 2.0 / best / 1e9)
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = wide;
        None
    }
}

/// The NEON f32 FMA loop: 12 independent chains of 4 lanes.
#[cfg(target_arch = "aarch64")]
#[target_feature(enable = "neon")]
pub fn fma_neon(n: u64) -> f32 {
    use std::arch::aarch64::{vaddvq_f32, vdupq_n_f32, vfmaq_f32};
    let mut acc = [vdupq_n_f32(0.0); 12];
    let (a, b) = (vdupq_n_f32(0.999), vdupq_n_f32(0.001));
    for _ in 0..n {
        for x in &mut acc {
            *x = vfmaq_f32(b, *x, a);
        }
    }
    acc.iter().map(|x| vaddvq_f32(*x)).sum()
}

/// The measured f32 FMA peak of one `aarch64` core in GFLOP/s on 4-lane NEON FMAs (the best of five
/// runs of the 12-chain loop), or `None` off `aarch64`.
#[must_use]
pub fn fma_peak_neon_gflops() -> Option<f64> {
    #[cfg(target_arch = "aarch64")]
    {
        let best = (0..5)
            .map(|_| {
                let t = Instant::now();
                // SAFETY: NEON is part of every aarch64 target this crate's NEON path builds for.
                std::hint::black_box(unsafe { fma_neon(FMA_ITERS) });
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        Some(FMA_ITERS as f64 * 12.0 * 4.0 * 2.0 / best / 1e9)
    }
    #[cfg(not(target_arch = "aarch64"))]
    None
}

/// The CPU this runs on, for a benchmark's first line, in the format of `fixtures/machine.py`:
/// `cpu: <model> (<n> logical CPUs; features ...)` from `/proc/cpuinfo`. On `aarch64`, where it
/// names no model, the board (`/proc/device-tree/model`: "NVIDIA Jetson AGX Orin", "Raspberry Pi 5
/// Model B") and the core (`CPU part`: 0xd0b Cortex-A76, 0xd42 Cortex-A78AE, ...), and the NEON-side
/// features (`asimd`, `asimddp`, `sve`, ...).
#[must_use]
pub fn cpu_line() -> String {
    let Ok(text) = std::fs::read_to_string("/proc/cpuinfo") else {
        return format!("cpu: {} (no /proc/cpuinfo)", std::env::consts::ARCH);
    };
    let field = |key: &str| {
        text.lines().find_map(|l| {
            let (k, v) = l.split_once(':')?;
            (k.trim() == key).then(|| v.trim().to_owned())
        })
    };
    let count = text.lines().filter(|l| l.split(':').next().is_some_and(|k| k.trim() == "processor")).count();
    let (model, flags, wanted): (String, String, &[&str]) = if let Some(m) = field("model name") {
        (m, field("flags").unwrap_or_default(), &["avx2", "fma", "avx512f", "avx512_bf16", "amx_tile", "amx_bf16"])
    } else {
        let part = field("CPU part").unwrap_or_default();
        let core = match part.as_str() {
            "0xd03" => "Cortex-A53",
            "0xd05" => "Cortex-A55",
            "0xd07" => "Cortex-A57",
            "0xd08" => "Cortex-A72",
            "0xd0b" => "Cortex-A76",
            "0xd41" => "Cortex-A78",
            "0xd42" => "Cortex-A78AE",
            "0xd0c" => "Neoverse-N1",
            "0xd40" => "Neoverse-V1",
            "0xd4f" => "Neoverse-V2",
            _ => "CPU part",
        };
        let board = std::fs::read_to_string("/proc/device-tree/model")
            .map(|b| format!("{}, ", b.trim_end_matches(['\0', '\n'])))
            .unwrap_or_default();
        (
            format!("{board}{core} {part}"),
            field("Features").unwrap_or_default(),
            &["asimd", "asimddp", "asimdhp", "sve", "sve2", "i8mm", "bf16"],
        )
    };
    let present: Vec<&str> = wanted.iter().copied().filter(|f| flags.split_whitespace().any(|x| x == *f)).collect();
    let features = if present.is_empty() { format!("none of {}", wanted.join(" ")) } else { present.join(" ") };
    format!("cpu: {model} ({count} logical CPUs; features {features})")
}

/// `Σ v` in eight independent 8-lane sums, one per eighth of `v`, in lockstep: eight streams of
/// consecutive memory (one core gets far more bandwidth from several streams than from one: on an
/// AMD EPYC here, 31.5 GB/s from eight against 18.8 GB/s from one, for 29 MiB).
fn sum_portable(v: &[f32]) -> f32 {
    let seg = v.len() / 64 * 8;
    let streams: [&[[f32; 8]]; 8] = std::array::from_fn(|s| v[s * seg..(s + 1) * seg].as_chunks::<8>().0);
    let mut acc = [[0.0f32; 8]; 8];
    for q in 0..seg / 8 {
        for (a, stream) in acc.iter_mut().zip(&streams) {
            let chunk = &stream[q];
            for l in 0..8 {
                a[l] += chunk[l];
            }
        }
    }
    acc.iter().flatten().sum::<f32>() + v[8 * seg..].iter().sum::<f32>()
}

/// [`sum_portable`] compiled for AVX2 (32-byte loads).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn sum_avx2(v: &[f32]) -> f32 {
    sum_portable(v)
}

/// The read bandwidth one core gets from a working set of `bytes` (rounded down to whole floats,
/// at least one), in GB/s (`10^9` bytes a second): the best of five passes over a buffer written
/// once beforehand, so that its pages exist and it sits wherever that size stays (L2, L3, memory).
#[must_use]
pub fn read_gbs(bytes: usize) -> f64 {
    let v = vec![1.0f32; (bytes / 4).max(1)];
    let sum = |v: &[f32]| {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 was detected just now.
            return unsafe { sum_avx2(v) };
        }
        sum_portable(v)
    };
    std::hint::black_box(sum(&v));
    let best = (0..5)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(sum(std::hint::black_box(&v)));
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min);
    (v.len() * 4) as f64 / best / 1e9
}
