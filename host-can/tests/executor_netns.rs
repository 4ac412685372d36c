//! The executor against the `piper-emulator` binary over `udp_multicast`, inside a loopback-only
//! network namespace this test makes and deletes (as `tests/udp_multicast_netns.rs` does): start,
//! a chunk run to its end under the 200 Hz driver, then a scheduled arm error (COMM_J3 at 3 s) that
//! must end in `Faulted{ArmErrors}`. Skipped (with the reason printed) without root or `ip`.
mod common;

use std::io::{BufRead, BufReader};
use std::ops::ControlFlow;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use vla_corrector_can::executor::driver::Driver;
use vla_corrector_can::executor::{
    Action, Chunk, Executor, ExecutorConfig, Fault, LoopEvent, LoopState, NoLatents, NoMonitor, replan_channel,
};
use vla_corrector_can::protocol::ArmErrors;
use vla_corrector_can::transport::udp_multicast::{UdpMulticastBus, UdpMulticastConfig};

const CHILD_ENV: &str = "VLAC_CAN_EXECUTOR_NETNS_CHILD";
const N: usize = 64;

fn skip_reason() -> Option<String> {
    common::netns_unavailable()
}

#[test]
fn executor_and_emulator_over_udp_multicast_in_a_netns() {
    if let Some(why) = skip_reason() {
        assert!(std::env::var_os("CI").is_none(), "{why} (CI is set: the namespace test must run)");
        eprintln!("SKIPPED executor_and_emulator_over_udp_multicast_in_a_netns: {why}");
        return;
    }
    let started = Instant::now();
    let status = common::run_child_in_netns(
        "vlac-exec",
        "netns_child",
        &[(CHILD_ENV, std::ffi::OsStr::new("1"))],
        Duration::from_secs(60),
    );
    assert!(status.success(), "the child failed: {status}");
    eprintln!("executor + emulator in a netns: {:.2} s", started.elapsed().as_secs_f64());
}

fn assert_loopback_only() {
    let names: Vec<String> = std::fs::read_dir("/sys/class/net")
        .expect("/sys/class/net")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["lo"], "refusing to send multicast outside a loopback-only network namespace");
}

#[test]
fn netns_child() {
    if std::env::var_os(CHILD_ENV).is_none() {
        return; // only meaningful inside the namespace made by the test above
    }
    assert_loopback_only();
    let mut emulator = Command::new(env!("CARGO_BIN_EXE_piper-emulator"))
        .args(["--errors", "0x0004@3.0", "--duration", "10"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start piper-emulator");
    let mut lines = BufReader::new(emulator.stdout.take().unwrap()).lines();
    let ready = lines.next().expect("emulator output").unwrap();
    assert!(ready.starts_with("ready"), "{ready}");
    let printer = std::thread::spawn(move || lines.map_while(Result::ok).for_each(|l| eprintln!("  emulator: {l}")));

    let bus = UdpMulticastBus::open(&UdpMulticastConfig::default()).expect("open udp_multicast");
    let (replanner, server) = replan_channel::<N>(4);
    let planner = std::thread::spawn(move || {
        let mut served = 0u32;
        while let Ok(q) = server.requests.recv() {
            let mut c = Chunk::<N>::new();
            for i in 0..10 {
                let mut p = q.hold_deg;
                p[0] += 1.0 * (i + 1) as f64;
                p[1] += 0.5 * (i + 1) as f64;
                c.push(Action::joints(p)).unwrap();
            }
            served += 1;
            if server.chunks.send(c).is_err() {
                break;
            }
        }
        served
    });
    let epoch = Instant::now();
    let mut exec = Executor::new(bus, NoMonitor, NoLatents, replanner, ExecutorConfig::default()).unwrap();
    exec.start().unwrap();
    let mut states = Vec::new();
    let mut chunks_done = 0;
    let mut last_measured = None;
    let (timing, end) = Driver::new(200.0).run(epoch, 1600, |now| {
        let out = exec.tick(now);
        for e in out.events.iter() {
            match e {
                LoopEvent::StateChanged { to, .. } => states.push(*to),
                LoopEvent::ChunkDone => chunks_done += 1,
                _ => {}
            }
        }
        last_measured = out.measured.or(last_measured);
        if out.state.is_terminal() { ControlFlow::Break(out.state) } else { ControlFlow::Continue(()) }
    });
    let stats = *exec.stats();
    drop(exec);
    let served = planner.join().unwrap();
    let _ = emulator.kill();
    let _ = emulator.wait();
    let _ = printer.join();
    eprintln!("states: {states:?}");
    eprintln!(
        "{} ticks ({:.2} s): lateness {}; period jitter {}; tick {}; overruns {}",
        timing.ticks,
        timing.elapsed.as_secs_f64(),
        timing.lateness,
        timing.period_error,
        timing.tick_duration,
        timing.overruns
    );
    eprintln!("chunks done {chunks_done}, served {served}; stats {stats:?}; last measured {last_measured:?}");
    assert!(states.contains(&LoopState::Streaming), "{states:?}");
    assert!(chunks_done >= 1, "a chunk ran to its end over udp_multicast");
    assert_eq!(end, Some(LoopState::Faulted { fault: Fault::ArmErrors(ArmErrors::COMM_J3) }));
    let m = last_measured.unwrap();
    assert!(m.degrees[0] > 5.0, "the emulated arm moved: {m:?}");
}
