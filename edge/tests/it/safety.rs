//! The edge's safety behaviour on the simulator, without a bus: the e-stop latch, a stalled
//! loop during a pick, and a driver that measures NaN.

use atmas_edge::{Arm, ControlConfig, Controller, Driver, EdgeConfig, Measurement};
use atmas_proto::msg::{
    Autonomy, AutonomyAction, AutonomyRequest, ControlMode, Heartbeat, HoldReason, IntentUpdate,
    Origin, PickPhase, Pose, RefusalReason, TeleopCommand,
};
use atmas_proto::wire;

const DT: f64 = 0.002;

fn sim() -> Box<dyn Driver> {
    EdgeConfig {
        robot: "r1".into(),
        ..EdgeConfig::default()
    }
    .build_driver()
    .expect("the default simulator")
}

fn controller(driver: Box<dyn Driver>) -> Controller {
    let mut c = Controller::new("r1".into(), driver, ControlConfig::default());
    c.set_period(DT);
    c
}

fn origin() -> Origin {
    of("station-1")
}

/// The origin of `station`'s run.
fn of(station: &str) -> Origin {
    Origin {
        station: station.into(),
        session: 9,
    }
}

/// The station's commands, in one sequence.
struct Station {
    seq: u64,
    beats: u64,
}

impl Station {
    fn hand(&mut self, c: &mut Controller, x: f64, clutch: bool) -> Result<(), RefusalReason> {
        self.seq += 1;
        c.teleop(
            &TeleopCommand {
                robot: "r1".into(),
                origin: origin(),
                seq: self.seq,
                stamp_ns: 0,
                hand: Pose::at([x, 0.0, 1.0]),
                clutch,
                grip: false,
                view_age_ms: 0,
            },
            0,
        )
    }

    fn request(&mut self, c: &mut Controller, action: AutonomyAction) {
        self.seq += 1;
        let check = c
            .autonomy(
                &AutonomyRequest {
                    robot: "r1".into(),
                    origin: origin(),
                    seq: self.seq,
                    stamp_ns: 0,
                    action,
                },
                0,
            )
            .expect("admitted");
        if let Some(check) = check {
            c.checked(check.run());
        }
    }

    /// Presses the clutch and lets go: the station is in control, its hand up.
    fn take_control(&mut self, c: &mut Controller) {
        self.hand(c, 0.0, true).expect("control taken");
        self.hand(c, 0.0, false).expect("admitted");
    }

    fn beat(&mut self, c: &mut Controller) {
        self.beats += 1;
        c.heartbeat(
            &Heartbeat {
                robot: "r1".into(),
                origin: origin(),
                seq: self.beats,
                stamp_ns: 0,
            },
            0,
        )
        .expect("admitted");
    }
}

fn x(c: &mut Controller) -> f64 {
    c.tick(DT, 0).ee.position[0]
}

#[test]
fn teleop_while_stopped_moves_nothing_and_a_clear_needs_a_fresh_press() {
    let mut c = controller(sim());
    let mut op = Station { seq: 0, beats: 0 };
    op.hand(&mut c, 0.0, true).expect("engaged");
    let start = x(&mut c);
    op.request(&mut c, AutonomyAction::EStop);
    // The hand moves 10 cm with the clutch held through the stop: refused, nothing moves.
    for _ in 0..200 {
        assert_eq!(op.hand(&mut c, 0.1, true), Err(RefusalReason::EStopped));
        let s = c.tick(DT, 0);
        assert_eq!(s.mode, ControlMode::EStop);
        assert_eq!(
            s.refusals.last.as_ref().map(|r| r.reason),
            Some(RefusalReason::EStopped)
        );
    }
    let stop = c.tick(DT, 0).estop.expect("the stop in the state").id;
    op.request(&mut c, AutonomyAction::ClearEStop { stop });
    // Still held after the clear: the arm stays.
    for _ in 0..300 {
        op.hand(&mut c, 0.1, true).expect("admitted");
        assert!((x(&mut c) - start).abs() < 1e-6, "moved with the old press");
    }
    assert_eq!(c.tick(DT, 0).mode, ControlMode::Idle);
    // Released, pressed anew and moved: the arm follows the new motion only.
    op.hand(&mut c, 0.1, false).expect("admitted");
    op.hand(&mut c, 0.1, true).expect("admitted");
    for _ in 0..300 {
        op.hand(&mut c, 0.15, true).expect("admitted");
        c.tick(DT, 0);
    }
    let moved = x(&mut c) - start;
    assert!(
        (moved - 0.05).abs() < 2e-3,
        "followed the new press by {moved} m"
    );
    // A grant right after a clear needs that fresh press too.
    op.request(&mut c, AutonomyAction::EStop);
    let stop = c.tick(DT, 0).estop.expect("stopped").id;
    op.request(&mut c, AutonomyAction::ClearEStop { stop });
    op.seq += 1;
    let grant = AutonomyRequest {
        robot: "r1".into(),
        origin: origin(),
        seq: op.seq,
        stamp_ns: 0,
        action: AutonomyAction::Grant,
    };
    assert_eq!(c.autonomy(&grant, 0).err(), Some(RefusalReason::AwaitPress));
    // A grant while stopped is refused with the reason.
    op.request(&mut c, AutonomyAction::EStop);
    op.seq += 1;
    let refused = c.autonomy(
        &AutonomyRequest {
            robot: "r1".into(),
            origin: origin(),
            seq: op.seq,
            stamp_ns: 0,
            action: AutonomyAction::Grant,
        },
        0,
    );
    assert_eq!(refused.err(), Some(RefusalReason::EStopped));
}

fn predict(c: &mut Controller, goal: u32) {
    c.intent(IntentUpdate {
        robot: "r1".into(),
        seq: 1,
        state_seq: 1,
        state_stamp_ns: 0,
        library_version: 1,
        beliefs: Vec::new(),
        predicted: Some(goal),
        confidence: 0.9,
    });
}

#[test]
fn a_stalled_loop_holds_and_the_grasp_gets_its_full_time() {
    let mut c = controller(sim());
    let mut op = Station { seq: 0, beats: 0 };
    op.take_control(&mut c);
    predict(&mut c, 2);
    op.request(&mut c, AutonomyAction::Grant);
    let mut grasp_ticks = 0;
    let mut stalled = false;
    for tick in 0..20_000u64 {
        if tick % 25 == 0 {
            op.beat(&mut c);
        }
        let phase = match c.tick(DT, 0).autonomy {
            Autonomy::Executing { phase, .. } => phase,
            Autonomy::Off => break,
            other => panic!("{other:?}"),
        };
        if phase == PickPhase::Grasp {
            grasp_ticks += 1;
            if !stalled {
                // The loop stalls for 150 ms as the grasp begins.
                stalled = true;
                let s = c.tick(0.150, 0);
                assert_eq!(s.mode, ControlMode::Hold(HoldReason::Overrun));
                assert!(
                    matches!(
                        s.autonomy,
                        Autonomy::Executing {
                            phase: PickPhase::Grasp,
                            ..
                        }
                    ),
                    "{:?}",
                    s.autonomy
                );
            }
        }
    }
    assert!(stalled, "the pick reached its grasp");
    let expected = (ControlConfig::default().pick.gripper_s / DT) as i64;
    assert!(
        (grasp_ticks - expected).abs() <= 2,
        "the grasp lasted {grasp_ticks} ticks, not {expected}"
    );
    assert_eq!(c.counts().overruns, 1);
    assert_eq!(c.counts().picks_done, 1);
}

/// A simulator whose measurements turn NaN while `broken` says so.
#[derive(Debug)]
struct Faulty {
    inner: Box<dyn Driver>,
    broken: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Driver for Faulty {
    fn mode(&self) -> ControlMode {
        self.inner.mode()
    }
    fn step(&mut self, dt: f64) -> Measurement {
        let mut m = self.inner.step(dt);
        if self.broken.load(std::sync::atomic::Ordering::SeqCst) {
            m.joints[3] = f64::NAN;
            m.ee.position[0] = f64::NAN;
        }
        m
    }
    fn arm(&mut self) -> Option<&mut dyn Arm> {
        self.inner.arm()
    }
}

#[test]
fn a_nan_from_the_driver_holds_and_every_state_still_goes_out() {
    let broken = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut c = controller(Box::new(Faulty {
        inner: sim(),
        broken: broken.clone(),
    }));
    let mut op = Station { seq: 0, beats: 0 };
    op.hand(&mut c, 0.0, true).expect("engaged");
    op.hand(&mut c, 0.1, true).expect("admitted");
    for _ in 0..50 {
        c.tick(DT, 0);
    }
    let before = c.tick(DT, 0);
    broken.store(true, std::sync::atomic::Ordering::SeqCst);
    for _ in 0..50 {
        op.hand(&mut c, 0.1, true).expect("admitted");
        let s = c.tick(DT, 0);
        assert_eq!(s.mode, ControlMode::Hold(HoldReason::DriverFault));
        // What is reported is the last finite measurement, so the state can be published.
        wire::encode(&s).expect("a state that encodes");
        assert!(s.joints.iter().all(|q| q.is_finite()));
    }
    assert_eq!(c.counts().driver_faults, 50);
    broken.store(false, std::sync::atomic::Ordering::SeqCst);
    let back = c.tick(DT, 0);
    assert_eq!(
        back.mode,
        ControlMode::Hold(HoldReason::DriverFault),
        "held until pressed"
    );
    let drift = (back.ee.position[0] - before.ee.position[0]).abs();
    assert!(
        drift < 0.01,
        "the arm kept moving by {drift} m while faulty"
    );
    op.hand(&mut c, 0.1, false).expect("admitted");
    op.hand(&mut c, 0.1, true).expect("admitted");
    assert_eq!(c.tick(DT, 0).mode, ControlMode::Teleop);
}

fn request_from(
    c: &mut Controller,
    station: &str,
    seq: u64,
    action: AutonomyAction,
) -> Result<(), RefusalReason> {
    let req = AutonomyRequest {
        robot: "r1".into(),
        origin: of(station),
        seq,
        stamp_ns: 0,
        action,
    };
    c.autonomy(&req, 0).map(|_| ())
}

fn hand_from(
    c: &mut Controller,
    station: &str,
    seq: u64,
    x: f64,
    clutch: bool,
) -> Result<(), RefusalReason> {
    let cmd = TeleopCommand {
        robot: "r1".into(),
        origin: of(station),
        seq,
        stamp_ns: 0,
        hand: Pose::at([x, 0.0, 1.0]),
        clutch,
        grip: false,
        view_age_ms: 0,
    };
    c.teleop(&cmd, 0)
}

#[test]
fn a_clear_undoes_only_the_stop_it_names_and_only_from_the_station_in_control() {
    let mut c = controller(sim());
    hand_from(&mut c, "station-1", 1, 0.0, true).expect("control taken");
    assert_eq!(c.tick(DT, 0).control.as_deref(), Some("station-1"));
    request_from(&mut c, "station-2", 1, AutonomyAction::EStop).expect("a stop, from anyone");
    let first = c.tick(DT, 0).estop.expect("stopped").id;
    // Stopped again before the clear of the first arrives: that clear is late.
    request_from(&mut c, "station-2", 2, AutonomyAction::EStop).expect("a stop");
    let second = c.tick(DT, 0).estop.expect("stopped").id;
    assert!(second > first);
    for (seq, stop) in [(1, first), (2, 0)] {
        assert_eq!(
            request_from(
                &mut c,
                "station-1",
                seq,
                AutonomyAction::ClearEStop { stop }
            ),
            Err(RefusalReason::StaleClear)
        );
    }
    // The current stop, named by a station not in control.
    assert_eq!(
        request_from(
            &mut c,
            "station-2",
            3,
            AutonomyAction::ClearEStop { stop: second }
        ),
        Err(RefusalReason::NotInControl)
    );
    let state = c.tick(DT, 0);
    assert_eq!(state.mode, ControlMode::EStop);
    assert_eq!(
        state.refusals.last.map(|r| (r.station, r.reason)),
        Some(("station-2".into(), RefusalReason::NotInControl))
    );
    request_from(
        &mut c,
        "station-1",
        3,
        AutonomyAction::ClearEStop { stop: second },
    )
    .expect("cleared");
    assert_eq!(c.tick(DT, 0).estop, None);
}

#[test]
fn one_station_drives_and_another_s_clutch_moves_nothing_until_control_is_given_up() {
    let mut c = controller(sim());
    let start = x(&mut c);
    hand_from(&mut c, "station-1", 1, 0.0, true).expect("control taken");
    // The second station's clutch, pressed and moved, is refused; the first one's hand still
    // drives the arm, alone.
    assert_eq!(
        hand_from(&mut c, "station-2", 1, 0.0, false),
        Err(RefusalReason::NotInControl)
    );
    for seq in 2..300 {
        hand_from(&mut c, "station-1", seq, 0.05, true).expect("driving");
        assert_eq!(
            hand_from(&mut c, "station-2", seq, -0.1, true),
            Err(RefusalReason::NotInControl)
        );
        c.tick(DT, 0);
    }
    assert!(
        (x(&mut c) - start - 0.05).abs() < 2e-3,
        "followed station-1 only"
    );
    assert_eq!(
        request_from(&mut c, "station-2", 1, AutonomyAction::Grant),
        Err(RefusalReason::NotInControl)
    );
    // Given up: station-2's held clutch is no press; released and pressed, it takes control.
    hand_from(&mut c, "station-1", 300, 0.05, false).expect("admitted");
    request_from(&mut c, "station-1", 1, AutonomyAction::Release).expect("given up");
    assert_eq!(c.tick(DT, 0).control, None);
    hand_from(&mut c, "station-2", 300, -0.1, true).expect("no press, nothing");
    assert_eq!(c.tick(DT, 0).control, None);
    hand_from(&mut c, "station-2", 301, -0.1, false).expect("admitted");
    hand_from(&mut c, "station-2", 302, -0.1, true).expect("control taken");
    assert_eq!(c.tick(DT, 0).control.as_deref(), Some("station-2"));
    assert_eq!(
        hand_from(&mut c, "station-1", 301, 0.05, true),
        Err(RefusalReason::NotInControl)
    );
}

#[test]
fn a_loop_stalled_long_enough_to_leave_the_site_wants_a_fresh_press_and_a_short_stall_does_not() {
    let mut c = controller(sim());
    let mut op = Station { seq: 0, beats: 0 };
    op.hand(&mut c, 0.0, true).expect("engaged");
    assert_eq!(c.tick(DT, 0).mode, ControlMode::Teleop);
    // A 0.2 s hiccup: one tick holds, and the held clutch steers on.
    assert_eq!(
        c.tick(0.2, 0).mode,
        ControlMode::Hold(atmas_proto::msg::HoldReason::Overrun)
    );
    op.hand(&mut c, 0.01, true).expect("admitted");
    assert_eq!(c.tick(DT, 0).mode, ControlMode::Teleop);
    // Stalled 0.6 s, as long as the site saw the robot gone: the arm stays put however the
    // held hand moves, until the clutch is pressed anew. (The hand's commands queued over the
    // stall are taken before the tick: no deadman.)
    op.hand(&mut c, 0.01, true).expect("admitted");
    c.tick(0.6, 0);
    let held = x(&mut c);
    for _ in 0..100 {
        op.hand(&mut c, 0.1, true).expect("admitted");
        assert!((x(&mut c) - held).abs() < 1e-9, "followed the old press");
    }
    assert_eq!(c.tick(DT, 0).mode, ControlMode::Idle);
    op.hand(&mut c, 0.1, false).expect("admitted");
    op.hand(&mut c, 0.1, true).expect("admitted");
    op.hand(&mut c, 0.12, true).expect("admitted");
    assert_eq!(c.tick(DT, 0).mode, ControlMode::Teleop);
}

/// The simulator, but its arm coasts for `ticks` steps after each command that moves it, as
/// one with inertia does: its rest pose is off its joints until then.
#[derive(Debug)]
struct Coasting {
    sim: atmas_edge::Simulator,
    ticks: u32,
    left: u32,
    rest: Vec<f64>,
}

impl Coasting {
    fn new(ticks: u32) -> Self {
        let mut template = sim();
        let arm = template.arm().expect("an arm");
        let sim = atmas_edge::Simulator::new(
            arm.chain().clone(),
            arm.joints().to_vec(),
            arm.world().clone(),
        )
        .expect("a simulator");
        let rest = arm.joints().to_vec();
        Self {
            sim,
            ticks,
            left: 0,
            rest,
        }
    }
}

impl Driver for Coasting {
    fn mode(&self) -> ControlMode {
        self.sim.mode()
    }
    fn step(&mut self, dt: f64) -> Measurement {
        let m = self.sim.step(dt);
        self.left = self.left.saturating_sub(1);
        self.rest.copy_from_slice(&m.joints);
        if self.left > 0 {
            self.rest[0] += 1e-3;
        }
        m
    }
    fn arm(&mut self) -> Option<&mut dyn Arm> {
        Some(self)
    }
}

impl Arm for Coasting {
    fn chain(&self) -> &atmas_edge::Chain {
        self.sim.chain()
    }
    fn joints(&self) -> &[f64] {
        self.sim.joints()
    }
    fn rest(&self) -> &[f64] {
        &self.rest
    }
    fn command(&mut self, joints: &[f64], close_gripper: bool) {
        let moves = joints
            .iter()
            .zip(self.sim.joints())
            .any(|(a, b)| (a - b).abs() > 1e-12);
        if moves {
            self.left = self.ticks;
        }
        self.sim.command(joints, close_gripper);
    }
    fn world(&self) -> &atmas_edge::World {
        self.sim.world()
    }
}

/// Drives the hand out with the clutch held for a while, then lets go of the clutch.
fn drive_then_let_go(c: &mut Controller, op: &mut Station) {
    op.take_control(c);
    op.hand(c, 0.0, true).expect("pressed");
    for k in 0..100 {
        op.hand(c, 0.001 * f64::from(k), true).expect("admitted");
        c.tick(DT, 0);
    }
    op.hand(c, 0.1, false).expect("admitted");
}

#[test]
fn a_grant_on_a_moving_arm_holds_it_and_plans_the_pick_once_it_is_at_rest() {
    let mut c = controller(Box::new(Coasting::new(50)));
    let mut op = Station { seq: 0, beats: 0 };
    drive_then_let_go(&mut c, &mut op);
    predict(&mut c, 2);
    op.beat(&mut c);
    // Still coasting: no check yet, and the arm holds meanwhile.
    op.request(&mut c, AutonomyAction::Grant);
    let held = c.tick(DT, 0);
    let mut waited = 0;
    let check = loop {
        let s = c.tick(DT, 0);
        assert_eq!(s.ee.position, held.ee.position, "the arm holds");
        assert_eq!(s.autonomy, Autonomy::Off);
        if let Some(check) = c.take_check() {
            break check;
        }
        waited += 1;
        assert!(waited < 100, "no check once the arm was at rest");
    };
    assert!(
        waited >= 45,
        "planned after {waited} ticks, before the arm was at rest"
    );
    c.checked(check.run());
    assert!(matches!(
        c.tick(DT, 0).autonomy,
        Autonomy::Executing { goal: 2, .. }
    ));
}

#[test]
fn a_grant_on_an_arm_that_never_comes_to_rest_is_refused_with_the_reason() {
    let mut c = controller(Box::new(Coasting::new(u32::MAX)));
    let mut op = Station { seq: 0, beats: 0 };
    drive_then_let_go(&mut c, &mut op);
    predict(&mut c, 2);
    op.request(&mut c, AutonomyAction::Grant);
    for _ in 0..600 {
        // The operator is there, hand up, as the grant waits.
        op.hand(&mut c, 0.1, false).expect("admitted");
        c.tick(DT, 0);
        assert!(c.take_check().is_none());
    }
    match c.tick(DT, 0).autonomy {
        Autonomy::Refused { reason } => {
            assert!(reason.contains("did not come to rest"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        c.grant_refusal(),
        Some(atmas_edge::GrantRefusal::StillMoving { .. })
    ));
}

#[test]
fn a_grant_waiting_for_the_arm_goes_with_an_operator_gone_silent() {
    // The arm coasts for longer than the deadman waits.
    let mut c = controller(Box::new(Coasting::new(300)));
    let mut op = Station { seq: 0, beats: 0 };
    drive_then_let_go(&mut c, &mut op);
    predict(&mut c, 2);
    op.request(&mut c, AutonomyAction::Grant);
    // No input for longer than the deadman while the arm comes to rest, and on after.
    for _ in 0..400 {
        // The cloud's prediction stays fresh: only the operator's silence stops the grant.
        predict(&mut c, 2);
        c.tick(DT, 0);
        assert!(c.take_check().is_none(), "a pick planned for nobody");
    }
    assert_eq!(
        c.tick(DT, 0).mode,
        ControlMode::Hold(atmas_proto::msg::HoldReason::Deadman)
    );
}
