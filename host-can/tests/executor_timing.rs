//! The driver at 200 Hz for 2 s against the emulator on a real-time in-memory bus (the emulator in
//! its own thread), replans served over `replan_channel` by a third thread. Reports the tick
//! timing (lateness, period jitter, tick duration: p50 / p99 / max) with the CPU; speed is measured
//! here, not asserted.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use vla_corrector_can::emulator::{ArmEmulator, EmulatorConfig};
use vla_corrector_can::executor::driver::Driver;
use vla_corrector_can::executor::{
    Action, Chunk, Executor, ExecutorConfig, LoopEvent, LoopState, NoLatents, NoMonitor, replan_channel,
};
use vla_corrector_can::transport::memory::{self, MemoryConfig, TimeSource};

const N: usize = 64;

fn cpu() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

#[test]
fn driver_at_200_hz_for_2_s() {
    let epoch = Instant::now();
    let (host, arm, _faults) = memory::pair(MemoryConfig { time: TimeSource::Real(epoch), ..MemoryConfig::default() });
    let stop = Arc::new(AtomicBool::new(false));
    let emu_stop = Arc::clone(&stop);
    let emulator = std::thread::spawn(move || {
        let mut emu = ArmEmulator::new(arm, EmulatorConfig::default());
        let mut deadline = Instant::now();
        while !emu_stop.load(Ordering::Relaxed) {
            if emu.step(epoch.elapsed()).is_err() {
                break; // the executor's end is gone
            }
            deadline += Duration::from_millis(1);
            if let Some(d) = deadline.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
        *emu.stats()
    });
    let (replanner, server) = replan_channel::<N>(4);
    let planner = std::thread::spawn(move || {
        let mut served = 0u32;
        while let Ok(q) = server.requests.recv() {
            let mut c = Chunk::<N>::new();
            let dir = if served.is_multiple_of(2) { 1.0 } else { -1.0 };
            for i in 0..10 {
                let mut p = q.hold_deg;
                p[0] += dir * 1.5 * (i + 1) as f64;
                c.push(Action::joints(p)).unwrap();
            }
            served += 1;
            if server.chunks.send(c).is_err() {
                break;
            }
        }
        served
    });
    let mut exec = Executor::new(host, NoMonitor, NoLatents, replanner, ExecutorConfig::default()).unwrap();
    exec.start().unwrap();
    let (mut streaming_ticks, mut chunks_done) = (0u32, 0u32);
    let driver = Driver::new(exec.config().tick_hz);
    let (timing, _) = driver.run(epoch, 400, |now| {
        let out = exec.tick(now);
        streaming_ticks += u32::from(out.state == LoopState::Streaming);
        chunks_done += out.events.iter().filter(|e| **e == LoopEvent::ChunkDone).count() as u32;
        ControlFlow::<()>::Continue(())
    });
    let state = exec.state();
    let stats = *exec.stats();
    stop.store(true, Ordering::Relaxed);
    drop(exec); // closes the channels: the planner thread ends
    let emu_stats = emulator.join().unwrap();
    let served = planner.join().unwrap();
    eprintln!("CPU: {} ({} logical CPUs)", cpu(), std::thread::available_parallelism().map_or(0, |n| n.get()));
    eprintln!(
        "200 Hz driver, {} ticks in {:.3} s, overruns {}",
        timing.ticks,
        timing.elapsed.as_secs_f64(),
        timing.overruns
    );
    eprintln!("  lateness      {}", timing.lateness);
    eprintln!("  period jitter {}", timing.period_error);
    eprintln!("  tick duration {}", timing.tick_duration);
    eprintln!(
        "  final state {state:?}; streaming ticks {streaming_ticks}, chunks done {chunks_done}, chunks served {served}; \
         frames sent {} received {}; emulator cycles {}",
        stats.frames_sent, stats.frames_received, emu_stats.cycles
    );
    assert_eq!(timing.ticks, 400);
    assert!(streaming_ticks > 0, "the loop streamed");
}
