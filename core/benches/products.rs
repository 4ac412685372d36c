//! Where the corrector's time goes: every matrix product of a forward and of a forward + input
//! gradient, timed inside the real passes (a [`Matmul`] wrapper that times each call), with its
//! GFLOP/s and share of the measured FMA peak; the rest of each pass (LayerNorm, SiLU, biases,
//! the loss) is its total minus the products.
//!
//! `cargo bench -p vla-corrector-core --bench products [-- L x D ...]` (default: every benchmark
//! shape; e.g. `-- 256x2048`). `VLA_KERNEL=portable|avx2|avx512` forces a kernel path.

mod support;

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::time::Instant;

use support::{A, EA, Rng, SHAPES, cpu_line, fma_peak_gflops, fma_peak_neon_gflops, kernel_from_env, random_model};
use vla_corrector_core::Matmul;
use vla_corrector_core::corrector::{Corrector, CorrectorConfig, CorrectorWeights, TensorView};
use vla_corrector_core::kernels::{Blocked, GemmDims, MatmulError, SimdLevel, simd_level};

/// Time spent per `(pass, product, m, n, k)`: calls and seconds.
type Log = BTreeMap<(&'static str, &'static str, usize, usize, usize), (u64, f64)>;

/// A [`Matmul`] that times every call of the kernel it wraps.
struct Timed<'l> {
    inner: Blocked,
    pass: &'static str,
    log: &'l RefCell<Log>,
}

impl Timed<'_> {
    fn record(&self, what: &'static str, d: GemmDims, secs: f64) {
        let mut log = self.log.borrow_mut();
        let e = log.entry((self.pass, what, d.m, d.n, d.k)).or_default();
        e.0 += 1;
        e.1 += secs;
    }
}

impl Matmul for Timed<'_> {
    fn scratch_len(&self, m: usize, n: usize, k: usize) -> usize {
        self.inner.scratch_len(m, n, k)
    }

    fn gemm_nt(
        &self,
        d: GemmDims,
        a: &[f32],
        lda: usize,
        w: &[f32],
        ldw: usize,
        c: &mut [f32],
        ldc: usize,
        s: &mut [f32],
    ) -> Result<(), MatmulError> {
        let t = Instant::now();
        let r = self.inner.gemm_nt(d, a, lda, w, ldw, c, ldc, s);
        self.record("nt (x Wᵀ)", d, t.elapsed().as_secs_f64());
        r
    }

    fn gemm_nn(
        &self,
        d: GemmDims,
        a: &[f32],
        lda: usize,
        b: &[f32],
        ldb: usize,
        c: &mut [f32],
        ldc: usize,
        s: &mut [f32],
    ) -> Result<(), MatmulError> {
        let t = Instant::now();
        let r = self.inner.gemm_nn(d, a, lda, b, ldb, c, ldc, s);
        self.record("nn (g W)", d, t.elapsed().as_secs_f64());
        r
    }
}

fn main() {
    let wanted: Vec<String> = std::env::args().skip(1).filter(|a| a.contains('x') && !a.starts_with('-')).collect();
    let kernel = kernel_from_env();
    let wide = kernel.path() == SimdLevel::Avx512;
    // On aarch64 the portable code is NEON too (the baseline LLVM vectorizes for).
    let peak = if cfg!(target_arch = "aarch64") { fma_peak_neon_gflops() } else { fma_peak_gflops(wide) };
    println!("{}", cpu_line());
    println!(
        "kernel {:?} (CPU best: {:?}); FMA peak {} GFLOP/s",
        kernel.path(),
        simd_level(),
        peak.map_or_else(|| "n/a".to_owned(), |p| format!("{p:.1}"))
    );
    for &(l, d, widths) in &SHAPES {
        let id = format!("{l}x{d}");
        if !wanted.is_empty() && !wanted.contains(&id) {
            continue;
        }
        let config = CorrectorConfig::new(d, A, EA, widths).unwrap();
        let mut rng = Rng(7);
        let model = random_model(&config, &mut rng);
        let lookup = |name: &str| model.get(name).map(|(s, v)| TensorView { shape: s, data: v });
        let weights = CorrectorWeights::from_tensors(config, &lookup).unwrap();
        let (z, a, target) = (rng.vec(l * d, 1.0, 0.0), rng.vec(A, 0.5, 0.0), rng.vec(l * d, 1.0, 0.0));
        let log = RefCell::new(Log::new());
        let mut totals = BTreeMap::new();
        let reps = ((2e9 / (2.0 * (l * config.macs_per_token()) as f64)) as usize).clamp(3, 2000);
        for pass in ["forward", "forward+grad"] {
            let corr = Corrector::with_kernel(weights, Timed { inner: kernel, pass, log: &log });
            let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
            let (mut out, mut grad) = (vec![0.0f32; l * d], vec![0.0f32; A]);
            let mut run = || {
                if pass == "forward" {
                    corr.forward(&z, &a, &mut out, &mut ws).unwrap();
                } else {
                    corr.loss_and_grad(&z, &a, &target, &mut grad, &mut ws).unwrap();
                }
            };
            run();
            log.borrow_mut().retain(|k, _| k.0 != pass);
            let t = Instant::now();
            for _ in 0..reps {
                run();
            }
            totals.insert(pass, t.elapsed().as_secs_f64() / reps as f64);
        }
        println!("\n{id} widths {widths:?}, {reps} runs per pass; ms per pass");
        println!("| pass | product | m x n x k | calls | ms | GFLOP/s | % of peak |");
        println!("|---|---|---|---|---|---|---|");
        let log = log.into_inner();
        for pass in ["forward", "forward+grad"] {
            let mut in_products = 0.0;
            for (&(p, what, m, n, k), &(calls, secs)) in &log {
                if p != pass {
                    continue;
                }
                let ms = secs / reps as f64 * 1e3;
                in_products += ms;
                let gflops = 2.0 * (m * n * k) as f64 * calls as f64 / secs / 1e9;
                let share = peak.map_or_else(String::new, |p| format!("{:.0}", 100.0 * gflops / p));
                println!(
                    "| {pass} | {what} | {m} x {n} x {k} | {} | {ms:.3} | {gflops:.1} | {share} |",
                    calls / reps as u64
                );
            }
            let total = totals[pass] * 1e3;
            println!("| {pass} | everything else | | | {:.3} | | |", total - in_products);
            println!("| {pass} | **total** | | | **{total:.3}** | | |");
        }
    }
}
