//! Frame-for-frame cross-check against AgileX's `piper_sdk` 0.6.2: every vector of
//! `tests/piper_sdk/vectors.json` (made by `gen_vectors.py` with `piper_sdk`'s own `C_PiperParserV2`),
//! and a re-run of the generator proving the committed vectors are current.

mod common;

use serde_json::Value;
use vla_corrector_can::Frame;
use vla_corrector_can::protocol::{
    CtrlMode, DriverStatus, EmergencyStop, EnableFlag, EncodeError, EndPosePart, GripperCode, GripperCtrl,
    GripperSetZero, GripperStatus, InstallationPos, Joint, JointPair, JointPairIndex, Message, MitMode, ModeCtrl,
    MotionCtrl1, MotorEnable, MotorSelect, MoveMode, TeachCtrl, TrackCtrl,
};
use vla_corrector_can::units::{Angle, Length, Torque};

fn load() -> Value {
    let text = std::fs::read_to_string(common::piper_dir().join("vectors.json")).expect("vectors.json");
    serde_json::from_str(&text).expect("valid JSON")
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len()).step_by(2).map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap()).collect()
}

fn int(v: &Value, key: &str) -> i64 {
    v[key].as_i64().unwrap_or_else(|| panic!("{key} in {v}"))
}

fn u8f(v: &Value, key: &str) -> u8 {
    u8::try_from(int(v, key)).unwrap_or_else(|_| panic!("{key} in {v} is no byte"))
}

/// Fields that do not fit the wire type: `None` (the message cannot even be built).
fn i32f(v: &Value, key: &str) -> Option<i32> {
    i32::try_from(int(v, key)).ok()
}

fn build(name: &str, f: &Value) -> Option<Message> {
    Some(match name {
        "motion_ctrl_1" => Message::MotionCtrl1(MotionCtrl1 {
            emergency_stop: EmergencyStop::from_u8(u8f(f, "emergency_stop")),
            track_ctrl: TrackCtrl::from_u8(u8f(f, "track_ctrl")),
            teach_ctrl: TeachCtrl::from_u8(u8f(f, "teach_ctrl")),
            ..MotionCtrl1::NONE
        }),
        "mode_ctrl" => Message::ModeCtrl(ModeCtrl {
            ctrl_mode: CtrlMode::from_u8(u8f(f, "ctrl_mode")),
            move_mode: MoveMode::from_u8(u8f(f, "move_mode")),
            speed_percent: u8f(f, "speed_percent"),
            mit_mode: MitMode::from_u8(u8f(f, "mit_mode")),
            residence_time_s: u8f(f, "residence_time_s"),
            installation: InstallationPos::from_u8(u8f(f, "installation")),
        }),
        "end_pose_target_0" => Message::EndPoseTarget(EndPosePart::XY {
            x: Length::from_micrometers(i32f(f, "a")?),
            y: Length::from_micrometers(i32f(f, "b")?),
        }),
        "end_pose_target_1" => Message::EndPoseTarget(EndPosePart::ZRx {
            z: Length::from_micrometers(i32f(f, "a")?),
            rx: Angle::from_millidegrees(i32f(f, "b")?),
        }),
        "end_pose_target_2" => Message::EndPoseTarget(EndPosePart::RyRz {
            ry: Angle::from_millidegrees(i32f(f, "a")?),
            rz: Angle::from_millidegrees(i32f(f, "b")?),
        }),
        n if n.starts_with("joint_target_") => Message::JointTarget(JointPair {
            pair: JointPairIndex::ALL[n[13..].parse::<usize>().unwrap()],
            first: Angle::from_millidegrees(i32f(f, "first")?),
            second: Angle::from_millidegrees(i32f(f, "second")?),
        }),
        "gripper_ctrl" => Message::GripperCtrl(GripperCtrl {
            stroke: Length::from_micrometers(i32f(f, "stroke")?),
            effort: Torque::from_millinewton_meters(i32f(f, "effort")?),
            code: GripperCode::from_u8(u8f(f, "code")),
            set_zero: GripperSetZero::from_u8(u8f(f, "set_zero")),
        }),
        "motor_enable" => Message::MotorEnable(MotorEnable {
            motor: MotorSelect::from_u8(u8f(f, "motor")),
            flag: EnableFlag::from_u8(u8f(f, "flag")),
        }),
        other => panic!("unknown vector message {other}"),
    })
}

/// `piper_sdk` maps a code it has no name for to UNKNOWN = 0xFF; this crate keeps the byte.
fn same_code(known: bool, byte: u8, sdk: &Value) -> bool {
    let sdk = sdk.as_i64().unwrap();
    if known { i64::from(byte) == sdk } else { sdk == 0xFF }
}

fn check_decoded(msg: &Message, sdk: &Value, ctx: &str) {
    let b = |x: bool| Value::Bool(x);
    match msg {
        Message::ModeCtrl(m) => {
            assert_eq!(i64::from(m.ctrl_mode.to_u8()), int(sdk, "ctrl_mode"), "{ctx}");
            assert_eq!(i64::from(m.move_mode.to_u8()), int(sdk, "move_mode"), "{ctx}");
            assert_eq!(i64::from(m.speed_percent), int(sdk, "speed_percent"), "{ctx}");
            assert_eq!(i64::from(m.mit_mode.to_u8()), int(sdk, "mit_mode"), "{ctx}");
            assert_eq!(i64::from(m.residence_time_s), int(sdk, "residence_time_s"), "{ctx}");
        }
        Message::JointTarget(j) | Message::Joints(j) => {
            assert_eq!(i64::from(j.first.millidegrees()), int(sdk, "first"), "{ctx}");
            assert_eq!(i64::from(j.second.millidegrees()), int(sdk, "second"), "{ctx}");
        }
        Message::GripperCtrl(g) => {
            assert_eq!(i64::from(g.stroke.micrometers()), int(sdk, "stroke"), "{ctx}");
            // `piper_sdk` decodes the 0x159 effort as int16 (it encodes uint16): the same two bytes.
            assert_eq!(g.effort.millinewton_meters() & 0xFFFF, (int(sdk, "effort") & 0xFFFF) as i32, "{ctx}");
            assert_eq!(i64::from(g.code.to_u8()), int(sdk, "code"), "{ctx}");
            assert_eq!(i64::from(g.set_zero.to_u8()), int(sdk, "set_zero"), "{ctx}");
        }
        Message::Status(s) => {
            assert!(same_code(s.ctrl_mode.is_known(), s.ctrl_mode.to_u8(), &sdk["ctrl_mode"]), "{ctx}");
            assert!(same_code(s.arm_status.is_known(), s.arm_status.to_u8(), &sdk["arm_status"]), "{ctx}");
            assert!(same_code(s.mode_feedback.is_known(), s.mode_feedback.to_u8(), &sdk["mode_feedback"]), "{ctx}");
            assert!(same_code(s.teach_status.is_known(), s.teach_status.to_u8(), &sdk["teach_status"]), "{ctx}");
            assert!(same_code(s.motion_status.is_known(), s.motion_status.to_u8(), &sdk["motion_status"]), "{ctx}");
            assert_eq!(i64::from(s.trajectory_num), int(sdk, "trajectory_num"), "{ctx}");
            assert_eq!(i64::from(s.errors.bits()), int(sdk, "errors"), "{ctx}");
            for j in Joint::ALL {
                assert_eq!(b(s.errors.angle_limit(j)), sdk["angle_limit"][j.index()], "{ctx} {j:?}");
                assert_eq!(b(s.errors.communication(j)), sdk["communication"][j.index()], "{ctx} {j:?}");
            }
        }
        Message::EndPose(p) => {
            let (a, b) = match *p {
                EndPosePart::XY { x, y } => (x.micrometers(), y.micrometers()),
                EndPosePart::ZRx { z, rx } => (z.micrometers(), rx.millidegrees()),
                EndPosePart::RyRz { ry, rz } => (ry.millidegrees(), rz.millidegrees()),
            };
            assert_eq!((i64::from(a), i64::from(b)), (int(sdk, "a"), int(sdk, "b")), "{ctx}");
        }
        Message::Gripper(g) => {
            assert_eq!(i64::from(g.stroke.micrometers()), int(sdk, "stroke"), "{ctx}");
            assert_eq!(i64::from(g.effort.millinewton_meters()), int(sdk, "effort"), "{ctx}");
            assert_eq!(i64::from(g.status.bits()), int(sdk, "status"), "{ctx}");
            let named = [
                GripperStatus::VOLTAGE_LOW,
                GripperStatus::MOTOR_OVER_TEMPERATURE,
                GripperStatus::DRIVER_OVER_CURRENT,
                GripperStatus::DRIVER_OVER_TEMPERATURE,
                GripperStatus::SENSOR_ERROR,
                GripperStatus::DRIVER_ERROR,
                GripperStatus::ENABLED,
                GripperStatus::ZEROED,
            ];
            for (i, flag) in named.into_iter().enumerate() {
                assert_eq!(b(g.status.contains(flag)), sdk["status_bits"][i], "{ctx} bit {i}");
            }
        }
        Message::MotorHighSpeed(m) => {
            assert_eq!(i64::from(m.speed.milliradians_per_second()), int(sdk, "speed"), "{ctx}");
            assert_eq!(i64::from(m.current.milliamperes()), int(sdk, "current"), "{ctx}");
            assert_eq!(i64::from(m.position_raw), int(sdk, "position_raw"), "{ctx}");
            let sdk_torque = sdk["estimated_torque"].as_f64().unwrap(); // in 0.001 N*m
            let ours = m.estimated_torque() * 1000.0;
            assert!((ours - sdk_torque).abs() <= 1e-9 * sdk_torque.abs().max(1.0), "{ctx}: {ours} vs {sdk_torque}");
        }
        Message::MotorLowSpeed(m) => {
            assert_eq!(i64::from(m.voltage_decivolts), int(sdk, "voltage"), "{ctx}");
            assert_eq!(i64::from(m.driver_temperature_c), int(sdk, "driver_temp"), "{ctx}");
            assert_eq!(i64::from(m.motor_temperature_c), int(sdk, "motor_temp"), "{ctx}");
            assert_eq!(i64::from(m.status.bits()), int(sdk, "status"), "{ctx}");
            assert_eq!(i64::from(m.bus_current_ma), int(sdk, "bus_current"), "{ctx}");
            let named = [
                DriverStatus::VOLTAGE_LOW,
                DriverStatus::MOTOR_OVER_TEMPERATURE,
                DriverStatus::DRIVER_OVER_CURRENT,
                DriverStatus::DRIVER_OVER_TEMPERATURE,
                DriverStatus::COLLISION,
                DriverStatus::DRIVER_ERROR,
                DriverStatus::ENABLED,
                DriverStatus::STALL,
            ];
            for (i, flag) in named.into_iter().enumerate() {
                assert_eq!(b(m.status.contains(flag)), sdk["status_bits"][i], "{ctx} bit {i}");
            }
        }
        other => panic!("{ctx}: piper_sdk decoded {other:?}, which it has no decoder for"),
    }
}

#[test]
fn every_vector_matches_piper_sdk() {
    let doc = load();
    assert_eq!(doc["piper_sdk"], "0.6.2");
    let vectors = doc["vectors"].as_array().unwrap();
    let (mut enc, mut rej, mut dec) = (0, 0, 0);
    for (i, v) in vectors.iter().enumerate() {
        let ctx = format!("vector {i}: {v}");
        match v["kind"].as_str().unwrap() {
            "encode" => {
                let msg = build(v["msg"].as_str().unwrap(), &v["fields"]).expect("fits the wire types");
                let frame = msg.encode().unwrap_or_else(|e| panic!("{ctx}: {e}"));
                assert_eq!(i64::from(frame.id()), int(v, "id"), "{ctx}");
                assert_eq!(frame.data(), hex(v["data"].as_str().unwrap()), "{ctx}");
                // Decoding our own frame gives the message back.
                let back = Message::decode(&frame).unwrap();
                assert_eq!(back.encode().unwrap(), frame, "{ctx}");
                if let Some(sdk) = v.get("sdk_decode") {
                    check_decoded(&back, sdk, &ctx);
                }
                enc += 1;
            }
            "encode_rejected" => {
                match build(v["msg"].as_str().unwrap(), &v["fields"]) {
                    Some(msg) => {
                        let err = msg.encode().expect_err(&ctx);
                        let reason = v["reason"].as_str().unwrap();
                        let kind_ok = match err {
                            EncodeError::JointLimit { .. } => reason == "joint_limit",
                            EncodeError::OutOfRange { .. } => reason == "out_of_range",
                            EncodeError::InvalidCode { .. } => reason == "invalid_code",
                            EncodeError::Unit(_) => false,
                        };
                        assert!(kind_ok, "{ctx}: got {err:?}");
                    }
                    None => {
                        // Beyond int32: not representable as a wire integer, and the f64 path refuses it.
                        assert_eq!(v["reason"], "int32_overflow", "{ctx}");
                        let f = &v["fields"];
                        let big = ["a", "b", "first", "second"]
                            .iter()
                            .filter_map(|k| f.get(*k).and_then(Value::as_i64))
                            .find(|x| i32::try_from(*x).is_err())
                            .unwrap();
                        assert!(Angle::from_degrees(big as f64 / 1000.0).is_err(), "{ctx}");
                        assert!(Length::from_millimeters(big as f64 / 1000.0).is_err(), "{ctx}");
                    }
                }
                rej += 1;
            }
            "decode" => {
                let frame =
                    Frame::new(u32::try_from(int(v, "id")).unwrap(), &hex(v["data"].as_str().unwrap())).unwrap();
                let msg = Message::decode(&frame).unwrap_or_else(|e| panic!("{ctx}: {e}"));
                check_decoded(&msg, &v["sdk"], &ctx);
                if !msg.is_command() {
                    // Feedback encodes (for emulators) back to the very same bytes.
                    assert_eq!(msg.encode().unwrap(), frame, "{ctx}");
                }
                dec += 1;
            }
            other => panic!("{ctx}: unknown kind {other}"),
        }
    }
    eprintln!("piper_sdk vectors: {enc} encode, {rej} rejected, {dec} decode");
    assert!(enc >= 80 && rej >= 50 && dec >= 300, "{enc} {rej} {dec}");
}

#[test]
fn committed_vectors_are_what_piper_sdk_generates_now() {
    let py = match common::python_with(&["piper_sdk", "can"]) {
        Ok(py) => py,
        Err(why) => {
            eprintln!("SKIPPED committed_vectors_are_what_piper_sdk_generates_now: {why}");
            return;
        }
    };
    let out = std::env::temp_dir().join(format!("vlac-can-vectors-{}.json", std::process::id()));
    let status = std::process::Command::new(&py)
        .arg(common::piper_dir().join("gen_vectors.py"))
        .arg(&out)
        .status()
        .expect("run gen_vectors.py");
    assert!(status.success(), "gen_vectors.py failed");
    let fresh = std::fs::read(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    let committed = std::fs::read(common::piper_dir().join("vectors.json")).unwrap();
    assert!(fresh == committed, "tests/piper_sdk/vectors.json is stale: re-run tests/piper_sdk/gen_vectors.py");
}
