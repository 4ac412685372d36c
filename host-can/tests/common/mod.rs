//! Shared helpers of the integration tests: finding a Python that has the cross-check packages.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

/// The crate's `tests/piper_sdk/` folder.
pub fn piper_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests").join("piper_sdk")
}

/// A Python interpreter that imports every module of `modules`: `$VLAC_CAN_PYTHON` if set, else the
/// workspace's `.venv` (where `scripts/test.sh` installs `host-can/requirements-test.txt`), else
/// `python3`. `Err` says why none qualifies: the caller skips with that reason, except under CI
/// (`CI` set), where a missing peer is a failure, so that the cross-checks cannot silently not run.
pub fn python_with(modules: &[&str]) -> Result<PathBuf, String> {
    let workspace = Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_default();
    let mut candidates: Vec<PathBuf> = Vec::new();
    if let Some(p) = std::env::var_os("VLAC_CAN_PYTHON") {
        candidates.push(PathBuf::from(p));
    }
    candidates.push(workspace.join(".venv/bin/python"));
    candidates.push(PathBuf::from("python3"));
    let import = format!("import {}", modules.join(", "));
    for py in &candidates {
        let ok = Command::new(py).args(["-c", &import]).output().is_ok_and(|o| o.status.success());
        if ok {
            return Ok(py.clone());
        }
    }
    let why = format!(
        "no Python with `{import}` (tried $VLAC_CAN_PYTHON, {}/.venv, python3); install with \
         `.venv/bin/python -m pip install -r host-can/requirements-test.txt`, the project's venv",
        workspace.display()
    );
    assert!(std::env::var_os("CI").is_none(), "{why} (CI is set: the cross-check must run)");
    Err(why)
}

/// A loopback-only network namespace (multicast must not leave the machine): `lo` up with multicast and
/// the 224.0.0.0/4 route; deleted when dropped, also when the test fails.
pub struct Netns(String);

impl Netns {
    /// Creates the namespace `name` and sets up its loopback.
    pub fn create(name: &str) -> Result<Self, String> {
        run(&["ip", "netns", "add", name])?;
        let ns = Self(name.to_owned()); // from here on, Drop deletes it
        run(&["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"])?;
        run(&["ip", "netns", "exec", name, "ip", "link", "set", "lo", "multicast", "on"])?;
        run(&["ip", "netns", "exec", name, "ip", "route", "add", "224.0.0.0/4", "dev", "lo"])?;
        Ok(ns)
    }

    /// The namespace's name (for `ip netns exec NAME`).
    pub fn name(&self) -> &str {
        &self.0
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "del", &self.0]).status();
    }
}

fn run(args: &[&str]) -> Result<(), String> {
    let out = Command::new(args[0]).args(&args[1..]).output().map_err(|e| format!("{args:?}: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("{args:?}: {}", String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// Why no namespace can be made here (not root, no `ip`), or `None`.
pub fn netns_unavailable() -> Option<String> {
    let uid = Command::new("id").arg("-u").output().ok().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned());
    if uid.as_deref() != Some("0") {
        return Some("needs root to create a network namespace".into());
    }
    if Command::new("ip").arg("-V").output().is_err() {
        return Some("no `ip` (iproute2)".into());
    }
    None
}

/// Runs this test binary's test `child_test` inside a fresh loopback-only namespace named
/// `{prefix}-{pid}` (with `env` set, and `CI` passed on), kills it after `timeout`, deletes the
/// namespace and checks it is gone; returns the child's exit status.
pub fn run_child_in_netns(
    prefix: &str,
    child_test: &str,
    env: &[(&str, &std::ffi::OsStr)],
    timeout: std::time::Duration,
) -> std::process::ExitStatus {
    use std::time::Instant;
    let name = format!("{prefix}-{}", std::process::id());
    let ns = Netns::create(&name).expect("create the loopback-only namespace");
    let exe = std::env::current_exe().unwrap();
    let mut command = Command::new("ip");
    command.args(["netns", "exec", ns.name()]).arg(&exe).args([
        child_test,
        "--exact",
        "--nocapture",
        "--test-threads=1",
    ]);
    for (key, value) in env {
        command.env(key, value);
    }
    let mut child = command.spawn().expect("run the child inside the namespace");
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the namespace child did not finish in {} s", timeout.as_secs());
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    drop(ns);
    let gone = Command::new("ip").args(["netns", "list"]).output().unwrap();
    assert!(!String::from_utf8_lossy(&gone.stdout).contains(&name), "namespace {name} left behind");
    status
}
