//! Encode/decode of every message: round trips, error values, and totality of decode (proptest).

use proptest::prelude::*;
use vla_corrector_can::Frame;
use vla_corrector_can::protocol::{
    CtrlMode, DecodeError, EncodeError, EndPose, GRIPPER_STROKE_MAX, GripperCode, GripperCtrl, GripperSetZero, Joint,
    JointPair, JointPairIndex, JointTargets, Message, ModeCtrl, MotionCtrl1, MotorEnable, MoveMode,
};
use vla_corrector_can::units::{Angle, Length, Torque};

#[test]
fn known_ids_with_wrong_length_and_unknown_ids_are_errors() {
    for id in [0x150u32, 0x151, 0x155, 0x159, 0x471, 0x2A1, 0x2A8, 0x251, 0x256, 0x261, 0x266] {
        for len in 0..8 {
            let f = Frame::new(id, &[0u8; 8][..len]).unwrap();
            #[allow(clippy::cast_possible_truncation)]
            let want = DecodeError::WrongLength { id: id as u16, len: len as u8 };
            assert_eq!(Message::decode(&f), Err(want));
        }
    }
    for id in [0x000u32, 0x158, 0x15A, 0x260, 0x267, 0x2A0, 0x2A9, 0x250, 0x257, 0x470, 0x7FF] {
        assert_eq!(Message::decode(&Frame::new(id, &[0; 8]).unwrap()), Err(DecodeError::UnknownId(id as u16)));
    }
}

#[test]
fn joint_limits_are_errors_not_clamps() {
    for j in Joint::ALL {
        let (lo, hi) = j.limits();
        assert!(j.check(lo).is_ok() && j.check(hi).is_ok());
        let over = Angle::from_millidegrees(hi.millidegrees() + 1);
        assert_eq!(j.check(over), Err(EncodeError::JointLimit { joint: j, value: over, min: lo, max: hi }));
        assert!(j.check(Angle::from_millidegrees(lo.millidegrees() - 1)).is_err());
    }
    assert!(matches!(
        JointTargets::from_degrees([0.0, 90.0, -171.0, 0.0, 0.0, 0.0]),
        Err(EncodeError::JointLimit { joint: Joint::J3, .. })
    ));
    assert!(matches!(JointTargets::from_degrees([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0]), Err(EncodeError::Unit(_))));
    let bad = Message::JointTarget(JointPair {
        pair: JointPairIndex::J12,
        first: Angle::ZERO,
        second: Angle::from_degrees(-0.001).unwrap(),
    });
    assert!(matches!(bad.encode(), Err(EncodeError::JointLimit { joint: Joint::J2, .. })));
    let t = JointTargets::from_radians([0.0, 1.0, -1.0, 0.5, -0.5, 2.0]).unwrap();
    assert_eq!(t.angles()[1].millidegrees(), 57_296);
}

#[test]
fn commands_refuse_codes_piper_sdk_refuses() {
    let mode = |m: ModeCtrl| Message::ModeCtrl(m).encode();
    assert!(mode(ModeCtrl::can_joint(100)).is_ok());
    assert!(matches!(mode(ModeCtrl::can_joint(101)), Err(EncodeError::OutOfRange { field: "speed_percent", .. })));
    let teaching = ModeCtrl { ctrl_mode: CtrlMode::Teaching, ..ModeCtrl::can_joint(10) };
    assert_eq!(mode(teaching), Err(EncodeError::InvalidCode { field: "ctrl_mode", value: 2 }));
    let unknown = ModeCtrl { move_mode: MoveMode::Unknown(9), ..ModeCtrl::can_joint(10) };
    assert_eq!(mode(unknown), Err(EncodeError::InvalidCode { field: "move_mode", value: 9 }));
    let grip = |stroke: i32, effort: i32| {
        Message::GripperCtrl(GripperCtrl {
            stroke: Length::from_micrometers(stroke),
            effort: Torque::from_millinewton_meters(effort),
            code: GripperCode::Enable,
            set_zero: GripperSetZero::No,
        })
        .encode()
    };
    assert!(grip(GRIPPER_STROKE_MAX.micrometers(), 5000).is_ok());
    assert!(grip(GRIPPER_STROKE_MAX.micrometers() + 1, 0).is_err());
    assert!(grip(0, 5001).is_err() && grip(0, -1).is_err() && grip(-1, 0).is_err());
    assert_eq!(Message::MotionCtrl1(MotionCtrl1::emergency_stop()).encode().unwrap().data(), [1, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(Message::MotionCtrl1(MotionCtrl1::resume()).encode().unwrap().data(), [2, 0, 0, 0, 0, 0, 0, 0]);
    assert_eq!(Message::MotorEnable(MotorEnable::ENABLE_ALL).encode().unwrap().data(), [7, 2, 0, 0, 0, 0, 0, 0]);
}

#[test]
fn aggregates_make_their_frames() {
    let pose = EndPose {
        x: Length::from_millimeters(100.5).unwrap(),
        y: Length::from_millimeters(-2.0).unwrap(),
        z: Length::from_millimeters(300.0).unwrap(),
        rx: Angle::from_degrees(180.0).unwrap(),
        ry: Angle::from_degrees(-0.5).unwrap(),
        rz: Angle::from_degrees(90.0).unwrap(),
    };
    let frames = pose.target_frames();
    assert_eq!(frames.map(|f| f.id()), [0x152, 0x153, 0x154]);
    let mut back = EndPose::default();
    for f in &frames {
        let Ok(Message::EndPoseTarget(p)) = Message::decode(f) else { panic!() };
        back.apply(p);
    }
    assert_eq!(back, pose);
    let t = JointTargets::from_degrees([1.0, 2.0, -3.0, 4.0, 5.0, 6.0]).unwrap();
    assert_eq!(t.frames().map(|f| f.id()), [0x155, 0x156, 0x157]);
}

proptest! {
    /// Decode is total: any frame gives a message or a typed error, never a panic; a decoded
    /// feedback frame encodes back to the same bytes.
    #[test]
    fn decode_never_panics(id in 0u16..=0x7FF, data in proptest::collection::vec(any::<u8>(), 0..=8)) {
        let f = Frame::new(u32::from(id), &data).unwrap();
        if let Ok(msg) = Message::decode(&f) {
            prop_assert_eq!(msg.id(), id);
            if !msg.is_command() {
                prop_assert_eq!(msg.encode().unwrap(), f);
            }
        }
    }

    /// The ids this crate knows, with random payloads: always decoded; feedback is lossless.
    #[test]
    fn known_ids_always_decode(pick in 0usize..35, data in any::<[u8; 8]>()) {
        let ids: Vec<u16> = (0x150..=0x157).chain([0x159, 0x471]).chain(0x2A1..=0x2A8).chain(0x251..=0x256).chain(0x261..=0x266).collect();
        let id = ids[pick % ids.len()];
        let msg = Message::decode(&Frame::from_array(id, data)).unwrap();
        if let Ok(f) = msg.encode() {
            prop_assert_eq!(Message::decode(&f).unwrap(), msg);
        }
    }

    /// Joint targets in range round-trip exactly through degrees and frames; out of range is an error.
    #[test]
    fn joint_targets_round_trip(raw in proptest::array::uniform6(-200_000i32..200_000)) {
        let angles = raw.map(Angle::from_millidegrees);
        let inside = Joint::ALL.iter().zip(angles).all(|(j, a)| j.check(a).is_ok());
        match JointTargets::new(angles) {
            Ok(t) => {
                prop_assert!(inside);
                let mut back = [Angle::ZERO; 6];
                for f in t.frames() {
                    let Ok(Message::JointTarget(p)) = Message::decode(&f) else { panic!() };
                    let (a, b) = p.pair.joints();
                    back[a.index()] = p.first;
                    back[b.index()] = p.second;
                }
                prop_assert_eq!(back, angles);
                let deg = JointTargets::from_degrees(angles.map(Angle::degrees)).unwrap();
                prop_assert_eq!(deg, t);
            }
            Err(EncodeError::JointLimit { .. }) => prop_assert!(!inside),
            Err(e) => prop_assert!(false, "{e}"),
        }
    }
}
