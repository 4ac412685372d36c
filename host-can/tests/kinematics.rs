//! Forward kinematics against AgileX's `piper_sdk` 0.6.2: every link pose of every configuration of
//! `tests/piper_sdk/fk_vectors.json` (made by `gen_fk_vectors.py` with `piper_sdk`'s own
//! `C_PiperForwardKinematics.CalFK`, both DH tables) to 1e-6 mm and 1e-6 degree, and a re-run of the
//! generator proving the committed vectors are current (when a Python with `piper_sdk` is there).

mod common;

use serde_json::Value;
use vla_corrector_can::kinematics::{DhVariant, PiperKinematics};

const TOL: f64 = 1e-6;

/// `|a - b|` for angles in degrees, modulo 360.
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

#[test]
fn fk_matches_piper_sdk_on_every_link() {
    let text = std::fs::read_to_string(common::piper_dir().join("fk_vectors.json")).expect("fk_vectors.json");
    let doc: Value = serde_json::from_str(&text).expect("valid JSON");
    assert_eq!(doc["piper_sdk"], "0.6.2");
    let cases = doc["cases"].as_array().unwrap();
    let (mut worst_mm, mut worst_deg, mut singular) = (0.0f64, 0.0f64, 0);
    for (n, case) in cases.iter().enumerate() {
        let variant = match case["dh_is_offset"].as_i64() {
            Some(1) => DhVariant::Offset2Deg,
            Some(0) => DhVariant::Legacy,
            other => panic!("case {n}: dh_is_offset {other:?}"),
        };
        let q: Vec<f64> = case["joints_rad"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        let q: [f64; 6] = q.try_into().unwrap();
        let ours = PiperKinematics::new(variant).link_poses(&q);
        for (link, (mine, sdk)) in ours.iter().zip(case["links"].as_array().unwrap()).enumerate() {
            let sdk: Vec<f64> = sdk.as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
            for i in 0..3 {
                let e = (mine.position_mm[i] - sdk[i]).abs();
                worst_mm = worst_mm.max(e);
                assert!(
                    e < TOL,
                    "case {n} link {} axis {i}: {} vs sdk {} ({q:?})",
                    link + 1,
                    mine.position_mm[i],
                    sdk[i]
                );
                let e = angle_diff(mine.rpy_deg[i], sdk[3 + i]);
                worst_deg = worst_deg.max(e);
                assert!(
                    e < TOL,
                    "case {n} link {} angle {i}: {} vs sdk {} ({q:?})",
                    link + 1,
                    mine.rpy_deg[i],
                    sdk[3 + i]
                );
            }
            if link == 5 && (sdk[4].abs() - 90.0).abs() < 1e-9 {
                singular += 1;
            }
        }
        // The flange helpers agree with the per-link chain.
        let deg = q.map(f64::to_degrees);
        let k = PiperKinematics::new(variant);
        let p = k.flange_position_deg(&deg);
        assert!((p.x - ours[5].position_mm[0]).abs() < 1e-9 && (p.z - ours[5].position_mm[2]).abs() < 1e-9);
    }
    eprintln!(
        "FK vs piper_sdk: {} configurations x 6 links, worst position error {worst_mm:.3e} mm, worst angle error \
         {worst_deg:.3e} deg, {singular} flange poses on the |pitch| = 90 branch",
        cases.len()
    );
    assert!(cases.len() >= 400, "{}", cases.len());
    assert!(singular >= 4, "the singular Euler branch is covered ({singular})");
}

#[test]
fn committed_fk_vectors_are_what_piper_sdk_generates_now() {
    let py = match common::python_with(&["piper_sdk"]) {
        Ok(py) => py,
        Err(why) => {
            eprintln!("SKIPPED committed_fk_vectors_are_what_piper_sdk_generates_now: {why}");
            return;
        }
    };
    let out = std::env::temp_dir().join(format!("vlac-can-fk-vectors-{}.json", std::process::id()));
    let status = std::process::Command::new(&py)
        .arg(common::piper_dir().join("gen_fk_vectors.py"))
        .arg(&out)
        .status()
        .expect("run gen_fk_vectors.py");
    assert!(status.success(), "gen_fk_vectors.py failed");
    let fresh = std::fs::read(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    let committed = std::fs::read(common::piper_dir().join("fk_vectors.json")).unwrap();
    assert!(fresh == committed, "tests/piper_sdk/fk_vectors.json is stale: re-run tests/piper_sdk/gen_fk_vectors.py");
}
