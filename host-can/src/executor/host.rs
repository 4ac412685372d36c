//! What the host (Python, ROS, a test) plugs into the executor: latents, replans and the monitor.
//!
//! Every method here is called from inside [`super::Executor::tick`], so implementations must not
//! block and should not allocate: a `LatentSource` copies a latent the host already has, a
//! `Replanner` hands a request to another thread (or a queue) and later delivers the chunk through
//! [`Replanner::poll`]. [`ChannelReplanner`] is such a queue over `std::sync::mpsc` bounded channels.

use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

use vla_corrector_core::{Event, Guidance, Monitor, Predictor};

use super::chunk::{Action, Chunk};
use super::feedback::JointState;

/// Why the executor asks for a new chunk.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ReplanReason {
    /// The loop just started (mode confirmed) and holds the measured pose.
    Start,
    /// The monitor fired an Interrupt: the rest of the chunk was dropped.
    Interrupt,
    /// The chunk ran to its end; the loop holds its last action.
    ChunkDone,
    /// The last chunk was refused (an action outside the joint limits or the workspace).
    ChunkRefused,
    /// Joint feedback came back after a watchdog hold; the old chunk was dropped.
    FeedbackRecovered,
}

/// What the executor tells the replanner; borrowed for the duration of [`Replanner::request`].
#[derive(Clone, Copy, Debug)]
pub struct ReplanRequest<'a> {
    /// Why.
    pub reason: ReplanReason,
    /// Policy steps executed so far (the monitor's step count when it is fed every step).
    pub policy_step: u64,
    /// The executor's clock at the request, since its epoch.
    pub at: Duration,
    /// The latest complete joint feedback, if any (degrees).
    pub measured: Option<JointState>,
    /// The joint target the loop now holds, degrees: the new chunk starts from here.
    pub hold_deg: [f64; 6],
    /// The monitor's Online Gradient Guidance payload after an Interrupt (`None` otherwise).
    pub guidance: Option<Guidance<'a>>,
}

/// Serves replans: called inside the tick, must not block.
pub trait Replanner<const N: usize> {
    /// A new chunk is wanted; start computing it (elsewhere). Called once per request.
    fn request(&mut self, request: &ReplanRequest<'_>);

    /// Writes a chunk into `out` and returns `true` when one is ready (polled every tick, also while
    /// streaming: a chunk delivered then replaces the current one at once). `false`: nothing yet.
    fn poll(&mut self, out: &mut Chunk<N>) -> bool;
}

/// What the executor tells the latent source at a policy step.
#[derive(Clone, Copy, Debug)]
pub struct LatentContext<'a> {
    /// The policy step index (0-based, counted over the whole run).
    pub policy_step: u64,
    /// The index of the action inside the current chunk.
    pub chunk_index: usize,
    /// The action whose execution begins now (`a_t`).
    pub action: &'a Action,
    /// The latest complete joint feedback (degrees), if any.
    pub measured: Option<JointState>,
    /// The executor's clock, since its epoch.
    pub at: Duration,
}

/// Supplies the latent `Z_t` the monitor needs once per policy step.
pub trait LatentSource {
    /// Writes `Z_t` (the monitor's `L * D` floats) into `out` and returns `true`, or `false` when no
    /// latent is available for this step (the step is then not fed to the monitor, and counted).
    fn latent(&mut self, context: &LatentContext<'_>, out: &mut [f32]) -> bool;
}

/// A monitor as the executor drives it: once per policy step, `(Z_t, a_t)` in, an event out.
pub trait ChunkMonitor {
    /// `L * D`, the latent length.
    fn latent_len(&self) -> usize;
    /// `A`, the action length the monitor takes (at most 7: J1..J6 in degrees, then the gripper
    /// stroke in mm, 0 when the action has none).
    fn action_len(&self) -> usize;
    /// One policy step; `None` when the monitor refused the input (wrong length, non-finite, a
    /// failed prediction): counted, never fatal.
    fn observe(&mut self, z: &[f32], a: &[f32]) -> Option<(Event, Option<f64>)>;
    /// The guidance payload after an Interrupt.
    fn guidance(&self) -> Option<Guidance<'_>>;
    /// Episode start (called by [`super::Executor::reset`]).
    fn reset(&mut self);
}

impl<P: Predictor, S: AsRef<[f32]> + AsMut<[f32]>, const W: usize> ChunkMonitor for Monitor<P, S, W> {
    fn latent_len(&self) -> usize {
        self.dims().latent_len()
    }

    fn action_len(&self) -> usize {
        self.dims().action()
    }

    fn observe(&mut self, z: &[f32], a: &[f32]) -> Option<(Event, Option<f64>)> {
        let report = self.step(z, a).ok()?;
        let score = match report.score {
            vla_corrector_core::Score::Defined(s) => Some(s),
            vla_corrector_core::Score::Undefined(_) => None,
        };
        Some((report.event, score))
    }

    fn guidance(&self) -> Option<Guidance<'_>> {
        Monitor::guidance(self)
    }

    fn reset(&mut self) {
        Monitor::reset(self);
    }
}

/// No monitor: chunks run to their end, never interrupted.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoMonitor;

impl ChunkMonitor for NoMonitor {
    fn latent_len(&self) -> usize {
        0
    }

    fn action_len(&self) -> usize {
        0
    }

    fn observe(&mut self, _z: &[f32], _a: &[f32]) -> Option<(Event, Option<f64>)> {
        Some((Event::None, None))
    }

    fn guidance(&self) -> Option<Guidance<'_>> {
        None
    }

    fn reset(&mut self) {}
}

/// No latents: the monitor is never fed (use with [`NoMonitor`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoLatents;

impl LatentSource for NoLatents {
    fn latent(&mut self, _context: &LatentContext<'_>, _out: &mut [f32]) -> bool {
        false
    }
}

/// A replan request as it crosses a thread: [`ReplanRequest`] without the borrowed guidance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OwnedReplanRequest {
    /// Why.
    pub reason: ReplanReason,
    /// Policy steps executed so far.
    pub policy_step: u64,
    /// The executor's clock at the request.
    pub at: Duration,
    /// The latest complete joint feedback, if any.
    pub measured: Option<JointState>,
    /// The joint target the loop holds (degrees).
    pub hold_deg: [f64; 6],
}

/// The executor's end of a pair of bounded channels: requests out, chunks in. Sending and receiving
/// on a bounded `std::sync::mpsc` channel never blocks here (`try_send`, `try_recv`) and does not
/// allocate (the buffer is allocated when the channel is made).
#[derive(Debug)]
pub struct ChannelReplanner<const N: usize> {
    requests: SyncSender<OwnedReplanRequest>,
    chunks: Receiver<Chunk<N>>,
    /// Requests lost because the host's queue was full or gone.
    pub lost_requests: u64,
}

/// The host's end: receives requests, sends chunks (from any thread).
#[derive(Debug)]
pub struct ReplanServer<const N: usize> {
    /// Requests from the executor.
    pub requests: Receiver<OwnedReplanRequest>,
    /// Chunks for the executor.
    pub chunks: SyncSender<Chunk<N>>,
}

/// A connected [`ChannelReplanner`] / [`ReplanServer`] pair, each channel holding `capacity`
/// messages (at least 1).
#[must_use]
pub fn replan_channel<const N: usize>(capacity: usize) -> (ChannelReplanner<N>, ReplanServer<N>) {
    let (rq_tx, rq_rx) = sync_channel(capacity.max(1));
    let (ch_tx, ch_rx) = sync_channel(capacity.max(1));
    (
        ChannelReplanner { requests: rq_tx, chunks: ch_rx, lost_requests: 0 },
        ReplanServer { requests: rq_rx, chunks: ch_tx },
    )
}

impl<const N: usize> Replanner<N> for ChannelReplanner<N> {
    fn request(&mut self, r: &ReplanRequest<'_>) {
        let owned = OwnedReplanRequest {
            reason: r.reason,
            policy_step: r.policy_step,
            at: r.at,
            measured: r.measured,
            hold_deg: r.hold_deg,
        };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = self.requests.try_send(owned) {
            self.lost_requests += 1;
        }
    }

    fn poll(&mut self, out: &mut Chunk<N>) -> bool {
        match self.chunks.try_recv() {
            Ok(c) => {
                *out = c;
                true
            }
            Err(_) => false,
        }
    }
}
