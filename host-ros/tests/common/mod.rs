//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

/// The crate's folder.
pub fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A Python with rosbags, mcap and mcap-ros2-support: `VLAC_ROS_PYTHON`, else the workspace's
/// `.venv`. `None` (with the reason printed) when there is none; panics instead when `CI` is set, so
/// that CI cannot skip the cross-checks silently.
pub fn python() -> Option<PathBuf> {
    let candidate = std::env::var_os("VLAC_ROS_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| crate_dir().join("../.venv/bin/python"));
    let ok = Command::new(&candidate)
        .args(["-c", "import rosbags, mcap, mcap_ros2, numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(candidate);
    }
    let reason = format!(
        "no Python with rosbags + mcap + mcap-ros2-support at {} (set VLAC_ROS_PYTHON, or pip install -r \
         host-ros/requirements-test.txt into the workspace's .venv)",
        candidate.display()
    );
    assert!(std::env::var_os("CI").is_none(), "CI is set, refusing to skip: {reason}");
    eprintln!("SKIPPED: {reason}");
    None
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
