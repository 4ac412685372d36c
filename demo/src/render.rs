//! The printed episode: a legend, a header, one aligned line per step, and a summary.

use std::io::{self, Write};
use std::ops::Range;

use vla_corrector_core::{CounterRule, DetectorConfig, Event, State};

use crate::episode::{ACTION, DETECTION_LAG, DIM, Episode, K, Row, Setup, Summary, TOKENS};

/// Bar characters per unit of `e_t`.
const BAR_SCALE: f64 = 20.0;
/// The largest `e_t` the bar draws; a larger one ends in `>`.
const BAR_MAX: f64 = 1.5;
/// Characters of the bar column.
#[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "1.5 * 20 = 30 exactly")]
const BAR_WIDTH: usize = (BAR_MAX * BAR_SCALE) as usize + 1;
/// The indent of a legend or summary line that continues the one above.
const MORE: &str = "               ";

/// Writes the whole episode to `out`.
///
/// # Errors
/// The first write that failed (for example [`io::ErrorKind::BrokenPipe`] when the reader left).
pub fn write_episode(out: &mut impl Write, episode: &Episode) -> io::Result<()> {
    write_legend(out, &episode.setup)?;
    writeln!(out, "   t dist  E_t    e_t    T_on   T_off   c  state   {:<BAR_WIDTH$} event", "e_t bar")?;
    for row in &episode.rows {
        writeln!(out, "{}", line(row).trim_end())?;
    }
    write_summary(out, &episode.setup, &episode.summary())
}

/// What the episode is and what each column means.
fn write_legend(out: &mut impl Write, setup: &Setup) -> io::Result<()> {
    let config = setup.preset.config();
    let (start, end) = (setup.disturbance.start, setup.disturbance.end);
    let (scored, preset) = (setup.scored(), setup.preset.name());
    writeln!(out, "vlac-episode: one simulated episode through the VLA-Corrector monitor")?;
    writeln!(out, "  setup        preset {preset}, seed {}, {} steps", setup.seed, setup.steps)?;
    writeln!(out, "  world        a {TOKENS}x{DIM} latent Z moves linearly with a {ACTION}-D action, plus noise;")?;
    writeln!(out, "{MORE}the predictor knows how, and predicts the move over the next k = {K} steps")?;
    writeln!(
        out,
        "  disturbance  steps {start}..{end} (dist *): the actions move Z another way, unknown to the predictor;"
    )?;
    writeln!(out, "{MORE}the scores see it on steps {}..={}", scored.start(), scored.end())?;
    writeln!(
        out,
        "  E_t          1 - cos(predicted, actual move of Z over the last k steps): near 0 on track, ~1 lost"
    )?;
    writeln!(out, "  e_t          {}", smoothing(&config))?;
    writeln!(out, "  T_on, T_off  thresholds from the median and MAD of the last {} e_t", config.window)?;
    let comma = if config.jump_trigger.is_some() { "," } else { "" };
    writeln!(out, "  c            {}{comma}", counter(&config))?;
    if let Some(jump) = config.jump_trigger {
        writeln!(out, "{MORE}and so does a jump of e_t by more than {jump} that lands over T_on")?;
    }
    writeln!(
        out,
        "  state        warmup (no Interrupt before step {}), normal, ALERT",
        setup.preset.first_trigger_step()
    )?;
    writeln!(out, "  bar          e_t as #, T_on as | (0 to {BAR_MAX})")?;
    writeln!(out, "  INTERRUPT    drop the rest of the action chunk and replan, guided towards a target of norm |g|;")?;
    writeln!(out, "{MORE}{}", cooldown(&config))?;
    writeln!(out, "  recovered    the ALERT ends: {} steps in a row with e_t under T_off", config.reset_steps)
}

/// The `e_t` line of the legend.
fn smoothing(config: &DetectorConfig) -> String {
    if config.ewma_alpha < 1.0 {
        format!("E_t smoothed: e_t = {} E_t + {} e_(t-1)", config.ewma_alpha, 1.0 - config.ewma_alpha)
    } else {
        "E_t itself (this preset does not smooth)".to_owned()
    }
}

/// The `c` line of the legend: the counter rule and the patience.
fn counter(config: &DetectorConfig) -> String {
    let over =
        if config.trigger_margin > 0.0 { format!("T_on + {}", config.trigger_margin) } else { "T_on".to_owned() };
    let counted = match config.counter_rule {
        CounterRule::Consecutive => format!("steps in a row with e_t over {over}"),
        CounterRule::Hysteresis => format!("steps with e_t over {over}, held above T_off, reset under it"),
    };
    format!("{counted}; {} fire an Interrupt", config.patience)
}

/// What may fire during the cooldown after an Interrupt.
fn cooldown(config: &DetectorConfig) -> String {
    let steps = config.cooldown;
    match config.hard_retrigger {
        Some(hard) => format!(
            "in the {steps} steps after one, only {} steps in a row over T_on + {} fire again",
            hard.steps, hard.margin
        ),
        None => format!("none fires in the {steps} steps after one"),
    }
}

/// One step, with trailing spaces.
fn line(row: &Row) -> String {
    let r = &row.report;
    let event = match (r.event, row.guidance) {
        (Event::Interrupt, Some(g)) => format!("INTERRUPT |g| {g:.2}"),
        (Event::Interrupt, None) => "INTERRUPT".to_owned(),
        (Event::Recovered, _) => "recovered".to_owned(),
        (Event::None, _) => String::new(),
    };
    format!(
        "{:>4}   {}   {} {} {} {} {:>2}  {:<7} {} {event}",
        row.t,
        if row.disturbed { '*' } else { ' ' },
        cell(r.score.value()),
        cell(r.smoothed),
        cell(Some(r.t_on)),
        cell(Some(r.t_off)),
        r.counter,
        state_name(r.state),
        bar(r.smoothed, r.t_on),
    )
}

/// A number in a 6-wide column: `-` when there is none, `inf` when infinite.
fn cell(value: Option<f64>) -> String {
    match value {
        None => format!("{:<6}", "-"),
        Some(v) if v.is_infinite() => format!("{:<6}", "inf"),
        Some(v) => format!("{v:<6.3}"),
    }
}

/// The state as printed: Alert in capitals, to stand out.
const fn state_name(state: State) -> &'static str {
    match state {
        State::Warmup => "warmup",
        State::Normal => "normal",
        State::Alert => "ALERT",
    }
}

/// [`BAR_WIDTH`] characters: `#` up to `e`, `>` at the end when `e` is over [`BAR_MAX`], `|` at `T_on`.
#[expect(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "clamped to 0..=30 first")]
fn bar(e: Option<f64>, t_on: f64) -> String {
    let column = |v: f64| (v.clamp(0.0, BAR_MAX) * BAR_SCALE).round() as usize;
    let mut bar = [' '; BAR_WIDTH];
    if let Some(e) = e {
        bar[..column(e)].fill('#');
        if e > BAR_MAX {
            bar[BAR_WIDTH - 1] = '>';
        }
    }
    if t_on <= BAR_MAX {
        bar[column(t_on)] = '|';
    }
    bar.iter().collect()
}

/// The Interrupts against the disturbance, the detection latency, and the recoveries.
fn write_summary(out: &mut impl Write, setup: &Setup, summary: &Summary) -> io::Result<()> {
    let (explained, Range { start, end }) = (setup.explained(), setup.disturbance.clone());
    let count = summary.interrupts.len();
    writeln!(out, "  summary      {count} Interrupt(s), at steps {}", list(&summary.interrupts))?;
    writeln!(
        out,
        "{MORE}{} caused by the disturbance (steps {}..={}: its scores + {DETECTION_LAG} steps of lag), {} false alarm(s)",
        count - summary.false_alarms,
        explained.start(),
        explained.end(),
        summary.false_alarms
    )?;
    match summary.latency {
        Some(steps) => writeln!(out, "{MORE}the first one {steps} step(s) after the disturbance began (step {start})")?,
        None => writeln!(out, "{MORE}the disturbance was not detected")?,
    }
    write_recoveries(out, &summary.recoveries, end)
}

/// The Recovered events against the step `end` at which the disturbance ended.
fn write_recoveries(out: &mut impl Write, recoveries: &[usize], end: usize) -> io::Result<()> {
    let (before, after): (Vec<usize>, Vec<usize>) = recoveries.iter().partition(|&&t| t < end);
    match after.first() {
        Some(first) => writeln!(
            out,
            "{MORE}recovered at step(s) {}, the first one {} step(s) after the disturbance ended (step {end})",
            list(&after),
            first - end
        )?,
        None => writeln!(out, "{MORE}no recovery after the disturbance ended (step {end})")?,
    }
    if before.is_empty() {
        return Ok(());
    }
    writeln!(
        out,
        "{MORE}and at step(s) {}, before it ended (recovered means only: e_t under T_off long enough)",
        list(&before)
    )
}

/// Step numbers separated by commas, `-` for none.
fn list(items: &[usize]) -> String {
    if items.is_empty() {
        return "-".to_owned();
    }
    items.iter().map(usize::to_string).collect::<Vec<_>>().join(", ")
}
