//! # vla-corrector-ros
//!
//! VLA-Corrector's monitor for robots that run ROS 2, with no ROS installation needed to build, test
//! or run it:
//!
//! * [`msg`]: the `vla_corrector_msgs` interface package (`host-ros/msg/`, buildable with colcon) as
//!   serde types whose CDR bytes ([`cdr`]) equal what rosidl produces (checked against `rosbags`).
//! * [`config`]: the node's parameters from YAML (plain or a ROS 2 `ros__parameters` file) and
//!   `--set key=value` overrides: detector preset and options, corrector folder, `k`, topics, `QoS`.
//! * [`engine`]: pairs latents and executed actions by stamp, runs the core [`Monitor`], turns each
//!   step into a [`msg::StepReport`] and each Interrupt into a [`msg::InterruptEvent`], starts a new
//!   episode on a [`msg::EpisodeReset`], and counts every rejected input with its reason.
//! * [`mcap_io`]: recording every input and output to MCAP (profile `ros2`, `ros2msg` schemas, CDR,
//!   zstd chunks flushed on a timer, so a killed node loses at most the last interval) and reading
//!   recordings back, truncated ones included.
//! * [`replay`]: a recording through the monitor offline, with the recorded or other detector
//!   settings, into a new MCAP of reports.
//! * [`node`]: the ROS 2 node on `ros2-client` (`RustDDS`).
//!
//! [`Monitor`]: vla_corrector_core::Monitor
#![deny(missing_docs)]
#![forbid(unsafe_code)]
#![warn(clippy::pedantic)]
#![allow(clippy::module_name_repetitions, clippy::cast_precision_loss)]

pub mod cdr;
pub mod config;
pub mod engine;
pub mod mcap_io;
pub mod msg;
pub mod node;
pub mod replay;
pub mod sim;
