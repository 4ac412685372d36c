//! The one-byte codes of the PiPER protocol (values from `piper_sdk` 0.6.2's message classes).
//!
//! Every enum is total: a byte with no named meaning decodes to `Unknown(byte)`, so decoding never
//! fails on a code and never loses it; encoders refuse `Unknown` where `piper_sdk` refuses the value.

macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        $name:ident { $( $(#[$vmeta:meta])* $variant:ident = $value:literal, )* }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $name {
            $( $(#[$vmeta])* $variant, )*
            /// A byte with no named meaning in `piper_sdk` 0.6.2, kept as received.
            Unknown(u8),
        }

        impl $name {
            /// The code for `byte`; `Unknown(byte)` when it has no name.
            #[must_use]
            pub const fn from_u8(byte: u8) -> Self {
                match byte {
                    $( $value => Self::$variant, )*
                    other => Self::Unknown(other),
                }
            }

            /// The byte on the wire.
            #[must_use]
            pub const fn to_u8(self) -> u8 {
                match self {
                    $( Self::$variant => $value, )*
                    Self::Unknown(other) => other,
                }
            }

            /// `true` unless this is `Unknown`.
            #[must_use]
            pub const fn is_known(self) -> bool {
                !matches!(Self::from_u8(self.to_u8()), Self::Unknown(_))
            }
        }
    };
}

wire_enum!(
    /// 0x150 byte 0: quick emergency stop.
    EmergencyStop {
        /// 0x00: no request (the frame's other fields act).
        None = 0x00,
        /// 0x01: quick emergency stop.
        Stop = 0x01,
        /// 0x02: resume from an emergency stop.
        Resume = 0x02,
    }
);

wire_enum!(
    /// 0x150 byte 1: trajectory command.
    TrackCtrl {
        /// 0x00: off.
        Off = 0x00,
        /// 0x01: pause the current plan.
        Pause = 0x01,
        /// 0x02: continue the current trajectory.
        Continue = 0x02,
        /// 0x03: clear the current trajectory.
        ClearCurrent = 0x03,
        /// 0x04: clear all trajectories.
        ClearAll = 0x04,
        /// 0x05: get the current planned trajectory.
        GetCurrent = 0x05,
        /// 0x06: terminate execution.
        Terminate = 0x06,
        /// 0x07: trajectory transfer.
        Transfer = 0x07,
        /// 0x08: end of trajectory transfer.
        TransferEnd = 0x08,
    }
);

wire_enum!(
    /// 0x150 byte 2 (drag-teach command) and 0x2A1 byte 3 (teach status).
    TeachCtrl {
        /// 0x00: off.
        Off = 0x00,
        /// 0x01: start teach recording (enter drag-teach mode).
        StartRecording = 0x01,
        /// 0x02: stop teach recording (leave drag-teach mode).
        StopRecording = 0x02,
        /// 0x03: execute the taught trajectory.
        Execute = 0x03,
        /// 0x04: pause execution.
        Pause = 0x04,
        /// 0x05: resume execution.
        Resume = 0x05,
        /// 0x06: terminate execution.
        Terminate = 0x06,
        /// 0x07: move to the trajectory's start.
        MoveToStart = 0x07,
    }
);

wire_enum!(
    /// 0x151 byte 0 (commanded) and 0x2A1 byte 0 (reported) control mode.
    ///
    /// A 0x151 command may only carry `Standby`, `CanCommand`, `Ethernet`, `Wifi` and
    /// `OfflineTrajectory` (`piper_sdk` refuses the others).
    CtrlMode {
        /// 0x00: standby.
        Standby = 0x00,
        /// 0x01: CAN command control (what this crate drives).
        CanCommand = 0x01,
        /// 0x02: teaching mode (feedback only).
        Teaching = 0x02,
        /// 0x03: Ethernet control.
        Ethernet = 0x03,
        /// 0x04: Wi-Fi control.
        Wifi = 0x04,
        /// 0x05: remote-controller control (feedback only).
        Remote = 0x05,
        /// 0x06: linkage teaching input (feedback only).
        LinkageTeachingInput = 0x06,
        /// 0x07: offline trajectory.
        OfflineTrajectory = 0x07,
    }
);

impl CtrlMode {
    /// Whether a 0x151 command may carry this mode (`piper_sdk`'s `ArmMsgMotionCtrl_2` check).
    #[must_use]
    pub const fn commandable(self) -> bool {
        matches!(self, Self::Standby | Self::CanCommand | Self::Ethernet | Self::Wifi | Self::OfflineTrajectory)
    }
}

wire_enum!(
    /// 0x151 byte 1 (commanded) and 0x2A1 byte 2 (reported) move mode.
    MoveMode {
        /// 0x00: MOVE P, point to point in Cartesian space.
        P = 0x00,
        /// 0x01: MOVE J, joint space (the joint targets 0x155-0x157 act).
        J = 0x01,
        /// 0x02: MOVE L, linear.
        L = 0x02,
        /// 0x03: MOVE C, circular.
        C = 0x03,
        /// 0x04: MOVE M (MIT), firmware V1.5-2 and later.
        M = 0x04,
        /// 0x05: MOVE CPV, firmware V1.8-1 and later.
        Cpv = 0x05,
    }
);

wire_enum!(
    /// 0x151 byte 3: MIT mode flag.
    MitMode {
        /// 0x00: position-velocity mode.
        PositionVelocity = 0x00,
        /// 0xAD: MIT mode.
        Mit = 0xAD,
        /// 0xFF: invalid (no change).
        Invalid = 0xFF,
    }
);

wire_enum!(
    /// 0x151 byte 5: installation position (firmware V1.5-2 and later; wiring facing back).
    InstallationPos {
        /// 0x00: invalid (no change).
        Invalid = 0x00,
        /// 0x01: horizontal, upright.
        Horizontal = 0x01,
        /// 0x02: side mount, left.
        SideLeft = 0x02,
        /// 0x03: side mount, right.
        SideRight = 0x03,
    }
);

wire_enum!(
    /// 0x159 byte 6: gripper enable code.
    GripperCode {
        /// 0x00: disable.
        Disable = 0x00,
        /// 0x01: enable.
        Enable = 0x01,
        /// 0x02: disable and clear errors.
        DisableClearError = 0x02,
        /// 0x03: enable and clear errors.
        EnableClearError = 0x03,
    }
);

wire_enum!(
    /// 0x159 byte 7: set the gripper's current position as zero.
    GripperSetZero {
        /// 0x00: no.
        No = 0x00,
        /// 0xAE: set the current position as zero.
        SetZero = 0xAE,
    }
);

wire_enum!(
    /// 0x471 byte 0: which motor(s) to enable or disable.
    ///
    /// AgileX's documents disagree on 7: the interface (`EnableArm`, `EnablePiper`) sends 7 to mean
    /// all motors, the message class documents 7 as the gripper and 0xFF as all motors.
    MotorSelect {
        /// 0x01: joint 1.
        J1 = 0x01,
        /// 0x02: joint 2.
        J2 = 0x02,
        /// 0x03: joint 3.
        J3 = 0x03,
        /// 0x04: joint 4.
        J4 = 0x04,
        /// 0x05: joint 5.
        J5 = 0x05,
        /// 0x06: joint 6.
        J6 = 0x06,
        /// 0x07: all motors, as `C_PiperInterface_V2.EnableArm()` / `EnablePiper()` send it.
        All = 0x07,
        /// 0xFF: all joint motors including the gripper, per `ArmMsgMotorEnableDisableConfig`'s docs.
        AllFF = 0xFF,
    }
);

wire_enum!(
    /// 0x471 byte 1: enable flag.
    EnableFlag {
        /// 0x01: disable.
        Disable = 0x01,
        /// 0x02: enable.
        Enable = 0x02,
    }
);

wire_enum!(
    /// 0x2A1 byte 1: arm status.
    ArmStatusCode {
        /// 0x00: normal.
        Normal = 0x00,
        /// 0x01: emergency stop.
        EmergencyStop = 0x01,
        /// 0x02: no (inverse-kinematics) solution.
        NoSolution = 0x02,
        /// 0x03: singularity.
        Singularity = 0x03,
        /// 0x04: target angle exceeds a limit.
        TargetExceedsLimit = 0x04,
        /// 0x05: joint communication error.
        JointCommunicationError = 0x05,
        /// 0x06: joint brake not released.
        JointBrakeNotReleased = 0x06,
        /// 0x07: collision.
        Collision = 0x07,
        /// 0x08: overspeed during drag teaching.
        OverspeedDuringDrag = 0x08,
        /// 0x09: joint status error.
        JointStatusError = 0x09,
        /// 0x0A: other error.
        OtherError = 0x0A,
        /// 0x0B: teach recording.
        TeachRecord = 0x0B,
        /// 0x0C: teach execution.
        TeachExecution = 0x0C,
        /// 0x0D: teach paused.
        TeachPause = 0x0D,
        /// 0x0E: main controller NTC over temperature.
        ControllerOverTemperature = 0x0E,
        /// 0x0F: release resistor NTC over temperature.
        ResistorOverTemperature = 0x0F,
    }
);

wire_enum!(
    /// 0x2A1 byte 4: motion status.
    MotionStatus {
        /// 0x00: reached the target position.
        Reached = 0x00,
        /// 0x01: not (yet) at the target position.
        NotReached = 0x01,
    }
);
