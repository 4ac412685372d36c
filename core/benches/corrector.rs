//! Corrector benchmarks: forward, forward + input gradient, a 10-step guided replan, and the
//! machine's f32 FMA peak (`fma_peak`), on random weights (Linear `U(-sqrt(3/fan_in), ..)`, so the
//! activations stay O(1) as with the reference's init). A = 4, Ea = 256, replan chunk [50, 32].
//!
//! `cargo bench -p vla-corrector-core --bench corrector`; ids `corrector_forward/<L>x<D>`,
//! `corrector_grad/<L>x<D>`, `corrector_replan10/<L>x<D>`, `fma_peak/avx512` (throughput in
//! "elements" = flops). With `--features faer` the same on the faer backend, as
//! `corrector_forward_faer/<L>x<D>` and so on.

use std::collections::HashMap;
use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use vla_corrector_core::Matmul;
use vla_corrector_core::corrector::{
    ChunkShape, Corrector, CorrectorConfig, CorrectorWeights, OggSchedule, TensorView, WeightSource,
};

const A: usize = 4;
const EA: usize = 256;
const SHAPES: [(usize, usize, &[usize]); 4] =
    [(256, 2048, &[2048; 4]), (64, 960, &[2048; 4]), (16, 256, &[256; 3]), (1, 512, &[1024; 3])];
const CHUNK: ChunkShape = ChunkShape { len: 50, dim: 32 };

struct Rng(u64);
impl Rng {
    fn uniform(&mut self) -> f32 {
        self.0 = self.0.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
    fn vec(&mut self, n: usize, scale: f32, offset: f32) -> Vec<f32> {
        (0..n).map(|_| offset + scale * self.uniform()).collect()
    }
}

fn random_model(config: &CorrectorConfig, rng: &mut Rng) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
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

/// Iterations of the FMA loop per benchmark call; 12 independent chains of 16 lanes.
const FMA_ITERS: u64 = 1 << 20;

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_avx512(n: u64) -> f32 {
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
fn fma_avx2(n: u64) -> f32 {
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
    g.finish();
}

criterion_group!(benches, fma_peak, corrector_benches);
criterion_main!(benches);
