//! Property tests of the detector state machine and the monitor (docs/design.md section 3 invariants),
//! and of the motion floor (docs/design.md section 2).
//!
//! Every property runs `PROPTEST_CASES` cases (10,000 unless the variable says otherwise), except the
//! motion-floor properties over whole monitor episodes, which run a quarter of them (they run up to three
//! monitors per case; a quarter keeps them within the suite's time budget).

use proptest::prelude::*;
use proptest::test_runner::Config;

use vla_corrector_core::{
    CounterRule, Detector, DetectorConfig, Event, HardRetrigger, HistoryMode, LagDims, MAX_MAGNITUDE, Monitor,
    Predictor, Report, Score, State, Undefined, deviation,
};

const W: usize = 32;

fn cases() -> Config {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(10_000);
    Config { cases, failure_persistence: None, ..Config::default() }
}

/// A quarter of [`cases`], at least one: the motion-floor properties' episodes are whole monitor runs.
fn floor_cases() -> Config {
    let all = cases();
    Config { cases: (all.cases / 4).max(1), ..all }
}

/// Valid configurations over the whole option space.
fn valid_config() -> impl Strategy<Value = DetectorConfig> {
    let thresholds = (1..=W, 0.0..6.0f64, 0.0..1.0f64, prop_oneof![Just(1.0), Just(1.4826), 0.1..3.0f64]);
    let bounds = (prop_oneof![Just(0.0), 0.0..0.1f64], prop_oneof![Just(0.0), 0.0..0.5f64], 0..20u32);
    let smoothing = (prop_oneof![Just(1.0), 0.05..1.0f64], 0..3u8, any::<bool>(), prop_oneof![Just(0.0), 0.0..0.1f64]);
    let counts = (1..8u32, proptest::option::of(0.0..0.3f64), 1..8u32, 0..15u32);
    let hard = proptest::option::of((0.0..0.3f64, 1..5u32));
    (thresholds, bounds, smoothing, counts, hard).prop_map(
        |(
            (window, lambda_on, off_share, mad_scale),
            (mad_min, floor, min_scores),
            (alpha, mode, consecutive, margin),
            (patience, jump, reset_steps, cooldown),
            hard,
        )| {
            let history = match mode {
                0 => HistoryMode::IncludesCurrent,
                1 => HistoryMode::ExcludesCurrent,
                _ => HistoryMode::ExcludesCurrentClipInAlert,
            };
            DetectorConfig {
                window,
                lambda_on,
                lambda_off: lambda_on * off_share,
                mad_scale,
                mad_min,
                floor,
                min_scores: if history.includes_current() { min_scores } else { min_scores.max(1) },
                warmup_threshold: f64::INFINITY,
                ewma_alpha: alpha,
                history,
                counter_rule: if consecutive { CounterRule::Consecutive } else { CounterRule::Hysteresis },
                trigger_margin: margin,
                patience,
                jump_trigger: jump,
                reset_steps,
                cooldown,
                hard_retrigger: hard.map(|(margin, steps)| HardRetrigger { margin, steps }),
                motion_floor: None,
            }
        },
    )
}

/// Score sequences with quiet stretches, drifts and undefined steps.
fn scores() -> impl Strategy<Value = Vec<Score>> {
    let one = prop_oneof![
        6 => (0.0..0.3f64).prop_map(Score::Defined),
        3 => (0.3..2.0f64).prop_map(Score::Defined),
        1 => Just(Score::Undefined(Undefined::External)),
    ];
    proptest::collection::vec(one, 0..200)
}

/// Anything a caller could pass, the non-finite and huge values included.
fn any_score() -> impl Strategy<Value = Score> {
    prop_oneof![
        4 => (0.0..2.0f64).prop_map(Score::Defined),
        1 => any::<f64>().prop_map(Score::Defined),
        1 => prop_oneof![Just(f64::NAN), Just(f64::INFINITY), Just(f64::NEG_INFINITY), Just(1e300)].prop_map(Score::Defined),
        1 => Just(Score::Undefined(Undefined::External)),
    ]
}

fn run<const N: usize>(detector: &mut Detector<N>, scores: &[Score]) -> Vec<Report> {
    scores.iter().map(|s| detector.step(*s).expect("finite scores are accepted")).collect()
}

proptest! {
    #![proptest_config(cases())]

    #[test]
    fn thresholds_are_ordered(config in valid_config(), scores in scores()) {
        let mut d = Detector::<W>::new(config).unwrap();
        for r in run(&mut d, &scores) {
            prop_assert!(r.t_off <= r.t_on, "T_off {} > T_on {}", r.t_off, r.t_on);
        }
    }

    #[test]
    fn triggers_follow_warmup_cooldown_and_patience(config in valid_config(), scores in scores()) {
        let mut d = Detector::<W>::new(config).unwrap();
        let mut defined_before = 0u32;
        let mut cooldown_left = 0u32;
        let mut counter = 0u32;
        let mut hard_run = 0u32;
        let mut prev_e: Option<f64> = None;
        for (score, r) in scores.iter().zip(run(&mut d, &scores)) {
            if matches!(score, Score::Undefined(_)) {
                prop_assert_eq!(r.event, Event::None);
                continue;
            }
            let e = r.smoothed.unwrap();
            let jump = prev_e.map_or(0.0, |p| (e - p).abs());
            prev_e = Some(e);
            if defined_before < config.min_scores {
                defined_before += 1;
                prop_assert_eq!(r.state, State::Warmup);
                prop_assert_eq!(r.event, Event::None);
                continue;
            }
            defined_before += 1;
            let over = e > r.t_on + config.trigger_margin;
            let under = e < r.t_off;
            let pre = if over { counter + 1 } else if under || config.counter_rule == CounterRule::Consecutive { 0 } else { counter };
            hard_run = match config.hard_retrigger { Some(h) if e > r.t_on + h.margin => hard_run + 1, _ => 0 };
            let recovered = r.event == Event::Recovered;
            let pre = if recovered { 0 } else { pre };
            if recovered {
                hard_run = 0;
            }
            let in_cooldown = cooldown_left > 0;
            let expected_trigger = if in_cooldown {
                cooldown_left -= 1;
                config.hard_retrigger.is_some_and(|h| hard_run >= h.steps)
            } else {
                pre >= config.patience || (config.jump_trigger.is_some_and(|j| jump > j) && e > r.t_on)
            };
            prop_assert_eq!(r.event == Event::Interrupt, expected_trigger);
            if expected_trigger {
                cooldown_left = config.cooldown;
                counter = 0;
                hard_run = 0;
                prop_assert_eq!(r.state, State::Alert);
            } else {
                counter = pre;
            }
            prop_assert_eq!(r.counter, counter);
        }
    }

    #[test]
    fn reset_equals_a_fresh_detector(config in valid_config(), first in scores(), second in scores()) {
        let mut used = Detector::<W>::new(config).unwrap();
        run(&mut used, &first);
        used.reset();
        let mut fresh = Detector::<W>::new(config).unwrap();
        prop_assert_eq!(run(&mut used, &second), run(&mut fresh, &second));
    }

    #[test]
    fn identical_input_gives_identical_output(config in valid_config(), scores in scores()) {
        let mut a = Detector::<W>::new(config).unwrap();
        let mut b = Detector::<W>::new(config).unwrap();
        prop_assert_eq!(run(&mut a, &scores), run(&mut b, &scores));
    }

    #[test]
    fn bad_scores_never_panic_nor_corrupt_state(config in valid_config(), inputs in proptest::collection::vec(any_score(), 0..200)) {
        let mut tested = Detector::<W>::new(config).unwrap();
        let mut twin = Detector::<W>::new(config).unwrap();
        for s in inputs {
            match tested.step(s) {
                Ok(r) => prop_assert_eq!(Ok(r), twin.step(s)),
                Err(_) => prop_assert!(matches!(s, Score::Defined(v) if !v.is_finite() || v.abs() > 1e100)),
            }
        }
    }

    #[test]
    fn any_configuration_is_validated_without_panic(
        window in 0..100usize, numbers in proptest::array::uniform8(any::<f64>()),
        counts in proptest::array::uniform4(any::<u32>()), mode in 0..3u8, hard in any::<bool>()
    ) {
        let config = DetectorConfig {
            window,
            lambda_on: numbers[0],
            lambda_off: numbers[1],
            mad_scale: numbers[2],
            mad_min: numbers[3],
            floor: numbers[4],
            min_scores: counts[0],
            warmup_threshold: numbers[5],
            ewma_alpha: numbers[6],
            history: [HistoryMode::IncludesCurrent, HistoryMode::ExcludesCurrent, HistoryMode::ExcludesCurrentClipInAlert][mode as usize],
            counter_rule: CounterRule::Hysteresis,
            trigger_margin: numbers[7],
            patience: counts[1],
            jump_trigger: Some(numbers[7]),
            reset_steps: counts[2],
            cooldown: counts[3],
            hard_retrigger: hard.then_some(HardRetrigger { margin: numbers[0], steps: counts[3] }),
            motion_floor: hard.then_some(numbers[5]),
        };
        if let Ok(mut d) = Detector::<W>::new(config) {
            prop_assert!(config.validate(W).is_ok());
            for i in 0..40 {
                let _ = d.step(Score::Defined(f64::from(i % 7) * 0.1));
            }
        }
    }

    #[test]
    fn monitor_rejects_bad_input_and_keeps_state(
        config in valid_config(),
        steps in proptest::collection::vec((proptest::collection::vec(any_f32(), 0..8), proptest::collection::vec(any_f32(), 0..4)), 0..60)
    ) {
        let dims = LagDims::new(2, 2, 3, 2).unwrap();
        let mut tested_storage = vec![0.0; dims.monitor_storage_len()];
        let mut tested = Monitor::<_, _, W>::new(dims, config, Linear, &mut tested_storage).unwrap();
        // The twin owns its storage (a `Vec` moved in): owned and borrowed storage behave the same.
        let mut twin = Monitor::<_, _, W>::new(dims, config, Linear, vec![0.0; dims.monitor_storage_len()]).unwrap();
        for (z, a) in &steps {
            match tested.step(z, a) {
                Ok(r) => prop_assert_eq!(Ok(r), twin.step(z, a).map_err(|_| ())),
                Err(_) => prop_assert!(z.len() != 6 || a.len() != 2 || z.iter().chain(a).any(|v| !v.is_finite())),
            }
            prop_assert_eq!(tested.steps(), twin.steps());
            prop_assert_eq!(tested.guidance().map(|g| g.target.to_vec()), twin.guidance().map(|g| g.target.to_vec()));
        }
    }
}

/// The monitor of the motion-floor properties: `k = 2`, `L = 2`, `D = 3`, and the action is the
/// prediction ([`Echo`]), so a step is `(Z_t, dZ_hat for t + k)`.
const FLOOR_DIMS: (usize, usize, usize) = (2, 2, 3);

/// Episodes with still stretches: each step's motion and prediction are noise of scale 1 or, for
/// a still arm (independently for the motion and the prediction, mostly together), 1e-3 or 0.
fn still_episode() -> impl Strategy<Value = Vec<(Vec<f32>, Vec<f32>)>> {
    let scale = || prop_oneof![3 => Just(1.0f32), 2 => Just(1e-3f32), 1 => Just(0.0f32)];
    let step = (
        scale(),
        any::<bool>(),
        scale(),
        proptest::array::uniform6(-1.0..1.0f32),
        proptest::array::uniform6(-1.0..1.0f32),
    );
    proptest::collection::vec(step, 0..60).prop_map(|steps| {
        let mut z = [0.5f32; 6];
        steps
            .into_iter()
            .map(|(motion, together, prediction, dz, dp)| {
                let prediction = if together { motion } else { prediction };
                z.iter_mut().zip(dz).for_each(|(z, d)| *z += motion * d);
                (z.to_vec(), dp.iter().map(|d| prediction * d).collect())
            })
            .collect()
    })
}

/// Floors around the norms of [`still_episode`]: 0, the still scale, the moving scale.
fn motion_floor() -> impl Strategy<Value = f64> {
    prop_oneof![Just(0.0), 0.0..0.01f64, 0.0..3.0f64]
}

/// A predictor that returns the action: the test chooses every prediction.
struct Echo;

impl Predictor for Echo {
    type Error = core::convert::Infallible;

    fn predict(&mut self, _z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        out.copy_from_slice(a);
        Ok(())
    }
}

/// The reports of a monitor with `config` over `episode`, and after each step its detector's state
/// (as its exact `Debug` text: every float round-trips).
fn run_monitor(config: DetectorConfig, episode: &[(Vec<f32>, Vec<f32>)]) -> Vec<(Report, String)> {
    let (k, tokens, dim) = FLOOR_DIMS;
    let dims = LagDims::new(k, tokens, dim, tokens * dim).unwrap();
    let mut monitor = Monitor::<_, _, W>::new(dims, config, Echo, vec![0.0; dims.monitor_storage_len()]).unwrap();
    episode
        .iter()
        .map(|(z, p)| {
            let report = monitor.step(z, p).expect("finite inputs of the right length");
            (report, format!("{:?}", monitor.detector()))
        })
        .collect()
}

proptest! {
    #![proptest_config(floor_cases())]

    #[test]
    fn motion_floor_none_is_the_plain_score(config in valid_config(), episode in still_episode()) {
        // The monitor without a floor is the f64 score of docs/design.md section 2 fed to a detector,
        // bit for bit, with the norms that score divides by.
        let k = FLOOR_DIMS.0;
        let mut detector = Detector::<W>::new(config).unwrap();
        for (t, (report, _)) in run_monitor(config, &episode).into_iter().enumerate() {
            let want = match t.checked_sub(k) {
                Some(s) => deviation(&episode[t].0, &episode[s].0, &episode[s].1, None).unwrap(),
                None => vla_corrector_core::Deviation { score: Score::Undefined(Undefined::BeforeLag), norms: None },
            };
            prop_assert_eq!(report.norms, want.norms);
            let plain = vla_corrector_core::deviation_score(&episode[t].0, &episode[t.max(k) - k].0, &episode[t.max(k) - k].1);
            if t >= k {
                prop_assert_eq!(Ok(want.score), plain);
            }
            prop_assert_eq!(Report { norms: None, ..report }, detector.step(want.score).unwrap());
        }
    }

    #[test]
    fn motion_floor_zero_is_no_floor(config in valid_config(), episode in still_episode()) {
        // The reports, not the states: a detector's state holds its configuration.
        let reports = |c| run_monitor(c, &episode).into_iter().map(|(r, _)| r).collect::<Vec<_>>();
        prop_assert_eq!(reports(DetectorConfig { motion_floor: Some(0.0), ..config }), reports(config));
    }

    #[test]
    fn still_steps_change_no_detector_state(config in valid_config(), floor in motion_floor(), episode in still_episode()) {
        // A step is still exactly when both norms are under the floor; it leaves the detector as it
        // was, so the floored monitor is the plain one's scores with the still steps undefined.
        let with_floor = DetectorConfig { motion_floor: Some(floor), ..config };
        let floored = run_monitor(with_floor, &episode);
        let plain = run_monitor(config, &episode);
        let mut detector = Detector::<W>::new(config).unwrap();
        let mut before = format!("{:?}", Detector::<W>::new(with_floor).unwrap());
        for ((got, state), (bare, _)) in floored.iter().zip(&plain) {
            let still = got.norms.is_some_and(|n| n.motion < floor && n.prediction < floor);
            prop_assert_eq!(got.score == Score::Undefined(Undefined::Still), still);
            prop_assert_eq!(got.norms, bare.norms);
            if still {
                prop_assert_eq!(state, &before);
            }
            let score = if still { Score::Undefined(Undefined::Still) } else { bare.score };
            prop_assert_eq!(Report { norms: None, ..*got }, detector.step(score).unwrap());
            before.clone_from(state);
        }
    }

    #[test]
    fn a_higher_floor_never_scores_what_a_lower_one_cuts(
        config in valid_config(), a in motion_floor(), b in motion_floor(), episode in still_episode()
    ) {
        let (low, high) = (a.min(b), a.max(b));
        let at = |m: f64| run_monitor(DetectorConfig { motion_floor: Some(m), ..config }, &episode);
        for ((l, _), (h, _)) in at(low).iter().zip(&at(high)) {
            if let Score::Defined(v) = h.score {
                prop_assert_eq!(l.score, Score::Defined(v));
            }
            if l.score == Score::Undefined(Undefined::Still) {
                prop_assert_eq!(h.score, Score::Undefined(Undefined::Still));
            }
        }
    }

    #[test]
    fn motion_floor_is_validated(m in prop_oneof![any::<f64>(), 0.0..10.0f64, Just(f64::NAN), Just(f64::INFINITY), Just(1e101)]) {
        let config = DetectorConfig { motion_floor: Some(m), ..DetectorConfig::paper() };
        prop_assert_eq!(config.validate(W).is_ok(), m.is_finite() && (0.0..=MAX_MAGNITUDE).contains(&m));
        prop_assert_eq!(Detector::<W>::new(config).is_ok(), config.validate(W).is_ok());
    }
}

/// Mostly ordinary values, sometimes NaN, infinities or extremes.
fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![8 => -2.0..2.0f32, 1 => any::<f32>(), 1 => Just(f32::NAN), 1 => Just(f32::INFINITY), 1 => Just(f32::MAX)]
}

/// A predictor that moves every token by `a[0] * z + a[1]`: it overflows to infinity for huge inputs,
/// which must make later scores undefined, not break the monitor.
struct Linear;

impl Predictor for Linear {
    type Error = core::convert::Infallible;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        for (o, v) in out.iter_mut().zip(z) {
            *o = a[0] * v + a[1];
        }
        Ok(())
    }
}
