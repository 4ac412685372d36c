//! The ROS 2 node on `ros2-client` (`RustDDS`; no ROS installation needed).
//!
//! Node `<namespace>/<node_name>` (default `/vla_corrector`). It subscribes to
//! `vla_corrector_msgs/msg/LatentFrame` on `topics.latents` and `ExecutedAction` on
//! `topics.actions`, pairs them by stamp ([`crate::engine`]), and publishes a `StepReport` per step
//! on `topics.reports` and an `InterruptEvent` per Interrupt on `topics.interrupts`; an
//! `EpisodeReset` on `topics.reset` starts a new episode ([`Engine::reset`]). On the wire the
//! topics are `rt/<name>` and the types `vla_corrector_msgs::msg::dds_::Name_`, as rmw does, so ROS 2
//! nodes (`ros2 topic echo`, rclpy, rclcpp) and Cyclone DDS or Fast-DDS peers interoperate.
//!
//! `QoS` ([`crate::config::Qos`]): history `KeepLast(depth)`, volatile; inputs reliable by default
//! (`best_effort` to match sensor-data publishers), reports and interrupts reliable. A producer
//! faster than the monitor fills the reader's history: DDS then replaces the oldest unread samples.
//! The node sees those as gaps in each writer's RTPS sequence numbers (numbered from 1 per writer)
//! and counts them per input (`dds_lost_*` in [`Counters`], logged); a writer's samples written
//! before the node matched it count as lost too. What does reach the node is either undecodable
//! (`undecodable_*`: refused by [`crate::cdr`]'s strict rules) or gets one of the verdicts of
//! [`crate::engine`] (processed in a step, or dropped with its reason), so that per input
//! `written = taken + dds_lost` with `taken = decoded + undecodable` and `decoded = processed +
//! dropped + pending`.
//!
//! The readers are `RustDDS` readers of the node's participant with the node's own deserializer
//! ([`StrictCdr`]): it never fails, it hands over the decoded message or why it did not decode, so
//! an undecodable sample comes with its writer and sequence number like any other and advances that
//! writer's sequence tracking ([`Gaps`]). (ros2-client's `Subscription::take` gives no writer or
//! sequence number with a decoding error, so the next good sample of that writer showed a gap that
//! was counted as lost by DDS.) Only a sample whose representation identifier none of the RTPS and
//! X-Types specs defines fails inside `RustDDS`, without its writer; it is counted undecodable and
//! explains one sample of the next gap on the same input ([`Gaps::unexplained`]), which is exact
//! with one writer per input. These readers are not announced in ROS 2's `ros_discovery_info`
//! (ros2-client keeps that to its own subscriptions), so `ros2 node info` lists the node's
//! publishers but not its subscriptions; DDS discovery, and so `ros2 topic info`, sees them.
//!
//! The loop waits on both subscriptions (mio) with a 50 ms timeout, which also drives the recorder's
//! flush timer and checks the stop flag; `SIGINT`/`SIGTERM` set the flag, and the node then finishes
//! the MCAP file (summary and footer) and returns its counters.

use std::collections::HashMap;
use std::fmt;
use std::fs::File;
use std::io::BufWriter;
use std::marker::PhantomData;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::dds::rustdds::no_key::{Decode, DefaultDecoder, DeserializerAdapter, SimpleDataReader};
use ros2_client::dds::rustdds::{QosPolicies, RepresentationIdentifier};
use ros2_client::qos::{Durability, History, QosProfile, WhenFull};
use ros2_client::{Context, ContextOptions, Gid, MessageInfo, MessageTypeName, Name, NodeName, NodeOptions};
use serde::Serialize;
use tracing::{info, warn};

use crate::cdr::{self, CdrError};
use crate::config::{NodeConfig, Reliability};
use crate::engine::{Counters, Engine, Input, StepOutput};
use crate::mcap_io::{HasHeader, Kind, Recorder, now_ns};
use crate::msg::{EpisodeReset, ExecutedAction, InterruptEvent, LatentFrame, PACKAGE, RosMessage, StepReport};
use crate::replay::RunSettings;

impl ros2_client::Message for StepReport {}
impl ros2_client::Message for InterruptEvent {}

/// What a node run ends with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Summary {
    /// Every verdict.
    pub counters: Counters,
    /// Latents still waiting for their action when the node stopped.
    pub pending_latents: usize,
    /// Actions still waiting for their latent when the node stopped.
    pub pending_actions: usize,
}

/// A sample as the node's readers hand it over: the message, or why its bytes did not decode.
#[derive(Debug)]
pub enum Sample<M> {
    /// Decoded ([`cdr::decode_parts`]).
    Message(M),
    /// Refused by [`cdr::decode_parts`].
    Undecodable(CdrError),
}

/// Every representation identifier the RTPS 2.5 and DDS X-Types 1.3 specs define (all of `RustDDS`'s):
/// a sample with any of them reaches [`StrictCdr`], which accepts only `CDR_LE` and `CDR_BE`.
const ENCODINGS: [RepresentationIdentifier; 16] = [
    RepresentationIdentifier::CDR_BE,
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::PL_CDR_BE,
    RepresentationIdentifier::PL_CDR_LE,
    RepresentationIdentifier::XML,
    RepresentationIdentifier::XCDR2_BE,
    RepresentationIdentifier::XCDR2_LE,
    RepresentationIdentifier::D_CDR2_BE,
    RepresentationIdentifier::D_CDR2_LE,
    RepresentationIdentifier::PL_XCDR2_BE,
    RepresentationIdentifier::PL_XCDR2_LE,
    RepresentationIdentifier::CDR2_BE,
    RepresentationIdentifier::CDR2_LE,
    RepresentationIdentifier::PL_CDR2_BE,
    RepresentationIdentifier::PL_CDR2_LE,
    RepresentationIdentifier::D_CDR_BE,
];

/// The node's `RustDDS` deserializer adapter: decodes with [`cdr::decode_parts`] and never fails
/// ([`Sample::Undecodable`] instead), so that every sample arrives with its [`MessageInfo`].
#[derive(Debug)]
pub struct StrictCdr<M>(PhantomData<M>);

impl<M> Clone for StrictCdr<M> {
    fn clone(&self) -> Self {
        Self(PhantomData)
    }
}

impl<M> DeserializerAdapter<Sample<M>> for StrictCdr<M> {
    type Error = CdrError;
    type Decoded = Sample<M>;

    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &ENCODINGS
    }

    fn transform_decoded(decoded: Sample<M>) -> Sample<M> {
        decoded
    }
}

impl<M: RosMessage> DefaultDecoder<Sample<M>> for StrictCdr<M> {
    type Decoder = Self;
    const DECODER: Self = Self(PhantomData);
}

impl<M: RosMessage> Decode<'_, Sample<M>> for StrictCdr<M> {
    type Error = CdrError;

    fn decode_bytes(self, bytes: &[u8], encoding: RepresentationIdentifier) -> Result<Sample<M>, CdrError> {
        Ok(match cdr::decode_parts(encoding.to_bytes(), bytes) {
            Ok(m) => Sample::Message(m),
            Err(e) => Sample::Undecodable(e),
        })
    }
}

/// One input's reader.
type Reader<M> = SimpleDataReader<Sample<M>, StrictCdr<M>>;

/// The last sequence number taken from each writer of one input, and the samples that failed
/// without naming their writer.
#[derive(Debug, Default)]
struct Gaps {
    newest: HashMap<Gid, i64>,
    /// Undecodable samples taken without a writer and sequence number (an undefined
    /// representation identifier): each explains one sample of a later gap on this input.
    unexplained: u64,
}

impl Gaps {
    /// How many samples of this writer DDS dropped before this one (RTPS numbers each writer's
    /// samples from 1; a sample older than the newest taken changes nothing), less the
    /// [`Gaps::unexplained`] samples the gap holds.
    fn lost(&mut self, info: &MessageInfo) -> u64 {
        let seq = info.sequence_number();
        let newest = self.newest.entry(info.publisher_gid()).or_insert(0);
        if seq <= *newest {
            return 0;
        }
        let gap = u64::try_from(seq - *newest - 1).unwrap_or(0);
        *newest = seq;
        let explained = gap.min(self.unexplained);
        self.unexplained -= explained;
        gap - explained
    }
}

/// Takes one sample of `input`, counts (and logs) what DDS dropped before it and records it; sets
/// `progressed` when there was a sample (an undecodable one is counted and gives `None`).
fn take<M: RosMessage + HasHeader + 'static>(
    reader: &Reader<M>,
    input: Input,
    gaps: &mut Gaps,
    engine: &mut Engine,
    recorder: &mut Option<Recorder<BufWriter<File>>>,
    progressed: &mut bool,
) -> Result<Option<M>, NodeError> {
    reader.drain_read_notifications();
    match reader.try_take_one() {
        Ok(Some(change)) => {
            *progressed = true;
            let info = MessageInfo::from(&change);
            let lost = gaps.lost(&info);
            if lost > 0 {
                engine.count_dds_lost(input, lost);
                warn!(?input, lost, seq = info.sequence_number(), counters = %engine.counters(), "samples dropped by DDS");
            }
            match change.into_value() {
                Sample::Message(m) => {
                    if let Some(r) = recorder.as_mut() {
                        let kind = match input {
                            Input::Latent => Kind::Latent,
                            Input::Action => Kind::Action,
                            Input::Reset => Kind::Reset,
                        };
                        r.write(kind, now_ns(), &m).map_err(err("recording"))?;
                    }
                    Ok(Some(m))
                }
                Sample::Undecodable(e) => {
                    engine.count_undecodable(input);
                    warn!(?input, seq = info.sequence_number(), "a sample did not decode: {e}");
                    Ok(None)
                }
            }
        }
        Ok(None) => Ok(None),
        Err(e) => {
            *progressed = true;
            engine.count_undecodable(input);
            gaps.unexplained += 1;
            warn!(?input, "a sample did not decode, without its writer: {e:?}");
            Ok(None)
        }
    }
}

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

/// Runs the node until `stop` is set; returns the counters and what is still pending.
///
/// # Errors
/// Settings, corrector, DDS or recording setup failed, or the recording could not be written.
#[allow(clippy::too_many_lines)]
pub fn run(config: &NodeConfig, stop: &Arc<AtomicBool>) -> Result<Summary, NodeError> {
    // A `ReplayError` names its part itself ("settings: ...").
    let (settings, model) = RunSettings::from_node(config).map_err(|e| NodeError(e.to_string()))?;
    let mut engine: Engine = settings.engine(model).map_err(err("monitor"))?;
    let mut recorder = match &config.record.path {
        Some(path) => {
            let info = settings.to_info(&[]).map_err(|e| NodeError(e.to_string()))?;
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
    let reset_t = topic(&node, &config.topics.reset, EpisodeReset::NAME, qos(config.qos.reset, depth))?;
    // The readers take their topic's QoS, as ros2-client's subscriptions do.
    let subscriber =
        context.domain_participant().create_subscriber(&QosPolicies::qos_none()).map_err(err("subscriber"))?;
    let mut latents: Reader<LatentFrame> =
        subscriber.create_simple_datareader_no_key(&latents_t, None).map_err(err("reader"))?;
    let mut actions: Reader<ExecutedAction> =
        subscriber.create_simple_datareader_no_key(&actions_t, None).map_err(err("reader"))?;
    let mut resets: Reader<EpisodeReset> =
        subscriber.create_simple_datareader_no_key(&reset_t, None).map_err(err("reader"))?;
    let reports = node.create_publisher::<StepReport>(&reports_t, None).map_err(err("publisher"))?;
    let interrupts = node.create_publisher::<InterruptEvent>(&interrupts_t, None).map_err(err("publisher"))?;

    let mut poll = Poll::new().map_err(err("poll"))?;
    poll.registry().register(&mut latents, Token(1), Interest::READABLE).map_err(err("poll"))?;
    poll.registry().register(&mut actions, Token(2), Interest::READABLE).map_err(err("poll"))?;
    poll.registry().register(&mut resets, Token(3), Interest::READABLE).map_err(err("poll"))?;
    let (mut latent_gaps, mut action_gaps, mut reset_gaps) = (Gaps::default(), Gaps::default(), Gaps::default());
    let mut events = Events::with_capacity(16);
    let dims = engine.dims();
    info!(
        node = %config.node_name, latents = %config.topics.latents, actions = %config.topics.actions,
        reports = %config.topics.reports, interrupts = %config.topics.interrupts, reset = %config.topics.reset,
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
        // Drain the readers (edge-triggered): resets, latents, actions, in arrival order within each.
        loop {
            let mut progressed = false;
            if let Some(m) = take(&resets, Input::Reset, &mut reset_gaps, &mut engine, &mut recorder, &mut progressed)?
            {
                let _ = engine.reset(&m);
            }
            if let Some(m) =
                take(&latents, Input::Latent, &mut latent_gaps, &mut engine, &mut recorder, &mut progressed)?
                && let Ok(Some(out)) = engine.on_latent(m)
            {
                publish(out, &mut recorder)?;
            }
            if let Some(a) =
                take(&actions, Input::Action, &mut action_gaps, &mut engine, &mut recorder, &mut progressed)?
                && let Ok(Some(out)) = engine.on_action(a)
            {
                publish(out, &mut recorder)?;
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
    let (pending_latents, pending_actions) = engine.pending();
    info!(counters = %engine.counters(), pending_latents, pending_actions, "stopped");
    Ok(Summary { counters: *engine.counters(), pending_latents, pending_actions })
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

#[cfg(test)]
mod tests {
    use super::*;

    fn info(writer: u8, seq: i64) -> MessageInfo {
        MessageInfo::new(None, None, seq, Gid::from([writer; 16]), None)
    }

    #[test]
    fn gaps_in_each_writers_sequence_numbers_are_the_dds_drops() {
        let mut g = Gaps::default();
        let lost: Vec<u64> = [(1, 1), (1, 2), (2, 3), (1, 5), (1, 4), (2, 4), (1, 9), (1, 9)]
            .into_iter()
            .map(|(w, s)| g.lost(&info(w, s)))
            .collect();
        // writer 1: 1, 2, then 3 and 4 lost (4 comes late: not counted again), 6..8 lost;
        // writer 2 starts at 3: 1 and 2 were lost (or written before the node matched it).
        assert_eq!(lost, [0, 0, 2, 2, 0, 0, 3, 0]);
    }

    #[test]
    fn a_sample_that_failed_without_its_writer_explains_one_sample_of_the_next_gap() {
        let mut g = Gaps::default();
        assert_eq!(g.lost(&info(1, 1)), 0);
        g.unexplained += 2;
        // 2..=4 missing: two of them were the failed samples, one was lost.
        assert_eq!(g.lost(&info(1, 5)), 1);
        assert_eq!(g.unexplained, 0);
        g.unexplained += 1;
        assert_eq!((g.lost(&info(1, 6)), g.unexplained), (0, 1), "no gap: nothing to explain yet");
        assert_eq!((g.lost(&info(1, 8)), g.unexplained), (0, 0));
    }

    #[test]
    fn the_strict_decoder_hands_over_what_it_refused() {
        let good = cdr::encode(&EpisodeReset::default()).unwrap();
        let decode = |id: RepresentationIdentifier, body: &[u8]| {
            StrictCdr::<EpisodeReset>::DECODER.decode_bytes(body, id).unwrap()
        };
        assert!(matches!(decode(RepresentationIdentifier::CDR_LE, &good[4..]), Sample::Message(_)));
        for (id, body) in [
            (RepresentationIdentifier::PL_CDR_LE, &good[4..]),
            (RepresentationIdentifier::CDR_LE, &good[4..good.len() - 4]),
        ] {
            assert!(matches!(decode(id, body), Sample::Undecodable(_)), "{id:?} {body:?}");
        }
    }
}
