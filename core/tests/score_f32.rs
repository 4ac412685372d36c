//! The compensated-f32 deviation score against the exact score of the Python reference
//! (`fixtures/golden/score/adversarial.score`, written by `fixtures/gen_score_golden.py`: exact
//! rationals, a 60-digit square root) and against the f64 score: the stated bound
//! `COMPENSATED_F32_BOUND` (9 · 2^-24) on every adversarial case (cancellation, huge and tiny norms, a
//! difference beyond f32's range, subnormal motion, near-parallel and near-antiparallel vectors, long
//! sums), the same undefined cases in the same order, and random inputs (proptest).

use std::path::Path;

use proptest::prelude::*;
use vla_corrector_core::{Arithmetic, COMPENSATED_F32_BOUND, Score, Undefined, deviation, deviation_with};

/// The f64 score against the exact one: its error is below `(n / 8 + 16) 2^-52` (score.rs), far
/// under this for the golden lengths.
const F64_TOL: f64 = 1e-12;
/// The norms of the two arithmetics agree within `3 · 2^-24` (relative); a little slack for the f64
/// norms' own rounding.
const NORM_TOL: f64 = 3.5 / 16_777_216.0;

/// One golden case.
struct Case {
    name: String,
    kind: String,
    exact: Option<f64>,
    current: Vec<f32>,
    lagged: Vec<f32>,
    predicted: Vec<f32>,
}

fn cases() -> Vec<Case> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/score/adversarial.score");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (run .venv/bin/python fixtures/gen_score_golden.py)", path.display()));
    let mut lines = text.lines().filter(|l| !l.starts_with('#'));
    assert_eq!(lines.next(), Some("vlac-score 1"));
    let mut out = Vec::new();
    while let Some(head) = lines.next() {
        let t: Vec<&str> = head.split_whitespace().collect();
        assert_eq!(t[0], "case", "{head}");
        let n: usize = t[2].parse().unwrap();
        let mut vector = |tag: &str| -> Vec<f32> {
            let line = lines.next().unwrap_or_else(|| panic!("{}: no {tag} line", t[1]));
            let mut tokens = line.split_whitespace();
            assert_eq!(tokens.next(), Some(tag), "{}", t[1]);
            let v: Vec<f32> = tokens.map(|x| f32::from_bits(u32::from_str_radix(x, 16).unwrap())).collect();
            assert_eq!(v.len(), n, "{} {tag}", t[1]);
            v
        };
        let (current, lagged, predicted) = (vector("c"), vector("l"), vector("p"));
        out.push(Case {
            name: t[1].to_string(),
            kind: t[3].to_string(),
            exact: t.get(4).map(|x| x.parse().unwrap()),
            current,
            lagged,
            predicted,
        });
    }
    out
}

fn kind(score: Score) -> &'static str {
    match score {
        Score::Defined(_) => "defined",
        Score::Undefined(Undefined::ZeroNorm) => "zero_norm",
        Score::Undefined(Undefined::NotFinite) => "not_finite",
        Score::Undefined(other) => panic!("unexpected {other:?}"),
    }
}

/// NaN-aware equality of two f64s (NaN equals NaN).
fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
}

#[test]
fn adversarial_cases_within_the_bound_of_the_exact_score() {
    let all = cases();
    assert!(all.len() >= 20, "the golden file lost cases");
    let mut worst = 0.0f64;
    for case in &all {
        let (c, l, p) = (&case.current, &case.lagged, &case.predicted);
        let f32 = deviation_with(Arithmetic::CompensatedF32, c, l, p, None).unwrap();
        let f64 = deviation_with(Arithmetic::F64, c, l, p, None).unwrap();
        assert_eq!(kind(f32.score), case.kind, "{}: f32 {:?}", case.name, f32.score);
        assert_eq!(kind(f64.score), case.kind, "{}: f64 {:?}", case.name, f64.score);
        if let (Score::Defined(e32), Score::Defined(e64), Some(exact)) = (f32.score, f64.score, case.exact) {
            assert!((e64 - exact).abs() <= F64_TOL, "{}: f64 {e64} vs exact {exact}", case.name);
            let err = (e32 - exact).abs();
            assert!(err <= COMPENSATED_F32_BOUND, "{}: f32 {e32} vs exact {exact}: {err:e}", case.name);
            assert!((e32 - e64).abs() <= COMPENSATED_F32_BOUND, "{}: f32 {e32} vs f64 {e64}", case.name);
            worst = worst.max(err);
        }
        let (n32, n64) = (f32.norms.unwrap(), f64.norms.unwrap());
        for (what, a, b) in [("|u|", n32.motion, n64.motion), ("|v|", n32.prediction, n64.prediction)] {
            if case.kind == "not_finite" {
                // Non-finite inputs take the f64 sums: the same norms, bit for bit.
                assert!(same(a, b), "{}: {what} {a} vs {b}", case.name);
            } else {
                assert!((a - b).abs() <= NORM_TOL * b, "{}: {what} {a} vs {b}", case.name);
            }
        }
    }
    assert!(worst > 0.0, "no case showed any rounding: the comparison proves nothing");
}

#[test]
fn the_configured_arithmetic_is_the_one_deviation_uses() {
    let want = if cfg!(feature = "score-f32") { Arithmetic::CompensatedF32 } else { Arithmetic::F64 };
    assert_eq!(Arithmetic::CONFIGURED, want);
    for case in cases() {
        let (c, l, p) = (&case.current, &case.lagged, &case.predicted);
        let a = deviation(c, l, p, None).unwrap();
        let b = deviation_with(want, c, l, p, None).unwrap();
        assert!(kind(a.score) == kind(b.score) && same(a.score.value().unwrap_or(0.0), b.score.value().unwrap_or(0.0)));
    }
}

#[test]
fn the_motion_floor_applies_to_the_f32_norms() {
    // |u| = 5 and |v| = 3 exactly in both arithmetics.
    let (lagged, current, predicted) = ([0.0f32; 3], [3.0f32, 4.0, 0.0], [0.0f32, 0.0, 3.0]);
    let at = |m| deviation_with(Arithmetic::CompensatedF32, &current, &lagged, &predicted, m).unwrap().score;
    assert_eq!(at(Some(6.0)), Score::Undefined(Undefined::Still));
    assert_eq!(at(Some(5.0)), Score::Defined(1.0));
    assert_eq!(at(None), Score::Defined(1.0));
}

#[test]
fn length_mismatch_is_an_error_in_both_arithmetics() {
    for arithmetic in [Arithmetic::F64, Arithmetic::CompensatedF32] {
        let err = deviation_with(arithmetic, &[0.0; 4], &[0.0; 4], &[0.0; 5], None).unwrap_err();
        assert_eq!((err.what, err.expected, err.got), ("prediction", 4, 5));
    }
}

/// A latent number: mostly moderate, sometimes huge, tiny or zero.
fn number() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => -4.0f32..4.0,
        1 => (-1.0f32..1.0).prop_map(|x| x * 1e30),
        1 => (-1.0f32..1.0).prop_map(|x| x * 1e-30),
        1 => Just(0.0f32),
    ]
}

proptest! {
    #[test]
    fn random_inputs_stay_within_the_bound_of_the_f64_score(
        triples in prop::collection::vec((number(), number(), number()), 0..600),
        scale in prop_oneof![Just(1.0f32), Just(1e-20), Just(1e20)],
    ) {
        let c: Vec<f32> = triples.iter().map(|t| t.0 * scale).collect();
        let l: Vec<f32> = triples.iter().map(|t| t.1 * scale).collect();
        let p: Vec<f32> = triples.iter().map(|t| t.2).collect();
        let a = deviation_with(Arithmetic::CompensatedF32, &c, &l, &p, None).unwrap().score;
        let b = deviation_with(Arithmetic::F64, &c, &l, &p, None).unwrap().score;
        prop_assert_eq!(kind(a), kind(b));
        if let (Score::Defined(x), Score::Defined(y)) = (a, b) {
            prop_assert!((x - y).abs() <= COMPENSATED_F32_BOUND, "f32 {} vs f64 {}", x, y);
        }
    }
}
