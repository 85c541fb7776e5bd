//! The edge's view from a ROS 2 stereo camera: a fake one on its own Zenoh session publishes a
//! rectified JPEG pair and both `CameraInfo`s, as `stereo_image_proc` does, at 15 Hz. The
//! scene carries its calibration, the frames keep its capture stamps, images that cannot go
//! on are counted by why, and the console draws the markers over its frames.

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use atmas_edge::{Camera, Chain, PANDA_HAND, Ros2CameraConfig, SimCamera, View, World};
use atmas_operator::{InputConfig, StudyConfig};
use atmas_proto::bus::{self, Subscription};
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{
    CameraFrame, Encoding, Eye, Method, NodeHealth, NodeKind, Scene, SceneRequest, StereoCamera,
};
use atmas_ros2::msg::{CameraInfo, CompressedImage, Header, Time};
use atmas_ros2::qos::Qos;
use atmas_ros2::{Node, Publisher};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

use crate::harness::*;
use crate::markers::{MARKED, composited};

const ROBOT: &str = "panda-1";
const BASELINE_M: f64 = 0.07;

/// The fake camera's calibration: half the default camera's size with its field of view, where
/// the default camera is (so the shelf is in view), a wider baseline.
fn calibration() -> StereoCamera {
    let default = atmas_edge::default_camera();
    StereoCamera {
        width: default.width / 2,
        height: default.height / 2,
        fx: default.fx / 2.0,
        fy: default.fy / 2.0,
        cx: default.cx / 2.0,
        cy: default.cy / 2.0,
        baseline_m: BASELINE_M,
        pose: default.pose,
    }
}

/// Each eye's `CameraInfo` as a rectified pair's: `P` the rectified intrinsics, the right one
/// with Tx = −fx·baseline; `K` and `D` those of the raw lens, which a rectified image is past.
fn infos(c: &StereoCamera) -> [CameraInfo; 2] {
    [0.0, -c.fx * c.baseline_m].map(|tx| CameraInfo {
        width: c.width,
        height: c.height,
        distortion_model: "plumb_bob".into(),
        d: vec![-0.05, 0.01, 0.0, 0.0, 0.0],
        k: [
            c.fx + 2.0,
            0.0,
            c.cx + 1.0,
            0.0,
            c.fy + 2.0,
            c.cy - 1.0,
            0.0,
            0.0,
            1.0,
        ],
        r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: [
            c.fx, 0.0, c.cx, tx, 0.0, c.fy, c.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
        ..CameraInfo::default()
    })
}

/// A rendered view of the shelf with the arm mid-range, as JPEG, both eyes.
fn pair(c: &StereoCamera) -> [Vec<u8>; 2] {
    let world = World::shelf(ROBOT).with_camera(*c);
    let scene = world.scene();
    let panda = Chain::panda(PANDA_HAND).expect("the shipped Panda");
    let mut arm = Vec::new();
    panda
        .bodies(&panda.mid_range(), &mut arm)
        .expect("its bodies");
    let view = View {
        scene: &scene,
        arm: &arm,
        stamp_ns: 1,
    };
    SimCamera::new(*c, 80)
        .capture(&view)
        .expect("rendered")
        .map(|f| f.data)
}

struct Eyes {
    images: [Publisher<CompressedImage>; 2],
    infos: [Publisher<CameraInfo>; 2],
}

/// A stereo camera node: both eyes' images and calibrations on `stereo_image_proc`'s topics.
struct FakeStereo {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
    /// The capture stamps of the pairs sent.
    sent: Arc<Mutex<Vec<u64>>>,
    jpegs: [Vec<u8>; 2],
    eyes: Arc<Eyes>,
    _node: Node,
}

fn image(stamp_ns: u64, format: &str, data: Vec<u8>) -> CompressedImage {
    CompressedImage {
        header: Header {
            stamp: Time::from_ns(stamp_ns),
            frame_id: "stereo_optical".into(),
        },
        format: format.into(),
        data,
    }
}

impl FakeStereo {
    async fn start(context: &atmas_ros2::Context) -> Self {
        let node = Node::new(context, "fake_stereo").await.expect("a node");
        let topic = |eye, what| format!("/stereo/{eye}/{what}");
        let mut images = Vec::new();
        let mut calibrations = Vec::new();
        for eye in ["left", "right"] {
            images.push(
                node.publisher(
                    &topic(eye, "image_rect_color/compressed"),
                    Qos::sensor_data(),
                )
                .await
                .expect("a publisher"),
            );
            calibrations.push(
                node.publisher(&topic(eye, "camera_info"), Qos::sensor_data())
                    .await
                    .expect("a publisher"),
            );
        }
        let eyes = Arc::new(Eyes {
            images: images.try_into().expect("two"),
            infos: calibrations.try_into().expect("two"),
        });
        let jpegs = pair(&calibration());
        let stop = Arc::new(AtomicBool::new(false));
        let sent: Arc<Mutex<Vec<u64>>> = Arc::default();
        let thread = std::thread::spawn({
            let (stop, sent, eyes, jpegs) = (
                Arc::clone(&stop),
                Arc::clone(&sent),
                Arc::clone(&eyes),
                jpegs.clone(),
            );
            move || {
                let infos = infos(&calibration());
                while !stop.load(Ordering::SeqCst) {
                    let stamp = atmas_ros2::msg::unix_ns();
                    // Noted first: the edge may pass the pair on before this thread runs again.
                    sent.lock()
                        .unwrap_or_else(PoisonError::into_inner)
                        .push(stamp);
                    for (i, info) in infos.iter().enumerate() {
                        let info = CameraInfo {
                            header: image(stamp, "", vec![]).header,
                            ..info.clone()
                        };
                        eyes.infos[i].put(&info).expect("sent");
                        eyes.images[i]
                            .put(&image(stamp, "jpeg", jpegs[i].clone()))
                            .expect("sent");
                    }
                    std::thread::sleep(Duration::from_millis(66));
                }
            }
        });
        Self {
            stop,
            thread: Some(thread),
            sent,
            jpegs,
            eyes,
            _node: node,
        }
    }

    fn sent(&self) -> Vec<u64> {
        self.sent
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }
}

impl Drop for FakeStereo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn camera_config() -> atmas_edge::CameraConfig {
    atmas_edge::CameraConfig {
        enabled: true,
        ros2: Some(Ros2CameraConfig::at(calibration().pose)),
        ..atmas_edge::CameraConfig::default()
    }
}

/// The scene through the fake camera: its intrinsics and baseline, the config's pose.
fn assert_seen_through_it(scene: &Scene) {
    let (seen, want) = (scene.camera, calibration());
    assert!(
        (seen.baseline_m - BASELINE_M).abs() < 1e-12,
        "baseline {}",
        seen.baseline_m
    );
    assert_eq!(
        StereoCamera {
            baseline_m: BASELINE_M,
            ..seen
        },
        want
    );
}

async fn next_frame(frames: &mut Subscription<CameraFrame>) -> CameraFrame {
    tokio::time::timeout(PATIENCE, frames.recv())
        .await
        .expect("a frame in time")
        .expect("open")
        .msg
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ros2_stereo_camera_is_the_edge_s_view_and_its_calibration_the_scene_s() {
    let site = unique_site("ros2-camera");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let sessions = mesh(2).await;
    let ros = super::RosMachine::start().await;
    let (mut edge, _, _) = configs(&site, dir.path());
    edge.camera = camera_config();
    edge.ros2 = ros.machine.client();
    let observer = &sessions[1];
    let mut scenes = Subscription::declare(observer, keys.port(ROBOT, port::SCENE), 256)
        .await
        .expect("subscribe");
    let mut left = Subscription::declare(observer, keys.port(ROBOT, port::CAMERA_LEFT), 256)
        .await
        .expect("subscribe");
    let mut right = Subscription::declare(observer, keys.port(ROBOT, port::CAMERA_RIGHT), 256)
        .await
        .expect("subscribe");
    let mut health: Subscription<NodeHealth> =
        Subscription::declare(observer, keys.health_port(NodeKind::Edge, ROBOT), 256)
            .await
            .expect("subscribe");
    let edge = spawn(&sessions[0], |s, stop| atmas_edge::run(s, edge, stop));
    let camera = FakeStereo::start(&ros.node).await;

    // The first scene is the configured one; the camera's calibration makes the next.
    let scene = tokio::time::timeout(PATIENCE, async {
        loop {
            let s = scenes.recv().await.expect("open").msg;
            if s.camera.width == calibration().width {
                return s;
            }
        }
    })
    .await
    .expect("a scene through the ROS 2 camera");
    assert_seen_through_it(&scene);
    let asked: Scene = bus::query(
        observer,
        &keys.scene_service(ROBOT),
        &SceneRequest {},
        PATIENCE,
    )
    .await
    .expect("the scene");
    assert_seen_through_it(&asked);

    // The pairs as the camera took them: one number for both eyes, its stamps, its bytes.
    for _ in 0..3 {
        let l = next_frame(&mut left).await;
        let r = loop {
            let r = next_frame(&mut right).await;
            if r.seq >= l.seq {
                break r;
            }
        };
        assert_eq!(r.seq, l.seq, "the right eye of pair {}", l.seq);
        for (frame, jpeg) in [(&l, &camera.jpegs[0]), (&r, &camera.jpegs[1])] {
            assert_eq!(frame.encoding, Encoding::Jpeg);
            assert_eq!((frame.width, frame.height), (320, 240));
            assert_eq!(&frame.data, jpeg, "{:?} passed on as it came", frame.eye);
        }
        assert_eq!(l.stamp_ns, r.stamp_ns);
        assert!(
            camera.sent().contains(&l.stamp_ns),
            "{} is a capture stamp the camera sent",
            l.stamp_ns
        );
    }

    // What cannot go on is counted by why: another format, another size, a lone eye.
    let long_ago = atmas_ros2::msg::unix_ns() - 1_000_000_000;
    let [l_jpeg, _] = camera.jpegs.clone();
    let small = pair(&StereoCamera {
        width: 160,
        height: 120,
        ..calibration()
    });
    let eyes = &camera.eyes;
    eyes.images[0]
        .put(&image(long_ago, "png", l_jpeg.clone()))
        .expect("sent");
    eyes.images[0]
        .put(&image(long_ago, "jpeg", small[0].clone()))
        .expect("sent");
    eyes.images[0]
        .put(&image(long_ago, "jpeg", l_jpeg))
        .expect("sent");
    // Until the edge reports them counted, no frame made of them comes out.
    let counted = |r: &NodeHealth| {
        ["format", "size", "unpaired"]
            .iter()
            .all(|why| r.counter(&format!("camera.ros2.dropped.{why}")) > 0)
    };
    let report = tokio::time::timeout(PATIENCE, async {
        loop {
            tokio::select! {
                Some(r) = health.recv() => if counted(&r.msg) { return r.msg },
                Some(f) = left.recv() => {
                    assert_ne!(f.msg.stamp_ns, long_ago, "a bad or lone image went out");
                    assert_eq!((f.msg.width, f.msg.height), (320, 240));
                }
            }
        }
    })
    .await
    .expect("the bad images counted in the edge's health");
    assert!(report.counter("camera.pairs_published") >= 3);
    assert!(report.counter("camera.ros2.left_image.taken") >= 3);
    assert_eq!(report.counter("camera.ros2.infos_rejected"), 0);
    assert_eq!(report.counter("camera.ros2.dropped.stamp"), 0);
    drop(camera);
    edge.stop().await;
    ros.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_console_draws_the_markers_over_a_ros2_camera_s_frames() {
    let site = unique_site("ros2-camera-markers");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let ros = super::RosMachine::start().await;
    let (mut edge, cloud, mut operator) = configs(&site, dir.path());
    edge.camera = camera_config();
    edge.ros2 = ros.machine.client();
    let console = free_port();
    operator.console.listen = format!("127.0.0.1:{console}");
    let watch = atmas_operator::ConsoleToken::generate().expect("a token");
    operator.console.watch_token = Some(watch.clone());
    operator.input = InputConfig::Participant(StudyConfig {
        methods: vec![Method::Ftm],
        trials: Some(1),
        ..StudyConfig::default()
    });
    let observer = &s[3];
    let mut raw_left = Subscription::declare(observer, keys.port(ROBOT, port::CAMERA_LEFT), 256)
        .await
        .expect("subscribe");
    let mut raw_right = Subscription::declare(observer, keys.port(ROBOT, port::CAMERA_RIGHT), 256)
        .await
        .expect("subscribe");
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
    let camera = FakeStereo::start(&ros.node).await;
    let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));
    let (mut page, _) = eventually("the console accepting a page", || {
        let request = console_socket(console, watch.as_str());
        async move { tokio_tungstenite::connect_async(request).await.ok() }
    })
    .await;

    // Each eye's frame from the console beside the edge's raw one of the same number.
    let mut raw: HashMap<(Eye, u64), CameraFrame> = HashMap::new();
    let mut marked: HashMap<Eye, usize> = HashMap::new();
    let done = |m: &HashMap<Eye, usize>| m.len() == 2;
    tokio::time::timeout(PATIENCE * 3, async {
        while !done(&marked) {
            tokio::select! {
                Some(d) = raw_left.recv() => { raw.insert((Eye::Left, d.msg.seq), d.msg); }
                Some(d) = raw_right.recv() => { raw.insert((Eye::Right, d.msg.seq), d.msg); }
                Some(message) = page.next() => {
                    let _ = page.send(Message::Text(r#"{"type":"heartbeat"}"#.into())).await;
                    let Ok(Message::Binary(bytes)) = message else { continue };
                    let Some((eye, _, drawn)) = composited(&raw, &bytes) else { continue };
                    if drawn >= MARKED {
                        *marked.entry(eye).or_default() += 1;
                    }
                }
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("markers over the ROS 2 camera's frames in both eyes: {marked:?}"));
    drop(page);
    operator.stop().await;
    drop(camera);
    edge.stop().await;
    cloud.stop().await;
    ros.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_camera_nobody_publishes_is_said_on_the_console_in_a_real_browser() {
    use atmas_operator::ConsoleToken;

    let site = unique_site("ros2-camera-missing");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(2).await;
    let ros = super::RosMachine::start().await;
    let (mut edge, _, mut operator) = configs(&site, dir.path());
    edge.camera = camera_config();
    edge.ros2 = ros.machine.client();
    let console = free_port();
    operator.console.listen = format!("127.0.0.1:{console}");
    operator.input = InputConfig::None;
    let token = ConsoleToken::generate().expect("a token");
    operator.console.token = Some(token.clone());
    let edge = spawn(&s[0], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&s[1], |s, stop| atmas_operator::run(s, operator, stop));
    let browser = crate::webdriver::Browser::start().await;
    browser
        .goto(&format!(
            "http://127.0.0.1:{console}/?token={}",
            token.as_str()
        ))
        .await;
    // No camera runs on the robot's machine: the edge's graph says so, and the page shows it.
    let said = eventually("the missing camera on the page", || {
        let b = &browser;
        async move {
            let text = b.text("ros2").await;
            text.contains("robot /stereo/left/camera_info: nothing publishes it")
                .then_some(text)
        }
    })
    .await;
    assert!(
        said.contains("robot /stereo/right/image_rect_color/compressed: nothing publishes it"),
        "{said}"
    );
    browser.quit().await;
    operator.stop().await;
    edge.stop().await;
    ros.stop().await;
}
