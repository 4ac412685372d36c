//! One matrix product, repeated, for counting instructions under an emulator (the NEON path under
//! `qemu-aarch64`, where time means nothing): `scripts/aarch64.sh --insns` runs it twice per
//! product, with 1 and with 3 repetitions, under QEMU's instruction-counting plugin, and reports
//! half the difference, the instructions of one product (the setup cancels out).
//!
//! `cargo bench -p vla-corrector-core --bench insns -- nt|nn MxNxK REPS` (`VLA_KERNEL` as for the
//! `products` bench) runs `C += A Wᵀ` (`nt`) or `C += A B` (`nn`) `REPS` times and prints the path
//! and a checksum of `C`; without a product it runs each of [`PRODUCTS`] once.

mod support;

use support::kernel_from_env;
use vla_corrector_core::Matmul;
use vla_corrector_core::kernels::{Blocked, GemmDims};

/// `(nt, m, n, k)`: the corrector's products at its benchmark shapes (`1x512` widths 1024: one
/// token; `16x256`: 16 tokens of 256; `64x960`: 64 tokens through 2048-wide layers).
const PRODUCTS: [(bool, usize, usize, usize); 6] = [
    (true, 1, 1024, 1024),
    (false, 1, 1024, 1024),
    (true, 16, 256, 256),
    (false, 16, 256, 256),
    (true, 64, 2048, 2048),
    (false, 64, 2048, 2048),
];

/// Values in [-0.5, 0.5) from an LCG (the stream of `tests/kernels.rs`).
fn values(seed: u64, n: usize) -> Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            #[allow(clippy::cast_precision_loss)]
            let v = (s >> 40) as f32 / (1u64 << 24) as f32 - 0.5;
            v
        })
        .collect()
}

/// Runs the product `reps` times on `kernel` and prints the path and `Σ C`.
fn run(kernel: Blocked, nt: bool, m: usize, n: usize, k: usize, reps: usize) {
    let a = values(1, m * k);
    let r = values(2, n * k);
    let mut c = vec![0.0f32; m * n];
    let mut scratch = vec![0.0f32; kernel.scratch_len(m, n, k)];
    let dims = GemmDims::new(m, n, k);
    for _ in 0..reps {
        let done = if nt {
            kernel.gemm_nt(dims, &a, k, &r, k, &mut c, n, &mut scratch)
        } else {
            kernel.gemm_nn(dims, &a, k, &r, n, &mut c, n, &mut scratch)
        };
        done.unwrap_or_else(|e| panic!("{e}"));
    }
    let sum: f64 = c.iter().map(|v| f64::from(*v)).sum();
    println!("{:?} {} {m}x{n}x{k} x{reps}: checksum {sum:.6}", kernel.path(), if nt { "nt" } else { "nn" });
}

fn main() {
    let kernel = kernel_from_env();
    // cargo bench passes `--bench`; the product is the first word that is not an option.
    let args: Vec<String> = std::env::args().skip(1).filter(|a| !a.starts_with('-')).collect();
    let [what, shape, reps] = args.as_slice() else {
        for (nt, m, n, k) in PRODUCTS {
            run(kernel, nt, m, n, k, 1);
        }
        return;
    };
    let nt = match what.as_str() {
        "nt" => true,
        "nn" => false,
        other => panic!("{other:?}: expected nt or nn"),
    };
    let dims: Vec<usize> = shape.split('x').map(|d| d.parse().unwrap_or_else(|e| panic!("{shape:?}: {e}"))).collect();
    let [m, n, k] = dims.as_slice() else { panic!("{shape:?}: expected MxNxK") };
    let reps = reps.parse().unwrap_or_else(|e| panic!("{reps:?}: {e}"));
    run(kernel, nt, *m, *n, *k, reps);
}
