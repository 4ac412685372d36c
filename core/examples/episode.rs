//! One simulated episode through the monitor: a latent world that responds linearly to actions, a
//! predictor that knows that response, and a disturbance (the object slips) between two steps that
//! the predictor cannot know about. Prints the per-step timeline: score, thresholds, state, events.
//!
//! ```text
//! cargo run --release -p vla-corrector-core --example episode [-- --preset reference_eval] [--disturb 60:85] [--seed 7]
//! ```

use std::process::ExitCode;

use vla_corrector_core::{DetectorConfig, Event, LagDims, Monitor, Predictor, State};

const K: usize = 2;
const TOKENS: usize = 4;
const DIM: usize = 16;
const ACTION: usize = 3;
const STEPS: usize = 120;
/// Per-element latent noise per step (camera noise, encoder jitter).
const NOISE: f32 = 0.3;

/// A small deterministic generator (SplitMix64) so that every run prints the same episode.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
}

/// `dZ = B a` per token: how the latent moves under an action.
struct Response([[f32; ACTION]; TOKENS * DIM]);

impl Response {
    fn random(rng: &mut Rng) -> Self {
        Self(std::array::from_fn(|_| std::array::from_fn(|_| rng.next())))
    }

    fn apply(&self, a: &[f32], out: &mut [f32], scale: f32) {
        for (o, row) in out.iter_mut().zip(&self.0) {
            *o = scale * row.iter().zip(a).map(|(b, a)| b * a).sum::<f32>();
        }
    }
}

/// The predictor: `k` steps of the nominal response to the executed action.
impl Predictor for Response {
    type Error = std::convert::Infallible;

    fn predict(&mut self, _z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        self.apply(a, out, K as f32);
        Ok(())
    }
}

struct Args {
    config: DetectorConfig,
    preset: &'static str,
    disturb: (usize, usize),
    seed: u64,
}

fn parse_args() -> Result<Args, String> {
    let mut args = Args { config: DetectorConfig::paper(), preset: "paper", disturb: (60, 85), seed: 7 };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--preset" => match value()?.as_str() {
                "paper" => (args.config, args.preset) = (DetectorConfig::paper(), "paper"),
                "reference_eval" => (args.config, args.preset) = (DetectorConfig::reference_eval(), "reference_eval"),
                other => return Err(format!("unknown preset {other:?} (paper, reference_eval)")),
            },
            "--disturb" => {
                let v = value()?;
                let (a, b) = v.split_once(':').ok_or("--disturb takes START:END")?;
                let parse = |s: &str| s.parse::<usize>().map_err(|e| format!("--disturb {v}: {e}"));
                args.disturb = (parse(a)?, parse(b)?);
            }
            "--seed" => args.seed = value()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "-h" | "--help" => {
                return Err("usage: episode [--preset paper|reference_eval] [--disturb START:END] [--seed N]".into());
            }
            other => return Err(format!("unknown argument {other:?} (try --help)")),
        }
    }
    Ok(args)
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(args) => args,
        Err(message) => {
            eprintln!("{message}");
            return ExitCode::from(2);
        }
    };
    let mut rng = Rng(args.seed);
    let nominal = Response::random(&mut rng);
    let slipped = Response::random(&mut rng);
    let dims = LagDims::new(K, TOKENS, DIM, ACTION).expect("fixed dims are valid");
    let mut storage = vec![0.0f32; dims.monitor_storage_len()];
    let mut monitor = match Monitor::<_, 15>::new(dims, args.config, nominal, &mut storage) {
        Ok(monitor) => monitor,
        Err(e) => {
            eprintln!("cannot build the monitor: {e}");
            return ExitCode::FAILURE;
        }
    };

    println!(
        "episode: k={K}, latent {TOKENS}x{DIM}, {ACTION}-D actions, preset {}, disturbance on steps {}..{}, seed {}",
        args.preset, args.disturb.0, args.disturb.1, args.seed
    );
    println!("   t  E_t     e_t     T_on    T_off   c  state   event      E_t (| marks T_on)");
    let mut z = vec![0.0f32; TOKENS * DIM];
    let mut dz = vec![0.0f32; TOKENS * DIM];
    let (mut interrupts, mut recoveries) = (0, 0);
    for t in 0..STEPS {
        // A smooth action chunk, as a policy would emit.
        let phase = t as f32 * 0.15;
        let a = [phase.sin(), (0.7 * phase).cos(), 0.5 * (1.3 * phase).sin()];
        let report = match monitor.step(&z, &a) {
            Ok(report) => report,
            Err(e) => {
                eprintln!("step {t}: {e}");
                return ExitCode::FAILURE;
            }
        };
        let cell = |v: f64| if v.is_finite() { format!("{v:<7.3}") } else { format!("{:<7}", "inf") };
        let score = report.score.value();
        let bar = score.map_or(String::new(), |e| {
            let width = |v: f64| ((v.clamp(0.0, 2.0) * 30.0).round()) as usize;
            let mut bar: Vec<char> = "#".repeat(width(e)).chars().collect();
            let mark = width(report.t_on);
            if report.t_on.is_finite() {
                bar.resize(bar.len().max(mark + 1), ' ');
                bar[mark] = '|';
            }
            bar.into_iter().collect()
        });
        let event = match report.event {
            Event::None => "",
            Event::Interrupt => {
                interrupts += 1;
                "INTERRUPT"
            }
            Event::Recovered => {
                recoveries += 1;
                "recovered"
            }
        };
        let state = match report.state {
            State::Warmup => "warmup",
            State::Normal => "normal",
            State::Alert => "ALERT",
        };
        println!(
            "{t:>4}  {}{}{}{}{:<2} {state:<7} {event:<10} {bar}",
            score.map_or(format!("{:<7}", "-"), cell),
            report.smoothed.map_or(format!("{:<7}", "-"), cell),
            cell(report.t_on),
            cell(report.t_off),
            report.counter,
        );
        if let Some(g) = monitor.guidance() {
            let norm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
            println!(
                "      guidance for the replan: |dZ_exp| {:.3}, |dZ_dev| {:.3}, |target| {:.3}",
                norm(g.expected),
                norm(g.deviation),
                norm(g.target)
            );
        }
        // The world moves: the nominal response, or the slipped one during the disturbance, plus noise.
        let world = if (args.disturb.0..args.disturb.1).contains(&t) { &slipped } else { monitor.predictor() };
        world.apply(&a, &mut dz, 1.0);
        for (zi, d) in z.iter_mut().zip(&dz) {
            *zi += d + NOISE * rng.next();
        }
    }
    println!("{STEPS} steps: {interrupts} interrupt(s), {recoveries} recovery(ies)");
    ExitCode::SUCCESS
}
