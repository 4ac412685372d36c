//! The Rust corrector against the torch reference's golden files (fixtures/golden/corrector/,
//! format in fixtures/CORRECTOR_GOLDEN.md).
//!
//! Error measure, per tensor: `err = max_i |x_i - ref_i| / max_i |ref_i|` (the max-norm relative
//! error); forward tier `< 1e-5`, gradient tier `< 1e-4`, losses absolute `< 1e-5`.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use vla_corrector_core::corrector::{
    ChunkShape, Corrector, CorrectorConfig, CorrectorWeights, OggSchedule, TensorView, euler,
};

const TOL_FORWARD: f64 = 1e-5;
const TOL_GRAD: f64 = 1e-4;
const TOL_LOSS: f64 = 1e-5;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/corrector")
}

struct Tensors {
    map: HashMap<String, (Vec<usize>, Vec<f32>)>,
    meta: HashMap<String, String>,
}

fn read_st(path: &Path) -> Tensors {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut map = HashMap::new();
    for (name, v) in st.iter() {
        assert_eq!(v.dtype(), safetensors::Dtype::F32, "{name}");
        let data = v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        map.insert(name.to_string(), (v.shape().to_vec(), data));
    }
    let meta = meta.metadata().clone().unwrap_or_default().into_iter().collect();
    Tensors { map, meta }
}

impl Tensors {
    fn get(&self, name: &str) -> &[f32] {
        &self.map.get(name).unwrap_or_else(|| panic!("no tensor {name}")).1
    }
    fn scalar(&self, name: &str) -> f32 {
        self.get(name)[0]
    }
    fn meta_usize(&self, key: &str) -> usize {
        self.meta[key].parse().unwrap()
    }
}

fn config_of(dir: &Path) -> CorrectorConfig {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let u = |k: &str| usize::try_from(v[k].as_u64().unwrap()).unwrap();
    let widths: Vec<usize> =
        v["widths"].as_array().unwrap().iter().map(|x| usize::try_from(x.as_u64().unwrap()).unwrap()).collect();
    CorrectorConfig::new(u("token_dim"), u("action_dim"), u("action_embed_dim"), &widths)
        .unwrap()
        .with_layer_norm_eps(v["layer_norm_eps"].as_f64().unwrap() as f32)
        .unwrap()
}

fn rel_err(x: &[f32], r: &[f32]) -> f64 {
    assert_eq!(x.len(), r.len());
    let den = r.iter().map(|v| f64::from(v.abs())).fold(0.0, f64::max);
    let num = x.iter().zip(r).map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs()).fold(0.0, f64::max);
    if den > 0.0 { num / den } else { num }
}

fn assert_close(what: &str, case: &str, x: &[f32], r: &[f32], tol: f64) {
    let e = rel_err(x, r);
    assert!(e < tol, "{case}/{what}: max-norm relative error {e:.3e} >= {tol:e}");
}

fn cases() -> Vec<String> {
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(golden_dir().join("index.json")).unwrap()).unwrap();
    assert_eq!(index["format"], "vla-corrector-golden-io/1");
    index["cases"].as_array().unwrap().iter().map(|c| c.as_str().unwrap().to_string()).collect()
}

fn run_case(case: &str) {
    let dir = golden_dir().join(case);
    let config = config_of(&dir);
    let model = read_st(&dir.join("model.safetensors"));
    let io = read_st(&dir.join("io.safetensors"));
    let lookup = |name: &str| model.map.get(name).map(|(s, d)| TensorView { shape: s, data: d });
    // The file has exactly the expected tensors.
    for name in model.map.keys() {
        assert!(CorrectorWeights::is_expected_name(&config, name), "{case}: unexpected {name}");
    }
    let weights = CorrectorWeights::from_tensors(config, &lookup).unwrap();
    let corr = Corrector::new(weights);
    let l = io.meta_usize("seq_len");
    let chunk = ChunkShape { len: io.meta_usize("chunk_len"), dim: io.meta_usize("action_space_dim") };
    let steps = io.meta_usize("euler_steps");
    let apply_every = io.meta_usize("apply_every");
    let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
    let (z, a, target) = (io.get("z"), io.get("a"), io.get("target"));

    let mut out = vec![0.0f32; z.len()];
    corr.forward(z, a, &mut out, &mut ws).unwrap();
    assert_close("forward_out", case, &out, io.get("forward_out"), TOL_FORWARD);

    let na = config.action_dim();
    let mut g = vec![0.0f32; na];
    let loss = corr.loss_and_grad(z, a, target, &mut g, &mut ws).unwrap();
    assert!(
        (f64::from(loss) - f64::from(io.scalar("loss"))).abs() < TOL_LOSS,
        "{case}: loss {loss} vs {}",
        io.scalar("loss")
    );
    assert_close("grad_a", case, &g, io.get("grad_a"), TOL_GRAD);

    let (tau, eta) = (io.scalar("tau"), io.scalar("eta"));
    let mut s = corr.session(z, target, &mut ws).unwrap();
    let mut v = io.get("v").to_vec();
    let step = s.guide_velocity(&mut v, io.get("x_tau"), tau, eta, chunk).unwrap();
    assert!((f64::from(step.loss) - f64::from(io.scalar("loss_hat"))).abs() < TOL_LOSS, "{case}: loss_hat");
    assert_close("v_guided", case, &v, io.get("v_guided"), TOL_GRAD);
    let a_hat: Vec<f32> = io.get("x_tau")[..na].iter().zip(&io.get("v")[..na]).map(|(x, vv)| x - tau * vv).collect();
    assert_close("a_hat", case, &a_hat, io.get("a_hat"), TOL_FORWARD);
    let mut gh = vec![0.0f32; na];
    s.loss_and_grad(&a_hat, &mut gh).unwrap();
    assert_close("grad_a_hat", case, &gh, io.get("grad_a_hat"), TOL_GRAD);
    // Only row 0, columns :A move.
    for (i, (x, r)) in v.iter().zip(io.get("v")).enumerate() {
        if i >= na {
            assert_eq!(x.to_bits(), r.to_bits(), "{case}: v[{i}] changed");
        }
    }

    let mut x0 = io.get("x0").to_vec();
    let step = s.guide_x0(&mut x0, eta, chunk).unwrap();
    assert!((f64::from(step.loss) - f64::from(io.scalar("x0_loss"))).abs() < TOL_LOSS, "{case}: x0_loss");
    assert_close("x0_guided", case, &x0, io.get("x0_guided"), TOL_GRAD);
    let mut gx0 = vec![0.0f32; na];
    s.loss_and_grad(&io.get("x0")[..na], &mut gx0).unwrap();
    assert_close("x0_grad_a", case, &gx0, io.get("x0_grad_a"), TOL_GRAD);

    // Euler loops with the synthetic field v(x, tau) = (x - c) + tau * B.
    let (c, bb) = (io.get("vf_c").to_vec(), io.get("vf_b").to_vec());
    let field = |x: &[f32], tau: f32, v: &mut [f32]| -> Result<(), ()> {
        for (((vv, xv), cv), bv) in v.iter_mut().zip(x).zip(&c).zip(&bb) {
            *vv = (xv - cv) + tau * bv;
        }
        Ok(())
    };
    let taus = io.get("euler_tau");
    for (s_i, t) in taus.iter().enumerate() {
        assert_eq!(vla_corrector_core::corrector::euler_tau(s_i, steps).to_bits(), t.to_bits(), "{case}: tau {s_i}");
    }
    assert_eq!(vla_corrector_core::corrector::euler_dt(steps).to_bits(), io.scalar("euler_dt").to_bits());
    let x1 = io.get("euler_x1");
    let mut outp = vec![0.0f32; x1.len()];
    let mut vs = vec![0.0f32; x1.len()];
    euler(x1, &mut outp, &mut vs, steps, field).unwrap();
    assert_close("euler_out_plain", case, &outp, io.get("euler_out_plain"), TOL_FORWARD);
    let mut outg = vec![0.0f32; x1.len()];
    s.guided_euler(x1, &mut outg, &mut vs, chunk, steps, OggSchedule { eta, apply_every }, field).unwrap();
    assert_close("euler_out_guided", case, &outg, io.get("euler_out_guided"), TOL_GRAD);
}

#[test]
fn golden_cases() {
    let cs = cases();
    assert!(!cs.is_empty());
    for case in &cs {
        run_case(case);
    }
}

/// Forward and gradient of every case through the corrector with kernel `kernel`.
fn forward_and_grad_with<K: vla_corrector_core::Matmul + Copy>(kernel: K, label: &str) {
    for case in &cases() {
        let dir = golden_dir().join(case);
        let config = config_of(&dir);
        let model = read_st(&dir.join("model.safetensors"));
        let io = read_st(&dir.join("io.safetensors"));
        let lookup = |name: &str| model.map.get(name).map(|(s, d)| TensorView { shape: s, data: d });
        let corr = Corrector::with_kernel(CorrectorWeights::from_tensors(config, &lookup).unwrap(), kernel);
        let l = io.meta_usize("seq_len");
        let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
        let mut out = vec![0.0f32; io.get("z").len()];
        corr.forward(io.get("z"), io.get("a"), &mut out, &mut ws).unwrap();
        assert_close(&format!("forward_out ({label})"), case, &out, io.get("forward_out"), TOL_FORWARD);
        let mut g = vec![0.0f32; config.action_dim()];
        corr.loss_and_grad(io.get("z"), io.get("a"), io.get("target"), &mut g, &mut ws).unwrap();
        assert_close(&format!("grad_a ({label})"), case, &g, io.get("grad_a"), TOL_GRAD);
    }
}

#[test]
fn golden_cases_portable_kernel() {
    use vla_corrector_core::kernels::{Blocked, KernelChoice};
    forward_and_grad_with(Blocked::with_choice(KernelChoice::Portable).unwrap(), "portable");
}

/// The goldens on each SIMD path, forced (where the CPU has it; `tests/kernels.rs` checks that no
/// path the CPU has is skipped).
#[test]
fn golden_cases_every_simd_kernel() {
    use vla_corrector_core::kernels::{Blocked, KernelChoice};
    for (choice, label) in
        [(KernelChoice::Avx2, "avx2"), (KernelChoice::Avx512, "avx512"), (KernelChoice::Neon, "neon")]
    {
        if let Ok(kernel) = Blocked::with_choice(choice) {
            forward_and_grad_with(kernel, label);
        }
    }
}

#[cfg(feature = "faer")]
#[test]
fn golden_cases_faer_kernel() {
    forward_and_grad_with(vla_corrector_core::kernels::Faer, "faer");
}

/// The converted authors'-layout checkpoint: fixtures/golden/corrector/ckpt/ (best_model.pt ->
/// convert_checkpoint.py -> model.safetensors + config.json) gives the stored output.
#[test]
fn converted_checkpoint_round_trip() {
    let dir = golden_dir().join("ckpt");
    let config = config_of(&dir);
    let model = read_st(&dir.join("model.safetensors"));
    let io = read_st(&dir.join("io.safetensors"));
    let lookup = |name: &str| model.map.get(name).map(|(s, d)| TensorView { shape: s, data: d });
    let corr = Corrector::new(CorrectorWeights::from_tensors(config, &lookup).unwrap());
    let l = io.meta_usize("seq_len");
    let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
    let mut out = vec![0.0f32; io.get("z").len()];
    corr.forward(io.get("z"), io.get("a"), &mut out, &mut ws).unwrap();
    assert_close("forward_out", "ckpt", &out, io.get("forward_out"), TOL_FORWARD);
    let mut g = vec![0.0f32; config.action_dim()];
    let loss = corr.loss_and_grad(io.get("z"), io.get("a"), io.get("target"), &mut g, &mut ws).unwrap();
    assert!((f64::from(loss) - f64::from(io.scalar("loss"))).abs() < TOL_LOSS);
    assert_close("grad_a", "ckpt", &g, io.get("grad_a"), TOL_GRAD);
}
