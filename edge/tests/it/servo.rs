//! The servo near and at a singularity: it slows and bends, it never jumps or stops.

use atmas_edge::{Chain, Goal, Servo, ServoOptions, grasp_orientation};
use nalgebra::{Isometry3, Translation3};

const DT: f64 = 0.002;

#[test]
fn reaching_to_full_extension_slows_smoothly_and_never_jumps() {
    let chain = Chain::panda("panda_tcp").expect("shipped Panda");
    let mut servo = Servo::new(chain.clone(), ServoOptions::default());
    let mut q = vec![0.0, -0.3, 0.0, -2.2, 0.0, 2.6, -2.356];
    let start = chain.forward(&q).expect("valid joints");
    let mut next = q.clone();
    let mut previous_tool = start.translation.vector;
    let mut lowest_manipulability = f64::INFINITY;
    // The target runs out along x at 0.3 m/s to well past the arm's reach (about 0.86 m
    // from the shoulder), where the straight arm is singular.
    for tick in 0..4000 {
        let x = (start.translation.x + 0.3 * DT * tick as f64).min(1.3);
        let target = Isometry3::from_parts(
            Translation3::new(x, 0.0, start.translation.z),
            grasp_orientation(0.7),
        );
        let t = servo
            .step(&q, &target, Goal::Position, DT, &mut next)
            .expect("finite inputs");
        for (i, joint) in chain.joints().iter().enumerate() {
            let step = (next[i] - q[i]).abs();
            assert!(
                step <= joint.velocity() * DT * (1.0 + 1e-9),
                "tick {tick}: joint {i} jumped {step} rad"
            );
            assert!(
                joint.admits(next[i]),
                "tick {tick}: joint {i} left its limits"
            );
        }
        let tool = chain
            .forward(&next)
            .expect("valid joints")
            .translation
            .vector;
        // Catching up after slowing, the tool may outpace its target, but never by a jump: a
        // change of IK branch would move it centimetres in a tick.
        assert!(
            (tool - previous_tool).norm() <= 1.0 * DT,
            "tick {tick}: the tool jumped {} m",
            (tool - previous_tool).norm()
        );
        lowest_manipulability = lowest_manipulability.min(t.manipulability);
        previous_tool = tool;
        std::mem::swap(&mut q, &mut next);
    }
    let shoulder = nalgebra::Vector3::new(0.0, 0.0, 0.333);
    let reach = (previous_tool - shoulder).norm();
    assert!(
        reach > 0.80,
        "the arm stopped short at {reach} m from the shoulder"
    );
    assert!(
        lowest_manipulability < 0.02,
        "the test never came near the singularity ({lowest_manipulability})"
    );
}
