//! The AR markers in the frames the console serves: none before any prediction, and in the
//! frames captured right after the first plan, in both eyes. Each frame the console sends is
//! compared with the edge's raw frame of the same eye and number.

use std::collections::HashMap;

use atmas_operator::markers::Image;
use atmas_operator::{InputConfig, StudyConfig};
use atmas_proto::bus::Subscription;
use atmas_proto::keys::{Keys, port};
use atmas_proto::msg::{CameraFrame, Encoding, Eye, Method};
use atmas_proto::time::now_ns;
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

use crate::harness::*;

/// A channel differing by more than this is drawn over, not JPEG noise from re-encoding.
const DRAWN: u8 = 90;
/// A marker disc covers at least ~30 pixels; five of them, far more than any noise.
pub(crate) const MARKED: usize = 60;

/// Pixels of `composited` that differ strongly from `raw`.
fn drawn_pixels(raw: &Image, composited: &Image) -> usize {
    raw.rgb
        .chunks_exact(3)
        .zip(composited.rgb.chunks_exact(3))
        .filter(|(a, b)| a.iter().zip(b.iter()).any(|(x, y)| x.abs_diff(*y) > DRAWN))
        .count()
}

/// A frame the console sent (`bytes`: the eye, the pair's number, the JPEG), with the edge's
/// raw frame it was drawn over and how many pixels were drawn; `None` for a frame whose raw one
/// was not seen.
pub(crate) fn composited<'a>(
    raw: &'a HashMap<(Eye, u64), CameraFrame>,
    bytes: &[u8],
) -> Option<(Eye, &'a CameraFrame, usize)> {
    let eye = if bytes[0] == 0 { Eye::Left } else { Eye::Right };
    let seq = u64::from_le_bytes(bytes[1..9].try_into().expect("a pair number"));
    let original = raw.get(&(eye, seq))?;
    let composited = CameraFrame {
        data: bytes[9..].to_vec(),
        encoding: Encoding::Jpeg,
        ..original.clone()
    };
    let drawn = drawn_pixels(
        &Image::decode(original).expect("the edge's frame decodes"),
        &Image::decode(&composited).expect("the console's frame decodes"),
    );
    Some((eye, original, drawn))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn markers_appear_in_both_eyes_with_the_first_plan() {
    let site = unique_site("markers");
    let keys = Keys::new(&site).expect("valid site");
    let dir = tempfile::tempdir().expect("temp dir");
    let s = mesh(4).await;
    let (mut edge, cloud, mut operator) = configs(&site, dir.path());
    edge.camera.enabled = true;
    let port = free_port();
    operator.console.listen = format!("127.0.0.1:{port}");
    let watch = atmas_operator::ConsoleToken::generate().expect("a token");
    operator.console.watch_token = Some(watch.clone());
    operator.input = InputConfig::Participant(StudyConfig {
        methods: vec![Method::Ftm],
        trials: Some(1),
        ..StudyConfig::default()
    });
    let observer = &s[3];
    let robot = "panda-1";
    let mut raw_left = Subscription::declare(observer, keys.port(robot, port::CAMERA_LEFT), 256)
        .await
        .expect("subscribe");
    let mut raw_right = Subscription::declare(observer, keys.port(robot, port::CAMERA_RIGHT), 256)
        .await
        .expect("subscribe");
    let mut plans = Subscription::declare(observer, keys.port(robot, port::PLAN), 256)
        .await
        .expect("subscribe");
    let cloud = spawn(&s[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&s[1], |s, stop| atmas_edge::run(s, edge, stop));
    // The operator starts last so that the console's first frames come before any plan.
    let mut first_raw = None;
    while first_raw.is_none() {
        first_raw = raw_left.recv().await;
    }
    let operator = spawn(&s[2], |s, stop| atmas_operator::run(s, operator, stop));
    let (mut page, _) = eventually("the console accepting a page", || {
        let request = console_socket(port, watch.as_str());
        async move { tokio_tungstenite::connect_async(request).await.ok() }
    })
    .await;

    let mut raw: HashMap<(Eye, u64), CameraFrame> = HashMap::new();
    let mut first_plan_ns: Option<u64> = None;
    let mut unmarked_before_plan = 0usize;
    // Per eye, frames captured after the first plan arrived, and whether each was marked.
    let mut after: HashMap<Eye, Vec<bool>> = HashMap::new();
    let done = |after: &HashMap<Eye, Vec<bool>>| {
        [Eye::Left, Eye::Right]
            .iter()
            .all(|e| after.get(e).is_some_and(|v| v.len() >= 2))
    };
    tokio::time::timeout(PATIENCE * 3, async {
        while !done(&after) {
            tokio::select! {
                // A plan and a frame drawn from it can be ready together: the plan first.
                biased;
                Some(_) = plans.recv() => { first_plan_ns.get_or_insert_with(now_ns); }
                Some(d) = raw_left.recv() => { raw.insert((Eye::Left, d.msg.seq), d.msg); }
                Some(d) = raw_right.recv() => { raw.insert((Eye::Right, d.msg.seq), d.msg); }
                Some(message) = page.next() => {
                    // Decoding both frames takes a debug build a while, and the console closes
                    // a page it hears nothing from for a second: this one says it is alive.
                    let _ = page.send(Message::Text(r#"{"type":"heartbeat"}"#.into())).await;
                    let Ok(Message::Binary(bytes)) = message else { continue };
                    let Some((eye, original, drawn)) = composited(&raw, &bytes) else { continue };
                    match first_plan_ns {
                        None => {
                            assert!(drawn < MARKED, "{drawn} pixels drawn before any plan");
                            unmarked_before_plan += 1;
                        }
                        Some(t0) if original.stamp_ns > t0 => {
                            after.entry(eye).or_default().push(drawn >= MARKED);
                        }
                        Some(_) => {}
                    }
                }
            }
        }
    })
    .await
    .expect("frames from before and after the first plan");
    assert!(
        unmarked_before_plan > 0,
        "frames were seen before the first plan"
    );
    for eye in [Eye::Left, Eye::Right] {
        let marks = &after[&eye];
        // The frame captured just after the plan may have been composited a moment before the
        // console heard of it; the next one, a frame period later, may not.
        assert!(
            marks[1],
            "{eye:?}: the second frame captured after the first plan shows the markers: {marks:?}"
        );
    }
    drop(page);
    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;
}
