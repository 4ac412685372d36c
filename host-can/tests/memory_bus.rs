//! The in-memory bus and its faults, on a manual clock (deterministic), plus one real-time wait.

use std::time::{Duration, Instant};

use vla_corrector_can::transport::ErrorFrame;
use vla_corrector_can::transport::memory::{self, ManualClock, MemoryConfig, Side, TimeSource};
use vla_corrector_can::{BusError, BusState, CanBus, ControllerState, Frame};

fn manual(capacity: usize) -> (memory::MemoryBus, memory::MemoryBus, memory::Faults, ManualClock) {
    let clock = ManualClock::new();
    let config =
        MemoryConfig { capacity, silence_after: Duration::from_millis(50), time: TimeSource::Manual(clock.clone()) };
    let (a, b, f) = memory::pair(config);
    (a, b, f, clock)
}

fn frame(n: u8) -> Frame {
    Frame::new(0x100 + u32::from(n), &[n; 8]).unwrap()
}

#[test]
fn frames_arrive_in_order_both_ways() {
    let (mut a, mut b, _, _) = manual(16);
    for n in 0..5 {
        a.send(&frame(n)).unwrap();
        b.send(&frame(n + 10)).unwrap();
    }
    for n in 0..5 {
        assert_eq!(b.recv(Duration::ZERO), Ok(Some(frame(n))));
        assert_eq!(a.recv(Duration::ZERO), Ok(Some(frame(n + 10))));
    }
    assert_eq!(a.recv(Duration::from_secs(1)), Ok(None), "manual time never waits");
}

#[test]
fn drop_delay_and_full_queue() {
    let (mut a, mut b, faults, clock) = manual(4);
    faults.drop_next(Side::A, 2);
    for n in 0..4 {
        a.send(&frame(n)).unwrap();
    }
    assert_eq!(faults.dropped(Side::A), 2);
    assert_eq!(b.recv(Duration::ZERO), Ok(Some(frame(2))));
    assert_eq!(b.recv(Duration::ZERO), Ok(Some(frame(3))));
    faults.drop_every(Side::A, 3);
    let got: Vec<_> = (0..6)
        .filter_map(|n| {
            a.send(&frame(n)).unwrap();
            b.recv(Duration::ZERO).unwrap()
        })
        .collect();
    assert_eq!(got.len(), 4, "every third frame lost");
    faults.drop_every(Side::A, 0);
    faults.set_delay(Side::A, Duration::from_millis(5));
    a.send(&frame(9)).unwrap();
    clock.advance(Duration::from_millis(4));
    assert_eq!(b.recv(Duration::ZERO), Ok(None));
    clock.advance(Duration::from_millis(1));
    assert_eq!(b.recv(Duration::ZERO), Ok(Some(frame(9))));
    for n in 0..4 {
        a.send(&frame(n)).unwrap();
    }
    assert_eq!(a.send(&frame(5)), Err(BusError::TxQueueFull));
}

#[test]
fn silence_is_a_state() {
    let (mut a, mut b, faults, clock) = manual(8);
    assert_eq!(b.state(), BusState::Active);
    faults.set_silent(Side::A, true);
    a.send(&frame(1)).unwrap(); // the sender cannot tell
    clock.advance(Duration::from_millis(51));
    assert_eq!(b.recv(Duration::ZERO), Ok(None));
    assert_eq!(b.state(), BusState::Silent { silent_for: Duration::from_millis(51) });
    faults.set_silent(Side::A, false);
    a.send(&frame(2)).unwrap();
    assert_eq!(b.recv(Duration::ZERO), Ok(Some(frame(2))));
    assert_eq!(b.state(), BusState::Active);
}

#[test]
fn error_frames_move_the_state_and_bus_off_refuses_sends() {
    let (mut a, mut b, faults, _) = manual(8);
    faults.inject_error(Side::A, ErrorFrame::controller(ControllerState::Warning));
    faults.inject_error(Side::A, ErrorFrame::controller(ControllerState::Passive));
    faults.inject_error(Side::A, ErrorFrame::controller(ControllerState::BusOff));
    assert!(matches!(a.recv(Duration::ZERO), Err(BusError::ErrorFrame(_))));
    assert_eq!(a.state(), BusState::Warning);
    assert!(matches!(a.recv(Duration::ZERO), Err(BusError::ErrorFrame(_))));
    assert_eq!(a.state(), BusState::Passive);
    assert!(matches!(a.recv(Duration::ZERO), Err(BusError::ErrorFrame(_))));
    assert_eq!(a.state(), BusState::BusOff);
    assert_eq!(a.send(&frame(1)), Err(BusError::BusOff));
    faults.inject_error(Side::A, ErrorFrame::new(ErrorFrame::RESTARTED, [0; 8]));
    assert!(
        matches!(a.recv(Duration::ZERO), Err(BusError::ErrorFrame(e)) if e.controller_effect() == Some(ControllerState::Active))
    );
    a.send(&frame(1)).unwrap();
    assert_eq!(b.recv(Duration::ZERO), Ok(Some(frame(1))));
    // A bus-off receiver loses what arrives.
    faults.set_controller(Side::B, ControllerState::BusOff);
    a.send(&frame(2)).unwrap();
    assert_eq!(faults.dropped(Side::A), 1);
    assert_eq!(b.state(), BusState::BusOff);
}

#[test]
fn a_dropped_peer_is_disconnected() {
    let (mut a, b, _, _) = manual(8);
    drop(b);
    assert_eq!(a.send(&frame(1)), Err(BusError::Disconnected));
    assert_eq!(a.recv(Duration::ZERO), Err(BusError::Disconnected));
}

#[test]
fn real_time_recv_waits_for_a_delayed_frame_and_times_out() {
    let config = MemoryConfig { time: TimeSource::real(), ..MemoryConfig::default() };
    let (mut a, mut b, faults) = memory::pair(config);
    let t0 = Instant::now();
    assert_eq!(b.recv(Duration::from_millis(20)), Ok(None));
    assert!(t0.elapsed() >= Duration::from_millis(20));
    faults.set_delay(Side::A, Duration::from_millis(10));
    let sender = std::thread::spawn(move || {
        a.send(&frame(7)).unwrap();
        a
    });
    assert_eq!(b.recv(Duration::from_secs(5)), Ok(Some(frame(7))));
    let _a = sender.join().unwrap();
}
