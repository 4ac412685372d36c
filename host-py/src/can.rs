//! `PiperLoop`: the `PiPER` chunk executor of `vla-corrector-can` on its own thread, driven from Python.
//!
//! The Rust loop keeps the timing: [`vla_corrector_can::executor::driver::Driver`] ticks the
//! [`Executor`] at `tick_hz` on a thread that never takes the GIL. Python talks to it only through
//! non-blocking queues and slots made before the thread starts:
//!
//! * chunks in: a bounded channel of `Chunk<CHUNK_CAPACITY>` (`submit_chunk`);
//! * latents in: one slot holding the newest latent (`push_latent`); the tick takes it at a policy
//!   step with `try_lock` (a latent pushed since the last policy step is used once; none, or the slot
//!   busy that instant: the step is not fed to the monitor and counted as `latent_unavailable`);
//! * replan requests out: a bounded channel (`poll_replan`); after an Interrupt the guidance payload
//!   travels in one of a few buffers allocated up front (a free list returns them), so the tick copies
//!   it without allocating;
//! * events and state out: a bounded event channel (`poll_events`, overflow counted) and a snapshot
//!   the tick refreshes with `try_lock` (`state`);
//! * `emergency_stop()` is the executor's `EStopHandle` (the next tick sends 0x150); `stop()` asks the
//!   thread to stop the executor and returns the driver's timing.
//!
//! The monitor, when there is one, is the core `Monitor` over the `Corrector` (no Python callable: that
//! would need the GIL inside the tick).

use std::ops::ControlFlow;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use vla_corrector_can::executor::driver::{Driver, Percentiles, Timing};
use vla_corrector_can::executor::{
    Action, Chunk, ChunkMonitor, Executor, ExecutorConfig, LatentContext, LatentSource, LoopEvent, LoopState,
    OwnedReplanRequest, ReplanReason, ReplanRequest, Replanner, Stats, StopAction,
};
use vla_corrector_can::kinematics::Workspace;
use vla_corrector_can::transport::udp_multicast::{UdpMulticastBus, UdpMulticastConfig};
use vla_corrector_can::{BusError, BusState, CanBus, Frame};
use vla_corrector_core::corrector::{Corrector, CorrectorPredictor};
use vla_corrector_core::{DetectorConfig, Event, Guidance, LagDims, Monitor};

use crate::arrays::{borrow_f32, latent_axes};
use crate::config::{CAPACITY, PyDetectorConfig};
use crate::corrector::{PyCorrector, SharedWeights};

/// The most actions one chunk may hold.
pub const CHUNK_CAPACITY: usize = 256;
/// Guidance buffers (Interrupts whose payload Python has not taken yet).
const GUIDANCE_POOL: usize = 4;
/// Replan requests and chunks queued at most.
const QUEUE: usize = 8;
/// Events queued at most (about 20 s of a busy 200 Hz loop); more are counted, not kept.
const EVENT_QUEUE: usize = 4096;
/// The driver runs in segments this long; `stop()` reports the last segment's percentiles.
const SEGMENT_SECONDS: f64 = 600.0;

type LoopChunk = Chunk<CHUNK_CAPACITY>;

/// A bus chosen by name at run time.
enum AnyBus {
    Udp(UdpMulticastBus),
    #[cfg(target_os = "linux")]
    SocketCan(vla_corrector_can::transport::socketcan::SocketCanBus),
}

impl CanBus for AnyBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        match self {
            Self::Udp(b) => b.send(frame),
            #[cfg(target_os = "linux")]
            Self::SocketCan(b) => b.send(frame),
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        match self {
            Self::Udp(b) => b.recv(timeout),
            #[cfg(target_os = "linux")]
            Self::SocketCan(b) => b.recv(timeout),
        }
    }

    fn state(&self) -> BusState {
        match self {
            Self::Udp(b) => b.state(),
            #[cfg(target_os = "linux")]
            Self::SocketCan(b) => b.state(),
        }
    }
}

type CorrectorMonitor = Monitor<CorrectorPredictor<SharedWeights, Vec<f32>>, Vec<f32>, CAPACITY>;

/// No monitor, or the core monitor over the corrector.
enum LoopMonitor {
    Off,
    Corrector(Box<CorrectorMonitor>),
}

impl ChunkMonitor for LoopMonitor {
    fn latent_len(&self) -> usize {
        match self {
            Self::Off => 0,
            Self::Corrector(m) => m.dims().latent_len(),
        }
    }

    fn action_len(&self) -> usize {
        match self {
            Self::Off => 0,
            Self::Corrector(m) => m.dims().action(),
        }
    }

    fn observe(&mut self, z: &[f32], a: &[f32]) -> Option<(Event, Option<f64>)> {
        match self {
            Self::Off => Some((Event::None, None)),
            Self::Corrector(m) => ChunkMonitor::observe(m.as_mut(), z, a),
        }
    }

    fn guidance(&self) -> Option<Guidance<'_>> {
        match self {
            Self::Off => None,
            Self::Corrector(m) => m.guidance(),
        }
    }

    fn reset(&mut self) {
        if let Self::Corrector(m) = self {
            m.reset();
        }
    }
}

/// The newest latent pushed from Python.
struct LatentSlot {
    data: Vec<f32>,
    fresh: bool,
}

/// The executor's end of the latent slot.
struct SlotLatents {
    slot: Arc<Mutex<LatentSlot>>,
}

impl LatentSource for SlotLatents {
    fn latent(&mut self, _context: &LatentContext<'_>, out: &mut [f32]) -> bool {
        let Ok(mut slot) = self.slot.try_lock() else { return false };
        if !slot.fresh || slot.data.len() != out.len() {
            return false;
        }
        out.copy_from_slice(&slot.data);
        slot.fresh = false;
        true
    }
}

/// The guidance payload of one Interrupt, in a buffer allocated up front.
struct GuidanceBuf {
    latent: Vec<f32>,
    expected: Vec<f32>,
    deviation: Vec<f32>,
    target: Vec<f32>,
}

/// A replan request as it crosses to Python.
struct Request {
    owned: OwnedReplanRequest,
    guidance: Option<Box<GuidanceBuf>>,
}

/// The executor's replanner: requests out, chunks in, guidance through the buffer pool.
struct QueueReplanner {
    requests: SyncSender<Request>,
    chunks: Receiver<LoopChunk>,
    pool: Receiver<Box<GuidanceBuf>>,
    counters: Arc<Counters>,
}

impl Replanner<CHUNK_CAPACITY> for QueueReplanner {
    fn request(&mut self, r: &ReplanRequest<'_>) {
        let guidance = r.guidance.and_then(|g| {
            let Ok(mut buf) = self.pool.try_recv() else {
                self.counters.guidance_dropped.fetch_add(1, Ordering::Relaxed);
                return None;
            };
            for (dst, src) in [
                (&mut buf.latent, g.latent),
                (&mut buf.expected, g.expected),
                (&mut buf.deviation, g.deviation),
                (&mut buf.target, g.target),
            ] {
                if dst.len() == src.len() {
                    dst.copy_from_slice(src);
                }
            }
            Some(buf)
        });
        let owned = OwnedReplanRequest {
            reason: r.reason,
            policy_step: r.policy_step,
            at: r.at,
            measured: r.measured,
            hold_deg: r.hold_deg,
        };
        if let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) =
            self.requests.try_send(Request { owned, guidance })
        {
            self.counters.requests_lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn poll(&mut self, out: &mut LoopChunk) -> bool {
        match self.chunks.try_recv() {
            Ok(c) => {
                *out = c;
                true
            }
            Err(_) => false,
        }
    }
}

/// Counters the loop thread updates without locks.
#[derive(Default)]
struct Counters {
    events_lost: AtomicU64,
    requests_lost: AtomicU64,
    guidance_dropped: AtomicU64,
}

/// What the tick publishes for `state()`.
#[derive(Clone, Copy)]
struct Snapshot {
    now: Duration,
    state: LoopState,
    stats: Stats,
    policy_step: u64,
    target_deg: Option<[f64; 6]>,
    measured_deg: Option<[f64; 6]>,
    feedback_age: Option<Duration>,
    bus: BusState,
    chunk_len: usize,
}

type LoopExecutor = Executor<AnyBus, LoopMonitor, SlotLatents, QueueReplanner, CHUNK_CAPACITY>;

/// The lower-case name of a reason.
const fn reason_name(r: ReplanReason) -> &'static str {
    match r {
        ReplanReason::Start => "start",
        ReplanReason::Interrupt => "interrupt",
        ReplanReason::ChunkDone => "chunk_done",
        ReplanReason::ChunkRefused => "chunk_refused",
        ReplanReason::FeedbackRecovered => "feedback_recovered",
    }
}

/// The variant name of an event (`"Interrupt"`, `"StateChanged"`, ...).
fn event_name(e: &LoopEvent) -> String {
    let debug = format!("{e:?}");
    debug.split([' ', '(', '{']).next().unwrap_or("").to_owned()
}

/// The variant name of a state (`"Streaming"`, `"Stopped"`, ...).
fn state_name(s: &LoopState) -> &'static str {
    match s {
        LoopState::Idle => "Idle",
        LoopState::Enabling { .. } => "Enabling",
        LoopState::Streaming => "Streaming",
        LoopState::Holding { .. } => "Holding",
        LoopState::Stopped { .. } => "Stopped",
        LoopState::Faulted { .. } => "Faulted",
    }
}

/// The `AgileX` `PiPER` chunk executor of `vla-corrector-can`, run by Rust on its own thread.
///
/// Opens the bus (`transport="udp_multicast"`, `channel` the IPv4 group, default `239.74.163.2`, `port`
/// 43113: python-can's wire format, the emulator `piper-emulator`; or `transport="socketcan"`,
/// `channel` the interface, default `can0`: a real arm), starts the loop (enable + CAN/MOVE J mode,
/// then holding the measured pose until a chunk arrives) at `tick_hz`, and returns. Chunks are
/// joint targets in degrees (`(n, 6)`, or `(n, 7)` with the gripper stroke in mm), `radians=True`
/// converts. With a `corrector`, the core monitor (`k`, `tokens`, `detector`, default the `paper`
/// preset) is fed once per policy step with the newest latent from `push_latent` and the action
/// (J1.. in degrees, then the gripper), and an Interrupt truncates the chunk and asks for a guided
/// replan. Every safety rule of the executor applies (joint limits, step limit `max_step_deg`,
/// feedback watchdog, arm faults, `workspace`: `"default"`, `None`, `("box", min_xyz, max_xyz)` or
/// `("cylinder", radius, z_min, z_max)` in mm).
#[pyclass(name = "PiperLoop", module = "vla_corrector._native")]
pub struct PyPiperLoop {
    chunks: SyncSender<LoopChunk>,
    requests: Mutex<Receiver<Request>>,
    pool: SyncSender<Box<GuidanceBuf>>,
    events: Mutex<Receiver<(Duration, LoopEvent)>>,
    latent: Arc<Mutex<LatentSlot>>,
    snapshot: Arc<Mutex<Option<Snapshot>>>,
    counters: Arc<Counters>,
    stop_flag: Arc<AtomicBool>,
    estop: vla_corrector_can::executor::EStopHandle,
    thread: Option<JoinHandle<Timing>>,
    timing: Option<Timing>,
    shape: [usize; 2],
    action_len: usize,
}

fn open_bus(transport: &str, channel: Option<&str>, port: u16) -> PyResult<AnyBus> {
    // An open error names the transport and its target itself ("cannot open socketcan can0: ...").
    let os = |e: BusError| match e {
        BusError::Open { .. } => PyOSError::new_err(e.to_string()),
        other => PyOSError::new_err(format!("{transport}: {other}")),
    };
    match transport {
        "udp_multicast" => {
            let mut config = UdpMulticastConfig { port, ..UdpMulticastConfig::default() };
            if let Some(c) = channel {
                config.group = c
                    .parse()
                    .map_err(|_| PyValueError::new_err(format!("channel: {c:?} is no IPv4 multicast group")))?;
            }
            UdpMulticastBus::open(&config).map(AnyBus::Udp).map_err(os)
        }
        #[cfg(target_os = "linux")]
        "socketcan" => vla_corrector_can::transport::socketcan::SocketCanBus::open(
            channel.unwrap_or("can0"),
            Duration::from_millis(50),
        )
        .map(AnyBus::SocketCan)
        .map_err(os),
        other => {
            Err(PyValueError::new_err(format!("transport: expected \"udp_multicast\" or \"socketcan\", got {other:?}")))
        }
    }
}

fn parse_workspace(obj: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Workspace>> {
    let Some(obj) = obj else { return Ok(None) };
    if let Ok(s) = obj.extract::<String>() {
        return if s == "default" {
            Ok(Some(Workspace::DEFAULT))
        } else {
            Err(PyValueError::new_err(format!("workspace: expected \"default\", None or a tuple, got {s:?}")))
        };
    }
    let bad = || {
        PyTypeError::new_err("workspace: expected (\"box\", min_xyz, max_xyz) or (\"cylinder\", radius, z_min, z_max)")
    };
    let kind: String = obj.get_item(0).and_then(|k| k.extract()).map_err(|_| bad())?;
    let w = match kind.as_str() {
        "box" => {
            let (_, min_mm, max_mm): (String, [f64; 3], [f64; 3]) = obj.extract().map_err(|_| bad())?;
            Workspace::Box { min_mm, max_mm }
        }
        "cylinder" => {
            let (_, radius_mm, z_min_mm, z_max_mm): (String, f64, f64, f64) = obj.extract().map_err(|_| bad())?;
            Workspace::Cylinder { radius_mm, z_min_mm, z_max_mm }
        }
        _ => return Err(bad()),
    };
    w.validate().map_err(|e| PyValueError::new_err(format!("{e}")))?;
    Ok(Some(w))
}

fn percentiles<'py>(py: Python<'py>, p: &Percentiles) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    let us = |x: Duration| x.as_secs_f64() * 1e6;
    d.set_item("p50_us", us(p.p50))?;
    d.set_item("p99_us", us(p.p99))?;
    d.set_item("max_us", us(p.max))?;
    Ok(d)
}

fn stats_dict<'py>(py: Python<'py>, s: &Stats) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    macro_rules! put {
        ($($f:ident),*) => { $( d.set_item(stringify!($f), s.$f)?; )* };
    }
    put!(
        ticks,
        frames_sent,
        frames_received,
        step_limited_ticks,
        policy_steps,
        monitor_steps,
        skipped_policy_steps,
        latent_unavailable,
        monitor_refused,
        interrupts,
        replans,
        chunks,
        chunks_refused,
        error_frames,
        tx_queue_full,
        decode_errors,
        event_overflows,
        drain_limit_hits
    );
    Ok(d)
}

fn array6(py: Python<'_>, v: Option<[f64; 6]>) -> Option<Bound<'_, PyArray1<f64>>> {
    v.map(|v| PyArray1::from_slice(py, &v))
}

impl PyPiperLoop {
    fn take_timing(&mut self) -> Option<Timing> {
        if let Some(t) = self.thread.take() {
            self.timing = t.join().ok();
        }
        self.timing
    }
}

#[pymethods]
impl PyPiperLoop {
    #[new]
    #[pyo3(signature = (
        transport = "udp_multicast",
        *,
        channel = None,
        port = 43113,
        tick_hz = 200.0,
        policy_hz = 10.0,
        speed_percent = 50,
        max_step_deg = 0.5,
        workspace = None,
        stop_action = "emergency_stop",
        corrector = None,
        k = 1,
        tokens = 1,
        detector = None,
    ))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        transport: &str,
        channel: Option<&str>,
        port: u16,
        tick_hz: f64,
        policy_hz: f64,
        speed_percent: u8,
        max_step_deg: f64,
        workspace: Option<&Bound<'_, PyAny>>,
        stop_action: &str,
        corrector: Option<&PyCorrector>,
        k: usize,
        tokens: usize,
        detector: Option<&PyDetectorConfig>,
    ) -> PyResult<Self> {
        let stop_action = match stop_action {
            "emergency_stop" => StopAction::EmergencyStop,
            "disable" => StopAction::Disable,
            "none" => StopAction::None,
            other => {
                return Err(PyValueError::new_err(format!(
                    "stop_action: expected \"emergency_stop\", \"disable\" or \"none\", got {other:?}"
                )));
            }
        };
        // `workspace=None` from Python means the default cylinder unless the caller passes "off".
        let workspace = match workspace {
            Some(w) if w.extract::<String>().is_ok_and(|s| s == "off") => None,
            Some(w) => parse_workspace(Some(w))?,
            None => Some(Workspace::DEFAULT),
        };
        let config = ExecutorConfig {
            tick_hz,
            policy_hz,
            speed_percent,
            max_step_deg,
            stop_action,
            workspace,
            ..ExecutorConfig::default()
        };
        config.validate().map_err(|e| PyValueError::new_err(format!("{e}")))?;
        let (monitor, shape) = match corrector {
            None => (LoopMonitor::Off, [0, 0]),
            Some(c) => {
                let corrector: Corrector<SharedWeights> = c.inner.clone();
                let cfg = *corrector.config();
                let dims = LagDims::new(k, tokens, cfg.token_dim(), cfg.action_dim())
                    .map_err(|e| PyValueError::new_err(format!("{e}")))?;
                let len = corrector
                    .workspace_len(tokens)
                    .ok_or_else(|| PyValueError::new_err("tokens: the corrector workspace would overflow"))?;
                let detector: DetectorConfig = detector.map_or_else(DetectorConfig::paper, |d| d.inner);
                let monitor = Monitor::new(
                    dims,
                    detector,
                    CorrectorPredictor::new(corrector, vec![0.0; len]),
                    vec![0.0; dims.monitor_storage_len()],
                )
                .map_err(|e| PyValueError::new_err(format!("monitor: {e:?}")))?;
                (LoopMonitor::Corrector(Box::new(monitor)), [tokens, cfg.token_dim()])
            }
        };
        let latent_len = shape[0] * shape[1];
        let action_len = monitor.action_len();
        let bus = open_bus(transport, channel, port)?;

        let counters = Arc::new(Counters::default());
        let (rq_tx, rq_rx) = sync_channel(QUEUE);
        let (ch_tx, ch_rx) = sync_channel(QUEUE);
        let (pool_tx, pool_rx) = sync_channel(GUIDANCE_POOL);
        for _ in 0..GUIDANCE_POOL {
            let v = || vec![0.0f32; latent_len];
            let _ = pool_tx.try_send(Box::new(GuidanceBuf { latent: v(), expected: v(), deviation: v(), target: v() }));
        }
        let (ev_tx, ev_rx) = sync_channel(EVENT_QUEUE);
        let latent = Arc::new(Mutex::new(LatentSlot { data: vec![0.0; latent_len], fresh: false }));
        let replanner =
            QueueReplanner { requests: rq_tx, chunks: ch_rx, pool: pool_rx, counters: Arc::clone(&counters) };
        let mut exec: LoopExecutor =
            Executor::new(bus, monitor, SlotLatents { slot: Arc::clone(&latent) }, replanner, config)
                .map_err(|e| PyValueError::new_err(format!("{e}")))?;
        exec.start().map_err(|e| PyRuntimeError::new_err(format!("start: {e:?}")))?;
        let estop = exec.estop_handle();
        let snapshot = Arc::new(Mutex::new(None));
        let stop_flag = Arc::new(AtomicBool::new(false));
        let thread = {
            let (snapshot, stop_flag, counters) =
                (Arc::clone(&snapshot), Arc::clone(&stop_flag), Arc::clone(&counters));
            std::thread::Builder::new()
                .name("vlac-piper-loop".into())
                .spawn(move || run_loop(exec, &snapshot, &stop_flag, &counters, &ev_tx))
                .map_err(|e| PyOSError::new_err(format!("spawn the loop thread: {e}")))?
        };
        Ok(Self {
            chunks: ch_tx,
            requests: Mutex::new(rq_rx),
            pool: pool_tx,
            events: Mutex::new(ev_rx),
            latent,
            snapshot,
            counters,
            stop_flag,
            estop,
            thread: Some(thread),
            timing: None,
            shape,
            action_len,
        })
    }

    /// Queues a chunk for the loop: joint targets in degrees, shape `(n, 6)` or `(n, 7)` (the last
    /// column the gripper stroke in mm), any float dtype; `radians=True` for joints in radians. The
    /// loop checks it whole (joint limits, workspace) when it takes it; a chunk taken while another
    /// streams replaces it at once. Raises `ValueError` for a wrong shape, a non-finite value or more
    /// than `chunk_capacity` actions, `RuntimeError` when the queue is full or the loop has ended.
    #[pyo3(signature = (chunk, *, radians = false))]
    fn submit_chunk(&self, chunk: &Bound<'_, PyAny>, radians: bool) -> PyResult<()> {
        let np = chunk.py().import("numpy")?;
        let array = np.call_method1("asarray", (chunk, "float64"))?;
        let shape: Vec<usize> = array.getattr("shape")?.extract()?;
        let cols = match shape.as_slice() {
            [n, c @ (6 | 7)] if *n >= 1 => *c,
            _ => {
                return Err(PyValueError::new_err(format!(
                    "chunk: expected shape (n, 6) or (n, 7) with n >= 1, got {shape:?}"
                )));
            }
        };
        if shape[0] > CHUNK_CAPACITY {
            return Err(PyValueError::new_err(format!(
                "chunk: {} actions, the loop holds at most {CHUNK_CAPACITY}",
                shape[0]
            )));
        }
        let flat: Vec<f64> = array.call_method0("ravel")?.call_method0("tolist")?.extract()?;
        if let Some(i) = flat.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!("chunk: non-finite value at [{}, {}]", i / cols, i % cols)));
        }
        let mut c = LoopChunk::new();
        for row in flat.chunks(cols) {
            let mut joints = [0.0; 6];
            for (j, v) in joints.iter_mut().zip(row) {
                *j = if radians { v.to_degrees() } else { *v };
            }
            let action = Action { joints_deg: joints, gripper_mm: row.get(6).copied() };
            c.push(action).map_err(|e| PyValueError::new_err(format!("chunk: {e}")))?;
        }
        match self.chunks.try_send(c) {
            Ok(()) => Ok(()),
            Err(TrySendError::Full(_)) => Err(PyRuntimeError::new_err("submit_chunk: the chunk queue is full")),
            Err(TrySendError::Disconnected(_)) => Err(PyRuntimeError::new_err("submit_chunk: the loop has ended")),
        }
    }

    /// Hands the loop the newest latent `Z_t` (float32 `(L, D)` or flat `(L*D,)`), copied; it feeds
    /// the monitor at the next policy step (once). Raises without a monitor.
    fn push_latent(&self, z: &Bound<'_, PyAny>) -> PyResult<()> {
        if self.shape[0] == 0 {
            return Err(PyRuntimeError::new_err("push_latent: this loop has no monitor (pass corrector=...)"));
        }
        let view = borrow_f32(z, "z", &latent_axes(z, Some(self.shape[0]), self.shape[1]))?;
        let data = view.as_slice()?;
        if let Some(i) = data.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!("z: non-finite value at flat index {i}")));
        }
        let mut slot = self.latent.lock().unwrap_or_else(PoisonError::into_inner);
        slot.data.copy_from_slice(data);
        slot.fresh = true;
        Ok(())
    }

    /// The next replan request, waiting up to `timeout` seconds (0: poll), or `None`: a dict with
    /// `reason` (`"start"`, `"interrupt"`, `"chunk_done"`, `"chunk_refused"`, `"feedback_recovered"`),
    /// `policy_step`, `at` (seconds of the loop's clock), `measured_deg` (6 floats or `None`),
    /// `hold_deg` (the pose the loop holds: the new chunk starts there) and `guidance`: after an
    /// Interrupt `{"latent", "expected", "deviation", "target"}` float32 arrays of shape `(L, D)`
    /// (`Monitor.guidance()`), else `None`. The GIL is released while waiting.
    #[pyo3(signature = (timeout = 0.0))]
    fn poll_replan<'py>(&self, py: Python<'py>, timeout: f64) -> PyResult<Option<Bound<'py, PyDict>>> {
        let wait = Duration::try_from_secs_f64(timeout.max(0.0))
            .map_err(|_| PyValueError::new_err(format!("timeout: {timeout} is no duration")))?;
        let requests = &self.requests;
        let got = py.detach(|| {
            let requests = requests.lock().unwrap_or_else(PoisonError::into_inner);
            if wait.is_zero() {
                requests.try_recv().map_err(|e| matches!(e, TryRecvError::Disconnected))
            } else {
                requests.recv_timeout(wait).map_err(|e| matches!(e, RecvTimeoutError::Disconnected))
            }
        });
        let Ok(request) = got else { return Ok(None) };
        let d = PyDict::new(py);
        let q = request.owned;
        d.set_item("reason", reason_name(q.reason))?;
        d.set_item("policy_step", q.policy_step)?;
        d.set_item("at", q.at.as_secs_f64())?;
        d.set_item("measured_deg", array6(py, q.measured.map(|m| m.degrees)))?;
        d.set_item("hold_deg", PyArray1::from_slice(py, &q.hold_deg))?;
        match request.guidance {
            Some(buf) => {
                let g = PyDict::new(py);
                for (key, values) in [
                    ("latent", &buf.latent),
                    ("expected", &buf.expected),
                    ("deviation", &buf.deviation),
                    ("target", &buf.target),
                ] {
                    g.set_item(key, PyArray1::from_slice(py, values).reshape(self.shape)?)?;
                }
                let _ = self.pool.try_send(buf); // back to the free list
                d.set_item("guidance", g)?;
            }
            None => d.set_item("guidance", py.None())?,
        }
        Ok(Some(d))
    }

    /// Events since the last call (at most `max`), oldest first: `(at, name, detail)` with `at` in
    /// seconds of the loop's clock, `name` the event (`"StateChanged"`, `"PolicyStep"`, `"Interrupt"`,
    /// `"ReplanRequested"`, `"ChunkStarted"`, `"ChunkRefused"`, `"ChunkOutsideWorkspace"`,
    /// `"ChunkDone"`, `"StepLimited"`, `"StopActionSent"`, ...) and `detail` its Rust debug text.
    /// A tick's events are queued when the tick ends: they can arrive just after a replan request
    /// (or a `state()`) of the same tick.
    #[pyo3(signature = (max = 4096))]
    fn poll_events<'py>(&self, py: Python<'py>, max: usize) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        let events = self.events.lock().unwrap_or_else(PoisonError::into_inner);
        for _ in 0..max {
            let Ok((at, e)) = events.try_recv() else { break };
            list.append((at.as_secs_f64(), event_name(&e), format!("{e:?}")))?;
        }
        Ok(list)
    }

    /// The loop now: `state` (`"Idle"`, `"Enabling"`, `"Streaming"`, `"Holding"`, `"Stopped"`,
    /// `"Faulted"`), `detail` (its debug text, with the reason), `terminal`, `at` (seconds),
    /// `policy_step`, `chunk_len`, `target_deg`, `measured_deg` (arrays or `None`), `feedback_age`
    /// (seconds or `None`), `bus`, `stats` (the executor's counters), `events_lost`,
    /// `requests_lost`, `guidance_dropped`, `running`. `None` before the first tick.
    fn state<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let Some(s) = *self.snapshot.lock().unwrap_or_else(PoisonError::into_inner) else { return Ok(None) };
        let d = PyDict::new(py);
        d.set_item("state", state_name(&s.state))?;
        d.set_item("detail", format!("{:?}", s.state))?;
        d.set_item("terminal", s.state.is_terminal())?;
        d.set_item("at", s.now.as_secs_f64())?;
        d.set_item("policy_step", s.policy_step)?;
        d.set_item("chunk_len", s.chunk_len)?;
        d.set_item("target_deg", array6(py, s.target_deg))?;
        d.set_item("measured_deg", array6(py, s.measured_deg))?;
        d.set_item("feedback_age", s.feedback_age.map(|a| a.as_secs_f64()))?;
        d.set_item("bus", format!("{:?}", s.bus))?;
        d.set_item("stats", stats_dict(py, &s.stats)?)?;
        d.set_item("events_lost", self.counters.events_lost.load(Ordering::Relaxed))?;
        d.set_item("requests_lost", self.counters.requests_lost.load(Ordering::Relaxed))?;
        d.set_item("guidance_dropped", self.counters.guidance_dropped.load(Ordering::Relaxed))?;
        d.set_item("running", self.thread.as_ref().is_some_and(|t| !t.is_finished()))?;
        Ok(Some(d))
    }

    /// Emergency stop: the next tick (within one period) sends 0x150 quick stop and the loop enters
    /// `Stopped` (it keeps reading feedback until `stop()`).
    fn emergency_stop(&self) {
        self.estop.trigger();
    }

    /// Stops the loop (an orderly `Stopped{Requested}` unless already stopped: nothing more is sent,
    /// the arm keeps its last target), joins the thread and returns the driver's timing: `ticks`,
    /// `overruns`, `elapsed` (s), and `lateness`, `period_error` (the tick period jitter) and
    /// `tick_duration`, each `{"p50_us", "p99_us", "max_us"}` (over the last 10 minutes of the run).
    /// Idempotent.
    fn stop<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.stop_flag.store(true, Ordering::SeqCst);
        let timing = py.detach(|| self.take_timing()).unwrap_or_default();
        let d = PyDict::new(py);
        d.set_item("ticks", timing.ticks)?;
        d.set_item("overruns", timing.overruns)?;
        d.set_item("elapsed", timing.elapsed.as_secs_f64())?;
        d.set_item("lateness", percentiles(py, &timing.lateness)?)?;
        d.set_item("period_error", percentiles(py, &timing.period_error)?)?;
        d.set_item("tick_duration", percentiles(py, &timing.tick_duration)?)?;
        Ok(d)
    }

    /// `True` while the loop thread runs (until `stop()`).
    #[getter]
    fn running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// The most actions a chunk may hold.
    #[getter]
    #[allow(clippy::unused_self)] // a property of the instance in Python
    const fn chunk_capacity(&self) -> usize {
        CHUNK_CAPACITY
    }

    /// `(L, D)` of the latents `push_latent` takes, `(0, 0)` without a monitor.
    #[getter]
    const fn latent_shape(&self) -> (usize, usize) {
        (self.shape[0], self.shape[1])
    }

    /// The action values the monitor takes (J1.. in degrees, then the gripper), 0 without one.
    #[getter]
    const fn monitor_action_len(&self) -> usize {
        self.action_len
    }
}

impl Drop for PyPiperLoop {
    fn drop(&mut self) {
        self.stop_flag.store(true, Ordering::SeqCst);
        let _ = self.take_timing();
    }
}

/// The loop thread: the driver at `tick_hz` until the stop flag, publishing events and a snapshot
/// without blocking.
fn run_loop(
    mut exec: LoopExecutor,
    snapshot: &Mutex<Option<Snapshot>>,
    stop_flag: &AtomicBool,
    counters: &Counters,
    events: &SyncSender<(Duration, LoopEvent)>,
) -> Timing {
    let epoch = Instant::now();
    let driver = Driver::new(exec.config().tick_hz);
    // Segments of SEGMENT_SECONDS (the driver keeps one timing sample per tick in buffers sized up
    // front): the percentiles are those of the last segment, the counts cover the whole run.
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // tick_hz is validated, > 0
    let segment = ((exec.config().tick_hz * SEGMENT_SECONDS) as u64).max(1);
    let mut tick = |now: Duration| {
        let stopping = stop_flag.load(Ordering::SeqCst);
        if stopping && !exec.state().is_terminal() {
            exec.stop();
        }
        let out = exec.tick(now);
        for e in out.events.iter() {
            if events.try_send((now, *e)).is_err() {
                counters.events_lost.fetch_add(1, Ordering::Relaxed);
            }
        }
        if let Ok(mut slot) = snapshot.try_lock() {
            *slot = Some(Snapshot {
                now,
                state: out.state,
                stats: *exec.stats(),
                policy_step: exec.policy_step(),
                target_deg: exec.last_command(),
                measured_deg: out.measured.map(|m| m.degrees),
                feedback_age: out.feedback_age,
                bus: out.bus,
                chunk_len: exec.chunk().len(),
            });
        }
        if stopping { ControlFlow::Break(()) } else { ControlFlow::Continue(()) }
    };
    let mut total = Timing::default();
    loop {
        let (t, end) = driver.run(epoch, segment, &mut tick);
        total = Timing {
            ticks: total.ticks + t.ticks,
            overruns: total.overruns + t.overruns,
            elapsed: total.elapsed + t.elapsed,
            ..t
        };
        if end.is_some() {
            return total;
        }
    }
}
