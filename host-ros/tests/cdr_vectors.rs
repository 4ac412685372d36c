//! The CDR of every message against vectors serialized by rosbags (`tests/gen_cdr_vectors.py`),
//! both ways: the Rust encoding of each value equals rosbags' bytes, and decoding those bytes gives
//! the value back, bit for bit. The `malformed` vectors (bytes derived from rosbags' by
//! `gen_cdr_vectors.py`) are refused with the expected error, or accepted with the expected value.

mod common;

use std::collections::BTreeMap;
use std::process::Command;

use serde_json::Value;
use vla_corrector_ros::cdr::{self, CdrError};
use vla_corrector_ros::msg::{
    EpisodeReset, ExecutedAction, Header, InterruptEvent, LatentFrame, RosMessage, StepReport, Time,
};

fn header(v: &Value) -> Header {
    Header {
        stamp: Time {
            sec: i32::try_from(v["sec"].as_i64().unwrap()).unwrap(),
            nanosec: u32::try_from(v["nanosec"].as_u64().unwrap()).unwrap(),
        },
        frame_id: v["frame_id"].as_str().unwrap().to_string(),
    }
}

fn u32_of(v: &Value) -> u32 {
    u32::try_from(v.as_u64().unwrap()).unwrap()
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|b| f32::from_bits(u32_of(b))).collect()
}

fn f64_of(v: &Value) -> f64 {
    f64::from_bits(v.as_u64().unwrap())
}

fn bits32(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Encodes `value`, compares with `hex`, decodes `hex` and compares the re-encoding (the structs
/// hold floats, so equality is checked on the bytes, which carry every bit) and `same`.
fn both_ways<M: RosMessage + std::fmt::Debug>(case: &str, value: &M, hex: &str, same: impl Fn(&M, &M) -> bool) {
    let expected: Vec<u8> =
        (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect();
    let encoded = cdr::encode(value).unwrap();
    assert_eq!(encoded, expected, "{case}: Rust encoding differs from rosbags'");
    let decoded: M = cdr::decode(&expected).unwrap();
    assert!(same(&decoded, value), "{case}: decoded {decoded:?} differs from {value:?}");
    assert_eq!(cdr::encode(&decoded).unwrap(), expected, "{case}: re-encoding differs");
    // Every strict prefix is an error, never a panic.
    for cut in [0, 1, 3, 4, expected.len() / 2, expected.len().saturating_sub(1)] {
        if cut < expected.len() && expected.len() - cut > 3 {
            assert!(cdr::decode::<M>(&expected[..cut]).is_err(), "{case}: prefix {cut} decoded");
        }
    }
}

#[test]
fn every_vector_both_ways() {
    let text = std::fs::read_to_string(common::crate_dir().join("tests/data/cdr_vectors.json")).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for v in doc["vectors"].as_array().unwrap() {
        let (ty, case, value, hex) =
            (v["type"].as_str().unwrap(), v["case"].as_str().unwrap(), &v["value"], v["cdr"].as_str().unwrap());
        match ty {
            "LatentFrame" => {
                let m = LatentFrame {
                    header: header(&value["header"]),
                    tokens: u32_of(&value["tokens"]),
                    dim: u32_of(&value["dim"]),
                    data: f32s(&value["data"]),
                };
                both_ways(case, &m, hex, |a, b| {
                    a.header == b.header && (a.tokens, a.dim) == (b.tokens, b.dim) && bits32(&a.data) == bits32(&b.data)
                });
            }
            "ExecutedAction" => {
                let m = ExecutedAction { header: header(&value["header"]), data: f32s(&value["data"]) };
                both_ways(case, &m, hex, |a, b| a.header == b.header && bits32(&a.data) == bits32(&b.data));
            }
            "StepReport" => {
                let m = StepReport {
                    header: header(&value["header"]),
                    score: f64_of(&value["score"]),
                    smoothed: f64_of(&value["smoothed"]),
                    t_on: f64_of(&value["t_on"]),
                    t_off: f64_of(&value["t_off"]),
                    counter: u32_of(&value["counter"]),
                    state: u8::try_from(value["state"].as_u64().unwrap()).unwrap(),
                    event: u8::try_from(value["event"].as_u64().unwrap()).unwrap(),
                    step: value["step"].as_u64().unwrap(),
                    score_status: u8::try_from(value["score_status"].as_u64().unwrap()).unwrap(),
                };
                both_ways(case, &m, hex, |a, b| {
                    a.header == b.header
                        && [a.score, a.smoothed, a.t_on, a.t_off].map(f64::to_bits)
                            == [b.score, b.smoothed, b.t_on, b.t_off].map(f64::to_bits)
                        && (a.counter, a.state, a.event, a.step, a.score_status)
                            == (b.counter, b.state, b.event, b.step, b.score_status)
                });
            }
            "InterruptEvent" => {
                let m = InterruptEvent {
                    header: header(&value["header"]),
                    step: value["step"].as_u64().unwrap(),
                    tokens: u32_of(&value["tokens"]),
                    dim: u32_of(&value["dim"]),
                    target: f32s(&value["target"]),
                    latent: f32s(&value["latent"]),
                };
                both_ways(case, &m, hex, |a, b| {
                    a.header == b.header
                        && (a.step, a.tokens, a.dim) == (b.step, b.tokens, b.dim)
                        && bits32(&a.target) == bits32(&b.target)
                        && bits32(&a.latent) == bits32(&b.latent)
                });
            }
            "EpisodeReset" => {
                let m = EpisodeReset { header: header(&value["header"]) };
                both_ways(case, &m, hex, |a, b| a.header == b.header);
            }
            other => panic!("unknown type {other}"),
        }
        *counts.entry(ty.to_string()).or_default() += 1;
    }
    eprintln!("CDR vectors checked both ways: {counts:?}");
    for ty in ["LatentFrame", "ExecutedAction", "StepReport", "InterruptEvent", "EpisodeReset"] {
        assert!(counts.get(ty).copied().unwrap_or(0) >= 10, "{ty}: too few vectors");
    }
}

fn hex_bytes(hex: &str) -> Vec<u8> {
    (0..hex.len()).step_by(2).map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap()).collect()
}

#[test]
fn malformed_vectors_are_refused_or_accepted_as_expected() {
    let text = std::fs::read_to_string(common::crate_dir().join("tests/data/cdr_vectors.json")).unwrap();
    let doc: Value = serde_json::from_str(&text).unwrap();
    let cases = doc["malformed"].as_array().unwrap();
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for v in cases {
        let (case, expect) = (v["case"].as_str().unwrap(), v["expect"].as_str().unwrap());
        assert_eq!(v["type"], "ExecutedAction", "{case}");
        let got = cdr::decode::<ExecutedAction>(&hex_bytes(v["cdr"].as_str().unwrap()));
        match (expect, &got) {
            ("ok", Ok(m)) => {
                let value = &v["value"];
                assert_eq!(m.header, header(&value["header"]), "{case}");
                assert_eq!(bits32(&m.data), bits32(&f32s(&value["data"])), "{case}");
            }
            ("encapsulation", Err(CdrError::Encapsulation(_)))
            | ("body", Err(CdrError::Body(_)))
            | ("trailing", Err(CdrError::Trailing(_))) => {}
            _ => panic!("{case}: expected {expect}, got {got:?}"),
        }
        *seen.entry(expect.to_string()).or_default() += 1;
    }
    assert_eq!(seen.len(), 4, "every expectation is exercised: {seen:?}");
}

#[test]
fn the_committed_vectors_are_what_rosbags_generates() {
    let Some(python) = common::python() else { return };
    let dir = common::crate_dir().join("tests");
    let out = Command::new(python)
        .arg(dir.join("gen_cdr_vectors.py"))
        .arg("--check")
        .arg(dir.join("data/cdr_vectors.json"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
}

#[test]
fn malformed_bytes_are_errors() {
    assert_eq!(cdr::decode::<StepReport>(&[0, 1]), Err(CdrError::Short(2)));
    assert!(matches!(cdr::decode::<StepReport>(&[0, 7, 0, 0]), Err(CdrError::Encapsulation([0, 7]))));
    let mut ok = cdr::encode(&ExecutedAction::default()).unwrap();
    ok.extend_from_slice(&[0; 8]);
    assert!(matches!(cdr::decode::<ExecutedAction>(&ok), Err(CdrError::Trailing(8))));
    // A sequence length far beyond the bytes: an error, without allocating it.
    let mut huge = cdr::encode(&ExecutedAction::default()).unwrap();
    let n = huge.len();
    huge[n - 4..].copy_from_slice(&u32::MAX.to_le_bytes());
    assert!(cdr::decode::<ExecutedAction>(&huge).is_err());
    // Invalid UTF-8 in frame_id.
    let mut bad =
        cdr::encode(&ExecutedAction { header: Header { frame_id: "ab".into(), ..Header::default() }, data: vec![] })
            .unwrap();
    bad[16] = 0xff;
    assert!(cdr::decode::<ExecutedAction>(&bad).is_err());
    // Big-endian CDR decodes too.
    let be = [0u8, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0];
    let m: ExecutedAction = cdr::decode(&be).unwrap();
    assert_eq!((m.header.stamp.sec, m.header.stamp.nanosec, m.data.len()), (1, 2, 0));
}
