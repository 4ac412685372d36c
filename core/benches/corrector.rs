//! Corrector benchmarks: forward, forward + input gradient, a 10-step guided replan, and the
//! machine's f32 FMA peak (`fma_peak`), on random weights (Linear `U(-sqrt(3/fan_in), ..)`, so the
//! activations stay O(1) as with the reference's init). A = 4, Ea = 256, replan chunk [50, 32].
//!
//! `cargo bench -p vla-corrector-core --bench corrector`; ids `corrector_forward/<L>x<D>`,
//! `corrector_grad/<L>x<D>`, `corrector_replan10/<L>x<D>`, `fma_peak/avx512` (`avx2`, `neon`; throughput in
//! "elements" = flops). With `--features faer` the same on the faer backend, as
//! `corrector_forward_faer/<L>x<D>` and so on.

mod support;

use std::hint::black_box;
use std::time::Duration;

use support::{A, EA, Rng, SHAPES, random_model};
#[cfg(target_arch = "x86_64")]
use support::{FMA_ITERS, fma_avx2, fma_avx512};
#[cfg(target_arch = "aarch64")]
use support::{FMA_ITERS, fma_neon};

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use vla_corrector_core::Matmul;
use vla_corrector_core::corrector::{
    ChunkShape, Corrector, CorrectorConfig, CorrectorWeights, OggSchedule, TensorView, WeightSource,
};

const CHUNK: ChunkShape = ChunkShape { len: 50, dim: 32 };

/// The inputs of one shape's benchmarks.
struct Inputs {
    z: Vec<f32>,
    a: Vec<f32>,
    target: Vec<f32>,
    x1: Vec<f32>,
    vc: Vec<f32>,
    vb: Vec<f32>,
}

/// forward, forward + gradient and a 10-step guided replan of `corr`, as `<group><suffix>/<id>`.
fn bench_ops<Wt: WeightSource, K: Matmul>(
    c: &mut Criterion,
    suffix: &str,
    id: &str,
    corr: &Corrector<Wt, K>,
    inputs: &Inputs,
    flops: f64,
) {
    let Inputs { z, a, target, x1, vc, vb } = inputs;
    let l = z.len() / corr.config().token_dim();
    let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
    let mut out = vec![0.0f32; z.len()];
    let mut grad = vec![0.0f32; A];
    let mut xo = vec![0.0f32; CHUNK.numel()];
    let mut v = vec![0.0f32; CHUNK.numel()];
    let tune = |g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>| {
        if flops > 1e9 {
            g.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
        } else {
            g.warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(3));
        }
    };
    {
        let mut g = c.benchmark_group(format!("corrector_forward{suffix}"));
        tune(&mut g);
        g.throughput(Throughput::Elements(flops as u64));
        g.bench_function(BenchmarkId::from_parameter(id), |b| {
            b.iter(|| corr.forward(black_box(z), black_box(a), &mut out, &mut ws).unwrap());
        });
    }
    {
        let mut g = c.benchmark_group(format!("corrector_grad{suffix}"));
        tune(&mut g);
        g.bench_function(BenchmarkId::from_parameter(id), |b| {
            b.iter(|| corr.loss_and_grad(black_box(z), black_box(a), target, &mut grad, &mut ws).unwrap());
        });
    }
    {
        let mut g = c.benchmark_group(format!("corrector_replan10{suffix}"));
        tune(&mut g);
        g.bench_function(BenchmarkId::from_parameter(id), |b| {
            b.iter(|| {
                let mut s = corr.session(black_box(z), target, &mut ws).unwrap();
                s.guided_euler(
                    x1,
                    &mut xo,
                    &mut v,
                    CHUNK,
                    10,
                    OggSchedule::default(),
                    |x: &[f32], tau: f32, v: &mut [f32]| {
                        for (((vv, xv), cv), bv) in v.iter_mut().zip(x).zip(vc).zip(vb) {
                            *vv = (xv - cv) + tau * bv;
                        }
                        Ok::<(), ()>(())
                    },
                )
                .unwrap();
            });
        });
    }
}

fn corrector_benches(c: &mut Criterion) {
    for &(l, d, widths) in &SHAPES {
        let config = CorrectorConfig::new(d, A, EA, widths).unwrap();
        let mut rng = Rng(7);
        let model = random_model(&config, &mut rng);
        let lookup = |name: &str| model.get(name).map(|(s, v)| TensorView { shape: s, data: v });
        let weights = CorrectorWeights::from_tensors(config, &lookup).unwrap();
        let inputs = Inputs {
            z: rng.vec(l * d, 1.0, 0.0),
            a: rng.vec(A, 0.5, 0.0),
            target: rng.vec(l * d, 1.0, 0.0),
            x1: rng.vec(CHUNK.numel(), 1.0, 0.0),
            vc: rng.vec(CHUNK.numel(), 0.5, 0.0),
            vb: rng.vec(CHUNK.numel(), 0.5, 0.0),
        };
        let id = format!("{l}x{d}");
        let flops = 2.0 * (l * config.macs_per_token()) as f64;
        bench_ops(c, "", &id, &Corrector::new(weights), &inputs, flops);
        #[cfg(feature = "faer")]
        bench_ops(c, "_faer", &id, &Corrector::with_kernel(weights, vla_corrector_core::kernels::Faer), &inputs, flops);
    }
}

fn fma_peak(c: &mut Criterion) {
    let mut g = c.benchmark_group("fma_peak");
    g.warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(2));
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            g.throughput(Throughput::Elements(FMA_ITERS * 12 * 16 * 2));
            // SAFETY: AVX-512 F detected.
            g.bench_function("avx512", |b| b.iter(|| unsafe { fma_avx512(black_box(FMA_ITERS)) }));
        }
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            g.throughput(Throughput::Elements(FMA_ITERS * 12 * 8 * 2));
            // SAFETY: AVX2 and FMA detected.
            g.bench_function("avx2", |b| b.iter(|| unsafe { fma_avx2(black_box(FMA_ITERS)) }));
        }
    }
    #[cfg(target_arch = "aarch64")]
    {
        g.throughput(Throughput::Elements(FMA_ITERS * 12 * 4 * 2));
        // SAFETY: NEON is the aarch64 baseline.
        g.bench_function("neon", |b| b.iter(|| unsafe { fma_neon(black_box(FMA_ITERS)) }));
    }
    g.finish();
}

criterion_group!(benches, fma_peak, corrector_benches);
criterion_main!(benches);
