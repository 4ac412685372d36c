//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The crate's folder.
pub fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A Python with rosbags, mcap and mcap-ros2-support: `VLAC_ROS_PYTHON`, else the workspace's
/// `.venv`. `None` (with the reason printed) when there is none; panics instead when `CI` is set, so
/// that CI cannot skip the cross-checks silently.
pub fn python() -> Option<PathBuf> {
    python_with(&["rosbags", "mcap", "mcap_ros2", "numpy"])
}

/// A Python that imports every module of `modules` (as [`python`] finds it, skipping or, under `CI`,
/// failing the same way).
pub fn python_with(modules: &[&str]) -> Option<PathBuf> {
    let candidate = std::env::var_os("VLAC_ROS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| crate_dir().join("../.venv/bin/python"));
    let ok = Command::new(&candidate)
        .args(["-c", &format!("import {}", modules.join(", "))])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(candidate);
    }
    let reason = format!(
        "no Python with {} at {} (set VLAC_ROS_PYTHON, or pip install -r fixtures/requirements.txt -r \
         fixtures/requirements-torch.txt -r host-ros/requirements-test.txt into the workspace's .venv)",
        modules.join(" + "),
        candidate.display()
    );
    skip_unless_ci(&reason);
    None
}

/// Prints why a test is skipped; panics instead when `CI` is set.
pub fn skip_unless_ci(reason: &str) {
    assert!(std::env::var_os("CI").is_none(), "CI is set, refusing to skip: {reason}");
    eprintln!("SKIPPED: {reason}");
}

/// A network namespace that holds only loopback (multicast routed to it), deleted on drop: DDS
/// discovery inside it never leaves the machine.
pub struct Netns(String);

impl Netns {
    /// Creates the namespace `vlacros<tag><pid>`; `None` (skipped, or a failure under `CI`) when
    /// namespaces cannot be made here (needs root and iproute2).
    pub fn create(tag: &str) -> Option<Self> {
        let name = format!("vlacros{tag}{}", std::process::id());
        let ip =
            |args: &[&str]| Command::new("ip").args(args).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
        let _ = ip(&["netns", "delete", &name]);
        if !ip(&["netns", "add", &name]) {
            skip_unless_ci("cannot create a network namespace (needs root and iproute2)");
            return None;
        }
        let ns = Self(name);
        for args in [
            &["link", "set", "lo", "up"][..],
            &["link", "set", "lo", "multicast", "on"],
            &["route", "add", "224.0.0.0/4", "dev", "lo"],
        ] {
            let mut full = vec!["netns", "exec", &ns.0, "ip"];
            full.extend_from_slice(args);
            assert!(ip(&full), "ip {full:?} failed");
        }
        Some(ns)
    }

    /// `program` to run inside the namespace.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.0]).arg(program);
        c
    }

    /// The node binary inside the namespace with `args`, `RUST_LOG=info`, stderr into `log`
    /// (a file: a flood of warnings must not block on a pipe), stdout piped.
    pub fn node(&self, args: &[&str], log: &std::path::Path) -> Child {
        self.command(env!("CARGO_BIN_EXE_vla-corrector-ros"))
            .args(args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(log).unwrap())
            .spawn()
            .unwrap()
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "delete", &self.0]).status();
    }
}

/// Waits for `child` at most `limit`; kills it and returns false when it is still running then.
pub fn wait_with_timeout(child: &mut Child, limit: Duration) -> bool {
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

/// Sends `SIGTERM` to `child` and waits (at most 20 s) for it to stop.
pub fn terminate(child: &mut Child) -> bool {
    let stop = Command::new("kill").arg("-TERM").arg(child.id().to_string()).status().unwrap();
    stop.success() && wait_with_timeout(child, Duration::from_secs(20))
}

/// A fresh temporary folder for one test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vlac-ros-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The Python check of an MCAP file as JSON.
pub fn mcap_check(python: &PathBuf, path: &std::path::Path, stream: bool) -> serde_json::Value {
    let mut cmd = Command::new(python);
    cmd.arg(crate_dir().join("tests/mcap_check.py"));
    if stream {
        cmd.arg("--stream");
    }
    let out = cmd.arg(path).output().unwrap();
    assert!(out.status.success(), "mcap_check.py failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}
