//! Tick period jitter of the executor's driver: `cargo run --release -p vla-corrector-can --example
//! tick_jitter [-- SECONDS]` (default 10 s per run).
//!
//! Runs the executor against the emulator (its own thread, 1 kHz steps, on a real-time in-memory bus;
//! chunks served from a third thread) at 200 Hz and at 500 Hz, each without and with load: a busy-loop
//! child process (this binary with `--busy`) per logical CPU but one, so the other core is saturated
//! while the loop runs. Prints the CPU line of `/proc/cpuinfo` and, per run, the period error
//! `|interval between tick starts - period|` (p50 / p99 / max), the lateness against the deadline,
//! the tick's own duration and the overruns. Measured, never asserted.

use std::ops::ControlFlow;
use std::process::{Child, Command};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use vla_corrector_can::emulator::{ArmEmulator, EmulatorConfig};
use vla_corrector_can::executor::driver::{Driver, Timing};
use vla_corrector_can::executor::{Action, Chunk, Executor, ExecutorConfig, NoLatents, NoMonitor, replan_channel};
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

fn run(hz: f64, seconds: f64) -> Timing {
    let epoch = Instant::now();
    let (host, arm, _faults) = memory::pair(MemoryConfig { time: TimeSource::Real(epoch), ..MemoryConfig::default() });
    let stop = Arc::new(AtomicBool::new(false));
    let emu_stop = Arc::clone(&stop);
    let emulator = std::thread::spawn(move || {
        let mut emu = ArmEmulator::new(arm, EmulatorConfig { end_pose_feedback: true, ..EmulatorConfig::default() });
        let mut deadline = Instant::now();
        while !emu_stop.load(Ordering::Relaxed) {
            if emu.step(epoch.elapsed()).is_err() {
                break;
            }
            deadline += Duration::from_millis(1);
            if let Some(d) = deadline.checked_duration_since(Instant::now()) {
                std::thread::sleep(d);
            }
        }
    });
    let (replanner, server) = replan_channel::<N>(4);
    let planner = std::thread::spawn(move || {
        let mut served = 0u32;
        while let Ok(q) = server.requests.recv() {
            let mut c = Chunk::<N>::new();
            let dir = if served.is_multiple_of(2) { 1.0 } else { -1.0 };
            for i in 0..20 {
                let mut p = q.hold_deg;
                p[0] += dir * 1.0 * f64::from(i + 1);
                c.push(Action::joints(p)).unwrap();
            }
            served += 1;
            if server.chunks.send(c).is_err() {
                break;
            }
        }
    });
    let config = ExecutorConfig { tick_hz: hz, ..ExecutorConfig::default() };
    let mut exec = Executor::new(host, NoMonitor, NoLatents, replanner, config).unwrap();
    exec.start().unwrap();
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let ticks = (hz * seconds) as u64;
    let (timing, _) = Driver::new(hz).run(epoch, ticks, |now| {
        exec.tick(now);
        ControlFlow::<()>::Continue(())
    });
    let state = exec.state();
    stop.store(true, Ordering::Relaxed);
    drop(exec);
    emulator.join().unwrap();
    planner.join().unwrap();
    assert!(!state.is_terminal(), "the loop stopped: {state:?}");
    timing
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).is_some_and(|a| a == "--busy") {
        let mut x = 0u64;
        loop {
            x = std::hint::black_box(x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1));
        }
    }
    let seconds: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let cpus = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    println!("CPU: {} ({cpus} logical CPUs); {seconds} s per run; release build: {}", cpu(), !cfg!(debug_assertions));
    println!(
        "| rate | load | period jitter p50 / p99 / max (us) | lateness p50 / p99 / max (us) | tick p50 / p99 / max (us) | overruns |"
    );
    println!("|---|---|---|---|---|---|");
    for hz in [200.0, 500.0] {
        for load in [false, true] {
            let mut busy: Vec<Child> = Vec::new();
            if load {
                let exe = std::env::current_exe().unwrap();
                for _ in 0..cpus.saturating_sub(1).max(1) {
                    busy.push(Command::new(&exe).arg("--busy").spawn().expect("start the busy loop"));
                }
                std::thread::sleep(Duration::from_millis(200));
            }
            let t = run(hz, seconds);
            for mut b in busy {
                let _ = b.kill();
                let _ = b.wait();
            }
            let us = |d: Duration| d.as_secs_f64() * 1e6;
            let p = |x: &vla_corrector_can::executor::driver::Percentiles| {
                format!("{:.1} / {:.1} / {:.1}", us(x.p50), us(x.p99), us(x.max))
            };
            println!(
                "| {hz} Hz | {} | {} | {} | {} | {} of {} |",
                if load { "busy loop" } else { "none" },
                p(&t.period_error),
                p(&t.lateness),
                p(&t.tick_duration),
                t.overruns,
                t.ticks
            );
        }
    }
}
