//! `LoadedCorrector` (feature `std`): the golden directories load and reproduce the reference;
//! truncated, corrupt, wrong-dtype, missing- and extra-tensor files fail naming the tensor; an
//! unaligned data section is copied.

use std::path::{Path, PathBuf};

use vla_corrector_core::corrector::{Corrector, LoadError, LoadedCorrector};

fn golden(case: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/corrector").join(case)
}

fn io(case: &str) -> std::collections::HashMap<String, Vec<f32>> {
    let bytes = std::fs::read(golden(case).join("io.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    st.iter()
        .map(|(n, v)| {
            (n.to_string(), v.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
        })
        .collect()
}

fn max_rel(x: &[f32], r: &[f32]) -> f64 {
    let den = r.iter().map(|v| f64::from(v.abs())).fold(0.0, f64::max);
    x.iter().zip(r).map(|(a, b)| (f64::from(*a) - f64::from(*b)).abs()).fold(0.0, f64::max) / den
}

#[test]
fn golden_dirs_load_and_match() {
    for case in ["w_change", "l1", "a7", "tiny", "ckpt"] {
        let loaded = LoadedCorrector::from_dir(golden(case)).unwrap();
        let corr = Corrector::new(loaded.weights().unwrap());
        let io = io(case);
        let l = io["z"].len() / loaded.config().token_dim();
        let mut ws = vec![0.0f32; corr.workspace_len(l).unwrap()];
        let mut out = vec![0.0f32; io["z"].len()];
        corr.forward(&io["z"], &io["a"], &mut out, &mut ws).unwrap();
        assert!(max_rel(&out, &io["forward_out"]) < 1e-5, "{case}");
        let mut g = vec![0.0f32; loaded.config().action_dim()];
        corr.loss_and_grad(&io["z"], &io["a"], &io["target"], &mut g, &mut ws).unwrap();
        assert!(max_rel(&g, &io["grad_a"]) < 1e-4, "{case}");
    }
    assert_eq!(LoadedCorrector::from_dir(golden("w_change")).unwrap().config().k_step(), 10);
}

/// A safetensors image: `(name, dtype, shape, raw bytes)`; `pad` extra spaces after the header
/// JSON (an odd count makes the data section unaligned).
fn image(tensors: &[(String, &str, Vec<usize>, Vec<u8>)], pad: usize) -> Vec<u8> {
    let mut header = serde_json::Map::new();
    let mut off = 0;
    let mut data = Vec::new();
    for (name, dtype, shape, raw) in tensors {
        header.insert(
            name.clone(),
            serde_json::json!({"dtype": dtype, "shape": shape, "data_offsets": [off, off + raw.len()]}),
        );
        off += raw.len();
        data.extend_from_slice(raw);
    }
    let mut h = serde_json::to_vec(&serde_json::Value::Object(header)).unwrap();
    h.extend(std::iter::repeat_n(b' ', pad));
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend(h);
    out.extend(data);
    out
}

fn tensors_of(case: &str) -> Vec<(String, &'static str, Vec<usize>, Vec<u8>)> {
    let bytes = std::fs::read(golden(case).join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut v: Vec<_> = st.iter().map(|(n, t)| (n.to_string(), "F32", t.shape().to_vec(), t.data().to_vec())).collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

#[test]
fn broken_files_fail_with_names() {
    let dir = golden("w_change");
    let config = vla_corrector_core::corrector::CorrectorConfig::new(12, 4, 8, &[16, 16, 24, 8]).unwrap();
    let good = std::fs::read(dir.join("model.safetensors")).unwrap();
    assert!(LoadedCorrector::from_bytes(config, &good).is_ok());
    // Truncated / corrupt.
    assert!(matches!(LoadedCorrector::from_bytes(config, &good[..good.len() - 3]), Err(LoadError::Safetensors(_))));
    assert!(matches!(LoadedCorrector::from_bytes(config, &good[..5]), Err(LoadError::Safetensors(_))));
    let mut bad = good.clone();
    bad[9] = b'#';
    assert!(matches!(LoadedCorrector::from_bytes(config, &bad), Err(LoadError::Safetensors(_))));

    let base = tensors_of("w_change");
    // Unaligned data section: copied, still correct.
    let unaligned = LoadedCorrector::from_bytes(config, &image(&base, 1)).unwrap();
    assert!(unaligned.weights().is_ok());
    // Wrong dtype.
    let mut t = base.clone();
    let i = t.iter().position(|x| x.0 == "blocks.2.fc1.bias").unwrap();
    t[i].1 = "F16";
    let half = t[i].3.len() / 2;
    t[i].3.truncate(half);
    match LoadedCorrector::from_bytes(config, &image(&t, 0)) {
        Err(LoadError::Dtype { name, .. }) => assert_eq!(name, "blocks.2.fc1.bias"),
        other => panic!("{other:?}"),
    }
    // Missing.
    let t: Vec<_> = base.iter().filter(|x| x.0 != "out_proj.weight").cloned().collect();
    let e = LoadedCorrector::from_bytes(config, &image(&t, 0)).unwrap_err();
    assert!(e.to_string().contains("out_proj.weight"), "{e}");
    // Extra (transitions.0 where W0 == W1).
    let mut t = base.clone();
    t.push(("transitions.0.0.weight".into(), "F32", vec![16], vec![0; 64]));
    match LoadedCorrector::from_bytes(config, &image(&t, 0)) {
        Err(LoadError::Unexpected(name)) => assert_eq!(name, "transitions.0.0.weight"),
        other => panic!("{other:?}"),
    }
    // Misshaped.
    let mut t = base.clone();
    let i = t.iter().position(|x| x.0 == "in_proj.weight").unwrap();
    t[i].2 = vec![t[i].2[1], t[i].2[0]];
    let e = LoadedCorrector::from_bytes(config, &image(&t, 0)).unwrap_err();
    assert!(e.to_string().contains("in_proj.weight"), "{e}");
    // NaN.
    let mut t = base;
    let i = t.iter().position(|x| x.0 == "action_proj.bias").unwrap();
    t[i].3[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = LoadedCorrector::from_bytes(config, &image(&t, 0)).unwrap_err();
    assert!(e.to_string().contains("action_proj.bias"), "{e}");
    // config.json.
    assert!(vla_corrector_core::corrector::parse_config("{").is_err());
    assert!(
        vla_corrector_core::corrector::parse_config(r#"{"token_dim": 4, "action_dim": 2, "widths": [4]}"#).is_err()
    );
    let c = vla_corrector_core::corrector::parse_config(r#"{"token_dim": 4, "action_dim": 2, "action_embed_dim": 3, "widths": [4, 5], "k_step": 3, "layer_norm_eps": 1e-6}"#).unwrap();
    assert_eq!((c.k_step(), c.layer_norm_eps(), c.widths()), (3, 1e-6, &[4usize, 5][..]));
    assert!(matches!(LoadedCorrector::from_dir("/nonexistent-dir"), Err(LoadError::Io { .. })));
}
