//! Monitor hot paths: one detector step at windows 15 and 64, the deviation score at the paper's
//! latent size (256 x 2048) and a single-token one (1 x 512), and one whole monitor step (checks,
//! score, detector, staging, a trivial predictor) at 16 x 64.
//!
//! `cargo bench -p vla-corrector-core --bench monitor`; `python3 fixtures/bench_ref.py` then prints
//! the numpy reference on the same shapes beside these figures.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use vla_corrector_core::{Detector, DetectorConfig, LagDims, Monitor, Predictor, Score, deviation_score};

/// A fixed pseudo-random sequence (SplitMix64), so every run measures the same inputs.
fn uniform(seed: u64, n: usize) -> Vec<f64> {
    let mut state = seed;
    (0..n)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            (z ^ (z >> 31)) as f64 / u64::MAX as f64
        })
        .collect()
}

fn detector_step<const W: usize>(c: &mut Criterion, name: &str) {
    let config = DetectorConfig { window: W, min_scores: W as u32, ..DetectorConfig::reference_eval() };
    let mut detector = Detector::<W>::new(config).expect("valid config");
    // Steady scores around 0.1 with occasional excursions: mostly Normal, sometimes Alert.
    let scores: Vec<f64> =
        uniform(7, 4096).into_iter().map(|u| 0.05 + 0.1 * u + if u > 0.97 { 0.8 } else { 0.0 }).collect();
    for s in &scores[..W] {
        detector.step(Score::Defined(*s)).expect("finite");
    }
    let mut i = 0;
    c.bench_function(&format!("detector_step/{name}"), |b| {
        b.iter(|| {
            i = (i + 1) % scores.len();
            black_box(detector.step(Score::Defined(black_box(scores[i])))).ok()
        });
    });
}

fn detector(c: &mut Criterion) {
    detector_step::<15>(c, "w15");
    detector_step::<64>(c, "w64");
}

fn score(c: &mut Criterion) {
    for (tokens, dim) in [(256usize, 2048usize), (1, 512)] {
        let n = tokens * dim;
        let f32s = |seed| -> Vec<f32> { uniform(seed, n).into_iter().map(|u| (u - 0.5) as f32).collect() };
        let (current, lagged, predicted) = (f32s(1), f32s(2), f32s(3));
        c.bench_function(&format!("score/{tokens}x{dim}"), |b| {
            b.iter(|| deviation_score(black_box(&current), black_box(&lagged), black_box(&predicted)));
        });
    }
}

/// A predictor that costs one pass over its output: the monitor's own work dominates.
struct Scaled;

impl Predictor for Scaled {
    type Error = core::convert::Infallible;

    fn predict(&mut self, z: &[f32], _a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        out.iter_mut().zip(z).for_each(|(o, z)| *o = 0.01 * z);
        Ok(())
    }
}

fn monitor(c: &mut Criterion) {
    let dims = LagDims::new(2, 16, 64, 7).expect("valid dims");
    let mut storage = vec![0.0f32; dims.monitor_storage_len()];
    let mut monitor = Monitor::<_, _, 15>::new(dims, DetectorConfig::reference_eval(), Scaled, &mut storage).unwrap();
    let latents: Vec<Vec<f32>> = (0..64)
        .map(|seed| uniform(seed + 10, dims.latent_len()).into_iter().map(|u| (u - 0.5) as f32).collect())
        .collect();
    let action = [0.1f32; 7];
    let mut i = 0;
    c.bench_function("monitor_step/16x64", |b| {
        b.iter(|| {
            i = (i + 1) % latents.len();
            black_box(monitor.step(black_box(&latents[i]), &action)).ok()
        });
    });
}

criterion_group!(benches, detector, score, monitor);
criterion_main!(benches);
