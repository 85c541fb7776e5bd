//! A still of the operator's view (the paper's Fig. 3): what the console would show now.
//!
//! It joins the site as its own session, gathers the robot's scene, a stereo pair and the
//! latest state, prediction, plan and edge path into a [`Seen`], the same record the console
//! draws from, and draws it with the console's choice of path ([`Seen::overlay`]).

use std::time::{Duration, Instant};

use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{CameraFrame, Eye, Method, SceneRequest};
use atmas_proto::time::now_ns;
use zenoh::Session;

use crate::Error;
use crate::markers::{self, Image, MarkerStyle, PathShown};
use crate::seen::Seen;

/// What to take.
#[derive(Debug, Clone)]
pub struct SnapshotOptions {
    /// The eyes, left to right in the picture.
    pub eyes: Vec<Eye>,
    /// The view of the given method: FTW shows the camera with no markers.
    pub method: Method,
    /// How long to wait for the frames, the prediction and the plan.
    pub wait: Duration,
}

/// The picture and whether it shows a path.
#[derive(Debug)]
pub struct Snapshot {
    /// The chosen eyes side by side.
    pub image: Image,
    /// Whether markers were drawn: false with no path yet, or in the FTW view.
    pub markers: bool,
}

/// Takes `robot`'s view: the first stereo pair once there is a path to show (or at once in
/// FTW), or the last pair when `options.wait` is up.
pub async fn snapshot(
    session: &Session,
    keys: &Keys,
    robot: &str,
    options: &SnapshotOptions,
) -> Result<Snapshot, Error> {
    let wait = options.wait.max(Duration::from_millis(100));
    let deadline = Instant::now() + wait;
    let mut left = Subscription::declare(session, keys.port(robot, port::CAMERA_LEFT), 4).await?;
    let mut right = Subscription::declare(session, keys.port(robot, port::CAMERA_RIGHT), 4).await?;
    let mut intents = Subscription::declare(session, keys.port(robot, port::INTENT), 64).await?;
    let mut plans = Subscription::declare(session, keys.port(robot, port::PLAN), 64).await?;
    let mut states = Subscription::declare(session, keys.port(robot, port::STATE), 64).await?;
    let mut paths = Subscription::declare(session, keys.port(robot, port::PATH), 64).await?;
    let scene = bus::query(session, &keys.scene_service(robot), &SceneRequest {}, wait)
        .await
        .map_err(|source| Error::Scene {
            robot: robot.to_owned(),
            source,
        })?;
    let mut seen = Seen {
        scene: Some(scene),
        method: Some(options.method),
        ..Seen::default()
    };
    let (mut l, mut r): (Option<CameraFrame>, Option<CameraFrame>) = (None, None);
    loop {
        // Frames of one pair share a sequence number.
        let pair = matches!((&l, &r), (Some(a), Some(b)) if a.seq == b.seq);
        // The cloud's plan is coloured by its prediction; during a pick the cloud publishes
        // one only when it changes, so the robot's path is not kept waiting for it.
        let ready = match seen.overlay(now_ns()) {
            None => true,
            Some((_, Some(PathShown::Robot))) => true,
            Some((_, Some(PathShown::Cloud))) => seen.intent.is_some(),
            Some((_, None)) => false,
        };
        if pair && ready {
            break;
        }
        let left_over = deadline.saturating_duration_since(Instant::now());
        if left_over.is_zero() {
            if !pair {
                return Err(Error::NoStereoPair {
                    robot: robot.to_owned(),
                    within: wait,
                });
            }
            break;
        }
        let now = Instant::now();
        tokio::select! {
            Some(d) = left.recv() => l = Some(d.msg),
            Some(d) = right.recv() => r = Some(d.msg),
            Some(d) = intents.recv() => seen.intent = Some((now, d.msg)),
            Some(d) = plans.recv() => seen.plan = Some((now, d.msg)),
            Some(d) = states.recv() => seen.state = Some(d.msg),
            Some(d) = paths.recv() => seen.path = Some((now, d.msg)),
            () = tokio::time::sleep(left_over) => {}
        }
    }
    let overlay = seen.overlay(now_ns());
    let style = MarkerStyle::default();
    let mut eyes = Vec::new();
    for &eye in &options.eyes {
        let frame = match eye {
            Eye::Left => &l,
            Eye::Right => &r,
        };
        if let Some(frame) = frame {
            let mut image = Image::decode(frame)?;
            if let Some((overlay, _)) = &overlay {
                markers::draw_path(&mut image, overlay, eye, &style);
            }
            eyes.push(image);
        }
    }
    Ok(Snapshot {
        image: Image::side_by_side(&eyes),
        markers: matches!(overlay, Some((_, Some(_)))),
    })
}
