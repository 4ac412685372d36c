//! python-can interop of the `udp_multicast` transport, both directions, run ONLY inside a
//! loopback-only network namespace that this test creates and deletes (also on failure).
//!
//! `udp_multicast_with_python_can_in_a_netns` (needs root, `ip` and a Python with python-can and
//! msgpack; skips with the reason otherwise) makes the namespace `vlac-can-<pid>`, brings `lo` up with
//! multicast and a `224.0.0.0/4` route on it, and re-runs this test binary inside it
//! (`ip netns exec NAME <this binary> udp_interop_child --exact`, `VLAC_CAN_NETNS_CHILD=1`). The
//! child refuses to run unless the namespace holds nothing but `lo`, starts
//! `tests/piper_sdk/udp_peer.py` and exchanges frames with it. Without `VLAC_CAN_NETNS_CHILD` the
//! child test does nothing.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use vla_corrector_can::protocol::{JointTargets, Message};
use vla_corrector_can::transport::udp_multicast::{UdpMulticastBus, UdpMulticastConfig};
use vla_corrector_can::transport::{ErrorFrame, Unsupported};
use vla_corrector_can::{BusError, BusState, CanBus, ControllerState, Frame};

const CHILD_ENV: &str = "VLAC_CAN_NETNS_CHILD";

fn skip_reason() -> Option<String> {
    common::netns_unavailable().or_else(|| common::python_with(&["can", "msgpack"]).err())
}

#[test]
fn udp_multicast_with_python_can_in_a_netns() {
    if let Some(why) = skip_reason() {
        eprintln!("SKIPPED udp_multicast_with_python_can_in_a_netns: {why}");
        return;
    }
    let python = common::python_with(&["can", "msgpack"]).unwrap();
    let started = Instant::now();
    let status = common::run_child_in_netns(
        "vlac-can",
        "udp_interop_child",
        &[(CHILD_ENV, std::ffi::OsStr::new("1")), ("VLAC_CAN_PYTHON", python.as_os_str())],
        Duration::from_secs(90),
    );
    assert!(status.success(), "the child failed: {status}");
    eprintln!("udp_multicast interop in a netns: {:.2} s", started.elapsed().as_secs_f64());
}

/// Refuses unless the current network namespace has no interface but `lo`.
fn assert_loopback_only() {
    let names: Vec<String> = std::fs::read_dir("/sys/class/net")
        .expect("/sys/class/net")
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["lo"], "refusing to send multicast outside a loopback-only network namespace");
}

fn frames_to_send() -> Vec<Frame> {
    let mut frames: Vec<Frame> =
        (0..=8u8).map(|n| Frame::new(0x100 + u32::from(n), &[0xA0 + n; 8][..usize::from(n)]).unwrap()).collect();
    frames.push(Frame::new(0x000, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap());
    frames.push(Frame::new(0x7FE, &[0xFF; 8]).unwrap());
    frames.extend(JointTargets::from_degrees([10.0, 45.0, -30.5, 99.999, -70.0, 120.0]).unwrap().frames());
    frames
}

#[test]
fn udp_interop_child() {
    if std::env::var_os(CHILD_ENV).is_none() {
        return; // only meaningful inside the namespace made by the test above
    }
    assert_loopback_only();
    let python = std::env::var_os("VLAC_CAN_PYTHON").expect("VLAC_CAN_PYTHON");
    let config = UdpMulticastConfig { silence_after: Duration::from_secs(30), ..UdpMulticastConfig::default() };
    let mut bus = UdpMulticastBus::open(&config).expect("open udp_multicast");
    let mut peer = Command::new(python)
        .arg(common::piper_dir().join("udp_peer.py"))
        .stdout(Stdio::piped())
        .spawn()
        .expect("start udp_peer.py");
    let mut lines = BufReader::new(peer.stdout.take().unwrap()).lines();
    let ready = lines.next().expect("peer output").unwrap();
    assert!(ready.starts_with("ready"), "{ready}");
    let piper = ready.ends_with("piper=1");

    // Rust -> python-can.
    let sent = frames_to_send();
    for f in &sent {
        bus.send(f).unwrap();
    }
    bus.send(&Frame::new(0x7FF, b"END").unwrap()).unwrap();
    let got: serde_json::Value = serde_json::from_str(&lines.next().expect("peer report").unwrap()).unwrap();
    let got = got.as_array().unwrap();
    assert_eq!(got.len(), sent.len(), "python-can received {got:?}");
    for (f, g) in sent.iter().zip(got) {
        let hex: String = f.data().iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(g[0], u64::from(f.id()));
        assert_eq!(g[1], hex.as_str());
        assert_eq!(g[2], false, "is_extended_id");
        assert_eq!(g[3], u64::from(f.len()), "dlc");
        assert_eq!(g[4], false, "is_error_frame");
    }

    // python-can -> Rust, in order; none of our own frames may appear.
    let mut expect: Vec<Frame> = sent
        .iter()
        .map(|f| {
            let mut d = f.data().to_vec();
            d.reverse();
            Frame::new(u32::from(f.id()), &d).unwrap()
        })
        .collect();
    let deadline = Instant::now() + Duration::from_secs(20);
    let next = |bus: &mut UdpMulticastBus| loop {
        assert!(Instant::now() < deadline, "timed out waiting for python-can");
        match bus.recv(Duration::from_millis(200)) {
            Ok(None) => {}
            other => return other,
        }
    };
    for want in expect.drain(..) {
        assert_eq!(next(&mut bus), Ok(Some(want)));
    }
    assert_eq!(next(&mut bus), Err(BusError::Unsupported(Unsupported::ExtendedId(0x1ABCDE))));
    let bus_off = next(&mut bus);
    assert!(matches!(bus_off, Err(BusError::ErrorFrame(e)) if e.controller_effect() == Some(ControllerState::BusOff)));
    assert_eq!(bus.state(), BusState::BusOff);
    assert_eq!(bus.send(&sent[0]), Err(BusError::BusOff), "bus-off refuses sends");
    assert_eq!(next(&mut bus), Err(BusError::ErrorFrame(ErrorFrame::new(ErrorFrame::RESTARTED, [0; 8]))));
    assert_eq!(bus.state(), BusState::Active);
    assert_eq!(next(&mut bus), Err(BusError::Unsupported(Unsupported::Remote(0x123))));
    if piper {
        let f = next(&mut bus).unwrap().unwrap();
        let Ok(Message::JointTarget(pair)) = Message::decode(&f) else { panic!("{f:?}") };
        assert_eq!((pair.first.degrees(), pair.second.degrees()), (10.0, 45.0));
    }
    assert_eq!(next(&mut bus), Ok(Some(Frame::new(0x7FF, b"END").unwrap())));
    assert!(peer.wait().unwrap().success(), "udp_peer.py failed");
    // Nothing else: in particular none of our own frames.
    assert_eq!(bus.recv(Duration::from_millis(100)), Ok(None));
    eprintln!("udp_multicast interop: {} frames each way, piper_sdk frame: {piper}", sent.len());
}
