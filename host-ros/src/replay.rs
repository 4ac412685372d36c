//! A recording through the monitor offline, into a new recording with the replayed reports.
//!
//! The inputs (latents, actions and episode resets) are fed to a fresh [`Engine`] in the recorded order, with the
//! recorded settings ([`RunSettings`], from the metadata record) or other detector settings and
//! corrector. With the recorded settings the reports are the recorded ones, bit for bit
//! ([`ReplayOutcome::identical`]).
//!
//! A recording cut short (a killed node: it ends with its last complete chunk; or the file
//! [`crate::mcap_io::recover`] made of one, marked [`RECOVERED_KEY`]) can end between a
//! step's inputs and its report, or between a report and its interrupt event. Its replay feeds the
//! inputs up to the last recorded report only, says how many inputs after it were left out
//! ([`ReplayOutcome::dropped_inputs`]), and compares the steps whose report was recorded (and an
//! interrupt event cut off after the last report is not expected).

use std::collections::BTreeMap;
use std::fmt::{self, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tracing::info;
use vla_corrector_core::LagDims;

use crate::cdr;
use crate::config::{DetectorSettings, NodeConfig, Record};
use crate::engine::{Counters, Engine, Input, Model};
use crate::mcap_io::{Kind, McapIoError, RECOVERED_KEY, Recorder, Recording, now_ns, read_recording};
use crate::msg::{EpisodeReset, ExecutedAction, InterruptEvent, LatentFrame, StepReport};

/// The dynamics model of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelSpec {
    /// A corrector folder.
    Corrector(PathBuf),
    /// [`Model::ActionTiled`] with this gain.
    ActionTiled(f32),
}

impl ModelSpec {
    /// A corrector's [`corrector_sha256`]; `None` for other models.
    ///
    /// # Errors
    /// A corrector file cannot be read.
    pub fn sha256(&self) -> Result<Option<BTreeMap<String, String>>, ReplayError> {
        match self {
            Self::Corrector(dir) => corrector_sha256(dir).map(Some),
            Self::ActionTiled(_) => Ok(None),
        }
    }
}

/// Everything that decides a run's reports; stored in every recording.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSettings {
    /// `k`.
    pub k: usize,
    /// `L`.
    pub tokens: usize,
    /// `D`.
    pub dim: usize,
    /// `A`.
    pub action: usize,
    /// The detector, every option spelled out.
    pub detector: DetectorSettings,
    /// The model (a corrector folder's path as it was given).
    pub model: ModelSpec,
    /// The SHA-256 (hex) of each of the corrector's files ([`CORRECTOR_FILES`]), as `sha256sum`
    /// prints it: which model made a recording, wherever the folder is now. A replay with the
    /// recorded corrector refuses a folder whose files differ. Absent for other models and in
    /// recordings made before it existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corrector_sha256: Option<BTreeMap<String, String>>,
    /// Pending messages kept per input.
    pub max_pending: usize,
    /// The pending horizon in seconds ([`Engine::with_max_ahead`]); absent in recordings made
    /// before it existed, which therefore replay without one.
    #[serde(default)]
    pub max_ahead: Option<f64>,
}

/// Why settings could not be resolved or a replay failed.
#[derive(Debug)]
pub enum ReplayError {
    /// Bad or missing settings.
    Settings(String),
    /// Reading or writing MCAP.
    Mcap(McapIoError),
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Settings(e) => write!(f, "settings: {e}"),
            Self::Mcap(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for ReplayError {}

impl From<McapIoError> for ReplayError {
    fn from(e: McapIoError) -> Self {
        Self::Mcap(e)
    }
}

impl RunSettings {
    /// The settings of a node configuration; a corrector supplies `k`, `dim` and `action` unless
    /// they are given (and must agree when they are).
    ///
    /// # Errors
    /// Missing dimensions, a corrector that does not load or disagrees.
    pub fn from_node(config: &NodeConfig) -> Result<(Self, Model), ReplayError> {
        let (model, spec) = match &config.corrector {
            Some(dir) => (
                Model::load_corrector(dir, config.tokens).map_err(ReplayError::Settings)?,
                ModelSpec::Corrector(dir.clone()),
            ),
            None => return Err(ReplayError::Settings("corrector: a corrector folder is required".into())),
        };
        let (token_dim, action_dim, k_step) = model.corrector_dims().unwrap_or_default();
        let pick = |name: &str, given: Option<usize>, from: usize| match given {
            Some(v) if v != from && from != 0 => {
                Err(ReplayError::Settings(format!("{name} {v} disagrees with the corrector's {from}")))
            }
            Some(v) => Ok(v),
            None => Ok(from),
        };
        let corrector_sha256 = spec.sha256()?;
        let settings = Self {
            k: config.k.unwrap_or(k_step),
            tokens: config.tokens,
            dim: pick("dim", config.dim, token_dim)?,
            action: pick("action", config.action, action_dim)?,
            detector: DetectorSettings::explicit(&config.detector.resolve()),
            model: spec,
            corrector_sha256,
            max_pending: config.max_pending,
            max_ahead: config.max_ahead.get(),
        };
        Ok((settings, model))
    }

    /// Loads the model these settings name.
    ///
    /// # Errors
    /// The corrector does not load.
    pub fn load_model(&self) -> Result<Model, ReplayError> {
        match &self.model {
            ModelSpec::Corrector(dir) => Model::load_corrector(dir, self.tokens).map_err(ReplayError::Settings),
            ModelSpec::ActionTiled(gain) => Ok(Model::ActionTiled { gain: *gain }),
        }
    }

    /// An engine with these settings and `model`.
    ///
    /// # Errors
    /// Invalid dimensions or detector configuration, a model that does not fit.
    pub fn engine(&self, model: Model) -> Result<Engine, ReplayError> {
        let dims = LagDims::new(self.k, self.tokens, self.dim, self.action)
            .map_err(|e| ReplayError::Settings(format!("{e}")))?;
        Engine::new(dims, self.detector.resolve(), model, self.max_pending)
            .and_then(|e| e.with_max_ahead(self.max_ahead))
            .map_err(|e| ReplayError::Settings(e.0))
    }

    /// The metadata a recording stores (`settings`: these settings as YAML).
    ///
    /// # Errors
    /// Cannot fail for these types; kept so that no path panics.
    pub fn to_info(&self, extra: &[(&str, String)]) -> Result<BTreeMap<String, String>, ReplayError> {
        let yaml = serde_yaml::to_string(self).map_err(|e| ReplayError::Settings(e.to_string()))?;
        let mut info = BTreeMap::new();
        info.insert("settings".to_string(), yaml);
        info.insert("version".to_string(), env!("CARGO_PKG_VERSION").to_string());
        for (k, v) in extra {
            info.insert((*k).to_string(), v.clone());
        }
        Ok(info)
    }

    /// The settings a recording stored.
    ///
    /// # Errors
    /// No or malformed settings.
    pub fn from_info(info: &BTreeMap<String, String>) -> Result<Self, ReplayError> {
        let yaml = info.get("settings").ok_or_else(|| ReplayError::Settings("the recording has no settings".into()))?;
        serde_yaml::from_str(yaml).map_err(|e| ReplayError::Settings(format!("recorded settings: {e}")))
    }
}

/// The files of a corrector folder that decide its predictions.
pub const CORRECTOR_FILES: [&str; 2] = ["config.json", "model.safetensors"];

/// The SHA-256 (lowercase hex) of each of [`CORRECTOR_FILES`] in `dir`.
///
/// # Errors
/// A file cannot be read.
pub fn corrector_sha256(dir: &Path) -> Result<BTreeMap<String, String>, ReplayError> {
    CORRECTOR_FILES
        .iter()
        .map(|name| {
            let path = dir.join(name);
            let bytes = std::fs::read(&path)
                .map_err(|e| ReplayError::Settings(format!("corrector {}: {e}", path.display())))?;
            let hex = Sha256::digest(&bytes).iter().fold(String::with_capacity(64), |mut s, b| {
                let _ = write!(s, "{b:02x}");
                s
            });
            Ok(((*name).to_string(), hex))
        })
        .collect()
}

/// What to change for a replay.
#[derive(Clone, Debug, Default)]
pub struct ReplayOptions {
    /// Other detector settings (a preset with overrides); `None` = the recorded ones.
    pub detector: Option<DetectorSettings>,
    /// Another model; `None` = the recorded one.
    pub model: Option<ModelSpec>,
    /// Where to write the new recording (inputs, replayed reports and interrupts).
    pub output: Option<PathBuf>,
}

/// What a replay produced.
#[derive(Debug)]
pub struct ReplayOutcome {
    /// The settings used.
    pub settings: RunSettings,
    /// The replayed reports.
    pub reports: Vec<StepReport>,
    /// The replayed interrupts.
    pub interrupts: Vec<InterruptEvent>,
    /// The engine's counters.
    pub counters: Counters,
    /// Reports in the input recording.
    pub recorded_reports: usize,
    /// Every replayed report and interrupt has the CDR bytes of the recorded one, and as many.
    pub identical: bool,
    /// Where the input ended early (a killed recorder), if it did.
    pub truncated: Option<String>,
    /// Inputs of a truncated recording after its last report: not replayed (0 for a finished one).
    pub dropped_inputs: usize,
}

/// Replays `input` (see the module documentation).
///
/// # Errors
/// The input cannot be read, the settings are missing or invalid, the output cannot be written.
pub fn replay(input: &Path, options: &ReplayOptions) -> Result<ReplayOutcome, ReplayError> {
    let recording = read_recording(input)?;
    replay_recording(&recording, options)
}

/// The recorded settings with `options` applied; with the recorded corrector, its files must have
/// the recorded hashes.
fn replay_settings(recording: &Recording, options: &ReplayOptions) -> Result<RunSettings, ReplayError> {
    let mut settings = RunSettings::from_info(&recording.info)?;
    if let Some(d) = &options.detector {
        settings.detector = DetectorSettings::explicit(&d.resolve());
    }
    if let Some(m) = &options.model {
        settings.model = m.clone();
        settings.corrector_sha256 = m.sha256()?;
    } else if let (ModelSpec::Corrector(dir), Some(recorded)) = (&settings.model, &settings.corrector_sha256) {
        let now = corrector_sha256(dir)?;
        for (name, hash) in recorded {
            if now.get(name) != Some(hash) {
                return Err(ReplayError::Settings(format!(
                    "the corrector at {} is not the one the recording was made with: its {name} has sha256 {}, the \
                     recording's {hash} (pass --corrector to replay with it anyway)",
                    dir.display(),
                    now.get(name).map_or("(missing)", String::as_str)
                )));
            }
        }
    }
    Ok(settings)
}

/// [`replay`] on a recording already read.
///
/// # Errors
/// As [`replay`].
pub fn replay_recording(recording: &Recording, options: &ReplayOptions) -> Result<ReplayOutcome, ReplayError> {
    let settings = replay_settings(recording, options)?;
    let mut engine = settings.engine(settings.load_model()?)?;
    let mut recorder = match &options.output {
        Some(path) => {
            let info =
                settings.to_info(&[("replay_of", recording.info.get("settings").cloned().unwrap_or_default())])?;
            Some(Recorder::create(
                path,
                &recording.topics,
                &Record { path: Some(path.clone()), ..Record::default() },
                &info,
            )?)
        }
        None => None,
    };
    // A truncated recording (or one recovered from a truncated file): only the inputs up to its
    // last report.
    let cut = recording.truncated.is_some() || recording.info.contains_key(RECOVERED_KEY);
    let fed = if cut {
        recording.messages.iter().rposition(|m| m.kind == Kind::Report).map_or(0, |i| i + 1)
    } else {
        recording.messages.len()
    };
    let is_input = |m: &&crate::mcap_io::Recorded| matches!(m.kind, Kind::Latent | Kind::Action | Kind::Reset);
    let dropped_inputs = recording.messages[fed..].iter().filter(is_input).count();
    let (mut reports, mut interrupts) = (Vec::new(), Vec::new());
    for m in &recording.messages[..fed] {
        let output = match m.kind {
            Kind::Latent => {
                let Ok(v) = cdr::decode::<LatentFrame>(&m.data) else {
                    engine.count_undecodable(Input::Latent);
                    continue;
                };
                engine.on_latent(v)
            }
            Kind::Action => {
                let Ok(v) = cdr::decode::<ExecutedAction>(&m.data) else {
                    engine.count_undecodable(Input::Action);
                    continue;
                };
                engine.on_action(v)
            }
            Kind::Reset => {
                let Ok(v) = cdr::decode::<EpisodeReset>(&m.data) else {
                    engine.count_undecodable(Input::Reset);
                    continue;
                };
                let _ = engine.reset(&v);
                Ok(None)
            }
            Kind::Report | Kind::Interrupt => continue,
        };
        if let Some(r) = recorder.as_mut() {
            r.write_raw(m.kind, m.log_time, m.publish_time, &m.data)?;
        }
        if let Ok(Some(out)) = output {
            if let Some(r) = recorder.as_mut() {
                r.write(Kind::Report, m.log_time, &out.report)?;
                if let Some(i) = &out.interrupt {
                    r.write(Kind::Interrupt, m.log_time, i)?;
                }
            }
            reports.push(out.report);
            interrupts.extend(out.interrupt);
        }
    }
    if let Some(r) = recorder {
        r.finish()?;
    }
    // The last report's interrupt event may have been cut off after it.
    let cut_interrupt = cut
        && fed == recording.messages.len()
        && reports.last().is_some_and(|r| r.event == StepReport::EVENT_INTERRUPT);
    let compared = if cut_interrupt { interrupts.len().saturating_sub(1) } else { interrupts.len() };
    let identical = same_cdr(recording, Kind::Report, &reports)
        && (same_cdr(recording, Kind::Interrupt, &interrupts)
            || (cut_interrupt && same_cdr(recording, Kind::Interrupt, &interrupts[..compared])));
    let recorded_reports = recording.messages.iter().filter(|m| m.kind == Kind::Report).count();
    info!(reports = reports.len(), recorded_reports, identical, dropped_inputs, counters = %engine.counters(), "replayed at {}", now_ns());
    Ok(ReplayOutcome {
        settings,
        reports,
        interrupts,
        counters: *engine.counters(),
        recorded_reports,
        identical,
        truncated: recording.truncated.clone(),
        dropped_inputs,
    })
}

fn same_cdr<M: crate::msg::RosMessage>(recording: &Recording, kind: Kind, replayed: &[M]) -> bool {
    let recorded: Vec<&[u8]> =
        recording.messages.iter().filter(|m| m.kind == kind).map(|m| m.data.as_slice()).collect();
    recorded.len() == replayed.len()
        && recorded.iter().zip(replayed).all(|(r, m)| cdr::encode(m).is_ok_and(|b| b.as_slice() == *r))
}
