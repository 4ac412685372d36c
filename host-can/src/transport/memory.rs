//! An in-memory CAN bus: two endpoints joined by two bounded FIFO links, with fault injection, for
//! unit tests and emulators.
//!
//! ```
//! use std::time::Duration;
//! use vla_corrector_can::transport::memory::{self, ManualClock, MemoryConfig, Side, TimeSource};
//! use vla_corrector_can::{BusState, CanBus, Frame};
//!
//! let clock = ManualClock::new();
//! let config = MemoryConfig { time: TimeSource::Manual(clock.clone()), ..MemoryConfig::default() };
//! let (mut host, mut arm, faults) = memory::pair(config);
//! faults.set_delay(Side::A, Duration::from_millis(2));
//! host.send(&Frame::new(0x155, &[0; 8]).unwrap()).unwrap();
//! assert_eq!(arm.recv(Duration::ZERO).unwrap(), None); // still on the wire
//! clock.advance(Duration::from_millis(2));
//! assert_eq!(arm.recv(Duration::ZERO).unwrap().map(|f| f.id()), Some(0x155));
//! clock.advance(Duration::from_millis(100));
//! assert!(matches!(host.state(), BusState::Silent { .. })); // nothing came back
//! ```
//!
//! Time is either real ([`TimeSource::Real`]: `recv` waits up to its timeout on a condition
//! variable) or manual ([`TimeSource::Manual`]: `recv` never waits, time moves only by
//! [`ManualClock::advance`], so tests are deterministic). Queues are allocated once, when the pair
//! is made; `send` and `recv` do not allocate.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::{BusError, BusState, CanBus, ControllerState, ErrorFrame};
use crate::frame::Frame;

/// A clock that moves only when told to; clones share the time.
#[derive(Clone, Debug, Default)]
pub struct ManualClock(Arc<AtomicU64>);

impl ManualClock {
    /// A clock at time zero.
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    /// Moves the time forward by `by` (saturating at about 584 years).
    pub fn advance(&self, by: Duration) {
        let nanos = u64::try_from(by.as_nanos()).unwrap_or(u64::MAX);
        // fetch_update never fails with a closure that always returns Some.
        let _ = self.0.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |t| Some(t.saturating_add(nanos)));
    }

    /// The time since the clock was made.
    #[must_use]
    pub fn now(&self) -> Duration {
        Duration::from_nanos(self.0.load(Ordering::SeqCst))
    }
}

/// Where an in-memory bus takes its time from.
#[derive(Clone, Debug)]
pub enum TimeSource {
    /// The monotonic system clock; `recv` waits up to its timeout.
    Real(Instant),
    /// A [`ManualClock`]; `recv` never waits.
    Manual(ManualClock),
}

impl TimeSource {
    /// Real time from now on.
    #[must_use]
    pub fn real() -> Self {
        Self::Real(Instant::now())
    }

    fn now(&self) -> Duration {
        match self {
            Self::Real(origin) => origin.elapsed(),
            Self::Manual(c) => c.now(),
        }
    }
}

/// How an in-memory pair is built.
#[derive(Clone, Debug)]
pub struct MemoryConfig {
    /// Frames each link holds before `send` returns [`BusError::TxQueueFull`]; at least 1.
    pub capacity: usize,
    /// Receive silence longer than this makes [`CanBus::state`] [`BusState::Silent`].
    pub silence_after: Duration,
    /// The time source.
    pub time: TimeSource,
}

impl Default for MemoryConfig {
    /// 1024 frames a link, silence after 50 ms (ten missed 200 Hz feedback periods), real time.
    fn default() -> Self {
        Self { capacity: 1024, silence_after: Duration::from_millis(50), time: TimeSource::real() }
    }
}

/// One of the two endpoints of a pair.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Side {
    /// The first endpoint [`pair`] returns.
    A,
    /// The second endpoint.
    B,
}

impl Side {
    const fn index(self) -> usize {
        match self {
            Self::A => 0,
            Self::B => 1,
        }
    }

    const fn other(self) -> Self {
        match self {
            Self::A => Self::B,
            Self::B => Self::A,
        }
    }
}

#[derive(Clone, Copy, Debug)]
enum Item {
    Frame(Frame),
    Error(ErrorFrame),
}

#[derive(Clone, Copy, Debug, Default)]
struct LinkFaults {
    drop_next: u32,
    drop_every: u32,
    sent: u64,
    dropped: u64,
    delay: Duration,
    silent: bool,
}

#[derive(Debug)]
struct Inner {
    /// `links[i]`: frames sent by side `i`, waiting for the other side, with their delivery time.
    links: [VecDeque<(Duration, Item)>; 2],
    faults: [LinkFaults; 2],
    controller: [ControllerState; 2],
    alive: [bool; 2],
}

#[derive(Debug)]
struct Shared {
    inner: Mutex<Inner>,
    /// `arrived[i]`: signalled when something is queued for side `i`.
    arrived: [Condvar; 2],
    capacity: usize,
    time: TimeSource,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock cannot leave Inner inconsistent (every update is a single
        // assignment or push), so a poisoned lock is still usable.
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// One endpoint of an in-memory bus.
#[derive(Debug)]
pub struct MemoryBus {
    shared: Arc<Shared>,
    side: Side,
    silence_after: Duration,
    last_rx: Duration,
}

/// Fault injection for both links of a pair; clones act on the same pair.
#[derive(Clone, Debug)]
pub struct Faults {
    shared: Arc<Shared>,
}

/// Two connected endpoints and the handle that injects faults into their links.
#[must_use]
pub fn pair(config: MemoryConfig) -> (MemoryBus, MemoryBus, Faults) {
    let cap = config.capacity.max(1);
    let shared = Arc::new(Shared {
        inner: Mutex::new(Inner {
            links: [VecDeque::with_capacity(cap), VecDeque::with_capacity(cap)],
            faults: [LinkFaults::default(); 2],
            controller: [ControllerState::Active; 2],
            alive: [true; 2],
        }),
        arrived: [Condvar::new(), Condvar::new()],
        capacity: cap,
        time: config.time,
    });
    let now = shared.time.now();
    let mk = |side| MemoryBus { shared: Arc::clone(&shared), side, silence_after: config.silence_after, last_rx: now };
    let (a, b) = (mk(Side::A), mk(Side::B));
    (a, b, Faults { shared })
}

impl Faults {
    /// Drops the next `n` frames `from` sends (they count as sent).
    pub fn drop_next(&self, from: Side, n: u32) {
        self.shared.lock().faults[from.index()].drop_next = n;
    }

    /// Drops every `n`-th frame `from` sends (0 turns it off).
    pub fn drop_every(&self, from: Side, n: u32) {
        self.shared.lock().faults[from.index()].drop_every = n;
    }

    /// Delays every frame `from` sends from now on by `delay` (the link stays first in, first out).
    pub fn set_delay(&self, from: Side, delay: Duration) {
        self.shared.lock().faults[from.index()].delay = delay;
    }

    /// While `silent`, every frame `from` sends is lost (the sender sees success): bus silence as
    /// the other side sees it.
    pub fn set_silent(&self, from: Side, silent: bool) {
        self.shared.lock().faults[from.index()].silent = silent;
    }

    /// Queues the error frame `frame` for `to` (delivered in order with its frames); its
    /// [`ErrorFrame::controller_effect`] applies when `to` receives it.
    pub fn inject_error(&self, to: Side, frame: ErrorFrame) {
        let now = self.shared.time.now();
        let mut inner = self.shared.lock();
        inner.links[to.other().index()].push_back((now, Item::Error(frame)));
        drop(inner);
        self.shared.arrived[to.index()].notify_all();
    }

    /// Sets `side`'s controller state directly (bus-off refuses sends; a bus-off receiver loses
    /// what arrives).
    pub fn set_controller(&self, side: Side, state: ControllerState) {
        self.shared.lock().controller[side.index()] = state;
    }

    /// How many frames `from` sent that a fault dropped (drop, silence, receiver bus-off).
    #[must_use]
    pub fn dropped(&self, from: Side) -> u64 {
        self.shared.lock().faults[from.index()].dropped
    }
}

impl MemoryBus {
    /// This endpoint's side.
    #[must_use]
    pub const fn side(&self) -> Side {
        self.side
    }

    /// The controller state alone, without silence.
    #[must_use]
    pub fn controller(&self) -> ControllerState {
        self.shared.lock().controller[self.side.index()]
    }

    /// Takes the first due item for this side.
    fn take_due(&self, inner: &mut Inner, now: Duration) -> Option<Item> {
        let link = &mut inner.links[self.side.other().index()];
        match link.front() {
            Some(&(at, _)) if at <= now => link.pop_front().map(|(_, item)| item),
            _ => None,
        }
    }
}

impl CanBus for MemoryBus {
    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        let now = self.shared.time.now();
        let me = self.side.index();
        let mut inner = self.shared.lock();
        if inner.controller[me] == ControllerState::BusOff {
            return Err(BusError::BusOff);
        }
        if !inner.alive[self.side.other().index()] {
            return Err(BusError::Disconnected);
        }
        if inner.links[me].len() >= self.shared.capacity {
            return Err(BusError::TxQueueFull);
        }
        let receiver_off = inner.controller[self.side.other().index()] == ControllerState::BusOff;
        let f = &mut inner.faults[me];
        f.sent += 1;
        let every = f.drop_every != 0 && f.sent.is_multiple_of(u64::from(f.drop_every));
        let lost = if f.drop_next > 0 {
            f.drop_next -= 1;
            true
        } else {
            every || f.silent || receiver_off
        };
        if lost {
            f.dropped += 1;
            return Ok(());
        }
        let at = now + f.delay;
        inner.links[me].push_back((at, Item::Frame(*frame)));
        drop(inner);
        self.shared.arrived[self.side.other().index()].notify_all();
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Frame>, BusError> {
        let start = self.shared.time.now();
        let deadline = start.saturating_add(timeout);
        let me = self.side.index();
        let mut inner = self.shared.lock();
        loop {
            let now = self.shared.time.now();
            if let Some(item) = self.take_due(&mut inner, now) {
                match item {
                    Item::Frame(f) => {
                        self.last_rx = now;
                        return Ok(Some(f));
                    }
                    Item::Error(e) => {
                        if let Some(state) = e.controller_effect() {
                            inner.controller[me] = state;
                        }
                        return Err(BusError::ErrorFrame(e));
                    }
                }
            }
            let link = &inner.links[self.side.other().index()];
            if link.is_empty() && !inner.alive[self.side.other().index()] {
                return Err(BusError::Disconnected);
            }
            let TimeSource::Real(_) = self.shared.time else { return Ok(None) };
            if now >= deadline {
                return Ok(None);
            }
            let next_due = link.front().map_or(deadline, |&(at, _)| at.min(deadline));
            let wait = next_due.saturating_sub(now).max(Duration::from_micros(1));
            inner = self.shared.arrived[me].wait_timeout(inner, wait).map_or_else(|p| p.into_inner().0, |(g, _)| g);
        }
    }

    fn state(&self) -> BusState {
        let since = self.shared.time.now().saturating_sub(self.last_rx);
        BusState::from_parts(self.controller(), since, self.silence_after)
    }
}

impl Drop for MemoryBus {
    fn drop(&mut self) {
        self.shared.lock().alive[self.side.index()] = false;
        self.shared.arrived[self.side.other().index()].notify_all();
    }
}
