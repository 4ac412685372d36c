//! The `vla_corrector_msgs` messages (`host-ros/msg/msg/*.msg`) and the two standard types they use.
//!
//! Field order and types follow the `.msg` files exactly, so that the serde CDR encoding of these
//! structs is the rosidl one ([`crate::cdr`]). Constants of the `.msg` files are associated
//! constants here.

use serde::{Deserialize, Serialize};

use crate::cdr::{CdrError, check_len};

/// The interface package's name.
pub const PACKAGE: &str = "vla_corrector_msgs";

/// `builtin_interfaces/msg/Time`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Time {
    /// Seconds since the epoch (or since the clock's start).
    pub sec: i32,
    /// Nanoseconds, `0 ..= 999_999_999` for a valid stamp.
    pub nanosec: u32,
}

impl Time {
    /// The stamp in nanoseconds (may be negative), or `None` if `nanosec` is out of range.
    #[must_use]
    pub fn as_nanos(self) -> Option<i64> {
        (self.nanosec < 1_000_000_000).then(|| i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec))
    }

    /// A stamp from nanoseconds, `None` if the seconds do not fit an `i32`.
    #[must_use]
    pub fn from_nanos(ns: i64) -> Option<Self> {
        let sec = i32::try_from(ns.div_euclid(1_000_000_000)).ok()?;
        let nanosec = u32::try_from(ns.rem_euclid(1_000_000_000)).ok()?;
        Some(Self { sec, nanosec })
    }
}

impl std::fmt::Display for Time {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}.{:09}", self.sec, self.nanosec)
    }
}

/// `std_msgs/msg/Header`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Header {
    /// The step's stamp.
    pub stamp: Time,
    /// The coordinate frame (for latents: the camera or encoder they come from). Decoded strictly
    /// ([`crate::cdr::cdr_string`]: its NUL must be there).
    #[serde(deserialize_with = "crate::cdr::cdr_string")]
    pub frame_id: String,
}

/// `vla_corrector_msgs/msg/LatentFrame`: one latent `Z_t` (`tokens x dim`, row-major).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LatentFrame {
    /// Stamp of the step (the [`ExecutedAction`] of the step carries the same one).
    pub header: Header,
    /// `L`.
    pub tokens: u32,
    /// `D`.
    pub dim: u32,
    /// `Z_t`, `tokens * dim` values.
    pub data: Vec<f32>,
}

/// `vla_corrector_msgs/msg/ExecutedAction`: the action `a_t` executed at a step.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ExecutedAction {
    /// Stamp of the step: equal to the stamp of its [`LatentFrame`].
    pub header: Header,
    /// `a_t` (`A` values).
    pub data: Vec<f32>,
}

/// `vla_corrector_msgs/msg/StepReport`: the monitor's verdict for one step.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StepReport {
    /// Stamp and frame of the step's latent.
    pub header: Header,
    /// `E_t`, NaN when undefined (see [`StepReport::score_status`]).
    pub score: f64,
    /// `e_t`, NaN before the first defined score.
    pub smoothed: f64,
    /// `T_on`.
    pub t_on: f64,
    /// `T_off`.
    pub t_off: f64,
    /// The over-counter `c`.
    pub counter: u32,
    /// One of the `STATE_*` constants.
    pub state: u8,
    /// One of the `EVENT_*` constants.
    pub event: u8,
    /// The step index `t`.
    pub step: u64,
    /// One of the `SCORE_*` constants.
    pub score_status: u8,
}

impl StepReport {
    /// Fewer than `min_scores` defined scores so far.
    pub const STATE_WARMUP: u8 = 0;
    /// On track.
    pub const STATE_NORMAL: u8 = 1;
    /// After an Interrupt, until the score stayed under `T_off` for `reset_steps` steps.
    pub const STATE_ALERT: u8 = 2;
    /// Nothing happened.
    pub const EVENT_NONE: u8 = 0;
    /// The chunk is stale: replan (guided) now; an [`InterruptEvent`] follows.
    pub const EVENT_INTERRUPT: u8 = 1;
    /// The Alert ended.
    pub const EVENT_RECOVERED: u8 = 2;
    /// The score is defined.
    pub const SCORE_DEFINED: u8 = 0;
    /// `t < k`: no prediction for this step yet.
    pub const SCORE_BEFORE_LAG: u8 = 1;
    /// `|dZ_real| |dZ_hat|` is 0.
    pub const SCORE_ZERO_NORM: u8 = 2;
    /// `|dZ_real| |dZ_hat|` is not finite.
    pub const SCORE_NOT_FINITE: u8 = 3;
    /// Undefined for a reason given by the host.
    pub const SCORE_EXTERNAL: u8 = 4;
    /// Stillness: `|dZ_real|` and `|dZ_hat|` are both below the detector's `motion_floor`.
    pub const SCORE_STILL: u8 = 5;
}

/// `vla_corrector_msgs/msg/InterruptEvent`: what a policy server needs for the guided replan.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct InterruptEvent {
    /// Stamp and frame of the latent `Z_t`.
    pub header: Header,
    /// The step index `t`.
    pub step: u64,
    /// `L`.
    pub tokens: u32,
    /// `D`.
    pub dim: u32,
    /// `dZ_corr = dZ_exp - dZ_dev` (`tokens * dim`).
    pub target: Vec<f32>,
    /// `Z_t` (`tokens * dim`).
    pub latent: Vec<f32>,
}

/// `vla_corrector_msgs/msg/EpisodeReset`: a new episode starts at `header.stamp`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeReset {
    /// The first stamp of the new episode; `frame_id` may name the episode.
    pub header: Header,
}

/// `builtin_interfaces/msg/Time` as rosbag2 writes it into schemas.
pub const TIME_DEFINITION: &str = "\
# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 1e9), to be added to the seconds component.
# e.g.
# The time -1.7 seconds is represented as {sec: -2, nanosec: 3e8}
# The time 1.7 seconds is represented as {sec: 1, nanosec: 7e8}
uint32 nanosec
";

/// `std_msgs/msg/Header`'s definition.
pub const HEADER_DEFINITION: &str = "\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
";

/// A message of this package: its names and definition.
pub trait RosMessage: Serialize + for<'de> Deserialize<'de> {
    /// The bare name, e.g. `LatentFrame`.
    const NAME: &'static str;
    /// The `.msg` file's text.
    const DEFINITION: &'static str;

    /// Every string and sequence fits CDR's 32-bit length.
    ///
    /// # Errors
    /// The first one that does not.
    fn check_lengths(&self) -> Result<(), CdrError>;

    /// `vla_corrector_msgs/msg/NAME`, the ROS 2 type name (MCAP schema name).
    #[must_use]
    fn type_name() -> String {
        format!("{PACKAGE}/msg/{}", Self::NAME)
    }

    /// `vla_corrector_msgs::msg::dds_::NAME_`, the DDS type name.
    #[must_use]
    fn dds_type_name() -> String {
        format!("{PACKAGE}::msg::dds_::{}_", Self::NAME)
    }

    /// The full `ros2msg` schema as `ros2 bag record` writes it into MCAP: the definition, then each
    /// dependency after a line of 80 `=` and `MSG: pkg/Name`.
    #[must_use]
    fn ros2msg_schema() -> String {
        let rule = "=".repeat(80);
        format!(
            "{}\n{rule}\nMSG: std_msgs/Header\n{HEADER_DEFINITION}\n{rule}\nMSG: builtin_interfaces/Time\n{TIME_DEFINITION}",
            Self::DEFINITION.trim_end()
        )
    }
}

impl RosMessage for LatentFrame {
    const NAME: &'static str = "LatentFrame";
    const DEFINITION: &'static str = include_str!("../msg/msg/LatentFrame.msg");

    fn check_lengths(&self) -> Result<(), CdrError> {
        check_len("header.frame_id", self.header.frame_id.len())?;
        check_len("data", self.data.len())?;
        Ok(())
    }
}

impl RosMessage for ExecutedAction {
    const NAME: &'static str = "ExecutedAction";
    const DEFINITION: &'static str = include_str!("../msg/msg/ExecutedAction.msg");

    fn check_lengths(&self) -> Result<(), CdrError> {
        check_len("header.frame_id", self.header.frame_id.len())?;
        check_len("data", self.data.len())?;
        Ok(())
    }
}

impl RosMessage for StepReport {
    const NAME: &'static str = "StepReport";
    const DEFINITION: &'static str = include_str!("../msg/msg/StepReport.msg");

    fn check_lengths(&self) -> Result<(), CdrError> {
        check_len("header.frame_id", self.header.frame_id.len())?;
        Ok(())
    }
}

impl RosMessage for InterruptEvent {
    const NAME: &'static str = "InterruptEvent";
    const DEFINITION: &'static str = include_str!("../msg/msg/InterruptEvent.msg");

    fn check_lengths(&self) -> Result<(), CdrError> {
        check_len("header.frame_id", self.header.frame_id.len())?;
        check_len("target", self.target.len())?;
        check_len("latent", self.latent.len())?;
        Ok(())
    }
}

impl RosMessage for EpisodeReset {
    const NAME: &'static str = "EpisodeReset";
    const DEFINITION: &'static str = include_str!("../msg/msg/EpisodeReset.msg");

    fn check_lengths(&self) -> Result<(), CdrError> {
        check_len("header.frame_id", self.header.frame_id.len())
    }
}
