//! Every message kind's `MAX_BYTES` against the largest message its validation lets through:
//! that message must fit (else valid messages would be refused) and come close (else the bound
//! would let through far more than any valid message needs), and a payload one byte longer
//! must be refused as oversized without being decoded.

use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::*;
use atmas_proto::validate::{MAX_ID_LEN, MAX_TEXT_LEN};
use atmas_proto::wire::{self, Message};
use atmas_proto::{Error, Rejection};

fn id(c: char) -> String {
    c.to_string().repeat(MAX_ID_LEN)
}

fn text() -> String {
    "t".repeat(MAX_TEXT_LEN)
}

fn origin() -> Origin {
    Origin {
        station: id('s'),
        session: u64::MAX,
    }
}

fn pose() -> Pose {
    Pose::at([0.1, 0.2, 0.3])
}

fn segment() -> MinJerk {
    MinJerk {
        start: [0.1; 3],
        end: [0.2; 3],
        duration_s: 2.0,
        start_ns: u64::MAX,
    }
}

fn cuboid() -> Cuboid {
    Cuboid {
        center: [0.5; 3],
        half_extents: [0.1; 3],
    }
}

fn demo(i: usize, samples: usize) -> Demonstration {
    let mut demo_id = format!("{i:0>width$}", width = MAX_ID_LEN);
    demo_id.truncate(MAX_ID_LEN);
    Demonstration {
        id: demo_id,
        goal: u32::MAX,
        operator: id('o'),
        samples: (0..samples)
            .map(|k| TimedPoint {
                t: k as f64,
                p: [0.1; 3],
            })
            .collect(),
    }
}

/// Checks `largest`, the largest valid message of its kind, against the kind's bound.
fn check<M: Message + PartialEq + std::fmt::Debug>(largest: M) {
    let bytes = wire::encode(&largest).unwrap_or_else(|e| panic!("{}: {e}", M::NAME));
    let (len, max) = (bytes.len(), M::MAX_BYTES);
    assert!(len <= max, "{}: {len} bytes, bound {max}", M::NAME);
    // What slack there is comes from varints of values below their type's maximum (frame
    // sides, per-item counts of lists bounded in sum): a few bytes per item.
    assert!(
        max - len <= 16 + max / 200,
        "{}: the largest valid message is {len} bytes, the bound {max} is loose",
        M::NAME
    );
    assert_eq!(wire::decode::<M>(&bytes).expect("decodes"), largest);

    let mut over = bytes.clone();
    over.resize(max + 1, 0);
    match wire::decode::<M>(&over) {
        Err(e @ Error::Oversized { len, max: m, .. }) => {
            assert_eq!((len, m), (max + 1, max), "{}", M::NAME);
            assert_eq!(e.rejection(), Some(Rejection::Oversized));
        }
        other => panic!("{}: {} bytes gave {other:?}", M::NAME, max + 1),
    }
    // At the bound itself the payload is read, and refused for what it holds.
    if len < max {
        let mut at = bytes;
        at.resize(max, 0);
        assert!(
            matches!(wire::decode::<M>(&at), Err(Error::TrailingBytes { .. })),
            "{}",
            M::NAME
        );
    }
}

#[test]
fn command_kinds() {
    check(TeleopCommand {
        robot: id('r'),
        origin: origin(),
        seq: u64::MAX,
        stamp_ns: u64::MAX,
        hand: pose(),
        clutch: true,
        grip: true,
        view_age_ms: u32::MAX,
    });
    check(AutonomyRequest {
        robot: id('r'),
        origin: origin(),
        seq: u64::MAX,
        stamp_ns: u64::MAX,
        action: AutonomyAction::ClearEStop { stop: u64::MAX },
    });
    check(Heartbeat {
        robot: id('r'),
        origin: origin(),
        seq: u64::MAX,
        stamp_ns: u64::MAX,
    });
    check(ResetRequest { robot: id('r') });
    check(ResetDone {
        robot: id('r'),
        state_seq: u64::MAX,
    });
    check(SceneRequest {});
    check(RegistryRequest {});
    check(ExportRequest {});
    check(LibraryRequest {
        version: Some(u64::MAX),
    });
    check(VersionsRequest {
        rollback: Some(u64::MAX),
    });
    check(Refusal {
        reason: "x".repeat(MAX_REASON_LEN),
    });
    check(DemoReceipt {
        id: id('d'),
        stored_for_goal: u64::MAX,
    });
}

#[test]
fn state_kinds() {
    check(RobotState {
        robot: id('r'),
        seq: u64::MAX,
        stamp_ns: u64::MAX,
        joints: vec![0.5; MAX_JOINTS],
        ee: pose(),
        gripper: Gripper {
            opening: 1.0,
            holding: Some(u32::MAX),
        },
        mode: ControlMode::Hold(HoldReason::PublishFailed),
        autonomy: Autonomy::Refused { reason: text() },
        teleop_seq: u64::MAX,
        refusals: Refusals {
            count: u64::MAX,
            last: Some(CommandRefusal {
                command: CommandKind::Autonomy(AutonomyAction::ClearEStop { stop: u64::MAX }),
                station: id('s'),
                seq: u64::MAX,
                reason: RefusalReason::EStopped,
            }),
        },
        world: Some(WorldReport {
            collisions: u64::MAX,
            in_bin: vec![u32::MAX; MAX_GOALS],
        }),
        estop: Some(EStopState {
            id: u64::MAX,
            latch: LatchState::NotWritten,
        }),
        control: Some(id('c')),
    });
    check(EdgePath {
        robot: id('r'),
        seq: u64::MAX,
        stamp_ns: u64::MAX,
        source: PathSource::Pick { goal: u32::MAX },
        segments: vec![segment(); MAX_PATH_SEGMENTS],
    });
    let beliefs = vec![
        GoalBelief {
            goal: u32::MAX,
            probability: 1.0 / MAX_GOALS as f64,
            cost: 1.0,
        };
        MAX_GOALS
    ];
    check(IntentUpdate {
        robot: id('r'),
        seq: u64::MAX,
        state_seq: u64::MAX,
        state_stamp_ns: u64::MAX,
        library_version: u64::MAX,
        beliefs,
        predicted: Some(u32::MAX),
        confidence: 0.5,
    });
    check(Plan {
        robot: id('r'),
        seq: u64::MAX,
        goal: u32::MAX,
        library_version: u64::MAX,
        segment: segment(),
    });
    check(NodeHealth {
        kind: NodeKind::Operator,
        id: id('n'),
        stamp_ns: u64::MAX,
        uptime_s: 1.0,
        counters: vec![
            Counter {
                name: text(),
                value: u64::MAX,
            };
            MAX_COUNTERS
        ],
    });
    check(TrialResult {
        operator: id('o'),
        robot: id('r'),
        trial: u32::MAX,
        method: Method::Va,
        target: u32::MAX,
        target_name: text(),
        duration_s: 1.0,
        collisions: u64::MAX,
        success: true,
        predicted_at_half: Some(true),
        changed_mind: true,
        autonomous: true,
        answers: Some(atmas_proto::msg::Likert {
            q1: 7,
            q2: 7,
            q3: 7,
        }),
    });
}

#[test]
fn scene_and_camera() {
    let goal = Goal {
        id: u32::MAX,
        name: text(),
        pose: pose(),
        size: [0.1; 3],
    };
    check(Scene {
        robot: id('r'),
        goals: vec![goal; MAX_GOALS],
        shelf: vec![cuboid(); MAX_OBSTACLES],
        bin: cuboid(),
        camera: StereoCamera {
            width: 3840,
            height: 2160,
            fx: 500.0,
            fy: 500.0,
            cx: 320.0,
            cy: 240.0,
            baseline_m: 0.06,
            pose: pose(),
        },
    });
    check(CameraFrame {
        robot: id('r'),
        eye: Eye::Right,
        seq: u64::MAX,
        stamp_ns: u64::MAX,
        encoding: Encoding::Jpeg,
        width: 3840,
        height: 2160,
        data: vec![0xA5; MAX_FRAME_BYTES],
    });
}

#[test]
fn frame_sizes_are_capped() {
    for (w, h) in [(0, 480), (640, 0), (MAX_FRAME_SIDE + 1, 16), (4096, 4096)] {
        assert!(check_frame_size("width", w, h).is_err(), "{w}×{h}");
    }
    for (w, h) in [(1, 1), (640, 480), (3840, 2160), (MAX_FRAME_SIDE, 2025)] {
        check_frame_size("width", w, h).unwrap_or_else(|e| panic!("{w}×{h}: {e}"));
    }
    // A frame claiming a huge image is refused however few bytes it carries.
    let frame = CameraFrame {
        robot: "r".into(),
        eye: Eye::Left,
        seq: 1,
        stamp_ns: 1,
        encoding: Encoding::Jpeg,
        width: 65535,
        height: 65535,
        data: vec![0xFF, 0xD8],
    };
    assert!(matches!(
        wire::encode(&frame),
        Err(Error::Invalid { field: "width", .. })
    ));
}

#[test]
fn motion_kinds() {
    check(demo(0, MAX_SAMPLES));
    let per_goal = MAX_LIBRARY_ROLLOUT / MAX_GOALS;
    let primitive = |goal| GoalPrimitive {
        goal,
        dmp: DmpParams {
            k: 1.0,
            d: 1.0,
            alpha: 1.0,
            tau: 1.0,
            basis: Basis::Wendland,
            centers: vec![0.5; MAX_BASES],
            widths: vec![0.5; MAX_BASES],
            weights: vec![[0.5; 3]; MAX_BASES],
            x0: [0.1; 3],
            goal: [0.2; 3],
        },
        rollout: vec![[0.3; 3]; per_goal],
    };
    check(MotionLibrary {
        task: id('t'),
        version: u64::MAX,
        created_ns: u64::MAX,
        demos: (0..MAX_LIBRARY_DEMOS).map(|i| demo(i, 0).id).collect(),
        primitives: (0..MAX_GOALS as u32)
            .map(|g| primitive(u32::MAX - g))
            .collect(),
    });
    let per_demo = MAX_EXPORT_SAMPLES / MAX_EXPORT;
    check(DemoSet {
        demos: (0..MAX_EXPORT).map(|i| demo(i, per_demo)).collect(),
    });
    check(LibraryVersions {
        current: Some(u64::MAX),
        versions: vec![
            LibraryVersion {
                version: u64::MAX,
                created_ns: u64::MAX,
                demos: u64::MAX,
            };
            MAX_SAMPLES
        ],
    });
    check(RegistrySnapshot {
        robots: (0..MAX_ROBOTS)
            .map(|i| RobotEntry {
                robot: demo(i, 0).id,
                states: u64::MAX,
                last_seq: u64::MAX,
            })
            .collect(),
    });
}

#[test]
fn study_kinds() {
    check(TrialStart {
        robot: id('r'),
        operator: id('o'),
        trial: u32::MAX,
        method: Method::Va,
        target: u32::MAX,
        reset_seq: u64::MAX,
        stamp_ns: u64::MAX,
    });
    // Both bounds at once: the most steps, each as many goals as the values allow.
    let goals = MAX_TRACE_VALUES / MAX_TRACE_STEPS;
    check(TrialTrace {
        robot: id('r'),
        operator: id('o'),
        trial: u32::MAX,
        library_version: u64::MAX,
        goals: vec![u32::MAX; goals],
        steps: vec![
            TraceStep {
                t_s: 1.0,
                probability: vec![0.5; goals],
                cumulative_cost: vec![2.0; goals],
            };
            MAX_TRACE_STEPS
        ],
        dropped: u64::MAX,
    });
}

#[test]
fn aggregate_bounds_are_validated() {
    let mut set = DemoSet {
        demos: (0..MAX_EXPORT_SAMPLES / MAX_SAMPLES)
            .map(|i| demo(i, MAX_SAMPLES))
            .collect(),
    };
    wire::encode(&set).expect("at the bound");
    set.demos.push(demo(99, 1));
    assert!(matches!(
        wire::encode(&set),
        Err(Error::TooLong {
            field: "demos.samples",
            ..
        })
    ));
}

#[test]
fn every_kind_has_a_bound_below_the_session_limit() {
    macro_rules! all {
        ($($t:ty),*) => {[$((<$t>::NAME, <$t>::MAX_BYTES)),*]};
    }
    let bounds = atmas_proto::every_message!(all);
    for (name, max) in bounds {
        assert!(max <= MAX_PAYLOAD_BYTES, "{name}: {max}");
        assert!(
            max + 64 * 1024 <= atmas_proto::bus::MAX_MESSAGE_SIZE,
            "{name}: {max}"
        );
        println!("{name}: {max}");
    }
    assert!(bounds.iter().any(|&(_, max)| max == MAX_PAYLOAD_BYTES));
}
