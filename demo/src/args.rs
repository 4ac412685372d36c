//! The command line: four flags, parsed by hand, every value checked before anything runs.

use std::ffi::OsString;
use std::fmt;
use std::ops::Range;

use crate::episode::{Preset, Setup};

/// The longest episode `--steps` accepts.
const MAX_STEPS: usize = 100_000;

/// What the command line asks for.
#[derive(Debug, PartialEq, Eq)]
pub enum Command {
    /// Simulate and print this episode.
    Run(Setup),
    /// Print [`usage`].
    Help,
}

/// A command line that cannot run: the message says what is wrong.
#[derive(Debug, PartialEq, Eq)]
pub struct ArgError(String);

impl fmt::Display for ArgError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ArgError {}

/// The `--help` text.
pub fn usage() -> String {
    let d = Setup::DEFAULT;
    let first = d.preset.first_trigger_step();
    format!(
        "vlac-episode: one simulated episode through the VLA-Corrector monitor, one line per step.

Usage: vlac-episode [--preset NAME] [--disturb START:END] [--seed N] [--steps N]

  --preset NAME        the detector preset (docs/design.md section 3): reference_eval, the default,
                       whose thresholds never drop under 0.25 and which smooths the score; or paper,
                       with neither, which on this world also fires on the noise alone
  --disturb START:END  the actions of steps START to END - 1 move the world in a way the predictor
                       does not know; integers with {first} <= START < END <= steps, since no Interrupt
                       can fire during the detector's warm-up before step {first} (default {start}:{end};
                       in an episode shorter than {end} steps, its last {len} steps, from step {first} on)
  --seed N             the seed of the world and its noise, 0 to 2^64 - 1 (default {seed})
  --steps N            the episode length, 1 to {MAX_STEPS} (default {steps})
  -h, --help           this text

A value follows its flag as the next argument or after '=' (--seed=3).
",
        start = d.disturbance.start,
        end = d.disturbance.end,
        len = d.disturbance.len(),
        seed = d.seed,
        steps = d.steps,
    )
}

/// A flag that takes a value.
#[derive(Clone, Copy)]
enum Flag {
    /// `--preset NAME`.
    Preset,
    /// `--disturb START:END`.
    Disturb,
    /// `--seed N`.
    Seed,
    /// `--steps N`.
    Steps,
}

impl Flag {
    /// The flag named `name`, if there is one.
    fn named(name: &str) -> Option<Self> {
        match name {
            "--preset" => Some(Self::Preset),
            "--disturb" => Some(Self::Disturb),
            "--seed" => Some(Self::Seed),
            "--steps" => Some(Self::Steps),
            _ => None,
        }
    }
}

/// The flags given so far; `None` keeps the default.
#[derive(Default)]
struct Given {
    /// `--preset`.
    preset: Option<Preset>,
    /// `--disturb`.
    disturbance: Option<Range<usize>>,
    /// `--seed`.
    seed: Option<u64>,
    /// `--steps`.
    steps: Option<usize>,
}

/// Parses the arguments after the program name.
///
/// # Errors
/// An unknown flag, a missing or malformed value, or a disturbance that does not fit the episode.
pub fn parse(args: impl IntoIterator<Item = OsString>) -> Result<Command, ArgError> {
    let mut given = Given::default();
    let mut args = args.into_iter();
    while let Some(arg) = args.next() {
        let arg =
            arg.into_string().map_err(|arg| ArgError(format!("argument \"{}\" is not valid UTF-8", arg.display())))?;
        let (name, inline) = match arg.split_once('=') {
            Some((name, value)) if name.starts_with("--") => (name, Some(value.to_owned())),
            _ => (arg.as_str(), None),
        };
        if name == "-h" || name == "--help" {
            return Ok(Command::Help);
        }
        let flag = Flag::named(name).ok_or_else(|| ArgError(format!("unknown argument {name:?}")))?;
        let value = match inline {
            Some(value) => value,
            None => next_value(&mut args, name)?,
        };
        given.set(flag, &value)?;
    }
    given.into_setup().map(Command::Run)
}

/// The argument after flag `name`.
fn next_value(args: &mut impl Iterator<Item = OsString>, name: &str) -> Result<String, ArgError> {
    let value = args.next().ok_or_else(|| ArgError(format!("{name} needs a value")))?;
    value.into_string().map_err(|value| ArgError(format!("{name} \"{}\": not valid UTF-8", value.display())))
}

impl Given {
    /// Records `value` for `flag`.
    fn set(&mut self, flag: Flag, value: &str) -> Result<(), ArgError> {
        match flag {
            Flag::Preset => self.preset = Some(preset(value)?),
            Flag::Disturb => self.disturbance = Some(disturbance(value)?),
            Flag::Seed => self.seed = Some(number("--seed", value)?),
            Flag::Steps => self.steps = Some(steps(value)?),
        }
        Ok(())
    }

    /// The setup, with the defaults for what was not given, once the disturbance fits the episode.
    fn into_setup(self) -> Result<Setup, ArgError> {
        let d = Setup::DEFAULT;
        let preset = self.preset.unwrap_or(d.preset);
        let steps = self.steps.unwrap_or(d.steps);
        let disturbance = match self.disturbance {
            Some(given) => given,
            None => default_disturbance(steps, preset.first_trigger_step())?,
        };
        let setup = Setup { preset, disturbance, seed: self.seed.unwrap_or(d.seed), steps };
        check_fit(&setup)?;
        Ok(setup)
    }
}

/// `--preset NAME`.
fn preset(value: &str) -> Result<Preset, ArgError> {
    match value {
        "paper" => Ok(Preset::Paper),
        "reference_eval" => Ok(Preset::ReferenceEval),
        _ => Err(ArgError(format!("--preset {value:?}: unknown preset (paper or reference_eval)"))),
    }
}

/// `--disturb START:END`, with `START < END`.
fn disturbance(value: &str) -> Result<Range<usize>, ArgError> {
    let (start, end) = value
        .split_once(':')
        .ok_or_else(|| ArgError(format!("--disturb {value:?}: expected START:END, like 60:75")))?;
    let bound = |what: &str, s: &str| {
        s.parse::<usize>().map_err(|_| ArgError(format!("--disturb {value}: {what} {s:?} is not a step number")))
    };
    let (start, end) = (bound("START", start)?, bound("END", end)?);
    if start >= end {
        return Err(ArgError(format!(
            "--disturb {value}: START ({start}) must come before END ({end}); the disturbance runs on steps START to END - 1"
        )));
    }
    Ok(start..end)
}

/// `--steps N`, from 1 to [`MAX_STEPS`].
fn steps(value: &str) -> Result<usize, ArgError> {
    let steps: usize = number("--steps", value)?;
    if (1..=MAX_STEPS).contains(&steps) {
        Ok(steps)
    } else {
        Err(ArgError(format!("--steps {steps}: the episode length must be 1 to {MAX_STEPS}")))
    }
}

/// The unsigned integer `value` of flag `name`.
fn number<T: std::str::FromStr>(name: &str, value: &str) -> Result<T, ArgError> {
    value.parse().map_err(|_| ArgError(format!("{name} {value:?}: expected a non-negative integer")))
}

/// The disturbance when `--disturb` is not given: the default one when it fits an episode of `steps`,
/// else as many of its steps as fit at the end of the episode, none before `first` (the first step an
/// Interrupt can fire at).
///
/// # Errors
/// The episode ends before step `first`: no disturbance could be detected.
fn default_disturbance(steps: usize, first: usize) -> Result<Range<usize>, ArgError> {
    let default = Setup::DEFAULT.disturbance;
    if default.end <= steps {
        return Ok(default);
    }
    if steps <= first {
        return Err(ArgError(format!(
            "--steps {steps}: the episode ends before the detector's warm-up does (no Interrupt can fire before step {first}), so no disturbance can be detected; give --steps {} or more",
            first + 1
        )));
    }
    Ok(steps.saturating_sub(default.len()).max(first)..steps)
}

/// The disturbance starts after the warm-up and ends inside the episode.
fn check_fit(setup: &Setup) -> Result<(), ArgError> {
    let Range { start, end } = setup.disturbance;
    let first = setup.preset.first_trigger_step();
    if end > setup.steps {
        return Err(ArgError(format!(
            "--disturb {start}:{end}: END ({end}) is past the end of the episode ({} steps; see --steps)",
            setup.steps
        )));
    }
    if start < first {
        return Err(ArgError(format!(
            "--disturb {start}:{end}: START ({start}) must be at least {first}: the detector warms up on the first scores and cannot fire before step {first}"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parses `line`, split at spaces.
    fn parse_line(line: &str) -> Result<Command, ArgError> {
        parse(line.split_whitespace().map(OsString::from))
    }

    /// The message of a rejected `line`.
    fn error(line: &str) -> String {
        parse_line(line).expect_err(line).0
    }

    /// No flags: the default episode.
    #[test]
    fn no_arguments_run_the_default_episode() {
        assert_eq!(parse_line(""), Ok(Command::Run(Setup::DEFAULT)));
    }

    /// Every flag, as `--flag value` and as `--flag=value`.
    #[test]
    fn every_flag_is_read_in_both_spellings() {
        let expected = Setup { preset: Preset::Paper, disturbance: 30..40, seed: 3, steps: 50 };
        assert_eq!(
            parse_line("--preset paper --disturb 30:40 --seed 3 --steps 50"),
            Ok(Command::Run(expected.clone()))
        );
        assert_eq!(parse_line("--steps=50 --seed=3 --disturb=30:40 --preset=paper"), Ok(Command::Run(expected)));
    }

    /// `-h` and `--help` ask for the usage text, whatever follows them.
    #[test]
    fn help_stops_the_parsing() {
        assert_eq!(parse_line("--seed 1 -h --bogus"), Ok(Command::Help));
        assert_eq!(parse_line("--help"), Ok(Command::Help));
        assert!(usage().contains("--disturb START:END"));
    }

    /// `--disturb 90:10` (the case that once disturbed nothing, silently) names START and END.
    #[test]
    fn a_reversed_disturbance_is_rejected_naming_the_problem() {
        let message = error("--disturb 90:10");
        assert!(message.contains("START (90) must come before END (10)"), "{message}");
        assert!(error("--disturb 60:60").contains("START (60) must come before END (60)"));
    }

    /// The disturbance ends inside the episode and starts after the warm-up.
    #[test]
    fn the_default_disturbance_fits_a_short_episode() {
        let setup = |line: &str| match parse_line(line) {
            Ok(Command::Run(setup)) => setup,
            other => panic!("{line}: {other:?}"),
        };
        assert_eq!(setup("--steps 75").disturbance, 60..75);
        assert_eq!(setup("--steps 70").disturbance, 55..70);
        // Never before the warm-up ends (step 17 for the default preset, reference_eval).
        assert_eq!(setup("--steps 20").disturbance, 17..20);
        assert_eq!(setup("--steps 18").disturbance, 17..18);
        for steps in [1, 16, 17] {
            let message = error(&format!("--steps {steps}"));
            assert!(
                message.contains(&format!("--steps {steps}: the episode ends before the detector's warm-up")),
                "{message}"
            );
            assert!(message.contains("give --steps 18 or more"), "{message}");
        }
    }

    #[test]
    fn a_disturbance_must_fit_the_episode() {
        assert!(error("--disturb 60:121").contains("END (121) is past the end of the episode (120 steps"));
        assert!(
            error("--steps 70 --disturb 60:75")
                .contains("--disturb 60:75: END (75) is past the end of the episode (70 steps")
        );
        assert!(error("--disturb 10:30").contains("START (10) must be at least 17"));
        assert!(parse_line("--disturb 17:120").is_ok());
    }

    /// Values that are not what their flag takes.
    #[test]
    fn malformed_values_are_rejected() {
        assert!(error("--disturb 60").contains("expected START:END"));
        assert!(error("--disturb 60:x").contains("END \"x\" is not a step number"));
        assert!(error("--disturb -1:10").contains("START \"-1\" is not a step number"));
        assert!(error("--seed -3").contains("--seed \"-3\": expected a non-negative integer"));
        assert!(error("--steps 0").contains("must be 1 to 100000"));
        assert!(error("--steps 100001").contains("must be 1 to 100000"));
        assert!(error("--preset fast").contains("unknown preset (paper or reference_eval)"));
    }

    /// Flags that do not exist, positional arguments, and a flag without its value.
    #[test]
    fn unknown_flags_and_missing_values_are_rejected() {
        assert_eq!(error("--disturbance 60:75"), "unknown argument \"--disturbance\"");
        assert_eq!(error("60:75"), "unknown argument \"60:75\"");
        assert_eq!(error("--seed"), "--seed needs a value");
    }
}
