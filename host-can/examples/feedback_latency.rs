//! Command-to-feedback latency through the emulator, from Rust over `udp_multicast`, the figure to set
//! beside `piper_sdk` driving the same emulator (`tests/piper_sdk/sdk_drive.py` prints its own):
//!
//! ```text
//! cargo build --release -p vla-corrector-can --bin piper-emulator --example feedback_latency
//! sudo target/release/examples/feedback_latency [STEPS]      # default 20
//! ```
//!
//! It makes a loopback-only network namespace (multicast must not leave the machine, see
//! host-can/README.md; deleted at the end, also on failure), runs itself and the `piper-emulator`
//! binary (next to `examples/` in the target directory, or `$VLAC_PIPER_EMULATOR`) inside it, enables
//! the arm, sets CAN + MOVE J, and then, as `sdk_drive.py` does: with J1 at rest (the same feedback
//! for 30 ms), sends a J1 target 2 degrees away and times until the first joint feedback whose J1
//! differs. Prints the CPU line and min / p50 / max in ms. Measured, never asserted.

use std::path::PathBuf;
use std::process::{Child, Command, ExitCode};
use std::time::{Duration, Instant};

use vla_corrector_can::protocol::{CtrlMode, JointPairIndex, JointTargets, Message, ModeCtrl, MotorEnable, MoveMode};
use vla_corrector_can::transport::udp_multicast::{UdpMulticastBus, UdpMulticastConfig};
use vla_corrector_can::{CanBus, Frame};

const CHILD_ENV: &str = "VLAC_LATENCY_CHILD";

fn cpu() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(str::trim)
                .map(str::to_owned)
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).output().map_err(|e| format!("ip {args:?}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {args:?}: {}", String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// The parent: make the namespace, run the child in it, delete the namespace.
fn parent(steps: &str) -> Result<(), String> {
    let name = format!("vlac-lat-{}", std::process::id());
    ip(&["netns", "add", &name])?;
    let result = (|| {
        ip(&["netns", "exec", &name, "ip", "link", "set", "lo", "up"])?;
        ip(&["netns", "exec", &name, "ip", "link", "set", "lo", "multicast", "on"])?;
        ip(&["netns", "exec", &name, "ip", "route", "add", "224.0.0.0/4", "dev", "lo"])?;
        let exe = std::env::current_exe().map_err(|e| e.to_string())?;
        let status = Command::new("ip")
            .args(["netns", "exec", &name])
            .arg(exe)
            .arg(steps)
            .env(CHILD_ENV, "1")
            .status()
            .map_err(|e| e.to_string())?;
        if status.success() { Ok(()) } else { Err(format!("the measurement failed: {status}")) }
    })();
    let deleted = ip(&["netns", "del", &name]);
    result.and(deleted)
}

fn emulator_path() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("VLAC_PIPER_EMULATOR") {
        return Ok(p.into());
    }
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let path = exe.parent().and_then(|d| d.parent()).map(|d| d.join("piper-emulator")).ok_or("no target directory")?;
    if path.is_file() {
        Ok(path)
    } else {
        Err(format!("{} is missing: cargo build --release -p vla-corrector-can --bin piper-emulator", path.display()))
    }
}

fn send(bus: &mut UdpMulticastBus, message: &Message) -> Result<(), String> {
    let frame: Frame = message.encode().map_err(|e| format!("{e:?}"))?;
    bus.send(&frame).map_err(|e| format!("{e:?}"))
}

/// J1 in 0.001 degree from the next joint feedback 0x2A5 (waiting up to `timeout`).
fn next_j1(bus: &mut UdpMulticastBus, timeout: Duration) -> Result<i32, String> {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Ok(Some(frame)) = bus.recv(Duration::from_millis(1))
            && let Ok(Message::Joints(pair)) = Message::decode(&frame)
            && pair.pair == JointPairIndex::J12
        {
            return Ok(pair.first.millidegrees());
        }
    }
    Err("no joint feedback".into())
}

/// The child, inside the namespace: emulator up, arm enabled, the latency steps.
fn child(steps: usize) -> Result<(), String> {
    let interfaces: Vec<_> = std::fs::read_dir("/sys/class/net").map_err(|e| e.to_string())?.flatten().collect();
    if interfaces.len() != 1 || interfaces[0].file_name() != "lo" {
        return Err("not inside a loopback-only network namespace".into());
    }
    let mut emulator: Child = Command::new(emulator_path()?).arg("--quiet").spawn().map_err(|e| e.to_string())?;
    let outcome = (|| {
        let mut bus = UdpMulticastBus::open(&UdpMulticastConfig::default()).map_err(|e| format!("{e:?}"))?;
        next_j1(&mut bus, Duration::from_secs(10))?;
        send(&mut bus, &Message::MotorEnable(MotorEnable::ENABLE_ALL))?;
        send(&mut bus, &Message::ModeCtrl(ModeCtrl::can_joint(50)))?;
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(Some(frame)) = bus.recv(Duration::from_millis(1))
                && let Ok(Message::Status(s)) = Message::decode(&frame)
                && s.ctrl_mode == CtrlMode::CanCommand
                && s.mode_feedback == MoveMode::J
            {
                break;
            }
            if Instant::now() > deadline {
                return Err("the emulator never confirmed CAN + MOVE J".into());
            }
        }
        let mut latencies = Vec::with_capacity(steps);
        let mut target = [0.0f64, 45.0, -45.0, 0.0, 0.0, 0.0];
        for k in 0..steps {
            let mut before = next_j1(&mut bus, Duration::from_secs(10))?;
            loop {
                std::thread::sleep(Duration::from_millis(30));
                let now = next_j1(&mut bus, Duration::from_secs(10))?;
                if now == before {
                    break;
                }
                before = now;
            }
            target[0] = if k % 2 == 0 { 2.0 } else { -2.0 };
            let targets = JointTargets::from_degrees(target).map_err(|e| format!("{e:?}"))?;
            let sent = Instant::now();
            for frame in targets.frames() {
                bus.send(&frame).map_err(|e| format!("{e:?}"))?;
            }
            while next_j1(&mut bus, Duration::from_secs(10))? == before {}
            latencies.push(sent.elapsed().as_secs_f64() * 1e3);
        }
        latencies.sort_by(f64::total_cmp);
        println!("cpu: {}", cpu());
        println!(
            "command-to-feedback latency, Rust over udp_multicast through piper-emulator ({} steps): min {:.2} ms, \
             p50 {:.2} ms, max {:.2} ms",
            latencies.len(),
            latencies[0],
            latencies[latencies.len() / 2],
            latencies[latencies.len() - 1]
        );
        Ok(())
    })();
    let _ = emulator.kill();
    let _ = emulator.wait();
    outcome
}

fn main() -> ExitCode {
    let steps = std::env::args().nth(1).unwrap_or_else(|| "20".into());
    let result = if std::env::var_os(CHILD_ENV).is_some() {
        steps.parse().map_err(|e| format!("STEPS: {e}")).and_then(child)
    } else {
        parent(&steps)
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("feedback_latency: {e}");
            ExitCode::FAILURE
        }
    }
}
