//! `Executor::tick` allocates nothing: a counting global allocator around every tick of a run through
//! start, streaming, an Interrupt with a guided replan request, chunk ends, step limiting, a feedback
//! hold and its recovery, and a fault. (Allocation is counted per thread, only inside `tick`.)

#![allow(unsafe_code)] // a GlobalAlloc impl is unsafe by definition; it only forwards to System

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::Duration;

use vla_corrector_can::emulator::{ArmEmulator, EmulatorConfig};
use vla_corrector_can::executor::{
    Action, Chunk, Executor, ExecutorConfig, LatentContext, LatentSource, LoopEvent, LoopState, ReplanRequest,
    Replanner,
};
use vla_corrector_can::protocol::ArmErrors;
use vla_corrector_can::transport::memory::{self, ManualClock, MemoryConfig, TimeSource};
use vla_corrector_core::{DetectorConfig, LagDims, Monitor, Predictor};

struct Counting;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static COUNT: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // try_with: the allocator may run while thread-locals are torn down.
    let _ = ARMED.try_with(|a| {
        if a.get() {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
        }
    });
}

// SAFETY: forwards every call to the system allocator unchanged; the bookkeeping touches only
// const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: the caller's contract is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note();
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const N: usize = 64;

struct TowardsAction;

impl Predictor for TowardsAction {
    type Error = core::convert::Infallible;

    fn predict(&mut self, z: &[f32], a: &[f32], out: &mut [f32]) -> Result<(), Self::Error> {
        for ((o, z), a) in out.iter_mut().zip(z).zip(a) {
            *o = a - z;
        }
        Ok(())
    }
}

struct MeasuredJoints;

impl LatentSource for MeasuredJoints {
    fn latent(&mut self, context: &LatentContext<'_>, out: &mut [f32]) -> bool {
        let Some(m) = context.measured else { return false };
        for (o, d) in out.iter_mut().zip(m.degrees) {
            *o = d as f32;
        }
        true
    }
}

/// Answers each request with a sweep from the hold pose, built in place.
#[derive(Default)]
struct InPlace {
    wanted: Option<[f64; 6]>,
    requests: u32,
    guided: u32,
}

impl Replanner<N> for InPlace {
    fn request(&mut self, r: &ReplanRequest<'_>) {
        self.requests += 1;
        self.guided += u32::from(r.guidance.is_some());
        self.wanted = Some(r.hold_deg);
    }

    fn poll(&mut self, out: &mut Chunk<N>) -> bool {
        let Some(from) = self.wanted.take() else { return false };
        out.clear();
        for i in 0..40 {
            let mut p = from;
            p[0] += 0.8 * (i + 1) as f64;
            p[1] += 0.5 * (i + 1) as f64;
            if p[0] > 140.0 || p[1] > 170.0 {
                p = from;
            }
            // A first action 10 degrees away on J6 exercises the step limit.
            if i == 0 {
                p[5] = from[5] + 10.0;
            }
            let _ = out.push(Action::joints(p));
        }
        true
    }
}

#[test]
fn tick_never_allocates() {
    let clock = ManualClock::new();
    let (host, arm, _faults) = memory::pair(MemoryConfig {
        capacity: 4096,
        silence_after: Duration::from_millis(50),
        time: TimeSource::Manual(clock.clone()),
    });
    let dims = LagDims::new(2, 1, 6, 6).unwrap();
    let monitor = Monitor::<_, _, 15>::new(
        dims,
        DetectorConfig::reference_eval(),
        TowardsAction,
        vec![0.0; dims.monitor_storage_len()],
    )
    .unwrap();
    let mut exec = Executor::new(host, monitor, MeasuredJoints, InPlace::default(), ExecutorConfig::default()).unwrap();
    let mut emu = ArmEmulator::new(arm, EmulatorConfig::default());
    emu.step(clock.now()).unwrap();
    exec.start().unwrap();

    // Control: the counter sees an allocation made while armed.
    ARMED.with(|a| a.set(true));
    let control = std::hint::black_box(vec![1u8; 16]);
    ARMED.with(|a| a.set(false));
    drop(control);
    assert!(COUNT.with(Cell::get) >= 1, "the counting allocator is not in use");

    let (mut ticks, mut allocs) = (0u64, 0u64);
    let mut seen = [false; 6]; // interrupt, chunk done, step limited, feedback hold, recovered, faulted
    for t in 0..3000u32 {
        match t {
            700 => emu.faults.push_deg[3] = -10.0,
            760 => emu.faults.push_deg[3] = 0.0,
            1800 => emu.faults.silent = true,
            1808 => emu.faults.silent = false,
            2900 => emu.faults.errors = ArmErrors::LIMIT_J2,
            _ => {}
        }
        let now = clock.now();
        COUNT.with(|c| c.set(0));
        ARMED.with(|a| a.set(true));
        let out = exec.tick(now);
        ARMED.with(|a| a.set(false));
        let n = COUNT.with(Cell::get);
        allocs += n;
        ticks += 1;
        for e in out.events.iter() {
            match e {
                LoopEvent::Interrupt { .. } => seen[0] = true,
                LoopEvent::ChunkDone => seen[1] = true,
                LoopEvent::StepLimited { .. } => seen[2] = true,
                LoopEvent::StateChanged { to: LoopState::Holding { reason, .. }, .. } => {
                    if matches!(reason, vla_corrector_can::executor::HoldReason::FeedbackLost { .. }) {
                        seen[3] = true;
                    } else if seen[3] {
                        seen[4] = true;
                    }
                }
                LoopEvent::StateChanged { to: LoopState::Faulted { .. }, .. } => seen[5] = true,
                _ => {}
            }
        }
        assert_eq!(n, 0, "tick {t} allocated {n} times; events {:?}", out.events);
        for _ in 0..5 {
            clock.advance(Duration::from_millis(1));
            emu.step(clock.now()).unwrap();
        }
    }
    eprintln!(
        "{ticks} ticks, {allocs} allocations; covered [interrupt, chunk done, step limited, feedback hold, recovered, faulted] = {seen:?}"
    );
    assert_eq!(seen, [true; 6], "the run covers every path it claims");
    assert!(exec.replanner_mut().guided >= 1);
}
