//! The emulator as `piper_sdk` code expects a PiPER to be (issue 25), on the in-memory bus with a
//! manual clock: the low-speed driver feedback 0x261-0x266 with each motor's enable bit at 40 Hz
//! (what `EnablePiper()` / `GetArmEnableStatus()` read), the gripper's range, enable codes and
//! status, and the 0x151 values the firmware refuses. The same behaviours through `piper_sdk` itself
//! are checked by `tests/piper_sdk/sdk_quickstart.py` (`tests/piper_sdk_emulator_netns.rs`).

use std::time::Duration;

use vla_corrector_can::Frame;
use vla_corrector_can::emulator::{ArmEmulator, EmulatorConfig};
use vla_corrector_can::protocol::{
    CtrlMode, DriverStatus, EnableFlag, GripperCode, GripperCtrl, GripperSetZero, GripperStatus, InstallationPos,
    Joint, JointTargets, Message, MitMode, ModeCtrl, MotorEnable, MotorLowSpeed, MotorSelect, MoveMode,
};
use vla_corrector_can::transport::CanBus;
use vla_corrector_can::transport::memory::{self, ManualClock, MemoryBus, MemoryConfig, TimeSource};
use vla_corrector_can::units::{Length, Torque};

struct Rig {
    clock: ManualClock,
    host: MemoryBus,
    emu: ArmEmulator<MemoryBus>,
}

impl Rig {
    fn new() -> Self {
        let clock = ManualClock::new();
        let (host, arm, _) =
            memory::pair(MemoryConfig { time: TimeSource::Manual(clock.clone()), ..MemoryConfig::default() });
        let mut emu = ArmEmulator::new(arm, EmulatorConfig::default());
        emu.step(clock.now()).unwrap();
        let mut host = host;
        while let Ok(Some(_)) = host.recv(Duration::ZERO) {} // the first cycle, at t = 0
        Self { clock, host, emu }
    }

    fn send(&mut self, m: Message) {
        self.send_frame(&m.encode().unwrap());
    }

    fn send_frame(&mut self, f: &Frame) {
        self.host.send(f).unwrap();
    }

    /// Runs `ms` 1 ms steps; returns every frame the emulator sent meanwhile.
    fn run(&mut self, ms: u64) -> Vec<Message> {
        let mut out = Vec::new();
        for _ in 0..ms {
            self.clock.advance(Duration::from_millis(1));
            self.emu.step(self.clock.now()).unwrap();
            while let Ok(Some(f)) = self.host.recv(Duration::ZERO) {
                out.push(Message::decode(&f).unwrap_or_else(|e| panic!("the emulator sent {f:?}: {e}")));
            }
        }
        out
    }

    fn low_speed(&mut self, ms: u64) -> Vec<MotorLowSpeed> {
        self.run(ms)
            .into_iter()
            .filter_map(|m| if let Message::MotorLowSpeed(l) = m { Some(l) } else { None })
            .collect()
    }

    fn gripper_status(&mut self) -> GripperStatus {
        let last =
            self.run(10).into_iter().rev().find_map(|m| if let Message::Gripper(g) = m { Some(g) } else { None });
        last.expect("gripper feedback").status
    }
}

/// A raw 0x151 frame: `piper_sdk` refuses to build some of these, a raw python-can peer can send them.
fn raw_mode(ctrl: u8, moves: u8, speed: u8) -> Frame {
    Frame::from_array(0x151, [ctrl, moves, speed, 0, 0, 0, 0, 0])
}

fn raw_gripper(stroke_um: i32, effort_mnm: u16, code: u8) -> Frame {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&stroke_um.to_be_bytes());
    d[4..6].copy_from_slice(&effort_mnm.to_be_bytes());
    d[6] = code;
    Frame::from_array(0x159, d)
}

#[test]
fn low_speed_driver_feedback_at_40_hz_carries_each_motors_enable_bit() {
    let mut r = Rig::new();
    // 1 s: 40 cycles of 0x261..0x266 in order, every motor disabled at power-up.
    let lows = r.low_speed(1000);
    assert_eq!(lows.len(), 40 * 6, "40 Hz x 6 motors");
    for (i, l) in lows.iter().enumerate() {
        assert_eq!(l.joint, Joint::ALL[i % 6], "0x261..0x266 in order");
        assert!(!l.status.contains(DriverStatus::ENABLED), "{l:?}");
        assert_eq!(l.status, DriverStatus::empty(), "no fault bits by default: {l:?}");
        assert!((l.voltage_volts() - 24.0).abs() < 1e-9, "the 24 V supply: {l:?}");
        assert_eq!(l.bus_current_ma, 0, "a disabled driver draws no current");
    }
    // Enable all (motor 7, as EnablePiper sends it): the next cycle reports all six enabled.
    r.send(Message::MotorEnable(MotorEnable::ENABLE_ALL));
    let lows = r.low_speed(25);
    assert_eq!(lows.len(), 6);
    assert!(lows.iter().all(|l| l.status.contains(DriverStatus::ENABLED)), "{lows:?}");
    assert!(lows.iter().all(|l| l.bus_current_ma > 0), "{lows:?}");
    // One motor disabled: only its bit drops.
    r.send(Message::MotorEnable(MotorEnable { motor: MotorSelect::J3, flag: EnableFlag::Disable }));
    let lows = r.low_speed(25);
    let bits: Vec<bool> = lows.iter().map(|l| l.status.contains(DriverStatus::ENABLED)).collect();
    assert_eq!(bits, [true, true, false, true, true, true]);
    // A stalled joint reports its stall-protection bit; injected driver faults are reported as set.
    r.emu.faults.stalled[1] = true;
    r.emu.faults.driver_status[4] = DriverStatus::VOLTAGE_LOW | DriverStatus::DRIVER_OVER_TEMPERATURE;
    let lows = r.low_speed(25);
    assert!(lows[1].status.contains(DriverStatus::STALL), "{:?}", lows[1]);
    assert!(!lows[0].status.contains(DriverStatus::STALL));
    assert!(lows[4].status.contains(DriverStatus::VOLTAGE_LOW | DriverStatus::DRIVER_OVER_TEMPERATURE));
    assert!(lows[4].status.contains(DriverStatus::ENABLED));
    // The 200 Hz feedback is unchanged: 200 status frames a second.
    let status = r.run(1000).into_iter().filter(|m| matches!(m, Message::Status(_))).count();
    assert_eq!(status, 200);
}

#[test]
fn gripper_refuses_out_of_range_commands_and_says_so() {
    let mut r = Rig::new();
    r.send(Message::MotorEnable(MotorEnable::ENABLE_ALL));
    let ok = |mm: f64, code| GripperCtrl {
        stroke: Length::from_millimeters(mm).unwrap(),
        effort: Torque::from_millinewton_meters(1000),
        code,
        set_zero: GripperSetZero::No,
    };
    r.send(Message::GripperCtrl(ok(30.0, GripperCode::Enable)));
    r.run(1000);
    assert!((r.emu.state().gripper_mm - 30.0).abs() < 0.01, "{}", r.emu.state().gripper_mm);
    let st = r.gripper_status();
    assert!(st.contains(GripperStatus::ENABLED) && !st.contains(GripperStatus::DRIVER_ERROR), "{st:?}");
    // Outside 0..=70 mm or above 5 N*m (piper_sdk's documented 0..5000 in 0.001 N*m), an unknown code:
    // ignored, and the gripper reports a driver error until a clear-error code arrives.
    for (i, bad) in [
        raw_gripper(70_001, 1000, 1),
        raw_gripper(-1, 1000, 1),
        raw_gripper(10_000, 5001, 1),
        raw_gripper(10_000, 1000, 4),
    ]
    .iter()
    .enumerate()
    {
        r.send_frame(bad);
        r.run(300);
        assert!((r.emu.state().gripper_mm - 30.0).abs() < 0.01, "command {i} moved the gripper");
        assert!(r.gripper_status().contains(GripperStatus::DRIVER_ERROR), "command {i}: no error reported");
        assert_eq!(r.emu.stats().gripper_refused, i as u64 + 1);
    }
    // A valid Enable command moves it, the error stays latched ...
    r.send(Message::GripperCtrl(ok(50.0, GripperCode::Enable)));
    r.run(1000);
    assert!((r.emu.state().gripper_mm - 50.0).abs() < 0.01);
    assert!(r.gripper_status().contains(GripperStatus::DRIVER_ERROR));
    // ... until 0x03 (enable and clear errors).
    r.send(Message::GripperCtrl(ok(50.0, GripperCode::EnableClearError)));
    assert!(!r.gripper_status().contains(GripperStatus::DRIVER_ERROR));
    // The edges are accepted.
    r.send(Message::GripperCtrl(GripperCtrl {
        effort: Torque::from_millinewton_meters(5000),
        ..ok(70.0, GripperCode::Enable)
    }));
    r.run(1000);
    assert!((r.emu.state().gripper_mm - 70.0).abs() < 0.01);
    assert_eq!(r.emu.stats().gripper_refused, 4);
}

#[test]
fn gripper_disable_code_disables_it_and_the_feedback_says_so() {
    let mut r = Rig::new();
    r.send(Message::MotorEnable(MotorEnable::ENABLE_ALL));
    let cmd = |mm: f64, code| {
        Message::GripperCtrl(GripperCtrl {
            stroke: Length::from_millimeters(mm).unwrap(),
            effort: Torque::from_millinewton_meters(1000),
            code,
            set_zero: GripperSetZero::No,
        })
    };
    r.send(cmd(20.0, GripperCode::Enable));
    r.run(1000);
    // 0x00 disables: the target in the same frame is not taken, the enable bit drops.
    r.send(cmd(60.0, GripperCode::Disable));
    r.run(500);
    assert!((r.emu.state().gripper_mm - 20.0).abs() < 0.01, "{}", r.emu.state().gripper_mm);
    assert!(!r.gripper_status().contains(GripperStatus::ENABLED));
    assert!(!r.emu.state().gripper_enabled);
    // 0x01 enables and moves.
    r.send(cmd(60.0, GripperCode::Enable));
    r.run(1000);
    assert!((r.emu.state().gripper_mm - 60.0).abs() < 0.01);
    assert!(r.gripper_status().contains(GripperStatus::ENABLED));
    // 0x02 disables (and clears errors).
    r.send(cmd(10.0, GripperCode::DisableClearError));
    r.run(500);
    assert!((r.emu.state().gripper_mm - 60.0).abs() < 0.01);
    assert!(!r.gripper_status().contains(GripperStatus::ENABLED));
}

#[test]
fn mode_values_the_firmware_refuses_leave_the_mode_unchanged() {
    let mut r = Rig::new();
    r.send(Message::MotorEnable(MotorEnable::ENABLE_ALL));
    r.send(Message::ModeCtrl(ModeCtrl::can_joint(50)));
    r.run(10);
    assert_eq!((r.emu.state().ctrl_mode, r.emu.state().move_mode), (CtrlMode::CanCommand, MoveMode::J));
    // Teaching (0x02), remote (0x05), linkage teaching (0x06), an unnamed 0x08; move mode 0x06, 0x07;
    // speed 101 and 255; an unknown MIT flag and installation position: what piper_sdk will not send.
    let refused = [
        raw_mode(0x02, 0x01, 50),
        raw_mode(0x05, 0x01, 50),
        raw_mode(0x06, 0x01, 50),
        raw_mode(0x08, 0x01, 50),
        raw_mode(0x01, 0x06, 50),
        raw_mode(0x01, 0x07, 50),
        raw_mode(0x01, 0x00, 101),
        raw_mode(0x00, 0x00, 255),
        Frame::from_array(0x151, [0x01, 0x00, 50, 0x01, 0, 0, 0, 0]),
        Frame::from_array(0x151, [0x01, 0x00, 50, 0x00, 0, 0x04, 0, 0]),
    ];
    for (i, f) in refused.iter().enumerate() {
        r.send_frame(f);
        r.run(5);
        let s = r.emu.state();
        assert_eq!((s.ctrl_mode, s.move_mode, s.speed_percent), (CtrlMode::CanCommand, MoveMode::J, 50), "frame {i}");
        assert_eq!(r.emu.stats().mode_refused, i as u64 + 1);
    }
    // Joint targets still act in the mode that stayed.
    for f in JointTargets::from_degrees([5.0, 30.0, -45.0, 0.0, 15.0, 0.0]).unwrap().frames() {
        r.send_frame(&f);
    }
    r.run(1000);
    assert!((r.emu.state().position_deg[0] - 5.0).abs() < 0.01);
    // Every value piper_sdk does send is taken: speed 100, MOVE P, standby.
    let m = ModeCtrl {
        ctrl_mode: CtrlMode::Standby,
        move_mode: MoveMode::P,
        speed_percent: 100,
        mit_mode: MitMode::Invalid,
        residence_time_s: 0,
        installation: InstallationPos::Horizontal,
    };
    r.send(Message::ModeCtrl(m));
    r.run(5);
    let s = r.emu.state();
    assert_eq!((s.ctrl_mode, s.move_mode, s.speed_percent), (CtrlMode::Standby, MoveMode::P, 100));
    assert_eq!(r.emu.stats().mode_refused, refused.len() as u64);
}

#[test]
fn drop_next_drops_that_many_feedback_frames() {
    let mut r = Rig::new();
    r.emu.faults.drop_next = 3;
    // One 200 Hz cycle (end pose off by default, no low-speed cycle due at 5 ms).
    let ids: Vec<u16> = r.run(5).iter().map(Message::id).collect();
    assert_eq!(ids, [0x2A7, 0x2A8], "0x2A1, 0x2A5, 0x2A6 dropped");
    assert_eq!(r.emu.stats().feedback_dropped, 3);
    let ids: Vec<u16> = r.run(5).iter().map(Message::id).collect();
    assert_eq!(ids, [0x2A1, 0x2A5, 0x2A6, 0x2A7, 0x2A8], "then everything again");
}
