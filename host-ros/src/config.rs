//! The node's parameters: YAML (a plain map or a ROS 2 parameters file, `node: {ros__parameters:
//! {...}}`), then `--set dotted.key=value` overrides (each value read as YAML), then defaults.
//!
//! ```yaml
//! corrector: /models/corrector   # folder with config.json + model.safetensors
//! k: 10                          # default: the corrector's k_step
//! tokens: 256                    # L
//! dim: 2048                      # D (default: the corrector's token_dim)
//! detector: {preset: reference_eval, window: 20, jump_trigger: off}
//! topics: {latents: /vla_corrector/latents, actions: /vla_corrector/actions}
//! qos: {inputs: best_effort, depth: 10}
//! record: {path: /logs/run.mcap, flush_ms: 500}
//! ```

use std::fmt;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use vla_corrector_core::{CounterRule, DetectorConfig, HardRetrigger, HistoryMode};

/// Why parameters were rejected.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ConfigError(pub String);

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "parameters: {}", self.0)
    }
}

impl std::error::Error for ConfigError {}

/// A detector preset (docs/design.md section 3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Preset {
    /// The paper's values.
    Paper,
    /// The authors' evaluation code (the default: its floor keeps false alarms down).
    #[default]
    ReferenceEval,
}

/// A rule that is either `off` or on with a value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Switch<T> {
    /// The string `off`.
    Off(Off),
    /// The rule's value.
    On(T),
}

/// The word `off`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Off {
    /// `off`.
    Off,
}

impl<T: Copy> Switch<T> {
    /// The value, `None` for `off`.
    #[must_use]
    pub const fn get(self) -> Option<T> {
        match self {
            Self::Off(_) => None,
            Self::On(v) => Some(v),
        }
    }

    fn from_option(v: Option<T>) -> Self {
        v.map_or(Self::Off(Off::Off), Self::On)
    }
}

/// The hard retrigger rule's values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HardRule {
    /// Margin over `T_on`.
    pub margin: f64,
    /// Consecutive steps.
    pub steps: u32,
}

/// When `e_t` enters its history (the options `window_includes_current` and `clip_history_in_alert` of
/// docs/design.md section 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum History {
    /// `window_includes_current: true`.
    IncludesCurrent,
    /// `window_includes_current: false`.
    ExcludesCurrent,
    /// `window_includes_current: false, clip_history_in_alert: true`.
    ExcludesCurrentClipInAlert,
}

/// The counter rule.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Counter {
    /// Unchanged between `T_off` and `T_on`.
    Hysteresis,
    /// Reset whenever not over.
    Consecutive,
}

/// A preset and any options that override it (names as in docs/design.md section 3).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)] // each field is the docs/design.md section 3 option of the same name
pub struct DetectorSettings {
    /// The preset the overrides apply to.
    #[serde(default)]
    pub preset: Preset,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub window: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda_on: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lambda_off: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mad_scale: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mad_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_scores: Option<u32>,
    /// `T_on`/`T_off` reported in warm-up; `.inf` in YAML for infinity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warmup_threshold: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ewma_alpha: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub history: Option<History>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub counter_rule: Option<Counter>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trigger_margin: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub patience: Option<u32>,
    /// A number, or `off`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub jump_trigger: Option<Switch<f64>>,
    /// A number (`E_t` is undefined when both `|Z_t - Z_{t-k}|` and `|dZ_hat|` are below it), or
    /// `off` (both presets).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion_floor: Option<Switch<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reset_steps: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cooldown: Option<u32>,
    /// `{margin, steps}`, or `off`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hard_retrigger: Option<Switch<HardRule>>,
}

impl DetectorSettings {
    /// The preset with the overrides applied (validated later, by the monitor).
    #[must_use]
    pub fn resolve(&self) -> DetectorConfig {
        let mut c = match self.preset {
            Preset::Paper => DetectorConfig::paper(),
            Preset::ReferenceEval => DetectorConfig::reference_eval(),
        };
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { c.$f = v; } )* };
        }
        set!(window, lambda_on, lambda_off, mad_scale, mad_min, floor, min_scores, warmup_threshold);
        set!(ewma_alpha, trigger_margin, patience, reset_steps, cooldown);
        if let Some(h) = self.history {
            c.history = match h {
                History::IncludesCurrent => HistoryMode::IncludesCurrent,
                History::ExcludesCurrent => HistoryMode::ExcludesCurrent,
                History::ExcludesCurrentClipInAlert => HistoryMode::ExcludesCurrentClipInAlert,
            };
        }
        if let Some(r) = self.counter_rule {
            c.counter_rule = match r {
                Counter::Hysteresis => CounterRule::Hysteresis,
                Counter::Consecutive => CounterRule::Consecutive,
            };
        }
        if let Some(j) = self.jump_trigger {
            c.jump_trigger = j.get();
        }
        if let Some(m) = self.motion_floor {
            c.motion_floor = m.get();
        }
        if let Some(h) = self.hard_retrigger {
            c.hard_retrigger = h.get().map(|h| HardRetrigger { margin: h.margin, steps: h.steps });
        }
        c
    }

    /// Every option spelled out (the preset `paper` with all fields set): what a recording stores,
    /// so that a replay reproduces it whatever the presets become.
    #[must_use]
    pub fn explicit(config: &DetectorConfig) -> Self {
        Self {
            preset: Preset::Paper,
            window: Some(config.window),
            lambda_on: Some(config.lambda_on),
            lambda_off: Some(config.lambda_off),
            mad_scale: Some(config.mad_scale),
            mad_min: Some(config.mad_min),
            floor: Some(config.floor),
            min_scores: Some(config.min_scores),
            warmup_threshold: Some(config.warmup_threshold),
            ewma_alpha: Some(config.ewma_alpha),
            history: Some(match config.history {
                HistoryMode::IncludesCurrent => History::IncludesCurrent,
                HistoryMode::ExcludesCurrent => History::ExcludesCurrent,
                HistoryMode::ExcludesCurrentClipInAlert => History::ExcludesCurrentClipInAlert,
            }),
            counter_rule: Some(match config.counter_rule {
                CounterRule::Hysteresis => Counter::Hysteresis,
                CounterRule::Consecutive => Counter::Consecutive,
            }),
            trigger_margin: Some(config.trigger_margin),
            patience: Some(config.patience),
            jump_trigger: Some(Switch::from_option(config.jump_trigger)),
            motion_floor: Some(Switch::from_option(config.motion_floor)),
            reset_steps: Some(config.reset_steps),
            cooldown: Some(config.cooldown),
            hard_retrigger: Some(Switch::from_option(
                config.hard_retrigger.map(|h| HardRule { margin: h.margin, steps: h.steps }),
            )),
        }
    }
}

/// Topic names (ROS names; DDS sees them as `rt/...`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    /// `LatentFrame` input.
    pub latents: String,
    /// `ExecutedAction` input.
    pub actions: String,
    /// `StepReport` output.
    pub reports: String,
    /// `InterruptEvent` output.
    pub interrupts: String,
    /// `EpisodeReset` input: a new episode starts (the monitor state is reset).
    pub reset: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            latents: "/vla_corrector/latents".into(),
            actions: "/vla_corrector/actions".into(),
            reports: "/vla_corrector/reports".into(),
            interrupts: "/vla_corrector/interrupts".into(),
            reset: "/vla_corrector/reset".into(),
        }
    }
}

/// A `QoS` reliability.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Reliability {
    /// Sensor-data style: newest wins, nothing resent.
    BestEffort,
    /// Resent until acknowledged (within the history depth).
    Reliable,
}

/// `QoS` of the topics (all with `KeepLast(depth)` history, volatile durability).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Qos {
    /// Latents and actions. Default `reliable`: a lost action makes a whole step unpaired, so
    /// producers should publish reliably; `best_effort` matches sensor-data publishers.
    pub inputs: Reliability,
    /// Reports (default `reliable`).
    pub reports: Reliability,
    /// Interrupt events (always worth resending: default `reliable`).
    pub interrupts: Reliability,
    /// Episode resets (default `reliable`: a lost reset mixes two episodes).
    pub reset: Reliability,
    /// History depth of every topic.
    pub depth: u32,
}

impl Default for Qos {
    fn default() -> Self {
        Self {
            inputs: Reliability::Reliable,
            reports: Reliability::Reliable,
            interrupts: Reliability::Reliable,
            reset: Reliability::Reliable,
            depth: 16,
        }
    }
}

/// MCAP recording.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Record {
    /// The file to write; none = no recording.
    pub path: Option<PathBuf>,
    /// Uncompressed bytes after which a chunk is closed and written.
    pub chunk_size: u64,
    /// The longest a message waits in an open chunk before it is written and flushed (ms): after a
    /// `SIGKILL` at most this much is lost.
    pub flush_ms: u64,
}

impl Default for Record {
    fn default() -> Self {
        Self { path: None, chunk_size: 1 << 20, flush_ms: 500 }
    }
}

/// Every parameter of the node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NodeConfig {
    /// ROS node name.
    pub node_name: String,
    /// ROS namespace.
    pub namespace: String,
    /// Corrector folder (`config.json` + `model.safetensors`).
    pub corrector: Option<PathBuf>,
    /// Prediction interval `k`; default: the corrector's `k_step`.
    pub k: Option<usize>,
    /// `L`.
    pub tokens: usize,
    /// `D`; default: the corrector's `token_dim`.
    pub dim: Option<usize>,
    /// `A`; default: the corrector's `action_dim`.
    pub action: Option<usize>,
    /// Detector preset and overrides.
    pub detector: DetectorSettings,
    /// Topic names.
    pub topics: Topics,
    /// `QoS`.
    pub qos: Qos,
    /// Unpaired messages kept per input while their partner is awaited.
    pub max_pending: usize,
    /// Seconds: a pending message whose stamp is more than this after the newest step's is evicted
    /// (`evicted_ahead`; default 10), or `off`.
    pub max_ahead: Switch<f64>,
    /// MCAP recording.
    pub record: Record,
    /// ROS domain id.
    pub domain_id: u16,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            node_name: "vla_corrector".into(),
            namespace: "/".into(),
            corrector: None,
            k: None,
            tokens: 1,
            dim: None,
            action: None,
            detector: DetectorSettings::default(),
            topics: Topics::default(),
            qos: Qos::default(),
            max_pending: 64,
            max_ahead: Switch::On(10.0),
            record: Record::default(),
            domain_id: 0,
        }
    }
}

impl NodeConfig {
    /// Parameters from YAML text (plain, or one node's `ros__parameters`) with `key=value`
    /// overrides (dotted keys, YAML values) applied on top.
    ///
    /// # Errors
    /// Invalid YAML, an unknown key, a value of the wrong type, a malformed override.
    pub fn from_yaml(text: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut value: serde_yaml::Value = if text.trim().is_empty() {
            serde_yaml::Value::Mapping(serde_yaml::Mapping::new())
        } else {
            serde_yaml::from_str(text).map_err(|e| ConfigError(e.to_string()))?
        };
        if let Some(map) = value.as_mapping()
            && map.len() == 1
            && let Some(inner) = map.values().next().and_then(|v| v.get("ros__parameters"))
        {
            value = inner.clone();
        }
        if value.is_null() {
            value = serde_yaml::Value::Mapping(serde_yaml::Mapping::new());
        }
        for o in overrides {
            apply_override(&mut value, o)?;
        }
        serde_yaml::from_value(value).map_err(|e| ConfigError(e.to_string()))
    }
}

/// Sets `a.b.c=value` (value parsed as YAML) in a YAML tree.
fn apply_override(root: &mut serde_yaml::Value, item: &str) -> Result<(), ConfigError> {
    let (key, raw) =
        item.split_once('=').ok_or_else(|| ConfigError(format!("override {item:?}: expected key=value")))?;
    let parsed: serde_yaml::Value =
        serde_yaml::from_str(raw).map_err(|e| ConfigError(format!("override {item:?}: {e}")))?;
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        if part.is_empty() {
            return Err(ConfigError(format!("override {item:?}: empty key part")));
        }
        let map = node
            .as_mapping_mut()
            .ok_or_else(|| ConfigError(format!("override {item:?}: {part:?} is inside a value that is not a map")))?;
        let k = serde_yaml::Value::String((*part).to_string());
        if i + 1 == parts.len() {
            map.insert(k, parsed);
            return Ok(());
        }
        node = map.entry(k).or_insert_with(|| serde_yaml::Value::Mapping(serde_yaml::Mapping::new()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros_parameter_files_and_overrides() {
        let yaml = "vla_corrector:\n  ros__parameters:\n    tokens: 4\n    detector: {preset: paper, window: 20}\n";
        let c = NodeConfig::from_yaml(yaml, &["detector.jump_trigger=0.1".into(), "qos.inputs=best_effort".into()])
            .unwrap();
        assert_eq!(c.tokens, 4);
        let d = c.detector.resolve();
        assert_eq!((d.window, d.jump_trigger), (20, Some(0.1)));
        assert_eq!(c.qos.inputs, Reliability::BestEffort);
        let off = NodeConfig::from_yaml("detector: {hard_retrigger: off, jump_trigger: off}", &[]).unwrap();
        assert_eq!(off.detector.resolve().hard_retrigger, None);
        assert_eq!(off.detector.resolve().jump_trigger, None);
        assert!(NodeConfig::from_yaml("tokenz: 3", &[]).is_err());
        assert_eq!(c.max_ahead.get(), Some(10.0));
        assert_eq!(NodeConfig::from_yaml("max_ahead: off", &[]).unwrap().max_ahead.get(), None);
        assert_eq!(NodeConfig::from_yaml("", &["max_ahead=2.5".into()]).unwrap().max_ahead.get(), Some(2.5));
        assert!(NodeConfig::from_yaml("", &["k".into()]).is_err());
        assert!(NodeConfig::from_yaml("", &["tokens.x=1".into(), "tokens=2".into()]).is_ok());
    }

    #[test]
    fn the_motion_floor_is_off_unless_given() {
        assert_eq!(NodeConfig::default().detector.resolve().motion_floor, None);
        let on = NodeConfig::from_yaml("detector: {motion_floor: 0.01}", &[]).unwrap();
        assert_eq!(on.detector.resolve().motion_floor, Some(0.01));
        let set = NodeConfig::from_yaml("", &["detector.motion_floor=0.5".into()]).unwrap();
        assert_eq!(set.detector.resolve().motion_floor, Some(0.5));
        let off = NodeConfig::from_yaml("detector: {preset: paper, motion_floor: off}", &[]).unwrap();
        assert_eq!(off.detector.resolve().motion_floor, None);
        assert!(NodeConfig::from_yaml("detector: {motion_floor: low}", &[]).is_err());
    }

    #[test]
    fn explicit_settings_resolve_to_the_same_config() {
        let floored = DetectorConfig { motion_floor: Some(0.25), ..DetectorConfig::reference_eval() };
        for c in [DetectorConfig::paper(), DetectorConfig::reference_eval(), floored] {
            let s = DetectorSettings::explicit(&c);
            let yaml = serde_yaml::to_string(&s).unwrap();
            let back: DetectorSettings = serde_yaml::from_str(&yaml).unwrap();
            assert_eq!(back.resolve(), c);
        }
    }
}
