//! Rust publisher -> node -> Rust subscriber over DDS, inside a loopback-only network namespace that
//! the test creates and removes (also on failure): no traffic leaves the machine. The node records
//! to MCAP; the reports the subscriber received, the recorded ones and a replay's are the same bytes.

mod common;

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use vla_corrector_ros::mcap_io::{Kind, read_recording};
use vla_corrector_ros::replay::{ReplayOptions, replay};

/// A loopback-only namespace, deleted on drop.
struct Netns(String);

impl Netns {
    fn create(name: &str) -> Option<Self> {
        let ip =
            |args: &[&str]| Command::new("ip").args(args).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
        let _ = ip(&["netns", "delete", name]);
        if !ip(&["netns", "add", name]) {
            return None;
        }
        let ns = Self(name.to_string());
        for args in [
            &["link", "set", "lo", "up"][..],
            &["link", "set", "lo", "multicast", "on"],
            &["route", "add", "224.0.0.0/4", "dev", "lo"],
        ] {
            let mut full = vec!["netns", "exec", name, "ip"];
            full.extend_from_slice(args);
            assert!(ip(&full), "ip {full:?} failed");
        }
        Some(ns)
    }

    fn spawn(&self, args: &[&str]) -> Child {
        Command::new("ip")
            .args(["netns", "exec", &self.0, env!("CARGO_BIN_EXE_vla-corrector-ros")])
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.0]).status();
    }
}

fn wait_with_timeout(child: &mut Child, limit: Duration) -> bool {
    let end = Instant::now() + limit;
    while Instant::now() < end {
        if child.try_wait().unwrap().is_some() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
    false
}

#[test]
fn publisher_node_subscriber_in_a_loopback_namespace() {
    let name = format!("vlacros{}", std::process::id());
    let Some(ns) = Netns::create(&name) else {
        let reason = "cannot create a network namespace (needs root and iproute2)";
        assert!(std::env::var_os("CI").is_none(), "CI is set, refusing to skip: {reason}");
        eprintln!("SKIPPED: {reason}");
        return;
    };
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
    let mut node = ns.spawn(&["run", "--params", params.to_str().unwrap(), "--record", record.to_str().unwrap()]);
    let mut echo = ns.spawn(&["echo", "--count", "120", "--timeout", "40"]);
    std::thread::sleep(Duration::from_secs(1));
    let mut publisher = ns.spawn(&[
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
    ]);
    assert!(wait_with_timeout(&mut publisher, Duration::from_secs(40)), "the publisher hung");
    assert!(wait_with_timeout(&mut echo, Duration::from_secs(45)), "the subscriber hung");
    let echo_out = echo.wait_with_output().unwrap();
    let stop = Command::new("kill").arg("-TERM").arg(node.id().to_string()).status().unwrap();
    assert!(stop.success());
    // `ip netns exec` forwards the signal's effect: the node exits, finishing the MCAP file.
    assert!(wait_with_timeout(&mut node, Duration::from_secs(20)), "the node did not stop on SIGTERM");
    let node_out = node.wait_with_output().unwrap();
    let node_log = String::from_utf8_lossy(&node_out.stderr).to_string();
    assert!(node_out.status.success(), "node failed: {node_log}");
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
