//! An AgileX PiPER emulator that speaks the arm's CAN protocol over any [`CanBus`]: the in-memory bus
//! for unit tests, `udp_multicast` for network-namespace tests and for python-can tools such as
//! `piper_sdk` (binary `piper-emulator`).
//!
//! The model, per [`ArmEmulator::step`] at time `now`:
//!
//! * **Commands** (drained every step): 0x471 enables / disables motors (7 or 0xFF = all); 0x151
//!   sets the control and move mode, unless it carries a value `piper_sdk` 0.6.2 refuses to send
//!   (control mode other than 0x00, 0x01, 0x03, 0x04, 0x07, e.g. 0x02 teaching; move mode above
//!   0x05; speed above 100 %; an unnamed MIT flag or installation byte: exactly what
//!   [`Message::encode`] refuses), which is ignored and counted ([`EmulatorStats::mode_refused`]), or
//!   while [`EmulatorFaults::refuse_mode`]; 0x155-0x157 set the joint targets of their two joints,
//!   but only in CAN command mode + MOVE J, with motors enabled and no emergency stop; a target
//!   outside [`Joint::limits`] is ignored and raises the joint's angle-limit bit in 0x2A1 (as the
//!   arm reports it) until a valid target arrives; 0x159 (outside an emergency stop) with code 0x00
//!   or 0x02 disables the gripper, with 0x01 or 0x03 enables it and sets its target, 0x02 and 0x03
//!   also clear its error; a 0x159 outside what `piper_sdk` documents (stroke 0..=70 mm, effort
//!   0..=5 N*m, codes 0x00-0x03, set-zero 0x00 / 0xAE) is ignored, counted
//!   ([`EmulatorStats::gripper_refused`]) and raises the gripper's driver-error bit in 0x2A8 until a
//!   clear-error code; 0x150 `Stop` freezes the arm and reports `EmergencyStop`, `Resume` clears it.
//! * **Dynamics**: first order, each joint `x += (target - x) (1 - exp(-dt / tau))` with the time
//!   constant `tau` ([`EmulatorConfig::time_constant`], default 50 ms); the gripper likewise. Disabled
//!   motors, a stalled joint ([`EmulatorFaults::stalled`]) and an emergency stop hold the position
//!   (no gravity model: a disabled real arm may fall).
//! * **Feedback** every [`EmulatorConfig::feedback_period`] (default 5 ms = 200 Hz, the rate the
//!   PiPER's joint feedback is usually quoted at; this emulator sends status and gripper at the same
//!   rate): 0x2A1 status, 0x2A5, 0x2A6, 0x2A7 joints, 0x2A8 gripper, in that order, then, with
//!   [`EmulatorConfig::end_pose_feedback`], 0x2A2, 0x2A3, 0x2A4: the end pose of the reported joints
//!   by [`crate::kinematics`] (the flange, in `piper_sdk`'s convention). The reported
//!   joint angle is the position plus [`EmulatorFaults::push_deg`] (an external push holding the
//!   link displaced: the arm's controller does not pull it back while it lasts).
//! * **Low-speed driver feedback** every [`EmulatorConfig::low_speed_period`] (default 25 ms =
//!   40 Hz): 0x261-0x266, one frame per joint motor: [`EmulatorConfig::driver_voltage_decivolts`],
//!   the driver and motor temperatures, [`DriverStatus::ENABLED`] from the motor's enable state,
//!   [`DriverStatus::STALL`] for a stalled joint, the bits of [`EmulatorFaults::driver_status`], and
//!   [`EmulatorConfig::bus_current_ma`] while enabled (0 disabled). `piper_sdk`'s `EnablePiper()`,
//!   `DisablePiper()` and `GetArmEnableStatus()` read the enable bits of these frames.
//! * **Faults** on the feedback path, for any bus: `silent` (send nothing), `drop_next`,
//!   `drop_every`, `delay` (frames are queued and sent when due, order kept), and the reported
//!   `errors` bits and `arm_status`.

use std::collections::VecDeque;
use std::time::Duration;

use crate::frame::Frame;
use crate::kinematics::PiperKinematics;
use crate::protocol::{
    ArmErrors, ArmStatus, ArmStatusCode, CtrlMode, DriverStatus, EmergencyStop, EnableFlag, EndPose, GripperCode,
    GripperFeedback, GripperStatus, Joint, JointPair, JointPairIndex, Message, MotionStatus, MotorLowSpeed,
    MotorSelect, MoveMode, TeachCtrl,
};
use crate::transport::{BusError, CanBus};
use crate::units::{Angle, Length, Torque};

/// How the emulated arm behaves.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatorConfig {
    /// First-order time constant of every joint and the gripper (default 50 ms).
    pub time_constant: Duration,
    /// Feedback period (default 5 ms: 200 Hz).
    pub feedback_period: Duration,
    /// The joints at power-up, degrees (default `[0, 30, -45, 0, 15, 0]`, inside the limits).
    pub initial_deg: [f64; 6],
    /// The gripper stroke at power-up, mm (default 0).
    pub initial_gripper_mm: f64,
    /// Motors enabled at power-up (default `false`).
    pub start_enabled: bool,
    /// Frames drained per step at most (default 256).
    pub max_commands_per_step: usize,
    /// Also send the end pose 0x2A2-0x2A4 each cycle, from the reported joints' forward kinematics
    /// (default `false` here; the `piper-emulator` binary turns it on, as the real arm sends it).
    pub end_pose_feedback: bool,
    /// Period of the low-speed driver feedback 0x261-0x266 (default 25 ms: 40 Hz, what `piper_sdk`'s
    /// "about 3040 frames/s" for one arm leaves after 14 frames at 200 Hz: 240 / 6 motors).
    pub low_speed_period: Duration,
    /// Supply voltage every driver reports, 0.1 V (default 240: the PiPER's 24 V supply).
    pub driver_voltage_decivolts: u16,
    /// Driver temperature reported, degrees Celsius (default 30; a fixed value, no thermal model).
    pub driver_temperature_c: i16,
    /// Motor temperature reported, degrees Celsius (default 30; a fixed value, no thermal model).
    pub motor_temperature_c: i8,
    /// Bus current an enabled driver reports, 0.001 A (default 200; a fixed value, no load model).
    pub bus_current_ma: u16,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            time_constant: Duration::from_millis(50),
            feedback_period: Duration::from_millis(5),
            initial_deg: [0.0, 30.0, -45.0, 0.0, 15.0, 0.0],
            initial_gripper_mm: 0.0,
            start_enabled: false,
            max_commands_per_step: 256,
            end_pose_feedback: false,
            low_speed_period: Duration::from_millis(25),
            driver_voltage_decivolts: 240,
            driver_temperature_c: 30,
            motor_temperature_c: 30,
            bus_current_ma: 200,
        }
    }
}

/// Faults the emulator injects; set the fields at any time between steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EmulatorFaults {
    /// Send no feedback at all (bus silence as the host sees it).
    pub silent: bool,
    /// Drop the next this many feedback frames.
    pub drop_next: u32,
    /// Drop every n-th feedback frame (0 = off).
    pub drop_every: u32,
    /// Delay every feedback frame by this much (0 = off).
    pub delay: Duration,
    /// Error bits reported in 0x2A1 (combined with the limit bits the emulator raises itself).
    pub errors: ArmErrors,
    /// The arm status reported in 0x2A1 (an emergency stop overrides it).
    pub arm_status: ArmStatusCode,
    /// Joints that do not move (`true` = stalled).
    pub stalled: [bool; 6],
    /// An external push per joint, degrees, added to the reported angle.
    pub push_deg: [f64; 6],
    /// Ignore 0x151: the arm stays in its mode (for refusal-to-start tests).
    pub refuse_mode: bool,
    /// Status bits each joint driver reports in 0x261-0x266 on top of its own enable and stall bits.
    pub driver_status: [DriverStatus; 6],
}

impl Default for EmulatorFaults {
    fn default() -> Self {
        Self {
            silent: false,
            drop_next: 0,
            drop_every: 0,
            delay: Duration::ZERO,
            errors: ArmErrors::empty(),
            arm_status: ArmStatusCode::Normal,
            stalled: [false; 6],
            push_deg: [0.0; 6],
            refuse_mode: false,
            driver_status: [DriverStatus::empty(); 6],
        }
    }
}

/// The emulated arm's state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArmState {
    /// Joint positions, degrees (without the push).
    pub position_deg: [f64; 6],
    /// Joint targets, degrees.
    pub target_deg: [f64; 6],
    /// Motor enabled, per joint.
    pub enabled: [bool; 6],
    /// Gripper stroke, mm.
    pub gripper_mm: f64,
    /// Gripper target, mm.
    pub gripper_target_mm: f64,
    /// Gripper enabled.
    pub gripper_enabled: bool,
    /// The gripper's driver-error bit (0x2A8): raised by a refused 0x159, cleared by code 0x02 / 0x03.
    pub gripper_error: bool,
    /// Control mode (reported in 0x2A1 byte 0).
    pub ctrl_mode: CtrlMode,
    /// Move mode (0x2A1 byte 2).
    pub move_mode: MoveMode,
    /// Speed percent from the last 0x151.
    pub speed_percent: u8,
    /// In emergency stop (0x150).
    pub estopped: bool,
    /// Angle-limit bits raised by refused targets.
    pub limit_bits: ArmErrors,
}

/// Counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct EmulatorStats {
    /// Frames received (any).
    pub received: u64,
    /// Joint target frames applied.
    pub joint_targets: u64,
    /// Joint target frames ignored (wrong mode, disabled, e-stop, outside limits).
    pub joint_targets_ignored: u64,
    /// 0x151 frames.
    pub mode_frames: u64,
    /// 0x151 frames refused for a value `piper_sdk` does not send.
    pub mode_refused: u64,
    /// 0x159 frames refused (stroke, effort or code outside the documented range).
    pub gripper_refused: u64,
    /// 0x471 frames.
    pub enable_frames: u64,
    /// 0x150 emergency stops.
    pub emergency_stops: u64,
    /// Feedback frames sent.
    pub feedback_sent: u64,
    /// Feedback frames dropped by a fault.
    pub feedback_dropped: u64,
    /// Sends the bus refused.
    pub send_errors: u64,
    /// Receive errors (error frames, malformed frames).
    pub recv_errors: u64,
    /// Feedback cycles (200 Hz).
    pub cycles: u64,
    /// Low-speed driver feedback cycles (0x261-0x266).
    pub low_speed_cycles: u64,
}

/// `true` when the periodic event scheduled in `next` is due at `now`, and schedules the next one a
/// `period` later (from `now` when a step came later than a whole period: no burst of missed cycles).
fn due(next: &mut Option<Duration>, now: Duration, period: Duration) -> bool {
    let at = *next.get_or_insert(now);
    if now < at {
        return false;
    }
    let after = at + period;
    *next = Some(if after <= now { now + period } else { after });
    true
}

/// The emulated PiPER on bus `B`.
#[derive(Debug)]
pub struct ArmEmulator<B> {
    bus: B,
    config: EmulatorConfig,
    /// The faults in effect.
    pub faults: EmulatorFaults,
    state: ArmState,
    last_step: Option<Duration>,
    next_feedback: Option<Duration>,
    next_low_speed: Option<Duration>,
    delayed: VecDeque<(Duration, Frame)>,
    feedback_count: u64,
    stats: EmulatorStats,
}

impl<B: CanBus> ArmEmulator<B> {
    /// An emulated arm at `config.initial_deg`, in standby.
    #[must_use]
    pub fn new(bus: B, config: EmulatorConfig) -> Self {
        let state = ArmState {
            position_deg: config.initial_deg,
            target_deg: config.initial_deg,
            enabled: [config.start_enabled; 6],
            gripper_mm: config.initial_gripper_mm,
            gripper_target_mm: config.initial_gripper_mm,
            gripper_enabled: config.start_enabled,
            gripper_error: false,
            ctrl_mode: CtrlMode::Standby,
            move_mode: MoveMode::P,
            speed_percent: 0,
            estopped: false,
            limit_bits: ArmErrors::empty(),
        };
        Self {
            bus,
            config,
            faults: EmulatorFaults::default(),
            state,
            last_step: None,
            next_feedback: None,
            next_low_speed: None,
            delayed: VecDeque::with_capacity(1024),
            feedback_count: 0,
            stats: EmulatorStats::default(),
        }
    }

    /// The arm's state.
    #[must_use]
    pub const fn state(&self) -> &ArmState {
        &self.state
    }

    /// The arm's state, mutably (to place the arm).
    pub const fn state_mut(&mut self) -> &mut ArmState {
        &mut self.state
    }

    /// The counters.
    #[must_use]
    pub const fn stats(&self) -> &EmulatorStats {
        &self.stats
    }

    /// The bus.
    pub const fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// The joint angles as reported (position plus push), degrees.
    #[must_use]
    pub fn reported_deg(&self) -> [f64; 6] {
        let mut r = self.state.position_deg;
        for (r, p) in r.iter_mut().zip(self.faults.push_deg) {
            *r += p;
        }
        r
    }

    /// One emulation step at `now` (any monotonic clock; the first call only starts the clock):
    /// commands, dynamics, feedback when due (200 Hz, then low-speed), delayed frames when due.
    ///
    /// # Errors
    /// A transport failure ([`BusError::is_recoverable`] false); recoverable receive and send errors
    /// are counted.
    pub fn step(&mut self, now: Duration) -> Result<(), BusError> {
        self.read_commands()?;
        let dt = self.last_step.map_or(Duration::ZERO, |t| now.saturating_sub(t));
        self.last_step = Some(now);
        self.integrate(dt);
        if due(&mut self.next_feedback, now, self.config.feedback_period) {
            self.stats.cycles += 1;
            let (frames, n) = self.feedback_frames();
            self.emit(&frames[..n], now)?;
        }
        if due(&mut self.next_low_speed, now, self.config.low_speed_period) {
            self.stats.low_speed_cycles += 1;
            self.emit(&self.low_speed_frames(), now)?;
        }
        self.flush_delayed(now)
    }

    fn read_commands(&mut self) -> Result<(), BusError> {
        for _ in 0..self.config.max_commands_per_step {
            match self.bus.recv(Duration::ZERO) {
                Ok(None) => break,
                Ok(Some(frame)) => {
                    self.stats.received += 1;
                    if let Ok(m) = Message::decode(&frame) {
                        self.apply(m);
                    }
                }
                Err(e) if e.is_recoverable() => self.stats.recv_errors += 1,
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    fn apply(&mut self, message: Message) {
        let s = &mut self.state;
        match message {
            Message::MotorEnable(m) => {
                self.stats.enable_frames += 1;
                let on = match m.flag {
                    EnableFlag::Enable => true,
                    EnableFlag::Disable => false,
                    EnableFlag::Unknown(_) => return,
                };
                match m.motor {
                    MotorSelect::All | MotorSelect::AllFF => {
                        s.enabled = [on; 6];
                        s.gripper_enabled = on;
                    }
                    other => {
                        if let Some(j) = usize::from(other.to_u8()).checked_sub(1).filter(|&i| i < 6) {
                            s.enabled[j] = on;
                        }
                    }
                }
                if on {
                    // Enabling holds the current position.
                    for (i, t) in s.target_deg.iter_mut().enumerate() {
                        if !self.faults.stalled[i] {
                            *t = s.position_deg[i];
                        }
                    }
                }
            }
            Message::ModeCtrl(m) => {
                self.stats.mode_frames += 1;
                if message.encode().is_err() {
                    // A value piper_sdk refuses to send (teaching 0x02, move mode 0x07, speed 101 %, ...).
                    self.stats.mode_refused += 1;
                } else if !self.faults.refuse_mode {
                    s.ctrl_mode = m.ctrl_mode;
                    s.move_mode = m.move_mode;
                    s.speed_percent = m.speed_percent;
                }
            }
            Message::JointTarget(pair) => {
                let usable = s.ctrl_mode == CtrlMode::CanCommand && s.move_mode == MoveMode::J && !s.estopped;
                let (a, b) = pair.pair.joints();
                let mut applied = false;
                for (joint, angle) in [(a, pair.first), (b, pair.second)] {
                    let bit = ArmErrors::from_bits_retain(1 << (8 + joint.index()));
                    if !usable || !s.enabled[joint.index()] {
                        continue;
                    }
                    if joint.check(angle).is_err() {
                        s.limit_bits |= bit;
                        continue;
                    }
                    s.limit_bits.remove(bit);
                    s.target_deg[joint.index()] = angle.degrees();
                    applied = true;
                }
                if applied {
                    self.stats.joint_targets += 1;
                } else {
                    self.stats.joint_targets_ignored += 1;
                }
            }
            Message::GripperCtrl(g) => {
                if message.encode().is_err() {
                    // Stroke outside 0..=70 mm, effort outside 0..=5 N*m, or an unnamed code byte.
                    self.stats.gripper_refused += 1;
                    s.gripper_error = true;
                    return;
                }
                if s.estopped {
                    return;
                }
                if matches!(g.code, GripperCode::DisableClearError | GripperCode::EnableClearError) {
                    s.gripper_error = false;
                }
                s.gripper_enabled = matches!(g.code, GripperCode::Enable | GripperCode::EnableClearError);
                if s.gripper_enabled {
                    s.gripper_target_mm = g.stroke.millimeters();
                }
            }
            Message::MotionCtrl1(m) => match m.emergency_stop {
                EmergencyStop::Stop => {
                    self.stats.emergency_stops += 1;
                    s.estopped = true;
                }
                EmergencyStop::Resume => {
                    s.estopped = false;
                    s.target_deg = s.position_deg;
                }
                _ => {}
            },
            _ => {}
        }
    }

    fn integrate(&mut self, dt: Duration) {
        let tau = self.config.time_constant.as_secs_f64();
        let k = if tau > 0.0 { 1.0 - (-dt.as_secs_f64() / tau).exp() } else { 1.0 };
        let s = &mut self.state;
        if s.estopped {
            return;
        }
        for i in 0..6 {
            if s.enabled[i] && !self.faults.stalled[i] {
                s.position_deg[i] += (s.target_deg[i] - s.position_deg[i]) * k;
            }
        }
        if s.gripper_enabled {
            s.gripper_mm += (s.gripper_target_mm - s.gripper_mm) * k;
        }
    }

    /// The frames of one feedback cycle: 0x2A1, 0x2A5, 0x2A6, 0x2A7, 0x2A8, then 0x2A2, 0x2A3,
    /// 0x2A4 (the end pose) with [`EmulatorConfig::end_pose_feedback`]; the slice of the array that
    /// is sent is `[..n]` of the returned `(frames, n)`.
    #[must_use]
    pub fn feedback_frames(&self) -> ([Frame; 8], usize) {
        let s = &self.state;
        let reached = s.position_deg.iter().zip(&s.target_deg).all(|(p, t)| (p - t).abs() < 0.1);
        let status = ArmStatus {
            ctrl_mode: s.ctrl_mode,
            arm_status: if s.estopped { ArmStatusCode::EmergencyStop } else { self.faults.arm_status },
            mode_feedback: s.move_mode,
            teach_status: TeachCtrl::Off,
            motion_status: if reached { MotionStatus::Reached } else { MotionStatus::NotReached },
            trajectory_num: 0,
            errors: self.faults.errors | s.limit_bits,
        };
        let deg = self.reported_deg();
        let angle = |d: f64| Angle::from_degrees(d).unwrap_or(Angle::ZERO);
        let pair = |p: JointPairIndex| {
            let (a, b): (Joint, Joint) = p.joints();
            Message::Joints(JointPair { pair: p, first: angle(deg[a.index()]), second: angle(deg[b.index()]) })
        };
        let mut gstatus = GripperStatus::ZEROED;
        gstatus.set(GripperStatus::ENABLED, s.gripper_enabled);
        gstatus.set(GripperStatus::DRIVER_ERROR, s.gripper_error);
        let gripper = GripperFeedback {
            stroke: Length::from_millimeters(s.gripper_mm).unwrap_or(Length::ZERO),
            effort: Torque::ZERO,
            status: gstatus,
            reserved: 0,
        };
        let enc = |m: Message| m.encode().unwrap_or_else(|_| Frame::from_array(m.id(), [0; 8]));
        let pose = PiperKinematics::default().end_pose_deg(&deg);
        let mm = |v: f64| Length::from_millimeters(v).unwrap_or(Length::ZERO);
        let end = EndPose {
            x: mm(pose.position_mm[0]),
            y: mm(pose.position_mm[1]),
            z: mm(pose.position_mm[2]),
            rx: angle(pose.rpy_deg[0]),
            ry: angle(pose.rpy_deg[1]),
            rz: angle(pose.rpy_deg[2]),
        };
        let [xy, zrx, ryrz] = end.parts().map(|p| enc(Message::EndPose(p)));
        let frames = [
            enc(Message::Status(status)),
            enc(pair(JointPairIndex::J12)),
            enc(pair(JointPairIndex::J34)),
            enc(pair(JointPairIndex::J56)),
            enc(Message::Gripper(gripper)),
            xy,
            zrx,
            ryrz,
        ];
        (frames, if self.config.end_pose_feedback { 8 } else { 5 })
    }

    /// The frames of one low-speed cycle, 0x261..0x266 (J1..J6): each driver's enable bit, the stall
    /// bit of a stalled joint, the injected [`EmulatorFaults::driver_status`] bits, the configured
    /// voltage and temperatures, and the configured bus current while enabled (0 when disabled).
    #[must_use]
    pub fn low_speed_frames(&self) -> [Frame; 6] {
        Joint::ALL.map(|joint| {
            let j = joint.index();
            let enabled = self.state.enabled[j];
            let mut status = self.faults.driver_status[j];
            status.set(DriverStatus::ENABLED, enabled);
            status.set(DriverStatus::STALL, self.faults.stalled[j]);
            let m = Message::MotorLowSpeed(MotorLowSpeed {
                joint,
                voltage_decivolts: self.config.driver_voltage_decivolts,
                driver_temperature_c: self.config.driver_temperature_c,
                motor_temperature_c: self.config.motor_temperature_c,
                status,
                bus_current_ma: if enabled { self.config.bus_current_ma } else { 0 },
            });
            m.encode().unwrap_or_else(|_| Frame::from_array(m.id(), [0; 8]))
        })
    }

    /// Sends `frames` through the feedback faults (silence, drops, delay).
    fn emit(&mut self, frames: &[Frame], now: Duration) -> Result<(), BusError> {
        for &frame in frames {
            self.feedback_count += 1;
            let f = &mut self.faults;
            let every = f.drop_every != 0 && self.feedback_count.is_multiple_of(u64::from(f.drop_every));
            let dropped = if f.drop_next > 0 {
                f.drop_next -= 1;
                true
            } else {
                f.silent || every
            };
            if dropped {
                self.stats.feedback_dropped += 1;
                continue;
            }
            if self.faults.delay.is_zero() && self.delayed.is_empty() {
                self.send(&frame)?;
            } else {
                self.delayed.push_back((now + self.faults.delay, frame));
            }
        }
        Ok(())
    }

    fn flush_delayed(&mut self, now: Duration) -> Result<(), BusError> {
        while let Some(&(at, frame)) = self.delayed.front() {
            if at > now {
                break;
            }
            self.delayed.pop_front();
            self.send(&frame)?;
        }
        Ok(())
    }

    fn send(&mut self, frame: &Frame) -> Result<(), BusError> {
        match self.bus.send(frame) {
            Ok(()) => {
                self.stats.feedback_sent += 1;
                Ok(())
            }
            Err(e) if e.is_recoverable() => {
                self.stats.send_errors += 1;
                Ok(())
            }
            Err(e) => Err(e),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::{JointTargets, ModeCtrl, MotorEnable};
    use crate::transport::memory::{self, ManualClock, MemoryConfig, TimeSource};

    #[test]
    fn follows_targets_with_first_order_dynamics() {
        let clock = ManualClock::new();
        let (mut host, arm, _) =
            memory::pair(MemoryConfig { time: TimeSource::Manual(clock.clone()), ..MemoryConfig::default() });
        let mut emu = ArmEmulator::new(arm, EmulatorConfig::default());
        emu.step(clock.now()).unwrap();
        host.send(&Message::MotorEnable(MotorEnable::ENABLE_ALL).encode().unwrap()).unwrap();
        host.send(&Message::ModeCtrl(ModeCtrl::can_joint(50)).encode().unwrap()).unwrap();
        for f in JointTargets::from_degrees([10.0, 30.0, -45.0, 0.0, 15.0, 0.0]).unwrap().frames() {
            host.send(&f).unwrap();
        }
        // One time constant: 1 - 1/e of the way.
        for _ in 0..50 {
            clock.advance(Duration::from_millis(1));
            emu.step(clock.now()).unwrap();
        }
        let x = emu.state().position_deg[0];
        assert!((x - 10.0 * (1.0 - (-1.0f64).exp())).abs() < 0.05, "{x}");
        let mut joints = 0;
        while let Ok(Some(f)) = host.recv(Duration::ZERO) {
            if let Ok(Message::Joints(_)) = Message::decode(&f) {
                joints += 1;
            }
        }
        assert_eq!(joints, 3 * 11, "200 Hz feedback over 50 ms (+ the first cycle)");
    }

    #[test]
    fn end_pose_feedback_is_the_fk_of_the_reported_joints() {
        let clock = ManualClock::new();
        let (mut host, arm, _) =
            memory::pair(MemoryConfig { time: TimeSource::Manual(clock.clone()), ..MemoryConfig::default() });
        let config = EmulatorConfig { end_pose_feedback: true, ..EmulatorConfig::default() };
        let mut emu = ArmEmulator::new(arm, config);
        emu.step(clock.now()).unwrap();
        let mut pose = EndPose::default();
        let mut ids = Vec::new();
        while let Ok(Some(f)) = host.recv(Duration::ZERO) {
            ids.push(f.id());
            if let Ok(Message::EndPose(p)) = Message::decode(&f) {
                pose.apply(p);
            }
        }
        assert_eq!(
            ids,
            [0x2A1, 0x2A5, 0x2A6, 0x2A7, 0x2A8, 0x2A2, 0x2A3, 0x2A4, 0x261, 0x262, 0x263, 0x264, 0x265, 0x266]
        );
        let fk = PiperKinematics::default().end_pose_deg(&config.initial_deg);
        assert!((pose.x.millimeters() - fk.position_mm[0]).abs() <= 0.0005, "{pose:?} {fk:?}");
        assert!((pose.z.millimeters() - fk.position_mm[2]).abs() <= 0.0005, "{pose:?} {fk:?}");
        assert!((pose.ry.degrees() - fk.rpy_deg[1]).abs() <= 0.0005, "{pose:?} {fk:?}");
    }
}
