//! Latents and executed actions paired by stamp, through the core monitor, into reports.
//!
//! Pairing rules (every rejected or dropped message is counted in [`Counters`] and logged):
//!
//! * A step is the pair (`LatentFrame`, `ExecutedAction`) with **equal** `header.stamp`. The step
//!   runs as soon as its second message arrives, in either order.
//! * Steps run in strictly increasing stamp order. A message whose stamp is not after the last step's
//!   is **late** and dropped (this also catches stamps going backwards and replays of old steps).
//! * A second message with the stamp of one still pending on the same input is a **duplicate** and
//!   dropped; the first one is kept.
//! * When a step runs, pending messages with older stamps can no longer run (that would go back in
//!   time): they are dropped as **unpaired** (their partner is missing).
//! * At most `max_pending` messages wait per input; beyond that the oldest is dropped (**overflow**),
//!   unless a horizon is set and the newest pending one lies beyond it: then that one goes
//!   (**`evicted_ahead`**).
//! * With a horizon `max_ahead` ([`Engine::with_max_ahead`]; the node's default is 10 s), a pending
//!   message whose stamp is more than `max_ahead` after the newest step's is evicted when that step
//!   runs (**`evicted_ahead`**): a stamp from the future cannot wait for a partner forever. Without
//!   one (`off`, and recordings made before it existed) such a message waits until a later step
//!   passes it or a reset drops it.
//! * A latent whose `tokens`/`dim` differ from the monitor's, whose `data` length is not
//!   `tokens * dim`, an action of the wrong length, a NaN or infinity in either, or a stamp with
//!   `nanosec >= 1e9` is **invalid** and dropped at once; its partner, if it comes, ends unpaired.
//! * A step the monitor refuses (a failing predictor) changes nothing and is counted.
//! * An [`EpisodeReset`] with stamp `S` starts a new episode ([`Engine::reset`]): the monitor is
//!   reset (the next step is step 0, in warm-up), pending messages older than `S` are dropped
//!   (`reset_dropped`), those at or after `S` stay (all are dropped when `S` is not after the last
//!   step: the clock restarted), and from then on a message is late when its
//!   stamp is before `S` or not after the new episode's last step. Stamps may therefore restart
//!   with a new episode.
//!
//! Every input message ends in exactly one verdict, so that at any moment `latents + actions =
//! accounted + pending` ([`Counters::accounted`], [`Engine::pending`]). Messages that never reached the engine because DDS dropped them (a
//! reader's or writer's `KeepLast` history overwritten by a flood, a best-effort sample lost) are
//! counted by the node from the gaps in each writer's sequence numbers (`dds_lost_*`).

use std::collections::BTreeMap;
use std::fmt;

use serde::Serialize;
use tracing::{debug, info, warn};
use vla_corrector_core::{
    CorrectorError, CorrectorPredictor, DetectorConfig, Event, LagDims, LoadedCorrector, Monitor, Predictor, Report,
    Score, State, StepError, Undefined,
};

use crate::msg::{EpisodeReset, ExecutedAction, Header, InterruptEvent, LatentFrame, StepReport, Time};

/// The detector window capacity: the largest `window` a configuration may ask for.
pub const WINDOW_CAPACITY: usize = 256;

/// An input topic of the node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Input {
    /// `LatentFrame`.
    Latent,
    /// `ExecutedAction`.
    Action,
    /// `EpisodeReset`.
    Reset,
}

/// The dynamics model behind the monitor.
#[derive(Debug)]
pub enum Model {
    /// A trained corrector (`config.json` + `model.safetensors`).
    Corrector(Box<CorrectorPredictor<LoadedCorrector, Vec<f32>>>),
    /// `dZ_hat[i] = gain * a[i mod A]`: the toy world of [`crate::sim`] (and of tests).
    ActionTiled {
        /// The response of the latent to the action.
        gain: f32,
    },
}

impl Model {
    /// The corrector in `dir`, with a workspace for `tokens` tokens.
    ///
    /// # Errors
    /// The corrector does not load, or its workspace size overflows.
    pub fn load_corrector(dir: &std::path::Path, tokens: usize) -> Result<Self, String> {
        let loaded = LoadedCorrector::from_dir(dir).map_err(|e| format!("corrector {}: {e}", dir.display()))?;
        let corrector = vla_corrector_core::Corrector::new(loaded);
        let len = corrector.workspace_len(tokens).ok_or("corrector workspace size overflows")?;
        Ok(Self::Corrector(Box::new(CorrectorPredictor::new(corrector, vec![0.0; len]))))
    }

    /// The corrector's `(token_dim, action_dim, k_step)`, if this is one.
    #[must_use]
    pub fn corrector_dims(&self) -> Option<(usize, usize, usize)> {
        match self {
            Self::Corrector(c) => {
                let cfg = c.corrector().config();
                Some((cfg.token_dim(), cfg.action_dim(), cfg.k_step()))
            }
            Self::ActionTiled { .. } => None,
        }
    }
}

impl Predictor for Model {
    type Error = CorrectorError;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        match self {
            Self::Corrector(c) => c.predict(z, a, out),
            Self::ActionTiled { gain } => {
                if !a.is_empty() {
                    for (i, o) in out.iter_mut().enumerate() {
                        *o = *gain * a[i % a.len()];
                    }
                }
                Ok(())
            }
        }
    }
}

/// Why an input message was dropped.
#[derive(Debug, Clone, PartialEq)]
pub enum Rejected {
    /// The stamp is not after the last step's.
    Late {
        /// The message's stamp.
        stamp: Time,
        /// The last step's stamp.
        last: Time,
    },
    /// The stamp is before the start of the current episode (an [`EpisodeReset`]'s stamp).
    BeforeEpisode {
        /// The message's stamp.
        stamp: Time,
        /// The episode's first stamp.
        start: Time,
    },
    /// A message with this stamp is already pending on the same input.
    Duplicate(Time),
    /// Wrong dimensions or length, non-finite values, a bad stamp.
    Invalid(String),
    /// The monitor refused the step (it is unchanged).
    Step(String),
}

impl fmt::Display for Rejected {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Late { stamp, last } => write!(f, "late: stamp {stamp} is not after the last step's {last}"),
            Self::BeforeEpisode { stamp, start } => {
                write!(f, "late: stamp {stamp} is before the episode's start {start}")
            }
            Self::Duplicate(s) => write!(f, "duplicate: stamp {s} is already pending"),
            Self::Invalid(e) => write!(f, "invalid: {e}"),
            Self::Step(e) => write!(f, "monitor refused the step: {e}"),
        }
    }
}

impl std::error::Error for Rejected {}

/// What happened to every input so far.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    /// Latents received.
    pub latents: u64,
    /// Actions received.
    pub actions: u64,
    /// Steps run (reports produced).
    pub steps: u64,
    /// Interrupts fired.
    pub interrupts: u64,
    /// Late messages dropped.
    pub late: u64,
    /// Duplicates dropped.
    pub duplicate: u64,
    /// Invalid messages dropped.
    pub invalid: u64,
    /// Steps the monitor refused.
    pub step_errors: u64,
    /// Latents dropped because their action never came.
    pub unpaired_latents: u64,
    /// Actions dropped because their latent never came.
    pub unpaired_actions: u64,
    /// Messages dropped because too many were pending.
    pub overflow: u64,
    /// Pending messages evicted because their stamp was more than `max_ahead` after the newest
    /// step's.
    pub evicted_ahead: u64,
    /// Latent samples that did not decode ([`crate::cdr`]'s rules; counted by the node or the replay).
    pub undecodable_latents: u64,
    /// Action samples that did not decode.
    pub undecodable_actions: u64,
    /// Reset samples that did not decode.
    pub undecodable_resets: u64,
    /// Episode resets applied.
    pub resets: u64,
    /// Resets dropped as invalid (a bad stamp).
    pub invalid_resets: u64,
    /// Pending messages dropped by a reset (older than the new episode's start).
    pub reset_dropped: u64,
    /// Latents DDS dropped before the node took them (gaps in the writers' sequence numbers).
    pub dds_lost_latents: u64,
    /// Actions DDS dropped before the node took them.
    pub dds_lost_actions: u64,
    /// Resets DDS dropped before the node took them.
    pub dds_lost_resets: u64,
}

impl Counters {
    /// Input messages with a verdict other than pending: `2 * (steps + step_errors) + late +
    /// duplicate + invalid + unpaired_latents + unpaired_actions + overflow + evicted_ahead +
    /// reset_dropped`. Plus
    /// [`Engine::pending`] this is always `latents + actions`.
    #[must_use]
    pub const fn accounted(&self) -> u64 {
        2 * (self.steps + self.step_errors)
            + self.late
            + self.duplicate
            + self.invalid
            + self.unpaired_latents
            + self.unpaired_actions
            + self.overflow
            + self.evicted_ahead
            + self.reset_dropped
    }
}

impl fmt::Display for Counters {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "latents {} actions {} steps {} interrupts {} | late {} duplicate {} invalid {} step_errors {} \
             unpaired_latents {} unpaired_actions {} overflow {} evicted_ahead {} | undecodable latents {} actions {} resets {} | resets {} invalid_resets {} reset_dropped {} | \
             dds_lost latents {} actions {} resets {}",
            self.latents,
            self.actions,
            self.steps,
            self.interrupts,
            self.late,
            self.duplicate,
            self.invalid,
            self.step_errors,
            self.unpaired_latents,
            self.unpaired_actions,
            self.overflow,
            self.evicted_ahead,
            self.undecodable_latents,
            self.undecodable_actions,
            self.undecodable_resets,
            self.resets,
            self.invalid_resets,
            self.reset_dropped,
            self.dds_lost_latents,
            self.dds_lost_actions,
            self.dds_lost_resets
        )
    }
}

/// The outputs of one step.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutput {
    /// Always one report.
    pub report: StepReport,
    /// On an Interrupt, the guidance payload.
    pub interrupt: Option<InterruptEvent>,
}

/// Why an [`Engine`] could not be built.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EngineError(pub String);

impl fmt::Display for EngineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for EngineError {}

/// The monitor behind the pairing rules of this module.
#[derive(Debug)]
pub struct Engine {
    monitor: Monitor<Model, Vec<f32>, WINDOW_CAPACITY>,
    latents: BTreeMap<Time, LatentFrame>,
    actions: BTreeMap<Time, ExecutedAction>,
    last: Option<Time>,
    start: Option<Time>,
    max_pending: usize,
    max_ahead_ns: Option<i64>,
    counters: Counters,
}

impl Engine {
    /// An engine for `dims` with the detector `config`, the model, and at most `max_pending`
    /// messages waiting per input (at least 1).
    ///
    /// # Errors
    /// An invalid detector configuration, or a corrector that does not fit `dims`.
    pub fn new(dims: LagDims, config: DetectorConfig, model: Model, max_pending: usize) -> Result<Self, EngineError> {
        if let Some((token_dim, action_dim, _)) = model.corrector_dims()
            && (token_dim, action_dim) != (dims.dim(), dims.action())
        {
            return Err(EngineError(format!(
                "the corrector has token_dim {token_dim} and action_dim {action_dim}, the monitor dim {} and action {}",
                dims.dim(),
                dims.action()
            )));
        }
        let storage = vec![0.0; dims.monitor_storage_len()];
        let monitor = Monitor::new(dims, config, model, storage).map_err(|e| EngineError(e.to_string()))?;
        Ok(Self {
            monitor,
            latents: BTreeMap::new(),
            actions: BTreeMap::new(),
            last: None,
            start: None,
            max_pending: max_pending.max(1),
            max_ahead_ns: None,
            counters: Counters::default(),
        })
    }

    /// The engine with a horizon: pending messages more than `seconds` after the newest step's stamp
    /// are evicted (see the module documentation); `None` keeps them.
    ///
    /// # Errors
    /// `seconds` is not a positive finite number of at most `9.2e9` (what `i64` nanoseconds hold).
    pub fn with_max_ahead(mut self, seconds: Option<f64>) -> Result<Self, EngineError> {
        self.max_ahead_ns = match seconds {
            None => None,
            Some(s) if s.is_finite() && s > 0.0 && s <= 9.2e9 =>
            {
                #[allow(clippy::cast_possible_truncation)]
                Some((s * 1e9).round() as i64)
            }
            Some(s) => return Err(EngineError(format!("max_ahead {s} is not a positive number of seconds"))),
        };
        Ok(self)
    }

    /// The first stamp beyond the horizon of the newest step, if there are both.
    fn beyond(&self) -> Option<Time> {
        let last = self.last?.as_nanos()?;
        Time::from_nanos(last.checked_add(self.max_ahead_ns?)?.checked_add(1)?)
    }

    /// The counters.
    #[must_use]
    pub const fn counters(&self) -> &Counters {
        &self.counters
    }

    /// Counts a sample of `input` that did not decode.
    pub const fn count_undecodable(&mut self, input: Input) {
        match input {
            Input::Latent => self.counters.undecodable_latents += 1,
            Input::Action => self.counters.undecodable_actions += 1,
            Input::Reset => self.counters.undecodable_resets += 1,
        }
    }

    /// Counts `n` messages of `input` that DDS dropped before the node took them.
    pub const fn count_dds_lost(&mut self, input: Input, n: u64) {
        match input {
            Input::Latent => self.counters.dds_lost_latents += n,
            Input::Action => self.counters.dds_lost_actions += n,
            Input::Reset => self.counters.dds_lost_resets += n,
        }
    }

    /// Messages waiting for their partner: `(latents, actions)`.
    #[must_use]
    pub fn pending(&self) -> (usize, usize) {
        (self.latents.len(), self.actions.len())
    }

    /// A new episode starts at `reset.header.stamp` (see the module documentation).
    ///
    /// # Errors
    /// The stamp is invalid (`nanosec >= 1e9`): nothing changes, the reset is counted invalid.
    pub fn reset(&mut self, reset: &EpisodeReset) -> Result<(), Rejected> {
        let start = reset.header.stamp;
        if start.nanosec >= 1_000_000_000 {
            let e = Rejected::Invalid(format!("reset stamp nanosec {} is not below 1e9", start.nanosec));
            self.counters.invalid_resets += 1;
            warn!(counters = %self.counters, "reset dropped: {e}");
            return Err(e);
        }
        self.monitor.reset();
        // A start not after the last step is a clock that restarted: everything pending is old.
        let from =
            if self.last.is_some_and(|last| start <= last) { Time { sec: i32::MAX, nanosec: u32::MAX } } else { start };
        let keep_l = self.latents.split_off(&from);
        let keep_a = self.actions.split_off(&from);
        let dropped =
            std::mem::replace(&mut self.latents, keep_l).len() + std::mem::replace(&mut self.actions, keep_a).len();
        self.counters.reset_dropped += dropped as u64;
        self.counters.resets += 1;
        self.last = None;
        self.start = Some(start);
        info!(%start, episode = %reset.header.frame_id, dropped, "episode reset");
        Ok(())
    }

    /// The monitor's dimensions.
    #[must_use]
    pub const fn dims(&self) -> LagDims {
        self.monitor.dims()
    }

    /// The detector configuration.
    #[must_use]
    pub const fn detector_config(&self) -> &DetectorConfig {
        self.monitor.detector().config()
    }

    /// A latent arrived: runs the step if its action is here.
    ///
    /// # Errors
    /// The latent was dropped (counted), or the monitor refused the step.
    pub fn on_latent(&mut self, m: LatentFrame) -> Result<Option<StepOutput>, Rejected> {
        self.counters.latents += 1;
        let stamp = m.header.stamp;
        let checked = self.admit(stamp, self.latents.contains_key(&stamp)).and_then(|()| self.check_latent(&m));
        let result = checked.and_then(|()| {
            if let Some(a) = self.actions.remove(&stamp) {
                self.run(&m, &a).map(Some)
            } else {
                let beyond = self.beyond();
                insert_bounded(&mut self.latents, stamp, m, self.max_pending, beyond, &mut self.counters);
                Ok(None)
            }
        });
        self.count(result)
    }

    /// An executed action arrived: runs the step if its latent is here.
    ///
    /// # Errors
    /// The action was dropped (counted), or the monitor refused the step.
    pub fn on_action(&mut self, a: ExecutedAction) -> Result<Option<StepOutput>, Rejected> {
        self.counters.actions += 1;
        let stamp = a.header.stamp;
        let checked = self.admit(stamp, self.actions.contains_key(&stamp)).and_then(|()| self.check_action(&a));
        let result = checked.and_then(|()| {
            if let Some(m) = self.latents.remove(&stamp) {
                self.run(&m, &a).map(Some)
            } else {
                let beyond = self.beyond();
                insert_bounded(&mut self.actions, stamp, a, self.max_pending, beyond, &mut self.counters);
                Ok(None)
            }
        });
        self.count(result)
    }

    fn count(&mut self, result: Result<Option<StepOutput>, Rejected>) -> Result<Option<StepOutput>, Rejected> {
        if let Err(e) = &result {
            match e {
                Rejected::Late { .. } | Rejected::BeforeEpisode { .. } => self.counters.late += 1,
                Rejected::Duplicate(_) => self.counters.duplicate += 1,
                Rejected::Invalid(_) => self.counters.invalid += 1,
                Rejected::Step(_) => self.counters.step_errors += 1,
            }
            warn!(counters = %self.counters, "input dropped: {e}");
        }
        result
    }

    fn admit(&self, stamp: Time, pending_same_side: bool) -> Result<(), Rejected> {
        if stamp.nanosec >= 1_000_000_000 {
            return Err(Rejected::Invalid(format!("stamp nanosec {} is not below 1e9", stamp.nanosec)));
        }
        if let Some(last) = self.last
            && stamp <= last
        {
            return Err(Rejected::Late { stamp, last });
        }
        if let Some(start) = self.start
            && stamp < start
        {
            return Err(Rejected::BeforeEpisode { stamp, start });
        }
        if pending_same_side {
            return Err(Rejected::Duplicate(stamp));
        }
        Ok(())
    }

    fn check_latent(&self, m: &LatentFrame) -> Result<(), Rejected> {
        let dims = self.monitor.dims();
        let (tokens, dim) = (m.tokens as usize, m.dim as usize);
        if (tokens, dim) != (dims.tokens(), dims.dim()) {
            return Err(Rejected::Invalid(format!(
                "latent {} has tokens x dim = {tokens} x {dim}, the monitor expects {} x {}",
                m.header.stamp,
                dims.tokens(),
                dims.dim()
            )));
        }
        if m.data.len() != dims.latent_len() {
            return Err(Rejected::Invalid(format!(
                "latent {} has {} values, tokens x dim = {}",
                m.header.stamp,
                m.data.len(),
                dims.latent_len()
            )));
        }
        finite("latent", m.header.stamp, &m.data)
    }

    fn check_action(&self, a: &ExecutedAction) -> Result<(), Rejected> {
        let n = self.monitor.dims().action();
        if a.data.len() != n {
            return Err(Rejected::Invalid(format!(
                "action {} has {} values, the monitor expects {n}",
                a.header.stamp,
                a.data.len()
            )));
        }
        finite("action", a.header.stamp, &a.data)
    }

    fn run(&mut self, m: &LatentFrame, a: &ExecutedAction) -> Result<StepOutput, Rejected> {
        let stamp = m.header.stamp;
        let step = self.monitor.steps();
        let report = self.monitor.step(&m.data, &a.data).map_err(|e| Rejected::Step(describe(&e)))?;
        self.last = Some(stamp);
        // Older pending messages can no longer pair: their partners are missing.
        let keep_l = self.latents.split_off(&stamp);
        let keep_a = self.actions.split_off(&stamp);
        let (old_l, old_a) =
            (std::mem::replace(&mut self.latents, keep_l), std::mem::replace(&mut self.actions, keep_a));
        if !old_l.is_empty() || !old_a.is_empty() {
            self.counters.unpaired_latents += old_l.len() as u64;
            self.counters.unpaired_actions += old_a.len() as u64;
            warn!(latents = old_l.len(), actions = old_a.len(), before = %stamp, "unpaired inputs dropped");
        }
        if let Some(beyond) = self.beyond() {
            let (far_l, far_a) = (self.latents.split_off(&beyond), self.actions.split_off(&beyond));
            if !far_l.is_empty() || !far_a.is_empty() {
                self.counters.evicted_ahead += (far_l.len() + far_a.len()) as u64;
                warn!(latents = far_l.len(), actions = far_a.len(), from = %beyond, "pending inputs evicted: too far ahead of the newest step");
            }
        }
        self.counters.steps += 1;
        let header = Header { stamp, frame_id: m.header.frame_id.clone() };
        let interrupt = (report.event == Event::Interrupt).then(|| self.interrupt(&header, step)).flatten();
        if interrupt.is_some() {
            self.counters.interrupts += 1;
        }
        debug!(step, %stamp, ?report.event, "step");
        Ok(StepOutput { report: report_msg(header, step, &report), interrupt })
    }

    fn interrupt(&self, header: &Header, step: u64) -> Option<InterruptEvent> {
        let g = self.monitor.guidance()?;
        let dims = self.monitor.dims();
        Some(InterruptEvent {
            header: header.clone(),
            step,
            tokens: u32::try_from(dims.tokens()).ok()?,
            dim: u32::try_from(dims.dim()).ok()?,
            target: g.target.to_vec(),
            latent: g.latent.to_vec(),
        })
    }
}

fn describe(e: &StepError<CorrectorError>) -> String {
    e.to_string()
}

fn finite(what: &str, stamp: Time, values: &[f32]) -> Result<(), Rejected> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(Rejected::Invalid(format!("{what} {stamp}: value {i} is {}", values[i]))),
        None => Ok(()),
    }
}

/// Inserts a pending message; over `max`, drops the newest if it is at or after `beyond`
/// (`evicted_ahead`), else the oldest (`overflow`).
fn insert_bounded<T>(
    map: &mut BTreeMap<Time, T>,
    stamp: Time,
    value: T,
    max: usize,
    beyond: Option<Time>,
    counters: &mut Counters,
) {
    map.insert(stamp, value);
    while map.len() > max {
        let far = beyond.is_some_and(|b| map.last_key_value().is_some_and(|(t, _)| *t >= b));
        if far {
            map.pop_last();
            counters.evicted_ahead += 1;
        } else {
            map.pop_first();
            counters.overflow += 1;
        }
    }
}

/// The message form of a core report.
#[must_use]
pub fn report_msg(header: Header, step: u64, r: &Report) -> StepReport {
    let (score, score_status) = match r.score {
        Score::Defined(v) => (v, StepReport::SCORE_DEFINED),
        Score::Undefined(u) => (
            f64::NAN,
            match u {
                Undefined::BeforeLag => StepReport::SCORE_BEFORE_LAG,
                Undefined::ZeroNorm => StepReport::SCORE_ZERO_NORM,
                Undefined::NotFinite => StepReport::SCORE_NOT_FINITE,
                Undefined::External => StepReport::SCORE_EXTERNAL,
                Undefined::Still => StepReport::SCORE_STILL,
            },
        ),
    };
    StepReport {
        header,
        score,
        smoothed: r.smoothed.unwrap_or(f64::NAN),
        t_on: r.t_on,
        t_off: r.t_off,
        counter: r.counter,
        state: match r.state {
            State::Warmup => StepReport::STATE_WARMUP,
            State::Normal => StepReport::STATE_NORMAL,
            State::Alert => StepReport::STATE_ALERT,
        },
        event: match r.event {
            Event::None => StepReport::EVENT_NONE,
            Event::Interrupt => StepReport::EVENT_INTERRUPT,
            Event::Recovered => StepReport::EVENT_RECOVERED,
        },
        step,
        score_status,
    }
}
