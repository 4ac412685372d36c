//! Replays the golden traces written by the numpy reference (`fixtures/gen_golden.py`, format in
//! `fixtures/TRACE_FORMAT.md`) through the Rust detector and monitor, step by step; in the traces with
//! a motion floor, the score's norms and which steps the floor cut too. With the feature `score-f32`
//! the monitor's score is the compensated-f32 one: its decisions (events, states, counters, the steps
//! the floor cut) must still be the reference's exactly, its numbers within the stated bound.

use std::fs;
use std::path::{Path, PathBuf};

use vla_corrector_core::{
    CounterRule, Detector, DetectorConfig, Event, HardRetrigger, HistoryMode, LagDims, Monitor, Norms, Predictor,
    Report, Score, State, StepError, Undefined,
};

const CAPACITY: usize = 64;

/// Monitor traces: scores, smoothed scores and thresholds. In f64 the sums only run in another order;
/// with `score-f32` each score is within `COMPENSATED_F32_BOUND` of the f64 one, and a smoothed score, a
/// median or a MAD-based threshold (`M + lambda * scale * MAD`, lambda * scale below 10 in every trace)
/// within 20 times that.
const MONITOR_TOL: f64 =
    if cfg!(feature = "score-f32") { 20.0 * vla_corrector_core::COMPENSATED_F32_BOUND } else { 1e-9 };
/// The norms, relative: another summation order in f64, `3 * 2^-24` (plus the f64 rounding) with
/// `score-f32`.
const NORM_TOL: f64 = if cfg!(feature = "score-f32") { 3.5 / 16_777_216.0 } else { 1e-12 };

/// The replay predictor: returns the `p` vector recorded for the current step.
struct Replay {
    next: Vec<f32>,
}

impl Predictor for Replay {
    type Error = &'static str;

    fn predict(&mut self, _z: &[f32], _a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        if out.len() != self.next.len() {
            return Err("recorded prediction has the wrong length");
        }
        out.copy_from_slice(&self.next);
        Ok(())
    }
}

#[derive(Debug)]
struct Expected {
    score: Option<f64>,
    smoothed: f64,
    t_on: f64,
    t_off: f64,
    counter: u32,
    state: State,
    event: Event,
}

#[derive(Debug)]
enum Outcome {
    Report(Expected),
    Error(String),
}

#[derive(Debug)]
struct Step {
    score_in: Option<f64>,
    z: Vec<f32>,
    a: Vec<f32>,
    p: Vec<f32>,
    outcome: Outcome,
    target: Option<Vec<f32>>,
    /// The `n` line of a trace with a motion floor: the norms (`None` before `t = k`) and whether the
    /// floor cut the step.
    norms: Option<(Option<Norms>, bool)>,
}

#[derive(Debug)]
struct Trace {
    path: PathBuf,
    kind: String,
    preset: String,
    config: DetectorConfig,
    dims: Option<LagDims>,
    steps: Vec<Step>,
}

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../fixtures/golden/monitor")
}

fn parse_f64(tok: &str) -> f64 {
    tok.parse().unwrap_or_else(|_| panic!("not a float: {tok:?}"))
}

fn floats(tokens: &[&str]) -> Vec<f32> {
    // f32 values are written as the exact f64 of the f32: the cast is exact.
    #[allow(clippy::cast_possible_truncation)]
    tokens.iter().map(|t| parse_f64(t) as f32).collect()
}

fn parse_config(tokens: &[&str]) -> DetectorConfig {
    const KEYS: [&str; 20] = [
        "window",
        "lambda_on",
        "lambda_off",
        "mad_scale",
        "mad_min",
        "floor",
        "min_scores",
        "warmup_threshold",
        "ewma_alpha",
        "window_includes_current",
        "clip_history_in_alert",
        "counter_rule",
        "trigger_margin",
        "patience",
        "jump_trigger",
        "reset_steps",
        "cooldown",
        "hard_margin",
        "hard_steps",
        "motion_floor",
    ];
    let pairs: Vec<(&str, &str)> = tokens.chunks(2).map(|c| (c[0], c[1])).collect();
    assert!(matches!(pairs.len(), 19 | 20), "config line must have 19 or 20 key/value pairs: {tokens:?}");
    for (i, (key, _)) in pairs.iter().enumerate() {
        assert_eq!(*key, KEYS[i], "config key {i}");
    }
    let v = |i: usize| pairs[i].1;
    let f = |i: usize| parse_f64(v(i));
    let u = |i: usize| -> u32 { v(i).parse().expect("integer") };
    let includes = v(9) == "1";
    let clip = v(10) == "1";
    let jump = f(14);
    let hard_steps = u(18);
    DetectorConfig {
        window: v(0).parse().expect("window"),
        lambda_on: f(1),
        lambda_off: f(2),
        mad_scale: f(3),
        mad_min: f(4),
        floor: f(5),
        min_scores: u(6),
        warmup_threshold: f(7),
        ewma_alpha: f(8),
        history: match (includes, clip) {
            (true, false) => HistoryMode::IncludesCurrent,
            (false, false) => HistoryMode::ExcludesCurrent,
            (false, true) => HistoryMode::ExcludesCurrentClipInAlert,
            (true, true) => panic!("trace has an invalid history mode"),
        },
        counter_rule: match v(11) {
            "hysteresis" => CounterRule::Hysteresis,
            "consecutive" => CounterRule::Consecutive,
            other => panic!("unknown counter rule {other}"),
        },
        trigger_margin: f(12),
        patience: u(13),
        jump_trigger: jump.is_finite().then_some(jump),
        reset_steps: u(15),
        cooldown: u(16),
        hard_retrigger: (hard_steps > 0).then(|| HardRetrigger { margin: f(17), steps: hard_steps }),
        motion_floor: (pairs.len() == 20).then(|| f(19)),
    }
}

fn parse_norms(tokens: &[&str]) -> (Option<Norms>, bool) {
    assert_eq!(tokens.len(), 3, "norms line: {tokens:?}");
    let norms = (tokens[0] != "u").then(|| Norms { motion: parse_f64(tokens[0]), prediction: parse_f64(tokens[1]) });
    (norms, tokens[2] == "still")
}

fn parse_report(tokens: &[&str]) -> Expected {
    assert_eq!(tokens.len(), 7, "report line: {tokens:?}");
    Expected {
        score: (tokens[0] != "u").then(|| parse_f64(tokens[0])),
        smoothed: parse_f64(tokens[1]),
        t_on: parse_f64(tokens[2]),
        t_off: parse_f64(tokens[3]),
        counter: tokens[4].parse().expect("counter"),
        state: match tokens[5] {
            "warmup" => State::Warmup,
            "normal" => State::Normal,
            "alert" => State::Alert,
            other => panic!("unknown state {other}"),
        },
        event: match tokens[6] {
            "none" => Event::None,
            "interrupt" => Event::Interrupt,
            "recovered" => Event::Recovered,
            other => panic!("unknown event {other}"),
        },
    }
}

fn parse_trace(path: &Path) -> Trace {
    let text = fs::read_to_string(path).expect("read trace");
    let mut lines = text.lines().filter(|l| !l.trim_start().starts_with('#') && !l.trim().is_empty());
    let mut next = || -> Vec<&str> { lines.next().map(|l| l.split_whitespace().collect()).unwrap_or_default() };
    assert_eq!(next(), ["vlac-trace", "1"], "{}: header", path.display());
    let kind = next()[1].to_string();
    let _name = next();
    let config_line = next();
    assert_eq!(config_line[0], "config");
    let config = parse_config(&config_line[1..]);
    let preset = next()[1].to_string();
    let dims = (kind == "monitor").then(|| {
        let d = next();
        assert_eq!(d[0], "dims");
        let n: Vec<usize> = d[1..].iter().map(|t| t.parse().expect("dim")).collect();
        LagDims::new(n[0], n[1], n[2], n[3]).expect("trace dims")
    });
    let steps_line = next();
    assert_eq!(steps_line[0], "steps");
    let count: usize = steps_line[1].parse().expect("step count");
    let mut steps = Vec::with_capacity(count);
    let mut pending: Option<Step> = None;
    loop {
        let line = next();
        if line.is_empty() {
            break;
        }
        let empty = || Step {
            score_in: None,
            z: vec![],
            a: vec![],
            p: vec![],
            outcome: Outcome::Error(String::new()),
            target: None,
            norms: None,
        };
        match line[0] {
            "s" => {
                steps.extend(pending.take());
                let mut s = empty();
                s.score_in = (line[1] != "u").then(|| parse_f64(line[1]));
                pending = Some(s);
            }
            "z" => {
                steps.extend(pending.take());
                let mut s = empty();
                s.z = floats(&line[1..]);
                pending = Some(s);
            }
            "a" => pending.as_mut().expect("a after z").a = floats(&line[1..]),
            "p" => pending.as_mut().expect("p after z").p = floats(&line[1..]),
            "r" => pending.as_mut().expect("r after input").outcome = Outcome::Report(parse_report(&line[1..])),
            "x" => pending.as_mut().expect("x after input").outcome = Outcome::Error(line[1].to_string()),
            "g" => pending.as_mut().expect("g after r").target = Some(floats(&line[1..])),
            "n" => pending.as_mut().expect("n after r").norms = Some(parse_norms(&line[1..])),
            other => panic!("{}: unknown record {other}", path.display()),
        }
    }
    steps.extend(pending);
    assert_eq!(steps.len(), count, "{}: step count", path.display());
    let floored = config.motion_floor.is_some();
    for (i, step) in steps.iter().enumerate() {
        let reported = matches!(step.outcome, Outcome::Report(_));
        assert_eq!(step.norms.is_some(), floored && reported, "{} step {i}: n line", path.display());
    }
    Trace { path: path.to_path_buf(), kind, preset, config, dims, steps }
}

fn traces(kind: &str) -> Vec<Trace> {
    let mut paths: Vec<PathBuf> = fs::read_dir(golden_dir())
        .expect("fixtures/golden/monitor exists (run fixtures/gen_golden.py)")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "trace"))
        .collect();
    paths.sort();
    let all: Vec<Trace> = paths.iter().map(|p| parse_trace(p)).filter(|t| t.kind == kind).collect();
    assert!(!all.is_empty(), "no {kind} traces");
    all
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a.is_nan() && b.is_nan()) || a == b || (a - b).abs() <= tol
}

fn compare(trace: &Trace, i: usize, got: &Report, want: &Expected, tol: f64) {
    let at = format!("{} step {i}", trace.path.display());
    match (got.score, want.score) {
        (Score::Defined(g), Some(w)) => assert!(close(g, w, tol), "{at}: E {g} vs {w}"),
        (Score::Undefined(_), None) => {}
        (g, w) => panic!("{at}: score {g:?} vs {w:?}"),
    }
    let smoothed = got.smoothed.unwrap_or(f64::NAN);
    assert!(close(smoothed, want.smoothed, tol), "{at}: e {smoothed} vs {}", want.smoothed);
    assert!(close(got.t_on, want.t_on, tol), "{at}: T_on {} vs {}", got.t_on, want.t_on);
    assert!(close(got.t_off, want.t_off, tol), "{at}: T_off {} vs {}", got.t_off, want.t_off);
    assert_eq!((got.counter, got.state, got.event), (want.counter, want.state, want.event), "{at}");
}

/// The norms within `NORM_TOL` relative (the sums run in another order), bit for bit where the reference's
/// norm is exactly the floor, and `Undefined::Still` exactly on the steps the reference cut.
fn compare_norms(trace: &Trace, i: usize, got: &Report, want: Option<Norms>, still: bool) {
    let at = format!("{} step {i}", trace.path.display());
    match (got.norms, want) {
        (Some(g), Some(w)) => {
            for (g, w) in [(g.motion, w.motion), (g.prediction, w.prediction)] {
                assert!(close(g, w, NORM_TOL * w.abs()), "{at}: norm {g} vs {w}");
                // A norm the reference puts exactly on the floor (exact latents) is exact here too.
                assert!(trace.config.motion_floor != Some(w) || g == w, "{at}: norm {g} vs {w} on the floor");
            }
        }
        (None, None) => {}
        (g, w) => panic!("{at}: norms {g:?} vs {w:?}"),
    }
    assert_eq!(got.score == Score::Undefined(Undefined::Still), still, "{at}: still");
}

fn check_preset(trace: &Trace) {
    match trace.preset.as_str() {
        "paper" => assert_eq!(trace.config, DetectorConfig::paper(), "{}", trace.path.display()),
        "reference_eval" => assert_eq!(trace.config, DetectorConfig::reference_eval(), "{}", trace.path.display()),
        _ => {}
    }
}

#[test]
fn detector_traces_match_the_numpy_reference() {
    let all = traces("detector");
    for trace in &all {
        check_preset(trace);
        let mut detector = Detector::<CAPACITY>::new(trace.config).expect("valid trace config");
        for (i, step) in trace.steps.iter().enumerate() {
            let score = step.score_in.map_or(Score::Undefined(Undefined::External), Score::Defined);
            match (&step.outcome, detector.step(score)) {
                (Outcome::Report(want), Ok(got)) => compare(trace, i, &got, want, 1e-12),
                (Outcome::Error(kind), Err(_)) => assert_eq!(kind, "nonfinite", "{}", trace.path.display()),
                (want, got) => panic!("{} step {i}: expected {want:?}, got {got:?}", trace.path.display()),
            }
        }
    }
    for preset in ["paper", "reference_eval"] {
        assert!(all.iter().any(|t| t.preset == preset), "no detector trace for {preset}");
    }
}

#[test]
fn monitor_traces_match_the_numpy_reference() {
    let all = traces("monitor");
    let (mut guided, mut floored) = (0, 0);
    for trace in &all {
        check_preset(trace);
        let dims = trace.dims.expect("monitor dims");
        let mut storage = vec![0.0f32; dims.monitor_storage_len()];
        let mut monitor =
            Monitor::<_, _, CAPACITY>::new(dims, trace.config, Replay { next: vec![] }, &mut storage).expect("monitor");
        for (i, step) in trace.steps.iter().enumerate() {
            monitor.predictor_mut().next.clone_from(&step.p);
            let before = monitor.steps();
            let result = monitor.step(&step.z, &step.a);
            match (&step.outcome, result) {
                (Outcome::Report(want), Ok(got)) => {
                    compare(trace, i, &got, want, MONITOR_TOL);
                    if let Some((norms, still)) = step.norms {
                        compare_norms(trace, i, &got, norms, still);
                        floored += 1;
                    }
                }
                (Outcome::Error(kind), Err(err)) => {
                    let matches = matches!(
                        (kind.as_str(), &err),
                        ("nonfinite_latent", StepError::NonFiniteLatent { .. })
                            | ("nonfinite_action", StepError::NonFiniteAction { .. })
                    );
                    assert!(matches, "{} step {i}: expected {kind}, got {err:?}", trace.path.display());
                    assert_eq!(monitor.steps(), before, "an errored step must not advance");
                }
                (want, got) => panic!("{} step {i}: expected {want:?}, got {got:?}", trace.path.display()),
            }
            match (&step.target, monitor.guidance()) {
                (Some(want), Some(g)) => {
                    guided += 1;
                    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(f32::MIN_POSITIVE);
                    for (j, (g, w)) in g.target.iter().zip(want).enumerate() {
                        assert!(
                            (g - w).abs() <= 1e-6 * scale,
                            "{} step {i}: target[{j}] {g} vs {w}",
                            trace.path.display()
                        );
                    }
                }
                (None, None) => {}
                (None, Some(_)) if matches!(step.outcome, Outcome::Error(_)) => {}
                (want, got) => {
                    panic!("{} step {i}: guidance {want:?} vs {:?}", trace.path.display(), got.map(|g| g.target.len()))
                }
            }
        }
    }
    assert!(guided > 0, "no monitor trace exercised the guidance payload");
    assert!(floored > 0, "no monitor trace has a motion floor");
}
