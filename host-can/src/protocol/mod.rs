//! Typed encode/decode of the AgileX PiPER CAN frames (protocol V2, as AgileX's `piper_sdk` 0.6.2 lays
//! them out).
//!
//! One [`Message`] is one 8-byte frame; multi-byte fields are big-endian. [`Message::decode`] accepts
//! any [`Frame`] and never panics: an unknown identifier or a length other than 8 is a
//! [`DecodeError`], and a code byte with no named meaning decodes to `Unknown(byte)`. Physical ranges
//! are not checked on decode (feedback reports what the arm did, a received command what a peer sent).
//! [`Message::encode`] checks every range the protocol, `piper_sdk` or the joint limits impose and
//! returns an [`EncodeError`] instead of clamping. Nothing here allocates.
//!
//! | id | direction | message |
//! |---|---|---|
//! | 0x150 | command | [`MotionCtrl1`]: emergency stop / resume, trajectory and teach commands |
//! | 0x151 | command | [`ModeCtrl`]: control mode, move mode, speed %, MIT flag |
//! | 0x152-0x154 | command | end-pose target ([`EndPosePart`]) |
//! | 0x155-0x157 | command | joint targets J1..J6 ([`JointPair`], 0.001 degree, joint limits enforced) |
//! | 0x159 | command | [`GripperCtrl`]: stroke 0.001 mm, effort 0.001 N*m, enable code |
//! | 0x471 | command | [`MotorEnable`] |
//! | 0x2A1 | feedback | [`ArmStatus`] with [`ArmErrors`] bits |
//! | 0x2A2-0x2A4 | feedback | end pose ([`EndPosePart`]) |
//! | 0x2A5-0x2A7 | feedback | joint angles ([`JointPair`]) |
//! | 0x2A8 | feedback | [`GripperFeedback`] with [`GripperStatus`] bits |
//! | 0x251-0x256 | feedback | [`MotorHighSpeed`]: speed, current, position per motor |
//! | 0x261-0x266 | feedback | [`MotorLowSpeed`]: voltage, temperatures, [`DriverStatus`] (enable bit), bus current per motor |

mod enums;

use core::fmt;

pub use enums::{
    ArmStatusCode, CtrlMode, EmergencyStop, EnableFlag, GripperCode, GripperSetZero, InstallationPos, MitMode,
    MotionStatus, MotorSelect, MoveMode, TeachCtrl, TrackCtrl,
};

use crate::frame::Frame;
use crate::units::{Angle, AngularVelocity, Current, Length, Torque, UnitError};

/// The CAN identifiers this module knows.
pub mod id {
    /// Motion control 1: emergency stop / resume, trajectory and teach commands.
    pub const MOTION_CTRL_1: u16 = 0x150;
    /// Motion control 2: control mode, move mode, speed %, MIT flag.
    pub const MODE_CTRL: u16 = 0x151;
    /// End-pose target X, Y.
    pub const END_POSE_TARGET_XY: u16 = 0x152;
    /// End-pose target Z, RX.
    pub const END_POSE_TARGET_Z_RX: u16 = 0x153;
    /// End-pose target RY, RZ.
    pub const END_POSE_TARGET_RY_RZ: u16 = 0x154;
    /// Joint targets J1, J2.
    pub const JOINT_TARGET_12: u16 = 0x155;
    /// Joint targets J3, J4.
    pub const JOINT_TARGET_34: u16 = 0x156;
    /// Joint targets J5, J6.
    pub const JOINT_TARGET_56: u16 = 0x157;
    /// Gripper command.
    pub const GRIPPER_CTRL: u16 = 0x159;
    /// Motor enable / disable.
    pub const MOTOR_ENABLE: u16 = 0x471;
    /// Arm status feedback.
    pub const STATUS: u16 = 0x2A1;
    /// End-pose feedback X, Y.
    pub const END_POSE_XY: u16 = 0x2A2;
    /// End-pose feedback Z, RX.
    pub const END_POSE_Z_RX: u16 = 0x2A3;
    /// End-pose feedback RY, RZ.
    pub const END_POSE_RY_RZ: u16 = 0x2A4;
    /// Joint feedback J1, J2.
    pub const JOINTS_12: u16 = 0x2A5;
    /// Joint feedback J3, J4.
    pub const JOINTS_34: u16 = 0x2A6;
    /// Joint feedback J5, J6.
    pub const JOINTS_56: u16 = 0x2A7;
    /// Gripper feedback.
    pub const GRIPPER: u16 = 0x2A8;
    /// High-speed driver feedback of motor 1; motors 2..6 follow at 0x252..0x256.
    pub const MOTOR_HIGH_SPEED_1: u16 = 0x251;
    /// High-speed driver feedback of motor 6.
    pub const MOTOR_HIGH_SPEED_6: u16 = 0x256;
    /// Low-speed driver feedback of motor 1; motors 2..6 follow at 0x262..0x266.
    pub const MOTOR_LOW_SPEED_1: u16 = 0x261;
    /// Low-speed driver feedback of motor 6.
    pub const MOTOR_LOW_SPEED_6: u16 = 0x266;
}

/// A PiPER joint, J1 (base) to J6 (wrist).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Joint {
    /// Joint 1, -150..=150 degrees.
    J1,
    /// Joint 2, 0..=180 degrees.
    J2,
    /// Joint 3, -170..=0 degrees.
    J3,
    /// Joint 4, -100..=100 degrees.
    J4,
    /// Joint 5, -70..=70 degrees.
    J5,
    /// Joint 6, -120..=120 degrees.
    J6,
}

impl Joint {
    /// J1..J6 in order.
    pub const ALL: [Self; 6] = [Self::J1, Self::J2, Self::J3, Self::J4, Self::J5, Self::J6];

    /// 0 for J1 .. 5 for J6.
    #[must_use]
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The joint at `index` (0 = J1 .. 5 = J6), `None` past 5.
    #[must_use]
    pub const fn from_index(index: usize) -> Option<Self> {
        if index < 6 { Some(Self::ALL[index]) } else { None }
    }

    /// The commandable range `(min, max)`, inclusive, in 0.001 degree: the limits `piper_sdk` 0.6.2
    /// documents in degrees (J1 +-150, J2 0..180, J3 -170..0, J4 +-100, J5 +-70, J6 +-120).
    #[must_use]
    pub const fn limits(self) -> (Angle, Angle) {
        let (lo, hi) = match self {
            Self::J1 => (-150_000, 150_000),
            Self::J2 => (0, 180_000),
            Self::J3 => (-170_000, 0),
            Self::J4 => (-100_000, 100_000),
            Self::J5 => (-70_000, 70_000),
            Self::J6 => (-120_000, 120_000),
        };
        (Angle::from_millidegrees(lo), Angle::from_millidegrees(hi))
    }

    /// `Ok` when `angle` is inside [`Joint::limits`].
    ///
    /// # Errors
    /// [`EncodeError::JointLimit`] outside.
    pub fn check(self, angle: Angle) -> Result<(), EncodeError> {
        let (min, max) = self.limits();
        if angle < min || angle > max {
            return Err(EncodeError::JointLimit { joint: self, value: angle, min, max });
        }
        Ok(())
    }
}

/// Which two joints a joint frame carries.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum JointPairIndex {
    /// J1 and J2 (0x155 target, 0x2A5 feedback).
    J12,
    /// J3 and J4 (0x156 target, 0x2A6 feedback).
    J34,
    /// J5 and J6 (0x157 target, 0x2A7 feedback).
    J56,
}

impl JointPairIndex {
    /// The three pairs in frame order.
    pub const ALL: [Self; 3] = [Self::J12, Self::J34, Self::J56];

    /// The two joints, in byte order (bytes 0..4 then 4..8).
    #[must_use]
    pub const fn joints(self) -> (Joint, Joint) {
        match self {
            Self::J12 => (Joint::J1, Joint::J2),
            Self::J34 => (Joint::J3, Joint::J4),
            Self::J56 => (Joint::J5, Joint::J6),
        }
    }

    const fn offset(self) -> u16 {
        match self {
            Self::J12 => 0,
            Self::J34 => 1,
            Self::J56 => 2,
        }
    }

    const fn from_offset(offset: u16) -> Self {
        match offset {
            0 => Self::J12,
            1 => Self::J34,
            _ => Self::J56,
        }
    }
}

/// The largest gripper stroke a [`GripperCtrl`] may command: 70 mm (`piper_sdk` 0.6.2's default
/// `gripper_range` of 0..0.07 m).
pub const GRIPPER_STROKE_MAX: Length = Length::from_micrometers(70_000);

/// The largest gripper effort a [`GripperCtrl`] may command: 5 N*m (`piper_sdk`'s check, 0..=5000).
pub const GRIPPER_EFFORT_MAX: Torque = Torque::from_millinewton_meters(5000);

/// 0x150, motion control 1: quick emergency stop / resume, trajectory and teach commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MotionCtrl1 {
    /// Byte 0.
    pub emergency_stop: EmergencyStop,
    /// Byte 1.
    pub track_ctrl: TrackCtrl,
    /// Byte 2: drag-teach command.
    pub teach_ctrl: TeachCtrl,
    /// Byte 3: index of the trajectory point just sent, 0..=255 (`piper_sdk` always sends 0).
    pub trajectory_index: u8,
    /// Bytes 4-5: trajectory package name index (`piper_sdk` always sends 0).
    pub name_index: u16,
    /// Bytes 6-7: CRC16 of the trajectory package (`piper_sdk` always sends 0).
    pub crc16: u16,
}

impl MotionCtrl1 {
    /// Everything off / zero.
    pub const NONE: Self = Self {
        emergency_stop: EmergencyStop::None,
        track_ctrl: TrackCtrl::Off,
        teach_ctrl: TeachCtrl::Off,
        trajectory_index: 0,
        name_index: 0,
        crc16: 0,
    };

    /// A quick emergency stop.
    #[must_use]
    pub const fn emergency_stop() -> Self {
        Self { emergency_stop: EmergencyStop::Stop, ..Self::NONE }
    }

    /// Resume from an emergency stop.
    #[must_use]
    pub const fn resume() -> Self {
        Self { emergency_stop: EmergencyStop::Resume, ..Self::NONE }
    }
}

/// 0x151, motion control 2: control mode, move mode, speed, MIT flag.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ModeCtrl {
    /// Byte 0; only [`CtrlMode::commandable`] modes encode.
    pub ctrl_mode: CtrlMode,
    /// Byte 1.
    pub move_mode: MoveMode,
    /// Byte 2: speed in percent, 0..=100.
    pub speed_percent: u8,
    /// Byte 3.
    pub mit_mode: MitMode,
    /// Byte 4: dwell at offline trajectory points, 0..=254 s; 255 ends the trajectory.
    pub residence_time_s: u8,
    /// Byte 5 (firmware V1.5-2 and later).
    pub installation: InstallationPos,
}

impl ModeCtrl {
    /// CAN command mode, MOVE J (joint targets), position-velocity control, `speed_percent` 0..=100:
    /// the mode the joint streaming loop runs in.
    #[must_use]
    pub const fn can_joint(speed_percent: u8) -> Self {
        Self {
            ctrl_mode: CtrlMode::CanCommand,
            move_mode: MoveMode::J,
            speed_percent,
            mit_mode: MitMode::PositionVelocity,
            residence_time_s: 0,
            installation: InstallationPos::Invalid,
        }
    }
}

/// One third of an end pose (0x152-0x154 target, 0x2A2-0x2A4 feedback): positions in 0.001 mm,
/// rotations in 0.001 degree.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EndPosePart {
    /// X and Y (0x152 / 0x2A2).
    XY {
        /// X position.
        x: Length,
        /// Y position.
        y: Length,
    },
    /// Z and RX (0x153 / 0x2A3).
    ZRx {
        /// Z position.
        z: Length,
        /// Rotation about X.
        rx: Angle,
    },
    /// RY and RZ (0x154 / 0x2A4).
    RyRz {
        /// Rotation about Y.
        ry: Angle,
        /// Rotation about Z.
        rz: Angle,
    },
}

impl EndPosePart {
    const fn offset(self) -> u16 {
        match self {
            Self::XY { .. } => 0,
            Self::ZRx { .. } => 1,
            Self::RyRz { .. } => 2,
        }
    }

    const fn words(self) -> (i32, i32) {
        match self {
            Self::XY { x, y } => (x.micrometers(), y.micrometers()),
            Self::ZRx { z, rx } => (z.micrometers(), rx.millidegrees()),
            Self::RyRz { ry, rz } => (ry.millidegrees(), rz.millidegrees()),
        }
    }

    const fn from_words(offset: u16, a: i32, b: i32) -> Self {
        match offset {
            0 => Self::XY { x: Length::from_micrometers(a), y: Length::from_micrometers(b) },
            1 => Self::ZRx { z: Length::from_micrometers(a), rx: Angle::from_millidegrees(b) },
            _ => Self::RyRz { ry: Angle::from_millidegrees(a), rz: Angle::from_millidegrees(b) },
        }
    }
}

/// A full end pose: position in 0.001 mm, rotation (RX, RY, RZ, degrees) in 0.001 degree.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct EndPose {
    /// X position.
    pub x: Length,
    /// Y position.
    pub y: Length,
    /// Z position.
    pub z: Length,
    /// Rotation about X.
    pub rx: Angle,
    /// Rotation about Y.
    pub ry: Angle,
    /// Rotation about Z.
    pub rz: Angle,
}

impl EndPose {
    /// The three parts in frame order (`XY`, `ZRx`, `RyRz`).
    #[must_use]
    pub const fn parts(&self) -> [EndPosePart; 3] {
        [
            EndPosePart::XY { x: self.x, y: self.y },
            EndPosePart::ZRx { z: self.z, rx: self.rx },
            EndPosePart::RyRz { ry: self.ry, rz: self.rz },
        ]
    }

    /// Sets the fields `part` carries.
    pub fn apply(&mut self, part: EndPosePart) {
        match part {
            EndPosePart::XY { x, y } => (self.x, self.y) = (x, y),
            EndPosePart::ZRx { z, rx } => (self.z, self.rx) = (z, rx),
            EndPosePart::RyRz { ry, rz } => (self.ry, self.rz) = (ry, rz),
        }
    }

    /// The three target frames 0x152, 0x153, 0x154.
    #[must_use]
    pub fn target_frames(&self) -> [Frame; 3] {
        self.parts().map(|p| pair_frame(id::END_POSE_TARGET_XY + p.offset(), p.words()))
    }
}

/// Two joint angles of one joint frame (0x155-0x157 target, 0x2A5-0x2A7 feedback), 0.001 degree.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct JointPair {
    /// Which joints.
    pub pair: JointPairIndex,
    /// The first joint's angle (J1, J3 or J5), bytes 0..4.
    pub first: Angle,
    /// The second joint's angle (J2, J4 or J6), bytes 4..8.
    pub second: Angle,
}

/// Six joint targets inside [`Joint::limits`], checked when built; [`JointTargets::frames`] gives the
/// three frames 0x155, 0x156, 0x157.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct JointTargets([Angle; 6]);

impl JointTargets {
    /// Targets for J1..J6.
    ///
    /// # Errors
    /// [`EncodeError::JointLimit`] for the first joint outside its limits.
    pub fn new(angles: [Angle; 6]) -> Result<Self, EncodeError> {
        for (joint, angle) in Joint::ALL.into_iter().zip(angles) {
            joint.check(angle)?;
        }
        Ok(Self(angles))
    }

    /// Targets for J1..J6 in degrees, rounded to 0.001 degree.
    ///
    /// # Errors
    /// [`EncodeError::Unit`] for a non-finite value, [`EncodeError::JointLimit`] outside the limits.
    pub fn from_degrees(degrees: [f64; 6]) -> Result<Self, EncodeError> {
        let mut angles = [Angle::ZERO; 6];
        for (a, d) in angles.iter_mut().zip(degrees) {
            *a = Angle::from_degrees(d).map_err(EncodeError::Unit)?;
        }
        Self::new(angles)
    }

    /// Targets for J1..J6 in radians, rounded to 0.001 degree.
    ///
    /// # Errors
    /// As [`JointTargets::from_degrees`].
    pub fn from_radians(radians: [f64; 6]) -> Result<Self, EncodeError> {
        Self::from_degrees(radians.map(f64::to_degrees))
    }

    /// The six angles, J1..J6.
    #[must_use]
    pub const fn angles(&self) -> [Angle; 6] {
        self.0
    }

    /// The pair `pair` as a [`JointPair`].
    #[must_use]
    pub const fn pair(&self, pair: JointPairIndex) -> JointPair {
        let (a, b) = pair.joints();
        JointPair { pair, first: self.0[a.index()], second: self.0[b.index()] }
    }

    /// The three target frames 0x155, 0x156, 0x157 (already range-checked, so infallible).
    #[must_use]
    pub fn frames(&self) -> [Frame; 3] {
        JointPairIndex::ALL.map(|p| {
            let jp = self.pair(p);
            pair_frame(id::JOINT_TARGET_12 + p.offset(), (jp.first.millidegrees(), jp.second.millidegrees()))
        })
    }
}

/// 0x159, gripper command.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GripperCtrl {
    /// Bytes 0-3, int32 in 0.001 mm; 0..=[`GRIPPER_STROKE_MAX`] encodes.
    pub stroke: Length,
    /// Bytes 4-5, uint16 in 0.001 N*m; 0..=[`GRIPPER_EFFORT_MAX`] encodes.
    pub effort: Torque,
    /// Byte 6.
    pub code: GripperCode,
    /// Byte 7.
    pub set_zero: GripperSetZero,
}

/// 0x471, motor enable / disable.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MotorEnable {
    /// Byte 0.
    pub motor: MotorSelect,
    /// Byte 1.
    pub flag: EnableFlag,
}

impl MotorEnable {
    /// Enable all motors (motor 7, as `piper_sdk`'s `EnablePiper` sends it).
    pub const ENABLE_ALL: Self = Self { motor: MotorSelect::All, flag: EnableFlag::Enable };
    /// Disable all motors (motor 7, as `piper_sdk`'s `DisablePiper` sends it).
    pub const DISABLE_ALL: Self = Self { motor: MotorSelect::All, flag: EnableFlag::Disable };
}

bitflags::bitflags! {
    /// 0x2A1 bytes 6-7 (big-endian u16): per-joint fault bits. Bits this crate does not name (6, 7,
    /// 14, 15: reserved) are kept as received.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
    pub struct ArmErrors: u16 {
        /// Joint 1 communication error (byte 7 bit 0).
        const COMM_J1 = 1 << 0;
        /// Joint 2 communication error.
        const COMM_J2 = 1 << 1;
        /// Joint 3 communication error.
        const COMM_J3 = 1 << 2;
        /// Joint 4 communication error.
        const COMM_J4 = 1 << 3;
        /// Joint 5 communication error.
        const COMM_J5 = 1 << 4;
        /// Joint 6 communication error.
        const COMM_J6 = 1 << 5;
        /// Joint 1 beyond its angle limit (byte 6 bit 0).
        const LIMIT_J1 = 1 << 8;
        /// Joint 2 beyond its angle limit.
        const LIMIT_J2 = 1 << 9;
        /// Joint 3 beyond its angle limit.
        const LIMIT_J3 = 1 << 10;
        /// Joint 4 beyond its angle limit.
        const LIMIT_J4 = 1 << 11;
        /// Joint 5 beyond its angle limit.
        const LIMIT_J5 = 1 << 12;
        /// Joint 6 beyond its angle limit.
        const LIMIT_J6 = 1 << 13;
        // Reserved bits stay representable.
        const _ = !0;
    }
}

impl ArmErrors {
    /// Whether `joint` reports a communication error.
    #[must_use]
    pub const fn communication(self, joint: Joint) -> bool {
        self.bits() & (1 << joint.index()) != 0
    }

    /// Whether `joint` reports being beyond its angle limit.
    #[must_use]
    pub const fn angle_limit(self, joint: Joint) -> bool {
        self.bits() & (1 << (8 + joint.index())) != 0
    }
}

bitflags::bitflags! {
    /// 0x2A8 byte 6: gripper driver status bits.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
    pub struct GripperStatus: u8 {
        /// Supply voltage low.
        const VOLTAGE_LOW = 1 << 0;
        /// Motor over temperature.
        const MOTOR_OVER_TEMPERATURE = 1 << 1;
        /// Driver over current.
        const DRIVER_OVER_CURRENT = 1 << 2;
        /// Driver over temperature.
        const DRIVER_OVER_TEMPERATURE = 1 << 3;
        /// Sensor error.
        const SENSOR_ERROR = 1 << 4;
        /// Driver error.
        const DRIVER_ERROR = 1 << 5;
        /// Driver enabled (1) or disabled (0).
        const ENABLED = 1 << 6;
        /// Zeroed, now or before.
        const ZEROED = 1 << 7;
    }
}

/// 0x2A1, arm status feedback.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ArmStatus {
    /// Byte 0: the control mode the arm is in.
    pub ctrl_mode: CtrlMode,
    /// Byte 1.
    pub arm_status: ArmStatusCode,
    /// Byte 2: the move mode the arm is in.
    pub mode_feedback: MoveMode,
    /// Byte 3.
    pub teach_status: TeachCtrl,
    /// Byte 4.
    pub motion_status: MotionStatus,
    /// Byte 5: current trajectory point, 0..=255 (offline trajectory mode).
    pub trajectory_num: u8,
    /// Bytes 6-7.
    pub errors: ArmErrors,
}

/// 0x2A8, gripper feedback.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct GripperFeedback {
    /// Bytes 0-3, int32 in 0.001 mm.
    pub stroke: Length,
    /// Bytes 4-5, int16 in 0.001 N*m (-32.768..=32.767 N*m encode).
    pub effort: Torque,
    /// Byte 6.
    pub status: GripperStatus,
    /// Byte 7, reserved; kept as received.
    pub reserved: u8,
}

/// 0x251-0x256, high-speed driver feedback of one joint motor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MotorHighSpeed {
    /// The motor (0x251 = J1 .. 0x256 = J6).
    pub joint: Joint,
    /// Bytes 0-1, int16 in 0.001 rad/s.
    pub speed: AngularVelocity,
    /// Bytes 2-3 in 0.001 A, read as int16 as `piper_sdk` 0.6.2 decodes it (its docs say uint16).
    pub current: Current,
    /// Bytes 4-7, int32 motor position as sent; `piper_sdk` documents the unit as "rad" and applies no
    /// scale, so this crate keeps the raw count.
    pub position_raw: i32,
}

impl MotorHighSpeed {
    /// The torque `piper_sdk` 0.6.2 derives from the current (`cal_effort`): current times 1.18125 for
    /// J1..J3 and 0.95844 for J4..J6, in N*m.
    #[must_use]
    pub fn estimated_torque(&self) -> f64 {
        let k = if self.joint.index() < 3 { 1.181_25 } else { 0.958_44 };
        self.current.amperes() * k
    }
}

bitflags::bitflags! {
    /// 0x261-0x266 byte 5: a joint driver's status bits (`piper_sdk` 0.6.2's `ArmMsgFeedbackLowSpd`).
    /// `piper_sdk`'s `GetArmEnableStatus()` is [`DriverStatus::ENABLED`] of the six motors, and
    /// `EnablePiper()` returns `true` once all six report it.
    #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
    pub struct DriverStatus: u8 {
        /// Supply voltage low.
        const VOLTAGE_LOW = 1 << 0;
        /// Motor over temperature.
        const MOTOR_OVER_TEMPERATURE = 1 << 1;
        /// Driver over current.
        const DRIVER_OVER_CURRENT = 1 << 2;
        /// Driver over temperature.
        const DRIVER_OVER_TEMPERATURE = 1 << 3;
        /// Collision protection triggered.
        const COLLISION = 1 << 4;
        /// Driver error.
        const DRIVER_ERROR = 1 << 5;
        /// Driver enabled (1) or disabled (0).
        const ENABLED = 1 << 6;
        /// Stall protection triggered.
        const STALL = 1 << 7;
    }
}

/// 0x261-0x266, low-speed driver feedback of one joint motor (every field as `piper_sdk` 0.6.2
/// decodes it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct MotorLowSpeed {
    /// The motor (0x261 = J1 .. 0x266 = J6).
    pub joint: Joint,
    /// Bytes 0-1, uint16: the driver's supply voltage in 0.1 V.
    pub voltage_decivolts: u16,
    /// Bytes 2-3, int16: the driver's temperature in degrees Celsius.
    pub driver_temperature_c: i16,
    /// Byte 4, int8: the motor's temperature in degrees Celsius.
    pub motor_temperature_c: i8,
    /// Byte 5.
    pub status: DriverStatus,
    /// Bytes 6-7, uint16: the driver's bus current in 0.001 A (0 from motors without current sensing).
    pub bus_current_ma: u16,
}

impl MotorLowSpeed {
    /// The supply voltage in volts, `voltage_decivolts / 10`.
    #[must_use]
    pub fn voltage_volts(&self) -> f64 {
        f64::from(self.voltage_decivolts) / 10.0
    }
}

/// The joint whose driver sends frame `base + offset` (`offset` 0..=5 from a checked id range).
const fn joint_at(offset: u16) -> Joint {
    match offset {
        0 => Joint::J1,
        1 => Joint::J2,
        2 => Joint::J3,
        3 => Joint::J4,
        4 => Joint::J5,
        _ => Joint::J6,
    }
}

/// One PiPER frame, typed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Message {
    /// 0x150.
    MotionCtrl1(MotionCtrl1),
    /// 0x151.
    ModeCtrl(ModeCtrl),
    /// 0x152-0x154.
    EndPoseTarget(EndPosePart),
    /// 0x155-0x157.
    JointTarget(JointPair),
    /// 0x159.
    GripperCtrl(GripperCtrl),
    /// 0x471.
    MotorEnable(MotorEnable),
    /// 0x2A1.
    Status(ArmStatus),
    /// 0x2A2-0x2A4.
    EndPose(EndPosePart),
    /// 0x2A5-0x2A7.
    Joints(JointPair),
    /// 0x2A8.
    Gripper(GripperFeedback),
    /// 0x251-0x256.
    MotorHighSpeed(MotorHighSpeed),
    /// 0x261-0x266.
    MotorLowSpeed(MotorLowSpeed),
}

/// Why a frame did not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DecodeError {
    /// No message of this crate has this identifier.
    UnknownId(u16),
    /// Every PiPER frame has 8 data bytes; this one had `len`.
    WrongLength {
        /// The frame's identifier.
        id: u16,
        /// Its data length.
        len: u8,
    },
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnknownId(id) => write!(f, "no PiPER message has CAN id {id:#05x}"),
            Self::WrongLength { id, len } => write!(f, "frame {id:#05x} has {len} data bytes, PiPER frames have 8"),
        }
    }
}

impl std::error::Error for DecodeError {}

/// Why a message did not encode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum EncodeError {
    /// A joint target outside [`Joint::limits`].
    JointLimit {
        /// The joint.
        joint: Joint,
        /// The requested angle.
        value: Angle,
        /// Its lowest allowed angle.
        min: Angle,
        /// Its highest allowed angle.
        max: Angle,
    },
    /// A numeric field outside its range (in wire steps).
    OutOfRange {
        /// The field.
        field: &'static str,
        /// The value, in wire steps.
        value: i64,
        /// Lowest allowed.
        min: i64,
        /// Highest allowed.
        max: i64,
    },
    /// A code byte the command may not carry (an `Unknown` one, or a mode only the arm reports).
    InvalidCode {
        /// The field.
        field: &'static str,
        /// The byte.
        value: u8,
    },
    /// A physical value that has no wire representation.
    Unit(UnitError),
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::JointLimit { joint, value, min, max } => write!(
                f,
                "{joint:?} target {} deg outside its limits {}..={} deg",
                value.degrees(),
                min.degrees(),
                max.degrees()
            ),
            Self::OutOfRange { field, value, min, max } => write!(f, "{field} = {value} outside {min}..={max}"),
            Self::InvalidCode { field, value } => write!(f, "{field} code {value:#04x} may not be sent"),
            Self::Unit(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for EncodeError {}

fn pair_frame(id: u16, (a, b): (i32, i32)) -> Frame {
    let mut d = [0u8; 8];
    d[..4].copy_from_slice(&a.to_be_bytes());
    d[4..].copy_from_slice(&b.to_be_bytes());
    Frame::from_array(id, d)
}

const fn be_i32(d: [u8; 8], at: usize) -> i32 {
    i32::from_be_bytes([d[at], d[at + 1], d[at + 2], d[at + 3]])
}

const fn be_u16(d: [u8; 8], at: usize) -> u16 {
    u16::from_be_bytes([d[at], d[at + 1]])
}

const fn be_i16(d: [u8; 8], at: usize) -> i16 {
    i16::from_be_bytes([d[at], d[at + 1]])
}

/// `byte` when `ok`, else [`EncodeError::InvalidCode`].
fn code(field: &'static str, byte: u8, ok: bool) -> Result<u8, EncodeError> {
    if ok { Ok(byte) } else { Err(EncodeError::InvalidCode { field, value: byte }) }
}

fn in_range(field: &'static str, value: i64, min: i64, max: i64) -> Result<i64, EncodeError> {
    if (min..=max).contains(&value) { Ok(value) } else { Err(EncodeError::OutOfRange { field, value, min, max }) }
}

fn i16_field(field: &'static str, steps: i32) -> Result<i16, EncodeError> {
    i16::try_from(steps).map_err(|_| EncodeError::OutOfRange {
        field,
        value: i64::from(steps),
        min: i64::from(i16::MIN),
        max: i64::from(i16::MAX),
    })
}

impl Message {
    /// The CAN identifier this message is sent with.
    #[must_use]
    pub const fn id(&self) -> u16 {
        match self {
            Self::MotionCtrl1(_) => id::MOTION_CTRL_1,
            Self::ModeCtrl(_) => id::MODE_CTRL,
            Self::EndPoseTarget(p) => id::END_POSE_TARGET_XY + p.offset(),
            Self::JointTarget(j) => id::JOINT_TARGET_12 + j.pair.offset(),
            Self::GripperCtrl(_) => id::GRIPPER_CTRL,
            Self::MotorEnable(_) => id::MOTOR_ENABLE,
            Self::Status(_) => id::STATUS,
            Self::EndPose(p) => id::END_POSE_XY + p.offset(),
            Self::Joints(j) => id::JOINTS_12 + j.pair.offset(),
            Self::Gripper(_) => id::GRIPPER,
            #[allow(clippy::cast_possible_truncation)] // index() is 0..=5
            Self::MotorHighSpeed(m) => id::MOTOR_HIGH_SPEED_1 + m.joint.index() as u16,
            #[allow(clippy::cast_possible_truncation)] // index() is 0..=5
            Self::MotorLowSpeed(m) => id::MOTOR_LOW_SPEED_1 + m.joint.index() as u16,
        }
    }

    /// `true` for the frames the host sends to the arm (0x150-0x159, 0x471).
    #[must_use]
    pub const fn is_command(&self) -> bool {
        matches!(
            self,
            Self::MotionCtrl1(_)
                | Self::ModeCtrl(_)
                | Self::EndPoseTarget(_)
                | Self::JointTarget(_)
                | Self::GripperCtrl(_)
                | Self::MotorEnable(_)
        )
    }

    /// Decodes any frame; never panics.
    ///
    /// # Errors
    /// [`DecodeError::UnknownId`] for an identifier no message has, [`DecodeError::WrongLength`] for a
    /// known identifier with other than 8 data bytes.
    pub fn decode(frame: &Frame) -> Result<Self, DecodeError> {
        let fid = frame.id();
        let known_id = matches!(fid, 0x150..=0x157 | 0x159 | 0x471 | 0x2A1..=0x2A8 | 0x251..=0x256 | 0x261..=0x266);
        if !known_id {
            return Err(DecodeError::UnknownId(fid));
        }
        if frame.len() != 8 {
            return Err(DecodeError::WrongLength { id: fid, len: frame.len() });
        }
        let d = frame.raw_data();
        let words = (be_i32(d, 0), be_i32(d, 4));
        Ok(match fid {
            id::MOTION_CTRL_1 => Self::MotionCtrl1(MotionCtrl1 {
                emergency_stop: EmergencyStop::from_u8(d[0]),
                track_ctrl: TrackCtrl::from_u8(d[1]),
                teach_ctrl: TeachCtrl::from_u8(d[2]),
                trajectory_index: d[3],
                name_index: be_u16(d, 4),
                crc16: be_u16(d, 6),
            }),
            id::MODE_CTRL => Self::ModeCtrl(ModeCtrl {
                ctrl_mode: CtrlMode::from_u8(d[0]),
                move_mode: MoveMode::from_u8(d[1]),
                speed_percent: d[2],
                mit_mode: MitMode::from_u8(d[3]),
                residence_time_s: d[4],
                installation: InstallationPos::from_u8(d[5]),
            }),
            0x152..=0x154 => Self::EndPoseTarget(EndPosePart::from_words(fid - 0x152, words.0, words.1)),
            0x155..=0x157 => Self::JointTarget(JointPair {
                pair: JointPairIndex::from_offset(fid - 0x155),
                first: Angle::from_millidegrees(words.0),
                second: Angle::from_millidegrees(words.1),
            }),
            id::GRIPPER_CTRL => Self::GripperCtrl(GripperCtrl {
                stroke: Length::from_micrometers(words.0),
                effort: Torque::from_millinewton_meters(i32::from(be_u16(d, 4))),
                code: GripperCode::from_u8(d[6]),
                set_zero: GripperSetZero::from_u8(d[7]),
            }),
            id::MOTOR_ENABLE => {
                Self::MotorEnable(MotorEnable { motor: MotorSelect::from_u8(d[0]), flag: EnableFlag::from_u8(d[1]) })
            }
            id::STATUS => Self::Status(ArmStatus {
                ctrl_mode: CtrlMode::from_u8(d[0]),
                arm_status: ArmStatusCode::from_u8(d[1]),
                mode_feedback: MoveMode::from_u8(d[2]),
                teach_status: TeachCtrl::from_u8(d[3]),
                motion_status: MotionStatus::from_u8(d[4]),
                trajectory_num: d[5],
                errors: ArmErrors::from_bits_retain(be_u16(d, 6)),
            }),
            0x2A2..=0x2A4 => Self::EndPose(EndPosePart::from_words(fid - 0x2A2, words.0, words.1)),
            0x2A5..=0x2A7 => Self::Joints(JointPair {
                pair: JointPairIndex::from_offset(fid - 0x2A5),
                first: Angle::from_millidegrees(words.0),
                second: Angle::from_millidegrees(words.1),
            }),
            id::GRIPPER => Self::Gripper(GripperFeedback {
                stroke: Length::from_micrometers(words.0),
                effort: Torque::from_millinewton_meters(i32::from(be_i16(d, 4))),
                status: GripperStatus::from_bits_retain(d[6]),
                reserved: d[7],
            }),
            0x261..=0x266 => Self::MotorLowSpeed(MotorLowSpeed {
                joint: joint_at(fid - id::MOTOR_LOW_SPEED_1),
                voltage_decivolts: be_u16(d, 0),
                driver_temperature_c: be_i16(d, 2),
                motor_temperature_c: i8::from_be_bytes([d[4]]),
                status: DriverStatus::from_bits_retain(d[5]),
                bus_current_ma: be_u16(d, 6),
            }),
            // 0x251..=0x256, the only ids left.
            _ => Self::MotorHighSpeed(MotorHighSpeed {
                joint: joint_at(fid - id::MOTOR_HIGH_SPEED_1),
                speed: AngularVelocity::from_milliradians_per_second(i32::from(be_i16(d, 0))),
                current: Current::from_milliamperes(i32::from(be_i16(d, 2))),
                position_raw: words.1,
            }),
        })
    }

    /// Encodes to an 8-byte frame, checking every range.
    ///
    /// Commands: joint targets inside [`Joint::limits`]; speed 0..=100 %; gripper stroke
    /// 0..=[`GRIPPER_STROKE_MAX`], effort 0..=[`GRIPPER_EFFORT_MAX`]; only codes `piper_sdk` accepts.
    /// Feedback (for emulators): 16-bit fields must fit; any code byte, `Unknown` ones included, encodes.
    ///
    /// # Errors
    /// [`EncodeError`] naming the first field out of range; nothing is clamped.
    pub fn encode(&self) -> Result<Frame, EncodeError> {
        let mut d = [0u8; 8];
        match *self {
            Self::MotionCtrl1(m) => {
                d[0] = code("emergency_stop", m.emergency_stop.to_u8(), m.emergency_stop.is_known())?;
                d[1] = code("track_ctrl", m.track_ctrl.to_u8(), m.track_ctrl.is_known())?;
                d[2] = code("teach_ctrl", m.teach_ctrl.to_u8(), m.teach_ctrl.is_known())?;
                d[3] = m.trajectory_index;
                d[4..6].copy_from_slice(&m.name_index.to_be_bytes());
                d[6..8].copy_from_slice(&m.crc16.to_be_bytes());
            }
            Self::ModeCtrl(m) => {
                d[0] = code("ctrl_mode", m.ctrl_mode.to_u8(), m.ctrl_mode.commandable())?;
                d[1] = code("move_mode", m.move_mode.to_u8(), m.move_mode.is_known())?;
                in_range("speed_percent", i64::from(m.speed_percent), 0, 100)?;
                d[2] = m.speed_percent;
                d[3] = code("mit_mode", m.mit_mode.to_u8(), m.mit_mode.is_known())?;
                d[4] = m.residence_time_s;
                d[5] = code("installation", m.installation.to_u8(), m.installation.is_known())?;
            }
            Self::EndPoseTarget(p) | Self::EndPose(p) => return Ok(pair_frame(self.id(), p.words())),
            Self::JointTarget(j) => {
                let (a, b) = j.pair.joints();
                a.check(j.first)?;
                b.check(j.second)?;
                return Ok(pair_frame(self.id(), (j.first.millidegrees(), j.second.millidegrees())));
            }
            Self::Joints(j) => return Ok(pair_frame(self.id(), (j.first.millidegrees(), j.second.millidegrees()))),
            Self::GripperCtrl(g) => {
                in_range(
                    "gripper_stroke",
                    i64::from(g.stroke.micrometers()),
                    0,
                    i64::from(GRIPPER_STROKE_MAX.micrometers()),
                )?;
                let effort = in_range(
                    "gripper_effort",
                    i64::from(g.effort.millinewton_meters()),
                    0,
                    i64::from(GRIPPER_EFFORT_MAX.millinewton_meters()),
                )?;
                d[..4].copy_from_slice(&g.stroke.micrometers().to_be_bytes());
                #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)] // 0..=5000 checked above
                d[4..6].copy_from_slice(&(effort as u16).to_be_bytes());
                d[6] = code("gripper_code", g.code.to_u8(), g.code.is_known())?;
                d[7] = code("gripper_set_zero", g.set_zero.to_u8(), g.set_zero.is_known())?;
            }
            Self::MotorEnable(m) => {
                d[0] = code("motor", m.motor.to_u8(), m.motor.is_known())?;
                d[1] = code("enable_flag", m.flag.to_u8(), m.flag.is_known())?;
            }
            Self::Status(s) => {
                d[0] = s.ctrl_mode.to_u8();
                d[1] = s.arm_status.to_u8();
                d[2] = s.mode_feedback.to_u8();
                d[3] = s.teach_status.to_u8();
                d[4] = s.motion_status.to_u8();
                d[5] = s.trajectory_num;
                d[6..8].copy_from_slice(&s.errors.bits().to_be_bytes());
            }
            Self::Gripper(g) => {
                d[..4].copy_from_slice(&g.stroke.micrometers().to_be_bytes());
                d[4..6].copy_from_slice(&i16_field("gripper_effort", g.effort.millinewton_meters())?.to_be_bytes());
                d[6] = g.status.bits();
                d[7] = g.reserved;
            }
            Self::MotorHighSpeed(m) => {
                d[..2].copy_from_slice(&i16_field("motor_speed", m.speed.milliradians_per_second())?.to_be_bytes());
                d[2..4].copy_from_slice(&i16_field("motor_current", m.current.milliamperes())?.to_be_bytes());
                d[4..].copy_from_slice(&m.position_raw.to_be_bytes());
            }
            Self::MotorLowSpeed(m) => {
                d[..2].copy_from_slice(&m.voltage_decivolts.to_be_bytes());
                d[2..4].copy_from_slice(&m.driver_temperature_c.to_be_bytes());
                d[4] = m.motor_temperature_c.to_be_bytes()[0];
                d[5] = m.status.bits();
                d[6..].copy_from_slice(&m.bus_current_ma.to_be_bytes());
            }
        }
        Ok(Frame::from_array(self.id(), d))
    }
}
