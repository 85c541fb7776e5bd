//! Every message type against rosbags (an implementation not written here): the example
//! message in `fixtures/rosbags.json` encodes to the bytes rosbags wrote, rosbags' bytes decode
//! to it, and the type hash is rosbags' for Jazzy and Kilted.

use atmas_ros2::cdr;
use atmas_ros2::msg::{
    CameraInfo, CompressedImage, Float64MultiArray, JointState, JointTrajectory, Joy, Message,
    PoseStamped,
};
use serde_json::Value;

const FIXTURES: &str = include_str!("../fixtures/rosbags.json");

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).expect("hex"))
        .collect()
}

fn check<M: Message + PartialEq + std::fmt::Debug>() {
    let all: Value = serde_json::from_str(FIXTURES).expect("the fixtures are JSON");
    let fixture = &all["types"][M::TYPE];
    assert!(fixture.is_object(), "{} has a fixture", M::TYPE);
    for distro in ["jazzy", "kilted"] {
        assert_eq!(
            fixture["rihs01"][distro],
            M::HASH,
            "{} in {distro}",
            M::TYPE
        );
    }
    let example: M = serde_json::from_value(fixture["example"].clone()).expect("the example");
    let theirs = unhex(fixture["cdr_hex"].as_str().expect("hex"));
    let ours = cdr::encode(&example).expect("encodes");
    assert_eq!(ours, theirs, "{} as rosbags writes it", M::TYPE);
    assert_eq!(cdr::decode::<M>(&theirs).expect("decodes"), example);
    // Cut short anywhere, it is an error, not a panic or a different message.
    for len in [0, 3, 4, theirs.len() / 2, theirs.len() - 1] {
        assert!(
            cdr::decode::<M>(&theirs[..len]).is_err_and(|e| !e.to_string().is_empty()),
            "{} cut at {len}",
            M::TYPE
        );
    }
}

#[test]
fn every_type_is_byte_for_byte_rosbags_and_has_its_hash() {
    check::<JointState>();
    check::<Float64MultiArray>();
    check::<JointTrajectory>();
    check::<CompressedImage>();
    check::<CameraInfo>();
    check::<PoseStamped>();
    check::<Joy>();
}

#[test]
fn a_payload_that_is_not_what_it_claims_is_refused_by_name() {
    let all: Value = serde_json::from_str(FIXTURES).expect("JSON");
    let theirs = unhex(
        all["types"][JointState::TYPE]["cdr_hex"]
            .as_str()
            .expect("hex"),
    );
    let mut big_endian = theirs.clone();
    big_endian[1] = 0x00;
    let err = cdr::decode::<JointState>(&big_endian).expect_err("big-endian");
    assert!(err.to_string().contains("little-endian"), "{err}");
    let mut lying = theirs.clone();
    // The name sequence's count (after the header, stamp and frame id) says a million.
    lying[28..32].copy_from_slice(&1_000_000u32.to_le_bytes());
    assert!(cdr::decode::<JointState>(&lying).is_err());
    let huge = vec![0u8; JointState::MAX_BYTES + 1];
    let err = cdr::decode::<JointState>(&huge).expect_err("too big");
    assert!(err.to_string().contains("over the"), "{err}");
    let uneven = JointState {
        name: vec!["a".into(), "b".into()],
        position: vec![1.0],
        ..JointState::default()
    };
    let bytes = cdr::encode(&uneven).expect("encodes");
    let err = cdr::decode::<JointState>(&bytes).expect_err("uneven");
    assert!(err.to_string().contains("position"), "{err}");
    let nan = PoseStamped {
        pose: atmas_ros2::msg::Pose {
            position: atmas_ros2::msg::Point {
                x: f64::NAN,
                y: 0.0,
                z: 0.0,
            },
            ..Default::default()
        },
        ..PoseStamped::default()
    };
    let bytes = cdr::encode(&nan).expect("encodes");
    assert!(cdr::decode::<PoseStamped>(&bytes).is_err(), "no NaN pose");
}
