//! The node against an independent DDS peer: Python `cyclonedds` (Eclipse Cyclone DDS, not the node's
//! RustDDS) with ROS 2 topic and type names (`tests/dds_peer.py`), inside a loopback-only network
//! namespace that each test creates and removes. Without Python, cyclonedds and torch the tests are
//! skipped, unless `CI` is set: then they fail.
//!
//! * Two episodes with an `EpisodeReset` between them and invalid inputs in between: every report
//!   and interrupt event equals the fixtures' Python reference (`fixtures/monitor_ref.py` with the
//!   torch corrector of `fixtures/corrector_ref.py`), and the recording replays to the same reports.
//! * Undecodable samples between good ones (a parameter-list or undefined encapsulation, a body cut
//!   short, a string without its NUL, trailing bytes): each counted once, as undecodable, none as
//!   lost by DDS, and `written = decoded + undecodable + dds_lost` per input.
//! * A flood faster than the monitor: every sample written is taken by the node or counted as lost
//!   by DDS, every sample taken has a counted verdict, and the node keeps running.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Output};
use std::time::Duration;

use common::{Netns, terminate, wait_with_timeout};
use vla_corrector_ros::mcap_io::{Kind, read_recording};
use vla_corrector_ros::replay::{ReplayOptions, replay};

fn peer_python() -> Option<PathBuf> {
    common::python_with(&["cyclonedds", "torch", "safetensors", "numpy"])
}

/// The peer script with `args` inside the namespace, its output once it ends (at most `limit`).
fn peer(ns: &Netns, python: &Path, args: &[&str], limit: Duration) -> Output {
    let mut child = ns
        .command(python)
        .arg(common::crate_dir().join("tests/dds_peer.py"))
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    assert!(wait_with_timeout(&mut child, limit), "the Python peer {args:?} hung");
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.code().is_some(),
        "the Python peer {args:?} was killed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn stop(mut node: Child, log: &Path) -> String {
    assert!(terminate(&mut node), "the node did not stop on SIGTERM");
    let text = std::fs::read_to_string(log).unwrap();
    assert!(node.wait().unwrap().success(), "the node failed:\n{text}");
    text
}

fn stats(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The node in `ns` with the tiny fixtures corrector unless `params` says otherwise, recording to
/// `dir/node.mcap`, counters to `dir/stats.json`, log to `dir/node.log`.
fn start_node(ns: &Netns, dir: &Path, params: &str, set: &[&str]) -> Child {
    let file = dir.join("params.yaml");
    std::fs::write(&file, params).unwrap();
    let (record, stats) = (dir.join("node.mcap"), dir.join("stats.json"));
    let mut args = vec!["run", "--params", file.to_str().unwrap(), "--record", record.to_str().unwrap()];
    args.extend(["--stats", stats.to_str().unwrap()]);
    for s in set {
        args.extend(["--set", s]);
    }
    ns.node(&args, &dir.join("node.log"))
}

#[test]
fn a_cyclonedds_peer_gets_the_python_references_reports() {
    let Some(python) = peer_python() else { return };
    let Some(ns) = Netns::create("cy") else { return };
    let dir = common::temp_dir("cyclonedds");
    let corrector = common::crate_dir().join("../fixtures/golden/corrector/tiny"); // D 3, A 2, k 1
    let node = start_node(&ns, &dir, &format!("corrector: {}\ntokens: 4\n", corrector.display()), &[]);
    let out = peer(
        &ns,
        &python,
        &["episode", "--corrector", corrector.to_str().unwrap(), "--tokens", "4", "--steps", "120"],
        Duration::from_secs(120),
    );
    let log = stop(node, &dir.join("node.log"));
    drop(ns);
    let summary = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "the peer found differences: {summary}\n{}\nnode log:\n{log}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(summary.trim()).unwrap();
    assert_eq!((v["reports"].as_u64(), v["episodes"].as_u64()), (Some(240), Some(2)), "{summary}");
    assert!(v["interrupts"].as_u64().unwrap() >= 2, "{summary}");

    // The node's own account: the invalid inputs dropped, one reset, nothing else lost.
    let c = &stats(&dir.join("stats.json"))["counters"];
    assert_eq!((c["steps"].as_u64(), c["invalid"].as_u64(), c["resets"].as_u64()), (Some(240), Some(4), Some(1)));
    assert_eq!(c["dds_lost_latents"].as_u64(), Some(0));
    // The recording holds the reset and replays to the same reports and interrupts.
    let record = dir.join("node.mcap");
    assert_eq!(read_recording(&record).unwrap().messages.iter().filter(|m| m.kind == Kind::Reset).count(), 1);
    let o = replay(&record, &ReplayOptions::default()).unwrap();
    assert!(o.identical, "the recording does not replay to its reports");
    if let Some(python) = common::python() {
        let v = common::mcap_check(&python, &record, false);
        assert_eq!(v["topics"]["/vla_corrector/reset"]["count"], 1);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn undecodable_samples_are_counted_once_and_not_as_lost_by_dds() {
    let Some(python) = peer_python() else { return };
    let Some(ns) = Netns::create("ud") else { return };
    let dir = common::temp_dir("undecodable");
    let corrector = common::crate_dir().join("../fixtures/golden/corrector/tiny"); // D 3, A 2, k 1
    let node = start_node(&ns, &dir, &format!("corrector: {}\ntokens: 4\n", corrector.display()), &[]);
    let out = peer(
        &ns,
        &python,
        &["undecodable", "--tokens", "4", "--dim", "3", "--action", "2", "--steps", "40"],
        Duration::from_secs(120),
    );
    assert!(out.status.success(), "undecodable: {}", String::from_utf8_lossy(&out.stderr));
    let log = stop(node, &dir.join("node.log"));
    drop(ns);
    let sent: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &stats(&dir.join("stats.json"))["counters"];
    let n = |k: &str| c[k].as_u64().unwrap();
    for input in ["latents", "actions"] {
        let (written, bad) = (sent["written"][input].as_u64().unwrap(), sent["undecodable"][input].as_u64().unwrap());
        assert!(bad >= 10, "{sent}");
        assert_eq!(n(&format!("undecodable_{input}")), bad, "{input}: {c}");
        assert_eq!(n(&format!("dds_lost_{input}")), 0, "{input}: nothing was lost ({c})");
        assert_eq!(n(input) + n(&format!("undecodable_{input}")) + n(&format!("dds_lost_{input}")), written, "{c}");
    }
    assert_eq!((n("steps"), n("invalid")), (40, 0), "{c}");
    assert!(!log.contains("samples dropped by DDS"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_flood_gives_every_sample_a_counted_verdict_and_the_node_keeps_running() {
    let Some(python) = peer_python() else { return };
    let Some(ns) = Netns::create("fl") else { return };
    let dir = common::temp_dir("flood");
    // A corrector that takes a while per step (L 32 x D 32, one block of width 256), inputs
    // best-effort with a short history: samples written back to back outrun the monitor.
    let corrector = dir.join("corrector");
    let made = peer(
        &ns,
        &python,
        &["make-corrector", corrector.to_str().unwrap(), "--token-dim", "32", "--action-dim", "4", "--widths", "256"],
        Duration::from_secs(60),
    );
    assert!(made.status.success(), "make-corrector: {}", String::from_utf8_lossy(&made.stderr));
    let params = format!("corrector: {}\ntokens: 32\nmax_pending: 8\n", corrector.display());
    let node = start_node(&ns, &dir, &params, &["qos.inputs=best_effort", "qos.depth=4"]);
    let out = peer(
        &ns,
        &python,
        &["flood", "--tokens", "32", "--dim", "32", "--action", "4", "--count", "3000", "--best-effort"],
        Duration::from_secs(120),
    );
    assert!(out.status.success(), "flood: {}", String::from_utf8_lossy(&out.stderr));
    let written: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // The last step comes after a pause: wait until the node has taken it, then stop it.
    std::thread::sleep(Duration::from_secs(2));
    let log = stop(node, &dir.join("node.log"));
    drop(ns);

    let s = stats(&dir.join("stats.json"));
    let c = &s["counters"];
    let n = |k: &str| c[k].as_u64().unwrap();
    let (latents, actions) = (written["latents"].as_u64().unwrap(), written["actions"].as_u64().unwrap());
    // Every sample written was taken by the node (decoded or not) or counted as lost by DDS ...
    assert_eq!(n("latents") + n("undecodable_latents") + n("dds_lost_latents"), latents, "{c}");
    assert_eq!(n("actions") + n("undecodable_actions") + n("dds_lost_actions"), actions, "{c}");
    // ... and every sample taken has one verdict: in a step, dropped with a reason, or pending.
    let verdicts = 2 * (n("steps") + n("step_errors"))
        + [
            "late",
            "duplicate",
            "invalid",
            "unpaired_latents",
            "unpaired_actions",
            "overflow",
            "evicted_ahead",
            "reset_dropped",
        ]
        .iter()
        .map(|k| n(k))
        .sum::<u64>()
        + s["pending_latents"].as_u64().unwrap()
        + s["pending_actions"].as_u64().unwrap();
    assert_eq!(verdicts, n("latents") + n("actions"), "{c}");
    // It was a flood (something was dropped), the node kept running through it and ran the last
    // step after the pause.
    let dropped = n("dds_lost_latents") + n("dds_lost_actions") + n("overflow") + n("unpaired_latents");
    assert!(dropped > 0, "nothing was dropped: not a flood ({c})");
    assert!(n("steps") >= 1, "{c}");
    assert!(log.contains("samples dropped by DDS") || n("overflow") + n("unpaired_latents") > 0, "{log}");
    let rec = read_recording(&dir.join("node.mcap")).unwrap();
    let last = rec.decoded::<vla_corrector_ros::msg::StepReport>(Kind::Report).0.last().cloned().unwrap();
    assert_eq!(last.header.stamp.sec, 1003, "the last step (after the pause) has no report: {c}");
    eprintln!("flood: {latents} steps written, {c}");
    let _ = std::fs::remove_dir_all(&dir);
}
