//! Corrector properties: gradient against central finite differences, weight validation errors,
//! no panic on any input, kernel products against a naive reference, Monitor + Corrector.
//!
//! Every property runs `PROPTEST_CASES` cases (10,000 unless the variable says otherwise), as the
//! detector properties of `props.rs` do.

use std::collections::HashMap;

use proptest::prelude::*;
use vla_corrector_core::corrector::{
    ChunkShape, Corrector, CorrectorConfig, CorrectorError, CorrectorPredictor, CorrectorWeights, TensorView,
    WeightsError,
};
use vla_corrector_core::kernels::{Blocked, GemmDims, KernelChoice, Matmul, MatmulError};
use vla_corrector_core::{DetectorConfig, LagDims, Monitor};

/// The proptest configuration of every property here (see the module docs for the count).
fn cases() -> ProptestConfig {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(10_000);
    ProptestConfig { cases, ..ProptestConfig::default() }
}

type Model = HashMap<String, (Vec<usize>, Vec<f32>)>;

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

fn random_model(config: &CorrectorConfig, seed: u64) -> Model {
    let mut rng = Rng(seed);
    let (d, ea) = (config.token_dim(), config.action_embed_dim());
    let w = config.widths().to_vec();
    let mut m = Model::new();
    let lin = |m: &mut Model, name: &str, out: usize, inp: usize, rng: &mut Rng| {
        let s = (3.0 / inp as f32).sqrt();
        m.insert(format!("{name}.weight"), (vec![out, inp], rng.vec(out * inp, s, 0.0)));
        m.insert(format!("{name}.bias"), (vec![out], rng.vec(out, 0.1, 0.0)));
    };
    let ln = |m: &mut Model, name: &str, width: usize, rng: &mut Rng| {
        m.insert(format!("{name}.weight"), (vec![width], rng.vec(width, 0.1, 1.0)));
        m.insert(format!("{name}.bias"), (vec![width], rng.vec(width, 0.1, 0.0)));
    };
    lin(&mut m, "action_proj", ea, config.action_dim(), &mut rng);
    lin(&mut m, "in_proj", w[0], d + ea, &mut rng);
    for (i, &wi) in w.iter().enumerate() {
        ln(&mut m, &format!("blocks.{i}.norm"), wi, &mut rng);
        lin(&mut m, &format!("blocks.{i}.fc1"), wi, wi, &mut rng);
        lin(&mut m, &format!("blocks.{i}.fc2"), wi, wi, &mut rng);
        if config.has_transition(i) {
            ln(&mut m, &format!("transitions.{i}.0"), wi, &mut rng);
            lin(&mut m, &format!("transitions.{i}.1"), w[i + 1], wi, &mut rng);
        }
    }
    let last = w[w.len() - 1];
    ln(&mut m, "out_norm", last, &mut rng);
    lin(&mut m, "out_proj", d, last, &mut rng);
    m
}

fn weights<'m>(config: CorrectorConfig, m: &'m Model) -> Result<CorrectorWeights<'m>, WeightsError> {
    CorrectorWeights::from_tensors(config, &|name: &str| m.get(name).map(|(s, d)| TensorView { shape: s, data: d }))
}

/// Fourth-order central differences of the f32 loss, `(-f(2h) + 8 f(h) - 8 f(-h) + f(-2h)) / 12h`
/// with h = 1e-2: truncation error ~h⁴ |f⁽⁵⁾| (below 1e-6 here) and f32 rounding of the loss
/// (~1e-7 absolute) times 18/12h gives ~2e-5, so the check allows 1e-3 · max|g| + 5e-5.
#[test]
fn gradient_matches_central_differences() {
    for (seed, widths) in [(1u64, vec![8, 8, 12, 4]), (2, vec![16]), (3, vec![5, 9])] {
        let config = CorrectorConfig::new(6, 3, 5, &widths).unwrap();
        let m = random_model(&config, seed);
        let corr = Corrector::new(weights(config, &m).unwrap());
        let l = 3;
        let mut rng = Rng(seed + 100);
        let z = rng.vec(l * 6, 1.0, 0.0);
        let a = rng.vec(3, 0.7, 0.0);
        let target = rng.vec(l * 6, 1.0, 0.0);
        let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
        let mut g = vec![0.0f32; 3];
        corr.loss_and_grad(&z, &a, &target, &mut g, &mut ws).unwrap();
        let gmax = g.iter().fold(0.0f32, |x, y| x.max(y.abs()));
        let h = 1e-2f32;
        let mut scratch = vec![0.0f32; 3];
        for k in 0..3 {
            let mut f = |step: f32| {
                let mut ap = a.clone();
                ap[k] += step;
                f64::from(corr.loss_and_grad(&z, &ap, &target, &mut scratch, &mut ws).unwrap())
            };
            let fd = (-f(2.0 * h) + 8.0 * f(h) - 8.0 * f(-h) + f(-2.0 * h)) / (12.0 * f64::from(h));
            let err = (fd - f64::from(g[k])).abs();
            assert!(err <= 1e-3 * f64::from(gmax) + 5e-5, "seed {seed} k {k}: fd {fd} vs {}", g[k]);
        }
    }
}

#[test]
fn bad_weights_are_rejected_by_name() {
    let config = CorrectorConfig::new(4, 2, 3, &[6, 6, 8]).unwrap();
    let good = random_model(&config, 5);
    assert!(weights(config, &good).is_ok());

    let mut m = good.clone();
    m.remove("blocks.1.fc2.weight");
    match weights(config, &m) {
        Err(WeightsError::Missing(n)) => assert_eq!(n.as_str(), "blocks.1.fc2.weight"),
        other => panic!("{other:?}"),
    }
    let mut m = good.clone();
    m.get_mut("transitions.1.1.weight").unwrap().0 = vec![6, 8];
    match weights(config, &m) {
        Err(WeightsError::Shape { name, expected, expected_ndim }) => {
            assert_eq!(name.as_str(), "transitions.1.1.weight");
            assert_eq!(&expected[..expected_ndim], &[8, 6]);
        }
        other => panic!("{other:?}"),
    }
    let mut m = good.clone();
    m.get_mut("out_norm.bias").unwrap().1.pop();
    assert!(matches!(weights(config, &m), Err(WeightsError::DataLen { .. })));
    let mut m = good.clone();
    m.get_mut("in_proj.weight").unwrap().1[7] = f32::NAN;
    match weights(config, &m) {
        Err(WeightsError::NonFinite { name, index }) => {
            assert_eq!(name.as_str(), "in_proj.weight");
            assert_eq!(index, 7);
        }
        other => panic!("{other:?}"),
    }
    // The transition rule: widths [6, 6, 8] have transitions.1 only.
    assert!(!CorrectorWeights::is_expected_name(&config, "transitions.0.0.weight"));
    assert!(CorrectorWeights::is_expected_name(&config, "transitions.1.0.weight"));
    assert!(CorrectorWeights::is_expected_name(&config, "transitions.1.1.bias"));
    assert!(!CorrectorWeights::is_expected_name(&config, "transitions.2.1.bias"));
    assert!(!CorrectorWeights::is_expected_name(&config, "blocks.3.fc1.weight"));
    assert!(!CorrectorWeights::is_expected_name(&config, "blocks.01.fc1.weight"));
    assert!(!CorrectorWeights::is_expected_name(&config, "blocks.0.fc3.weight"));
    assert!(!CorrectorWeights::is_expected_name(&config, "in_proj.scale"));
    // Configurations.
    assert!(CorrectorConfig::new(0, 2, 3, &[4]).is_err());
    assert!(CorrectorConfig::new(4, 2, 3, &[]).is_err());
    assert!(CorrectorConfig::new(4, 2, 3, &[4, 0]).is_err());
    assert!(CorrectorConfig::new(4, 2, 3, &[4; 17]).is_err());
    assert!(config.with_layer_norm_eps(f32::NAN).is_err());
    assert!(config.with_layer_norm_eps(-1.0).is_err());
}

#[test]
fn bad_inputs_are_errors_and_leave_outputs_alone() {
    let config = CorrectorConfig::new(4, 2, 3, &[6, 8]).unwrap();
    let m = random_model(&config, 9);
    let corr = Corrector::new(weights(config, &m).unwrap());
    let mut ws = vec![0.0f32; corr.workspace_len(2).unwrap()];
    let z = vec![0.5f32; 8];
    let mut out = vec![7.0f32; 8];
    assert!(matches!(corr.forward(&z[..7], &[0.0, 0.0], &mut out[..7], &mut ws), Err(CorrectorError::Tokens { .. })));
    assert!(matches!(corr.forward(&z, &[0.0], &mut out, &mut ws), Err(CorrectorError::Shape(_))));
    assert!(matches!(
        corr.forward(&z, &[0.0, f32::NAN], &mut out, &mut ws),
        Err(CorrectorError::NonFinite { what: "action", index: 1 })
    ));
    let mut zn = z.clone();
    zn[3] = f32::INFINITY;
    assert!(matches!(
        corr.forward(&zn, &[0.0, 0.0], &mut out, &mut ws),
        Err(CorrectorError::NonFinite { what: "latent", index: 3 })
    ));
    let short = corr.workspace_len(2).unwrap() - 1;
    assert!(matches!(corr.forward(&z, &[0.0, 0.0], &mut out, &mut ws[..short]), Err(CorrectorError::Workspace { .. })));
    assert!(matches!(
        corr.forward(&[0.0; 12], &[0.0, 0.0], &mut [0.0; 12], &mut ws),
        Err(CorrectorError::Workspace { .. })
    ));
    assert!(out.iter().all(|v| *v == 7.0));
    // Huge inputs overflow to a non-finite result: an error, not a NaN output.
    let zb = vec![3e38f32; 8];
    let r = corr.forward(&zb, &[3e38, -3e38], &mut out, &mut ws);
    assert!(r.is_ok() || matches!(r, Err(CorrectorError::NonFiniteResult(_))));
    if r.is_err() {
        assert!(out.iter().all(|v| *v == 7.0));
    }
    // Guidance leaves v untouched on error.
    let target = vec![1.0f32; 8];
    let mut s = corr.session(&z, &target, &mut ws).unwrap();
    let chunk = ChunkShape { len: 2, dim: 3 };
    let mut v = vec![1.0f32; 6];
    assert!(s.guide_velocity(&mut v, &[0.0; 6], f32::NAN, 1.0, chunk).is_err());
    assert!(s.guide_velocity(&mut v, &[0.0; 5], 0.5, 1.0, chunk).is_err());
    assert!(s.guide_velocity(&mut v, &[0.0; 6], 0.5, 1.0, ChunkShape { len: 6, dim: 1 }).is_err());
    assert!(v.iter().all(|x| *x == 1.0));
    assert!(s.guide_velocity(&mut v, &[0.0; 6], 0.5, 1.0, chunk).is_ok());
    assert!(v[2..].iter().all(|x| *x == 1.0));
}

#[test]
fn monitor_with_corrector_is_the_lvm() {
    let config = CorrectorConfig::new(4, 2, 3, &[6, 6]).unwrap();
    let m = random_model(&config, 11);
    let corr = Corrector::new(weights(config, &m).unwrap());
    let l = 3;
    let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
    let dims = LagDims::new(2, l, 4, 2).unwrap();
    let mut storage = vec![0.0f32; dims.monitor_storage_len()];
    let mut monitor =
        Monitor::<_, _, 15>::new(dims, DetectorConfig::paper(), CorrectorPredictor::new(corr, &mut ws), &mut storage)
            .unwrap();
    let mut rng = Rng(3);
    for _ in 0..30 {
        let z = rng.vec(l * 4, 1.0, 0.0);
        let a = rng.vec(2, 1.0, 0.0);
        monitor.step(&z, &a).unwrap();
    }
    assert!(monitor.step(&[f32::NAN; 12], &[0.0, 0.0]).is_err());
    assert_eq!(monitor.steps(), 30);
}

#[allow(clippy::too_many_arguments)]
fn naive(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    lda: usize,
    b: impl Fn(usize, usize) -> f32,
    c: &mut [f32],
    ldc: usize,
) {
    for i in 0..m {
        for j in 0..n {
            let mut s = f64::from(c[i * ldc + j]);
            for p in 0..k {
                s += f64::from(a[i * lda + p]) * f64::from(b(p, j));
            }
            c[i * ldc + j] = s as f32;
        }
    }
}

/// Both products of `kern` against the f64 naive ones, with row strides padded by `pad`.
fn matches_naive<K: Matmul>(
    kern: K,
    m: usize,
    n: usize,
    k: usize,
    pad: (usize, usize, usize),
    seed: u64,
) -> Result<(), TestCaseError> {
    let (pa, pw, pc) = pad;
    let mut rng = Rng(seed);
    let (lda, ldw, ldc) = (k + pa, k + pw, n + pc);
    let a = rng.vec(m * lda, 1.0, 0.0);
    let w = rng.vec(n * ldw, 1.0, 0.0);
    let b = rng.vec(k * (n + pw), 1.0, 0.0);
    let c0 = rng.vec(m * ldc, 1.0, 0.0);
    let mut s = vec![0.0f32; kern.scratch_len(m, n, k)];
    let (mut c, mut r) = (c0.clone(), c0.clone());
    kern.gemm_nt(GemmDims::new(m, n, k), &a, lda, &w, ldw, &mut c, ldc, &mut s).unwrap();
    naive(m, n, k, &a, lda, |p, j| w[j * ldw + p], &mut r, ldc);
    let tol = 1e-5 * k as f32;
    for (x, y) in c.iter().zip(&r) {
        prop_assert!((x - y).abs() <= tol, "nt {x} vs {y}");
    }
    let (mut c, mut r) = (c0.clone(), c0);
    kern.gemm_nn(GemmDims::new(m, n, k), &a, lda, &b, n + pw, &mut c, ldc, &mut s).unwrap();
    naive(m, n, k, &a, lda, |p, j| b[p * (n + pw) + j], &mut r, ldc);
    for (x, y) in c.iter().zip(&r) {
        prop_assert!((x - y).abs() <= tol, "nn {x} vs {y}");
    }
    Ok(())
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn kernels_match_naive(m in 1usize..40, n in 1usize..70, k in 1usize..300, pa in 0usize..3, pw in 0usize..3, pc in 0usize..3, choice in 0u8..5, seed in any::<u64>()) {
        let forced = |c| Blocked::with_choice(c).ok();
        match choice {
            0 => matches_naive(Blocked::new(), m, n, k, (pa, pw, pc), seed)?,
            1 => matches_naive(Blocked::with_choice(KernelChoice::Portable).unwrap(), m, n, k, (pa, pw, pc), seed)?,
            // Each SIMD path forced where the CPU has it (`every_kernel_path_is_tested_here` checks
            // that none is skipped on a CPU that has it).
            2 => if let Some(kern) = forced(KernelChoice::Avx2) { matches_naive(kern, m, n, k, (pa, pw, pc), seed)? },
            3 => if let Some(kern) = forced(KernelChoice::Avx512) { matches_naive(kern, m, n, k, (pa, pw, pc), seed)? },
            #[cfg(feature = "faer")]
            _ => matches_naive(vla_corrector_core::kernels::Faer, m, n, k, (pa, pw, pc), seed)?,
            #[cfg(not(feature = "faer"))]
            _ => matches_naive(Blocked::new(), m, n, k, (pa, pw, pc), seed)?,
        }
    }

    #[test]
    fn kernels_reject_bad_slices(m in 0usize..9, n in 0usize..9, k in 0usize..9, la in 0usize..90, lw in 0usize..90, lc in 0usize..90, ls in 0usize..4000, lda in 0usize..12, ldw in 0usize..12, ldc in 0usize..12) {
        let kern = Blocked::new();
        let a = vec![1.0f32; la];
        let w = vec![1.0f32; lw];
        let mut c = vec![0.0f32; lc];
        let mut s = vec![0.0f32; ls];
        let r1 = kern.gemm_nt(GemmDims::new(m, n, k), &a, lda, &w, ldw, &mut c, ldc, &mut s);
        let r2 = kern.gemm_nn(GemmDims::new(m, n, k), &a, lda, &w, ldw, &mut c, ldc, &mut s);
        for r in [r1, r2] {
            if let Err(e) = r { let known = matches!(e, MatmulError::Stride { .. } | MatmulError::Len { .. } | MatmulError::Scratch { .. }); prop_assert!(known); }
        }
    }

    #[test]
    fn no_input_panics(
        widths in proptest::collection::vec(1usize..7, 1..4),
        d in 1usize..6, na in 1usize..4, ea in 1usize..5,
        l in 1usize..4,
        zlen in 0usize..30, alen in 0usize..5, tlen in 0usize..30, olen in 0usize..30,
        special in 0usize..4, at in 0usize..30, wslack in 0usize..3,
        tau in prop_oneof![Just(f32::NAN), Just(f32::INFINITY), -2.0f32..2.0],
        eta in prop_oneof![Just(f32::NAN), Just(1e30f32), -3.0f32..3.0],
        seed in any::<u64>(),
    ) {
        let config = CorrectorConfig::new(d, na, ea, &widths).unwrap();
        let m = random_model(&config, seed);
        let corr = Corrector::new(weights(config, &m).unwrap());
        let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap().saturating_sub(wslack)];
        let bad = [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e38][special];
        let mut rng = Rng(seed ^ 1);
        let mut z = rng.vec(zlen, 2.0, 0.0);
        if at < z.len() { z[at] = bad; }
        let a = rng.vec(alen, 2.0, 0.0);
        let t = rng.vec(tlen, 2.0, 0.0);
        let mut out = vec![0.0f32; olen];
        let _ = corr.forward(&z, &a, &mut out, &mut ws);
        let mut g = vec![0.0f32; alen];
        let _ = corr.loss_and_grad(&z, &a, &t, &mut g, &mut ws);
        if let Ok(mut s) = corr.session(&z, &t, &mut ws) {
            let chunk = ChunkShape { len: 2, dim: na + 1 };
            let mut v = rng.vec(chunk.numel(), 1.0, 0.0);
            let x = rng.vec(chunk.numel(), 1.0, 0.0);
            let before = v.clone();
            if s.guide_velocity(&mut v, &x, tau, eta, chunk).is_err() {
                prop_assert_eq!(&v, &before);
            }
            let mut x0 = x.clone();
            let _ = s.guide_x0(&mut x0, eta, chunk);
            let mut o = vec![0.0f32; chunk.numel()];
            let mut vs = vec![0.0f32; chunk.numel()];
            let _ = s.guided_euler(&x, &mut o, &mut vs, chunk, 3, vla_corrector_core::OggSchedule { eta, apply_every: 2 }, |x: &[f32], tau: f32, v: &mut [f32]| {
                for (vv, xv) in v.iter_mut().zip(x) { *vv = xv * tau; }
                Ok::<(), ()>(())
            });
        }
    }

    #[test]
    // Widths from 8 and D from 4 on: a LayerNorm over 2 or 3 values can be arbitrarily
    // ill-conditioned (a tiny variance amplifies last-bit differences of two summation orders without
    // bound), and with D = 1 the cosine is constant, so its gradient is pure rounding noise.
    fn simd_and_portable_kernels_agree(widths in proptest::collection::vec(8usize..40, 1..4), d in 4usize..40, l in 1usize..40, seed in any::<u64>()) {
        let config = CorrectorConfig::new(d, 4, 8, &widths).unwrap();
        let m = random_model(&config, seed);
        let w = weights(config, &m).unwrap();
        let fast = Corrector::new(w);
        let slow = Corrector::with_kernel(w, Blocked::with_choice(KernelChoice::Portable).unwrap());
        let mut rng = Rng(seed ^ 7);
        let z = rng.vec(l * d, 1.0, 0.0);
        let a = rng.vec(4, 1.0, 0.0);
        let t = rng.vec(l * d, 1.0, 0.0);
        let mut ws = vec![0.0f32; fast.workspace_len(l).unwrap().max(slow.workspace_len(l).unwrap())];
        let (mut o1, mut o2) = (vec![0.0f32; l * d], vec![0.0f32; l * d]);
        fast.forward(&z, &a, &mut o1, &mut ws).unwrap();
        slow.forward(&z, &a, &mut o2, &mut ws).unwrap();
        let scale = o2.iter().fold(0.0f32, |x, y| x.max(y.abs())).max(1e-3);
        for (x, y) in o1.iter().zip(&o2) { prop_assert!((x - y).abs() <= 1e-4 * scale); }
        let (mut g1, mut g2) = (vec![0.0f32; 4], vec![0.0f32; 4]);
        fast.loss_and_grad(&z, &a, &t, &mut g1, &mut ws).unwrap();
        slow.loss_and_grad(&z, &a, &t, &mut g2, &mut ws).unwrap();
        // A gradient far below its terms is mostly cancellation (D = 1 makes it exactly 0 in exact
        // arithmetic): compare against a floor of 1e-3, far below the gradients of real bugs.
        let gs = g2.iter().fold(0.0f32, |x, y| x.max(y.abs())).max(1e-3);
        for (x, y) in g1.iter().zip(&g2) { prop_assert!((x - y).abs() <= 1e-3 * gs, "{x} vs {y}"); }
    }
}
