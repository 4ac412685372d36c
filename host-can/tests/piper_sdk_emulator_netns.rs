//! AgileX's own `piper_sdk` 0.6.2 (`C_PiperInterface_V2` over `CreateCanBus(..., bustype="udp_multicast")`)
//! reading and commanding the `piper-emulator` binary, inside a loopback-only network namespace this
//! test makes and deletes (also on failure), as `tests/executor_netns.rs` does: the SDK enables the
//! arm, sets CAN + MOVE J, streams joint targets and reads back joint feedback, status (mode, motion,
//! error bits), end pose (against its own FK), gripper and emergency stop as the emulator's dynamics
//! give them (`tests/piper_sdk/sdk_drive.py` has every check); then, against a fresh emulator,
//! `piper_sdk`'s documented first program (`tests/piper_sdk/sdk_quickstart.py`: the `EnablePiper()`
//! loop on the low-speed driver feedback, `MotionCtrl_2`, `JointCtrl`, `GripperCtrl`, reading joints,
//! end pose and low-speed feedback, what the firmware refuses, the `DisablePiper()` loop, and the
//! emulator's bus-off behaviour). Skipped (reason printed) without root, `ip` or a Python with
//! `piper_sdk`, `can` and `msgpack`, except under `CI`, where that fails.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CHILD_ENV: &str = "VLAC_CAN_SDK_NETNS_CHILD";
const MODULES: [&str; 3] = ["piper_sdk", "can", "msgpack"];

fn skip_reason() -> Option<String> {
    common::netns_unavailable()
}

#[test]
fn piper_sdk_drives_the_emulator_in_a_netns() {
    if let Some(why) = skip_reason() {
        assert!(std::env::var_os("CI").is_none(), "{why} (CI is set: the namespace test must run)");
        eprintln!("SKIPPED piper_sdk_drives_the_emulator_in_a_netns: {why}");
        return;
    }
    let python = match common::python_with(&MODULES) {
        Ok(p) => p,
        Err(why) => {
            eprintln!("SKIPPED piper_sdk_drives_the_emulator_in_a_netns: {why}");
            return;
        }
    };
    let status = common::run_child_in_netns(
        "vlac-sdk",
        "sdk_netns_child",
        &[(CHILD_ENV, std::ffi::OsStr::new("1")), ("VLAC_CAN_PYTHON", python.as_os_str())],
        Duration::from_secs(60),
    );
    assert!(status.success(), "the child failed: {status}");
}

#[test]
fn sdk_netns_child() {
    if std::env::var_os(CHILD_ENV).is_none() {
        return; // only meaningful inside the namespace made by the test above
    }
    let names: Vec<String> = std::fs::read_dir("/sys/class/net")
        .expect("/sys/class/net")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["lo"], "refusing to send multicast outside a loopback-only network namespace");
    let summary = run_against_emulator("sdk_drive.py");
    assert!(summary["end_pose_vs_sdk_fk_max_error"].as_f64().unwrap() <= 0.0015);
    assert_eq!(summary["command_to_feedback_ms"]["n"], 20);
    let summary = run_against_emulator("sdk_quickstart.py");
    assert!(summary["enable_piper_tries"].as_u64().unwrap() < 500);
    assert!(summary["disable_piper_tries"].as_u64().unwrap() < 500);
    let period = summary["low_speed_period_ms_median"].as_f64().unwrap();
    assert!((22.0..=28.0).contains(&period), "{period}");
}

/// Runs `tests/piper_sdk/<script>` against a fresh `piper-emulator` (started here, killed after);
/// returns the script's JSON summary, its last stdout line.
fn run_against_emulator(script: &str) -> serde_json::Value {
    let python = common::python_with(&MODULES).expect("the parent checked");
    let mut emulator = Command::new(env!("CARGO_BIN_EXE_piper-emulator"))
        .args(["--duration", "40", "--quiet"])
        .stdout(Stdio::null())
        .spawn()
        .expect("start piper-emulator");
    let started = Instant::now();
    let out = Command::new(&python)
        .arg(common::piper_dir().join(script))
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .and_then(|c| c.wait_with_output())
        .unwrap_or_else(|e| panic!("run {script}: {e}"));
    let _ = emulator.kill();
    let _ = emulator.wait();
    let stderr = String::from_utf8_lossy(&out.stderr);
    for l in BufReader::new(stderr.as_bytes()).lines().map_while(Result::ok) {
        eprintln!("  {script}: {l}");
    }
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{script} failed ({}): {stdout}", out.status);
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("{script}'s JSON summary: {e}"));
    eprintln!("{script} against piper-emulator ({:.1} s): {summary}", started.elapsed().as_secs_f64());
    summary
}
