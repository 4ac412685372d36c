//! The measured f32 FMA peak of one core, as one JSON line for the side-by-side benchmark:
//! `{"avx512": GFLOP/s or null, "avx2": GFLOP/s or null}` (12 independent FMA chains, the best of
//! five runs of `2^20` iterations each).
//!
//! `cargo bench -p vla-corrector-core --bench fma_peak`

mod support;

use support::fma_peak_gflops;

fn main() {
    let show = |v: Option<f64>| v.map_or_else(|| "null".to_owned(), |g| format!("{g:.2}"));
    println!(r#"{{"avx512": {}, "avx2": {}}}"#, show(fma_peak_gflops(true)), show(fma_peak_gflops(false)));
}
