//! Shared rig of the executor tests: the executor and the emulator on one in-memory bus with a
//! manual clock, and a scripted replanner.

#![allow(dead_code)]

use std::collections::VecDeque;
use std::time::Duration;

use vla_corrector_can::emulator::{ArmEmulator, EmulatorConfig};
use vla_corrector_can::executor::{
    Action, Chunk, ChunkMonitor, Executor, ExecutorConfig, LatentSource, LoopEvent, LoopState, NoLatents, NoMonitor,
    OwnedReplanRequest, ReplanRequest, Replanner, TickOutcome,
};
use vla_corrector_can::transport::memory::{self, Faults, ManualClock, MemoryBus, MemoryConfig, TimeSource};

/// Chunk capacity of the tests.
pub const N: usize = 64;

/// The tests' chunk type.
pub type TestChunk = Chunk<N>;

/// Makes a chunk for a request (or none).
pub type Generator = Box<dyn FnMut(&OwnedReplanRequest) -> Option<Chunk<N>>>;

/// The tick period, 5 ms (200 Hz).
pub const TICK: Duration = Duration::from_millis(5);

/// Serves chunks: a queue of ready chunks, or a generator called on each request; `latency` polls
/// pass before a chunk is handed over.
pub struct ScriptedReplanner {
    pub ready: VecDeque<Chunk<N>>,
    pub generate: Option<Generator>,
    pub requests: Vec<OwnedReplanRequest>,
    pub guidance_seen: Vec<bool>,
    pub latency: u32,
    /// Hand chunks over without a request (as a pipelining host does); default `false`: one chunk
    /// per request.
    pub unrequested: bool,
    delivered: usize,
    pending: Option<(u32, Chunk<N>)>,
}

impl ScriptedReplanner {
    pub fn new() -> Self {
        Self {
            ready: VecDeque::new(),
            generate: None,
            requests: Vec::new(),
            guidance_seen: Vec::new(),
            latency: 0,
            unrequested: false,
            delivered: 0,
            pending: None,
        }
    }

    pub fn with_chunks(chunks: impl IntoIterator<Item = Chunk<N>>) -> Self {
        let mut r = Self::new();
        r.ready.extend(chunks);
        r
    }
}

impl Replanner<N> for ScriptedReplanner {
    fn request(&mut self, r: &ReplanRequest<'_>) {
        let owned = OwnedReplanRequest {
            reason: r.reason,
            policy_step: r.policy_step,
            at: r.at,
            measured: r.measured,
            hold_deg: r.hold_deg,
        };
        self.requests.push(owned);
        self.guidance_seen.push(r.guidance.is_some());
        if let Some(g) = self.generate.as_mut()
            && let Some(c) = g(&owned)
        {
            self.ready.push_back(c);
        }
    }

    fn poll(&mut self, out: &mut Chunk<N>) -> bool {
        if self.pending.is_none() && (self.unrequested || self.delivered < self.requests.len()) {
            self.pending = self.ready.pop_front().map(|c| (self.latency, c));
        }
        match &mut self.pending {
            Some((0, c)) => {
                *out = *c;
                self.pending = None;
                self.delivered += 1;
                true
            }
            Some((n, _)) => {
                *n -= 1;
                false
            }
            None => false,
        }
    }
}

/// A chunk from a function of the action index.
pub fn chunk(len: usize, f: impl Fn(usize) -> [f64; 6]) -> Chunk<N> {
    let mut c = Chunk::new();
    for i in 0..len {
        c.push(Action::joints(f(i))).unwrap();
    }
    c
}

/// The emulator's default start pose.
pub const HOME: [f64; 6] = [0.0, 30.0, -45.0, 0.0, 15.0, 0.0];

/// `HOME` with joint `j` moved by `by` degrees.
pub fn home_plus(j: usize, by: f64) -> [f64; 6] {
    let mut p = HOME;
    p[j] += by;
    p
}

pub struct Rig<M: ChunkMonitor, L: LatentSource> {
    pub exec: Executor<MemoryBus, M, L, ScriptedReplanner, N>,
    pub emu: ArmEmulator<MemoryBus>,
    pub faults: Faults,
    pub clock: ManualClock,
    pub log: Vec<TickOutcome>,
}

pub fn rig(replanner: ScriptedReplanner) -> Rig<NoMonitor, NoLatents> {
    rig_with(ExecutorConfig::default(), EmulatorConfig::default(), NoMonitor, NoLatents, replanner)
}

pub fn rig_with<M: ChunkMonitor, L: LatentSource>(
    config: ExecutorConfig,
    emu_config: EmulatorConfig,
    monitor: M,
    latents: L,
    replanner: ScriptedReplanner,
) -> Rig<M, L> {
    let clock = ManualClock::new();
    let (host, arm, faults) = memory::pair(MemoryConfig {
        capacity: 4096,
        silence_after: Duration::from_millis(50),
        time: TimeSource::Manual(clock.clone()),
    });
    let exec = Executor::new(host, monitor, latents, replanner, config).unwrap();
    let emu = ArmEmulator::new(arm, emu_config);
    Rig { exec, emu, faults, clock, log: Vec::new() }
}

impl<M: ChunkMonitor, L: LatentSource> Rig<M, L> {
    /// One 5 ms period: the executor's tick at `now`, then the emulator's five 1 ms steps.
    pub fn tick(&mut self) -> TickOutcome {
        let out = self.exec.tick(self.clock.now());
        for _ in 0..5 {
            self.clock.advance(Duration::from_millis(1));
            self.emu.step(self.clock.now()).unwrap();
        }
        self.log.push(out);
        out
    }

    /// Ticks until `pred` holds (returns the outcome) or `max` ticks ran (panics).
    pub fn until(&mut self, max: usize, what: &str, mut pred: impl FnMut(&TickOutcome) -> bool) -> TickOutcome {
        for _ in 0..max {
            let out = self.tick();
            if pred(&out) {
                return out;
            }
        }
        panic!("{what}: not reached in {max} ticks; state {:?}", self.exec.state());
    }

    pub fn ticks(&mut self, n: usize) {
        for _ in 0..n {
            self.tick();
        }
    }

    /// Starts and waits for streaming.
    pub fn start_streaming(&mut self) {
        self.emu.step(self.clock.now()).unwrap();
        self.exec.start().unwrap();
        self.until(200, "streaming", |o| o.state == LoopState::Streaming);
    }

    /// Every event logged so far.
    pub fn events(&self) -> Vec<LoopEvent> {
        self.log.iter().flat_map(|o| o.events.iter().copied().collect::<Vec<_>>()).collect()
    }

    /// The states entered so far, in order.
    pub fn states(&self) -> Vec<LoopState> {
        self.events()
            .into_iter()
            .filter_map(|e| if let LoopEvent::StateChanged { to, .. } = e { Some(to) } else { None })
            .collect()
    }
}
