//! Rust publisher -> node -> Rust subscriber over DDS, inside a loopback-only network namespace that
//! the test creates and removes (also on failure): no traffic leaves the machine. The node records
//! to MCAP; the reports the subscriber received, the recorded ones and a replay's are the same bytes.

mod common;

use std::time::Duration;

use common::{Netns, terminate, wait_with_timeout};

use vla_corrector_ros::mcap_io::{Kind, read_recording};
use vla_corrector_ros::replay::{ReplayOptions, replay};

#[test]
fn publisher_node_subscriber_in_a_loopback_namespace() {
    let Some(ns) = Netns::create("rs") else { return };
    let dir = common::temp_dir("netns");
    let record = dir.join("node.mcap");
    let corrector = common::crate_dir().join("../fixtures/golden/corrector/tiny"); // D 3, A 2, k 1
    let params = dir.join("params.yaml");
    std::fs::write(
        &params,
        format!(
            "vla_corrector:\n  ros__parameters:\n    corrector: {}\n    tokens: 4\n    detector: {{preset: paper}}\n",
            corrector.display()
        ),
    )
    .unwrap();
    let mut node = ns.node(
        &["run", "--params", params.to_str().unwrap(), "--record", record.to_str().unwrap()],
        &dir.join("node.log"),
    );
    let mut echo = ns.node(&["echo", "--count", "120", "--timeout", "40"], &dir.join("echo.log"));
    std::thread::sleep(Duration::from_secs(1));
    let mut publisher = ns.node(
        &[
            "sim-publish",
            "--steps",
            "120",
            "--rate",
            "60",
            "--tokens",
            "4",
            "--dim",
            "3",
            "--action",
            "2",
            "--wait",
            "3",
        ],
        &dir.join("publisher.log"),
    );
    assert!(wait_with_timeout(&mut publisher, Duration::from_secs(40)), "the publisher hung");
    assert!(wait_with_timeout(&mut echo, Duration::from_secs(45)), "the subscriber hung");
    let echo_out = echo.wait_with_output().unwrap();
    // `ip netns exec` execs the node: SIGTERM reaches it, and it exits finishing the MCAP file.
    assert!(terminate(&mut node), "the node did not stop on SIGTERM");
    let node_log = std::fs::read_to_string(dir.join("node.log")).unwrap();
    assert!(node.wait().unwrap().success(), "node failed: {node_log}");
    drop(ns);

    let lines: Vec<serde_json::Value> =
        String::from_utf8_lossy(&echo_out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 120, "reports received; node log:\n{node_log}");
    let steps: Vec<u64> = lines.iter().map(|l| l["step"].as_u64().unwrap()).collect();
    assert_eq!(steps, (0..120).collect::<Vec<_>>());

    let rec = read_recording(&record).unwrap();
    assert_eq!(rec.truncated, None);
    let recorded: Vec<String> = rec
        .messages
        .iter()
        .filter(|m| m.kind == Kind::Report)
        .map(|m| m.data.iter().map(|b| format!("{b:02x}")).collect())
        .collect();
    let received: Vec<String> = lines.iter().map(|l| l["cdr"].as_str().unwrap().to_string()).collect();
    assert_eq!(recorded, received, "received reports differ from the recorded ones");
    assert_eq!(rec.messages.iter().filter(|m| m.kind == Kind::Latent).count(), 120);
    let o = replay(&record, &ReplayOptions::default()).unwrap();
    assert!(o.identical, "the node's recording does not replay to its reports");
    assert_eq!(o.counters.steps, 120);
    if let Some(python) = common::python() {
        let v = common::mcap_check(&python, &record, false);
        assert_eq!(v["topics"]["/vla_corrector/reports"]["count"], 120);
    }
    let _ = std::fs::remove_dir_all(&dir);
}
