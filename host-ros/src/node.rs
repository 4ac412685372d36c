//! The ROS 2 node on `ros2-client` (`RustDDS`; no ROS installation needed).
//!
//! Node `<namespace>/<node_name>` (default `/vla_corrector`). It subscribes to
//! `vla_corrector_msgs/msg/LatentFrame` on `topics.latents` and `ExecutedAction` on
//! `topics.actions`, pairs them by stamp ([`crate::engine`]), and publishes a `StepReport` per step
//! on `topics.reports` and an `InterruptEvent` per Interrupt on `topics.interrupts`. On the wire the
//! topics are `rt/<name>` and the types `vla_corrector_msgs::msg::dds_::Name_`, as rmw does, so ROS 2
//! nodes (`ros2 topic echo`, rclpy, rclcpp) and Cyclone DDS or Fast-DDS peers interoperate.
//!
//! `QoS` ([`crate::config::Qos`]): history `KeepLast(depth)`, volatile; inputs reliable by default
//! (`best_effort` to match sensor-data publishers), reports and interrupts reliable. A producer
//! faster than the monitor fills the reader's history: DDS then replaces the oldest unread samples
//! (the monitor sees gaps in the stamps, which end as unpaired messages, counted).
//!
//! The loop waits on both subscriptions (mio) with a 50 ms timeout, which also drives the recorder's
//! flush timer and checks the stop flag; `SIGINT`/`SIGTERM` set the flag, and the node then finishes
//! the MCAP file (summary and footer) and returns its counters.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::qos::{Durability, History, QosProfile, WhenFull};
use ros2_client::{Context, ContextOptions, MessageTypeName, Name, NodeName, NodeOptions};
use tracing::{info, warn};

use crate::config::{NodeConfig, Reliability};
use crate::engine::{Counters, Engine, StepOutput};
use crate::mcap_io::{Kind, Recorder, now_ns};
use crate::msg::{ExecutedAction, InterruptEvent, LatentFrame, PACKAGE, RosMessage, StepReport};
use crate::replay::RunSettings;

impl ros2_client::Message for LatentFrame {}
impl ros2_client::Message for ExecutedAction {}
impl ros2_client::Message for StepReport {}
impl ros2_client::Message for InterruptEvent {}

/// Why the node stopped with an error.
#[derive(Debug)]
pub struct NodeError(pub String);

impl fmt::Display for NodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "node: {}", self.0)
    }
}

impl std::error::Error for NodeError {}

fn err<E: fmt::Display>(what: &str) -> impl FnOnce(E) -> NodeError + '_ {
    move |e| NodeError(format!("{what}: {e}"))
}

/// The `QoS` profile for one reliability and depth.
#[must_use]
pub fn qos(reliability: Reliability, depth: u32) -> QosProfile {
    let q = QosProfile::publisher_default()
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: depth.max(1) as usize });
    match reliability {
        Reliability::Reliable => q.reliability_reliable(WhenFull::DEFAULT),
        Reliability::BestEffort => q.reliability_best_effort(),
    }
}

/// A ROS topic name split for `ros2_client::Name`.
///
/// # Errors
/// Not a valid ROS name.
pub fn topic_name(full: &str) -> Result<Name, NodeError> {
    Name::parse(full).map_err(|e| NodeError(format!("topic {full:?}: {e:?}")))
}

/// Runs the node until `stop` is set; returns the counters.
///
/// # Errors
/// Settings, corrector, DDS or recording setup failed, or the recording could not be written.
#[allow(clippy::too_many_lines)]
pub fn run(config: &NodeConfig, stop: &Arc<AtomicBool>) -> Result<Counters, NodeError> {
    let (settings, model) = RunSettings::from_node(config).map_err(err("settings"))?;
    let mut engine: Engine = settings.engine(model).map_err(err("monitor"))?;
    let mut recorder = match &config.record.path {
        Some(path) => {
            let info = settings.to_info(&[]).map_err(err("settings"))?;
            Some(Recorder::create(path, &config.topics, &config.record, &info).map_err(err("recording"))?)
        }
        None => None,
    };

    let context = Context::with_options(ContextOptions::new().domain_id(config.domain_id)).map_err(err("DDS"))?;
    let mut node = context
        .new_node(
            NodeName::new(&config.namespace, &config.node_name).map_err(|e| NodeError(format!("node name: {e:?}")))?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(err("node"))?;
    let depth = config.qos.depth;
    let topic = |node: &ros2_client::dds::Node, name: &str, ty: &str, q: QosProfile| {
        node.create_topic(&topic_name(name)?, MessageTypeName::new(PACKAGE, ty), &q).map_err(err("topic"))
    };
    let in_q = qos(config.qos.inputs, depth);
    let latents_t = topic(&node, &config.topics.latents, LatentFrame::NAME, in_q.clone())?;
    let actions_t = topic(&node, &config.topics.actions, ExecutedAction::NAME, in_q.clone())?;
    let reports_t = topic(&node, &config.topics.reports, StepReport::NAME, qos(config.qos.reports, depth))?;
    let interrupts_t =
        topic(&node, &config.topics.interrupts, InterruptEvent::NAME, qos(config.qos.interrupts, depth))?;
    let mut latents = node.create_subscription::<LatentFrame>(&latents_t, None).map_err(err("subscription"))?;
    let mut actions = node.create_subscription::<ExecutedAction>(&actions_t, None).map_err(err("subscription"))?;
    let reports = node.create_publisher::<StepReport>(&reports_t, None).map_err(err("publisher"))?;
    let interrupts = node.create_publisher::<InterruptEvent>(&interrupts_t, None).map_err(err("publisher"))?;

    let mut poll = Poll::new().map_err(err("poll"))?;
    poll.registry().register(&mut latents, Token(1), Interest::READABLE).map_err(err("poll"))?;
    poll.registry().register(&mut actions, Token(2), Interest::READABLE).map_err(err("poll"))?;
    let mut events = Events::with_capacity(16);
    let dims = engine.dims();
    info!(
        node = %config.node_name, latents = %config.topics.latents, actions = %config.topics.actions,
        reports = %config.topics.reports, interrupts = %config.topics.interrupts,
        k = dims.k(), tokens = dims.tokens(), dim = dims.dim(), action = dims.action(),
        record = ?config.record.path, "vla-corrector node running"
    );

    let publish = |out: StepOutput, recorder: &mut Option<Recorder<_>>| -> Result<(), NodeError> {
        let t = now_ns();
        if let Some(r) = recorder.as_mut() {
            r.write(Kind::Report, t, &out.report).map_err(err("recording"))?;
            if let Some(i) = &out.interrupt {
                r.write(Kind::Interrupt, t, i).map_err(err("recording"))?;
            }
        }
        if let Some(i) = out.interrupt {
            info!(step = i.step, stamp = %i.header.stamp, "Interrupt");
            if let Err(e) = interrupts.publish(i) {
                warn!("publishing an interrupt failed: {e:?}");
            }
        }
        if let Err(e) = reports.publish(out.report) {
            warn!("publishing a report failed: {e:?}");
        }
        Ok(())
    };

    let mut last_status = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        match poll.poll(&mut events, Some(Duration::from_millis(50))) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(NodeError(format!("poll: {e}"))),
        }
        // Drain both readers (edge-triggered), latents first, in arrival order within each.
        loop {
            let mut progressed = false;
            match latents.take() {
                Ok(Some((m, _))) => {
                    progressed = true;
                    if let Some(r) = recorder.as_mut() {
                        r.write(Kind::Latent, now_ns(), &m).map_err(err("recording"))?;
                    }
                    if let Ok(Some(out)) = engine.on_latent(m) {
                        publish(out, &mut recorder)?;
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    progressed = true;
                    engine.count_undecodable();
                    warn!("a latent did not decode: {e:?}");
                }
            }
            match actions.take() {
                Ok(Some((a, _))) => {
                    progressed = true;
                    if let Some(r) = recorder.as_mut() {
                        r.write(Kind::Action, now_ns(), &a).map_err(err("recording"))?;
                    }
                    if let Ok(Some(out)) = engine.on_action(a) {
                        publish(out, &mut recorder)?;
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    progressed = true;
                    engine.count_undecodable();
                    warn!("an action did not decode: {e:?}");
                }
            }
            if !progressed {
                break;
            }
        }
        if let Some(r) = recorder.as_mut() {
            r.tick().map_err(err("recording"))?;
        }
        if last_status.elapsed() >= Duration::from_secs(10) {
            info!(counters = %engine.counters(), "status");
            last_status = Instant::now();
        }
    }
    if let Some(r) = recorder {
        r.finish().map_err(err("finishing the recording"))?;
    }
    info!(counters = %engine.counters(), "stopped");
    Ok(*engine.counters())
}

/// Registers `SIGINT` and `SIGTERM` to set the returned flag.
///
/// # Errors
/// The handlers could not be installed.
pub fn stop_flag() -> Result<Arc<AtomicBool>, NodeError> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop)).map_err(err("signal handler"))?;
    }
    Ok(stop)
}
