//! The console's WebXR path in a real headless Chromium. The browser has no headset to offer,
//! so the page is given an emulated one at the level of the WebXR Device API
//! (`xr_device.js`, injected before the page's scripts): the page's own XR code enters the
//! session, draws each eye's frame on its half of the layer, and turns the controller into the
//! operator's hand, against the real nodes. A headset's compositor and tracking are not here.

use std::time::{Duration, Instant};

use atmas_proto::msg::{ControlMode, HoldReason, RobotState};

use crate::console::{
    Rig, frames_shown, repeated_until, settled, settled_noting_holds, take_control, until_state,
};
use crate::harness::{PATIENCE, eventually};
use crate::webdriver::Browser;

/// The emulated headset and controller.
const DEVICE: &str = include_str!("xr_device.js");

/// Keeps the last hand the page sent, so the test sees what the page made of the controller.
const WATCH_HANDS: &str = r#"
const send = ws.send.bind(ws);
ws.send = (m) => {
  const msg = JSON.parse(m);
  if (msg.type === "hand") window.__hand = msg;
  send(m);
};
"#;

/// Compares each half of the layer, as the frame after this call left it, with both eyes'
/// images as the page holds them: the mean absolute difference per channel (0 to 255) over
/// the part of the viewport the page draws the image on (its middle 80 %), drawn half by image.
const COMPARE_EYES: &str = r#"
const done = arguments[arguments.length - 1];
__xr.capture().then(({ width, height, pixels }) => {
  const half = width / 2;
  const x0 = Math.round(half * 0.1), y0 = Math.round(height * 0.1);
  const w = Math.round(half * 0.8), h = Math.round(height * 0.8);
  const image = (id) => {
    const c = document.createElement("canvas");
    c.width = w; c.height = h;
    const g = c.getContext("2d");
    g.drawImage(document.getElementById(id), 0, 0, w, h);
    return g.getImageData(0, 0, w, h).data;
  };
  const eyes = [image("left"), image("right")];
  const diff = (side, img) => {
    let sum = 0;
    for (let y = 0; y < h; y++) {
      // readPixels rows run bottom up.
      const row = height - 1 - (y0 + y);
      for (let x = 0; x < w; x++) {
        const i = (row * width + side * half + x0 + x) * 4, j = (y * w + x) * 4;
        for (let c = 0; c < 3; c++) sum += Math.abs(pixels[i + c] - img[j + c]);
      }
    }
    return sum / (w * h * 3);
  };
  done({
    left_as_left: diff(0, eyes[0]), left_as_right: diff(0, eyes[1]),
    right_as_right: diff(1, eyes[1]), right_as_left: diff(1, eyes[0]),
    eyes_apart: (() => {
      let sum = 0;
      for (let j = 0; j < eyes[0].length; j += 4)
        for (let c = 0; c < 3; c++) sum += Math.abs(eyes[0][j + c] - eyes[1][j + c]);
      return sum / (w * h * 3);
    })(),
  });
});
"#;

/// WebXR (x right, y up, z back) to the robot's base frame (x forward, y left, z up), as the
/// page converts a controller's position.
fn robot_frame(p: [f64; 3]) -> [f64; 3] {
    [-p[2], -p[0], p[1]]
}

/// Puts the emulated controller at `position` (WebXR, m) and waits for the page to send it as
/// the hand, with the trigger as clutch and the squeeze as gripper.
async fn controller(b: &Browser, position: [f64; 3], trigger: bool, squeeze: bool) {
    b.run(&format!(
        "__xr.setGrip({{ position: {position:?} }}, {trigger}, {squeeze});"
    ))
    .await;
    let wanted = robot_frame(position);
    eventually(
        "the page sending the controller as the hand",
        || async move {
            let hand = b.run("return window.__hand || null;").await;
            let at = hand["position"].as_array()?;
            let near = (0..3).all(|i| at[i].as_f64().is_some_and(|v| (v - wanted[i]).abs() < 1e-9));
            (near && hand["clutch"] == trigger && hand["grip"] == squeeze).then_some(())
        },
    )
    .await;
}

/// Moves the controller by `by` (WebXR, m) with the trigger held, and checks that the tool
/// moved by as much along the robot's axes `robot`. A page starved of time long enough for the
/// edge's deadman to stop the arm loses the motion not yet made, so such a try is made again.
async fn follows(rig: &mut Rig, b: &Browser, at: &mut [f64; 3], by: [f64; 3], robot: [f64; 3]) {
    let deadman = |s: &RobotState| s.mode == ControlMode::Hold(HoldReason::Deadman);
    for _ in 0..5 {
        let p0 = settled(&mut rig.states).await.ee.position;
        *at = [at[0] + by[0], at[1] + by[1], at[2] + by[2]];
        controller(b, *at, true, false).await;
        // Two thirds of the way along the expected motion: it is under way in that direction.
        let along = |p: [f64; 3]| (0..3).map(|i| (p[i] - p0[i]) * robot[i]).sum::<f64>();
        let full = along([p0[0] + robot[0], p0[1] + robot[1], p0[2] + robot[2]]);
        let what = format!("the tool following the controller by {robot:?}");
        let under_way = until_state(&mut rig.states, &what, |s| {
            along(s.ee.position) > 2.0 / 3.0 * full || deadman(s)
        })
        .await;
        let (after, held) = settled_noting_holds(&mut rig.states).await;
        if held || deadman(&under_way) {
            continue;
        }
        let moved: Vec<f64> = (0..3).map(|i| after.ee.position[i] - p0[i]).collect();
        assert!(
            (0..3).all(|i| (moved[i] - robot[i]).abs() < 0.015),
            "the controller moved by {by:?} (WebXR): the tool should move by {robot:?} in the \
             base frame, it moved by {moved:?}"
        );
        return;
    }
    panic!("the edge stopped the arm for lost input on every try of a move by {by:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_drives_the_robot_from_an_emulated_headset() {
    // WebGL without a GPU is SwiftShader's, on the CPU: on a busy 2-core machine it stalls the
    // page's main thread past the default 1 s idle timeout, and the console rightly drops a
    // page that goes quiet that long (its own test is in `console`). A headset has a GPU.
    let mut rig = Rig::start_with("xr", |operator| {
        operator.console.idle_timeout_ms = 10_000;
    })
    .await;
    let browser = Browser::start().await;
    browser.on_new_document(DEVICE).await;
    browser.goto(&rig.url).await;
    let b = &browser;
    frames_shown(b).await;

    // The page offers VR, which only a person's gesture may start: a script cannot.
    eventually("the Enter VR button", || async move {
        (b.run("return !document.getElementById('xr').hidden;").await == true).then_some(())
    })
    .await;
    let refused = b
        .run_async(
            "const done = arguments[0];
             navigator.xr.requestSession('immersive-vr').then(() => done('started'), (e) => done(e.name));",
        )
        .await;
    assert_eq!(refused, "SecurityError", "a session without a gesture");
    b.click("xr").await;
    eventually("the session drawing frames", || async move {
        (b.run("return __xr.running && __xr.frames >= 10;").await == true).then_some(())
    })
    .await;

    // Each half of the layer shows its own eye's frame. The two eyes' images differ by the
    // stereo baseline, so a swap shows as a half nearer the other eye than its own; an empty
    // layer is far from both. A frame arriving between the draw and the comparison can spoil
    // one comparison, hence the retries.
    let deadline = Instant::now() + PATIENCE;
    loop {
        let c = b.run_async(COMPARE_EYES).await;
        let d = |k: &str| c[k].as_f64().unwrap_or(f64::NAN);
        let own = d("left_as_left").max(d("right_as_right"));
        if own < 6.0
            && d("left_as_left") < d("left_as_right")
            && d("right_as_right") < d("right_as_left")
        {
            eprintln!("each half of the layer against both eyes: {c}");
            break;
        }
        assert!(
            Instant::now() < deadline,
            "each half of the layer should show its own eye's frame: {c}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // The controller is the hand, converted to the base frame: position and orientation.
    b.run(WATCH_HANDS).await;
    take_control(b).await;
    let q = [0.1, 0.2, 0.3, 0.9];
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    b.run(&format!(
        "__xr.setGrip({{ position: [0.1, 0.2, -0.5], orientation: {q:?} }}, false, false);"
    ))
    .await;
    let expected = [-q[2] / n, -q[0] / n, q[1] / n, q[3] / n];
    eventually("the controller's pose in the base frame", || async move {
        let hand = b.run("return window.__hand || null;").await;
        let near = |k: &str, want: &[f64]| {
            hand[k].as_array().is_some_and(|a| {
                a.len() == want.len()
                    && a.iter()
                        .zip(want)
                        .all(|(v, w)| v.as_f64().is_some_and(|v| (v - w).abs() < 1e-6))
            })
        };
        (near("position", &[0.5, -0.1, 0.2]) && near("orientation", &expected)).then_some(())
    })
    .await;

    // With the trigger held, forward (WebXR −z) moves the tool towards the shelf (+x), left
    // (−x) to the robot's left (+y), up (+y) up (+z).
    let mut at = [0.0, 0.0, -0.3];
    controller(b, at, true, false).await;
    follows(&mut rig, b, &mut at, [0.0, 0.0, -0.06], [0.06, 0.0, 0.0]).await;
    follows(&mut rig, b, &mut at, [-0.06, 0.0, 0.0], [0.0, 0.06, 0.0]).await;
    follows(&mut rig, b, &mut at, [0.0, 0.06, 0.0], [0.0, 0.0, 0.06]).await;

    // The squeeze closes the gripper while it is held.
    controller(b, at, true, true).await;
    until_state(&mut rig.states, "the gripper closing", |s| {
        s.gripper.opening < 0.1
    })
    .await;
    controller(b, at, true, false).await;
    until_state(&mut rig.states, "the gripper opening", |s| {
        s.gripper.opening > 0.9
    })
    .await;

    // A controller the headset loses lets go of the arm even with its trigger held: where it
    // is is unknown, and when it is seen again elsewhere the arm would lunge after it.
    b.run("__xr.setTracked(false);").await;
    eventually("the page letting go of a lost controller", || async move {
        let hand = b.run("return window.__hand || null;").await;
        (hand["clutch"] == false).then_some(())
    })
    .await;
    b.run("__xr.setTracked(true);").await;
    controller(b, at, true, false).await;

    // Released, the trigger lets the controller move without the arm: once the edge has taken
    // many commands from the moved controller, the tool is where it was.
    controller(b, at, false, false).await;
    let held = settled(&mut rig.states).await;
    at[2] -= 0.1;
    controller(b, at, false, false).await;
    let seq = settled(&mut rig.states).await.teleop_seq;
    until_state(&mut rig.states, "commands from the moved controller", |s| {
        s.teleop_seq >= seq + 50
    })
    .await;
    let after = settled(&mut rig.states).await;
    let drift = (0..3)
        .map(|i| (after.ee.position[i] - held.ee.position[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(
        drift < 0.005,
        "the arm followed a released controller: {:?} → {:?}",
        held.ee.position,
        after.ee.position
    );

    // Ending the session (from the headset) with the squeeze held leaves the gripper closed,
    // as the page now says, and gives the keyboard back: G opens it, W moves the arm.
    controller(b, at, false, true).await;
    until_state(&mut rig.states, "the gripper closing", |s| {
        s.gripper.opening < 0.1
    })
    .await;
    b.run("__xr.end();").await;
    eventually("the page back from VR", || async move {
        let back = b
            .run(
                "const button = document.getElementById('xr');
                 return xrHand === null && !__xr.running && !button.hidden && !button.disabled;",
            )
            .await;
        (back == true).then_some(())
    })
    .await;
    eventually(
        "the keyboard's hand with the gripper closed",
        || async move {
            let hand = b.run("return window.__hand || null;").await;
            (hand["position"] == serde_json::json!([0, 0, 0]) && hand["grip"] == true).then_some(())
        },
    )
    .await;
    assert!(
        b.text("grip").await.contains("closed"),
        "the gripper button"
    );
    b.hold_key("g", Duration::from_millis(50)).await;
    until_state(
        &mut rig.states,
        "the gripper opening from the keyboard",
        |s| s.gripper.opening > 0.9,
    )
    .await;
    let x0 = settled(&mut rig.states).await.ee.position[0];
    repeated_until(
        &mut rig.states,
        "W moving the arm towards the shelf after VR",
        || b.hold_key("w", Duration::from_millis(1000)),
        |p| p[0] > x0 + 0.05,
    )
    .await;

    browser.quit().await;
    rig.stop().await;
}
