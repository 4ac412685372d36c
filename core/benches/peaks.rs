//! One core's measured peaks, as one JSON line for the side-by-side benchmark: the f32 FMA peak
//! per instruction set (12 independent FMA chains, the best of five runs of `2^20` iterations) and,
//! for each working-set size given, the read bandwidth ([`support::read_gbs`]):
//! `{"avx512": GFLOP/s or null, "avx2": GFLOP/s or null, "read_gbs": {"<bytes>": GB/s, ..}}`.
//!
//! `cargo bench -p vla-corrector-core --bench peaks [-- --read-bytes 30539776,2376704]`

mod support;

use support::{fma_peak_gflops, read_gbs};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let sizes: Vec<usize> = match args.iter().position(|a| a == "--read-bytes") {
        None => Vec::new(),
        Some(i) => {
            let Some(list) = args.get(i + 1) else {
                eprintln!("--read-bytes needs a comma-separated list of sizes in bytes");
                std::process::exit(2);
            };
            match list.split(',').map(str::parse).collect::<Result<Vec<usize>, _>>() {
                Ok(v) => v,
                Err(e) => {
                    eprintln!("--read-bytes {list:?}: {e}");
                    std::process::exit(2);
                }
            }
        }
    };
    let show = |v: Option<f64>| v.map_or_else(|| "null".to_owned(), |g| format!("{g:.2}"));
    let reads: Vec<String> = sizes.iter().map(|&b| format!(r#""{b}": {:.2}"#, read_gbs(b))).collect();
    println!(
        r#"{{"avx512": {}, "avx2": {}, "read_gbs": {{{}}}}}"#,
        show(fma_peak_gflops(true)),
        show(fma_peak_gflops(false)),
        reads.join(", ")
    );
}
