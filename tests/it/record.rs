//! Recording to MCAP (`atmas record`, `atmas up --record`) and the Foxglove live view
//! (`--foxglove`): the file read back with the `mcap` crate, the live view with a WebSocket
//! client, and both opened by `tests/foxglove/check.mjs` with the JavaScript libraries the
//! Foxglove app itself reads them with (`npm ci --prefix tests/foxglove` installs them).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use atmas_proto::bus::{self, ZenohSettings};
use atmas_proto::keys::{Keys, Topic};
use atmas_proto::msg::{CameraFrame, Encoding, Eye, IntentUpdate, RobotState};
use atmas_proto::wire;
use foxglove::Decode;
use futures_util::StreamExt;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::tungstenite::http::HeaderValue;

use crate::harness::*;

/// How long a recording may take to see everything a test looks for: camera frames come at a
/// debug build's pace.
const RECORD_PATIENCE: Duration = Duration::from_secs(90);

/// One message read back from an MCAP file.
struct Recorded {
    topic: String,
    schema: String,
    schema_encoding: String,
    encoding: String,
    publish_time: u64,
    data: Vec<u8>,
}

fn read_mcap(path: &Path) -> Vec<Recorded> {
    let bytes = std::fs::read(path).expect("read the recording");
    // A file that was finished has its summary section.
    let summary = mcap::Summary::read(&bytes)
        .expect("a valid MCAP file")
        .expect("a finished MCAP file has a summary");
    assert!(!summary.channels.is_empty());
    mcap::MessageStream::new(&bytes)
        .expect("a valid MCAP file")
        .map(|m| {
            let m = m.expect("a valid message record");
            let schema = m.channel.schema.as_ref();
            Recorded {
                topic: m.channel.topic.clone(),
                schema: schema.map(|s| s.name.clone()).unwrap_or_default(),
                schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
                encoding: m.channel.message_encoding.clone(),
                publish_time: m.publish_time,
                data: m.data.into_owned(),
            }
        })
        .collect()
}

/// Runs `tests/foxglove/check.mjs` with `args` and returns its JSON summary; panics with its
/// reason when a check fails.
async fn foxglove_check(args: Vec<String>) -> serde_json::Value {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove");
    let install = "run `npm ci --prefix tests/foxglove` (needs Node 20 and npm)";
    assert!(
        dir.join("node_modules").is_dir(),
        "tests/foxglove/node_modules is missing: {install}"
    );
    let script = dir.join("check.mjs");
    let output = tokio::task::spawn_blocking({
        let args = args.clone();
        move || Command::new("node").arg(script).args(args).output()
    })
    .await
    .expect("the checker's thread")
    .unwrap_or_else(|e| panic!("cannot run `node` ({e}): install Node 20, then {install}"));
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        output.status.success(),
        "check.mjs {args:?} failed ({}):\n{stderr}\n{stdout}\n(if a package is missing, {install})",
        output.status
    );
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("check.mjs printed no JSON summary ({e}):\n{stdout}\n{stderr}"))
}

/// What a Foxglove client needs from any recording or live view of the default system: both
/// eyes' images with their calibrations, the tool's frame, and scene updates.
fn assert_foxglove_view(summary: &serde_json::Value) {
    let count = |schema: &str| summary["schemas"][schema].as_u64().unwrap_or(0);
    for schema in [
        "foxglove.CompressedImage",
        "foxglove.CameraCalibration",
        "foxglove.FrameTransform",
        "foxglove.SceneUpdate",
    ] {
        assert!(count(schema) > 0, "no {schema} decoded: {summary:#}");
    }
    for eye in ["left", "right"] {
        let image = &summary["images"][format!("/panda-1/camera/{eye}")];
        assert!(
            image["frames"].as_u64() > Some(0),
            "no {eye} image: {summary:#}"
        );
        assert_eq!(image["frame_id"], format!("panda-1/camera_{eye}"));
        assert!(image["width"].as_u64() > Some(0) && image["height"].as_u64() > Some(0));
        // The 3-D panel projects each image through the calibration beside it: the default
        // camera's, at the image's size, in the image's frame.
        let calibration = &summary["calibrations"][format!("/panda-1/camera/{eye}/calibration")];
        let camera = atmas_proto::layout::default_camera();
        assert!(
            calibration["messages"].as_u64() > Some(0),
            "no {eye} calibration: {summary:#}"
        );
        assert_eq!(calibration["frame_id"], image["frame_id"]);
        assert_eq!(
            (&calibration["width"], &calibration["height"]),
            (&image["width"], &image["height"])
        );
        assert_eq!(calibration["fx"].as_f64(), Some(camera.fx));
        assert_eq!(calibration["cy"].as_f64(), Some(camera.cy));
        let tx = calibration["tx"].as_f64().expect("P's Tx");
        let expected = if eye == "right" {
            -camera.fx * camera.baseline_m
        } else {
            0.0
        };
        assert!((tx - expected).abs() < 1e-9, "{eye} Tx {tx}");
    }
    if let Some(astray) = summary.get("uncalibrated") {
        assert_eq!(astray, &serde_json::json!([]), "{summary:#}");
    }
    assert_eq!(
        summary["frames"]["panda-1/tool"], "panda-1/base",
        "{summary:#}"
    );
}

fn on<'a>(messages: &'a [Recorded], topic: &str) -> Vec<&'a Recorded> {
    messages.iter().filter(|m| m.topic == topic).collect()
}

/// The counts in one `atmas record` progress line, once all of `wanted` are at least their
/// number.
fn counts_reach(line: &str, wanted: &[(&str, u64)]) -> Option<()> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    let recorded = v.get("recorded")?;
    wanted
        .iter()
        .all(|(k, n)| recorded.get(k).and_then(serde_json::Value::as_u64) >= Some(*n))
        .then_some(())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn atmas_record_writes_raw_and_foxglove_channels() {
    let site = unique_site("record");
    let keys = Keys::new(&site).expect("valid site");
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let ports: Vec<u16> = (0..3).map(|_| free_port()).collect();
    let mut sessions = Vec::new();
    for (i, &port) in ports.iter().enumerate() {
        let settings = ZenohSettings::peer(
            vec![endpoint(port)],
            ports[..i].iter().map(|&p| endpoint(p)).collect(),
        );
        sessions.push(bus::open(&settings).await.expect("open a session"));
    }
    let (mut edge, cloud, mut operator) = configs(&site, dir);
    edge.camera.enabled = true;
    operator.console.enabled = false;
    let cloud = spawn(&sessions[0], |s, stop| atmas_cloud::run(s, cloud, stop));
    let edge = spawn(&sessions[1], |s, stop| atmas_edge::run(s, edge, stop));
    let operator = spawn(&sessions[2], |s, stop| {
        atmas_operator::run(s, operator, stop)
    });

    let connect: Vec<String> = ports
        .iter()
        .map(|&p| format!("{:?}", endpoint(p)))
        .collect();
    let config = dir.join("record.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh]\nlisten = [{:?}]\nconnect = [{}]\n[operator]\nsite = {site:?}\n",
            endpoint(free_port()),
            connect.join(", ")
        ),
    )
    .expect("write config");
    let out = dir.join("run.mcap");
    let out_arg = out.to_string_lossy().into_owned();
    let config_arg = config.to_string_lossy().into_owned();
    let mut recorder = start(
        &["record", "--out", &out_arg, "--config", &config_arg],
        "info,zenoh=warn",
        dir.join("record.log"),
    );
    recorder
        .until(
            "states, intents, the scene and both eyes' frames recorded",
            RECORD_PATIENCE,
            |line| {
                counts_reach(
                    line,
                    &[("state", 10), ("intent", 3), ("scene", 1), ("camera", 4)],
                )
            },
        )
        .await;
    recorder.interrupt(PATIENCE);
    operator.stop().await;
    edge.stop().await;
    cloud.stop().await;

    let messages = read_mcap(&out);
    let topics: BTreeMap<&str, (&str, &str)> = messages
        .iter()
        .map(|m| (m.topic.as_str(), (m.schema.as_str(), m.encoding.as_str())))
        .collect();

    // Raw channels: the wire bytes as they were, under the zenoh key.
    let state_key = keys.robot("panda-1", Topic::State);
    let states = on(&messages, &state_key);
    assert!(!states.is_empty(), "no raw state channel in {topics:?}");
    for m in &states {
        assert_eq!(m.encoding, "atmas-postcard");
        assert_eq!(
            m.schema,
            format!("atmas.wire.v{}.RobotState", wire::WIRE_VERSION)
        );
        let s: RobotState = wire::decode(&m.data).expect("a raw state decodes");
        assert_eq!(
            m.publish_time, s.stamp_ns,
            "publish time is the state's stamp"
        );
    }
    let intents = on(&messages, &keys.robot("panda-1", Topic::Intent));
    assert!(!intents.is_empty(), "no raw intent channel in {topics:?}");
    for m in &intents {
        wire::decode::<IntentUpdate>(&m.data).expect("a raw intent decodes");
    }
    let frames = on(&messages, &keys.robot("panda-1", Topic::CameraLeft));
    assert!(!frames.is_empty(), "no raw camera channel in {topics:?}");
    for m in &frames {
        let f: CameraFrame = wire::decode(&m.data).expect("a raw frame decodes");
        assert_eq!((f.eye, f.encoding), (Eye::Left, Encoding::Jpeg));
        assert_eq!(m.publish_time, f.stamp_ns);
    }

    // Foxglove channels.
    for eye in ["left", "right"] {
        let images = on(&messages, &format!("/panda-1/camera/{eye}"));
        assert!(!images.is_empty(), "no {eye} image channel in {topics:?}");
        for m in images {
            assert_eq!(
                (m.schema.as_str(), m.encoding.as_str()),
                ("foxglove.CompressedImage", "protobuf")
            );
            let image =
                foxglove::messages::CompressedImage::decode(&m.data[..]).expect("an image decodes");
            assert_eq!(image.format, "jpeg");
            assert_eq!(image.frame_id, format!("panda-1/camera_{eye}"));
            assert!(image.data.starts_with(&[0xFF, 0xD8]), "JPEG bytes");
        }
    }
    let tf = on(&messages, "/tf");
    assert!(
        tf.iter().any(|m| m.schema == "foxglove.FrameTransform"),
        "no transforms in {topics:?}"
    );
    let tool = tf
        .iter()
        .filter_map(|m| foxglove::messages::FrameTransform::decode(&m.data[..]).ok())
        .find(|t| t.child_frame_id == "panda-1/tool")
        .expect("a base → tool transform");
    assert_eq!(tool.parent_frame_id, "panda-1/base");
    let scene = on(&messages, "/panda-1/scene");
    assert!(
        scene.iter().any(|m| m.schema == "foxglove.SceneUpdate"),
        "no scene in {topics:?}"
    );
    let update = foxglove::messages::SceneUpdate::decode(&scene[0].data[..])
        .expect("a scene update decodes");
    let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
    assert_eq!(ids, ["shelf", "items", "bin"]);
    assert!(
        on(&messages, "/panda-1/markers")
            .iter()
            .any(|m| m.schema == "foxglove.SceneUpdate")
    );
    let probabilities = on(&messages, "/panda-1/intent");
    assert!(!probabilities.is_empty(), "no intent JSON in {topics:?}");
    for m in probabilities {
        assert_eq!(
            (m.schema_encoding.as_str(), m.encoding.as_str()),
            ("jsonschema", "json")
        );
        let v: serde_json::Value = serde_json::from_slice(&m.data).expect("JSON");
        let sum: f64 = v["beliefs"]
            .as_array()
            .expect("beliefs")
            .iter()
            .filter_map(|b| b["probability"].as_f64())
            .sum();
        assert!((sum - 1.0).abs() < 1e-6, "probabilities sum to {sum}");
        let by_goal = v["probability"].as_object().expect("probability by goal");
        assert!(!by_goal.is_empty());
    }

    let summary = foxglove_check(vec!["file".into(), out_arg.clone()]).await;
    assert_foxglove_view(&summary);
    assert!(summary["schemas"]["atmas.IntentUpdate"].as_u64() > Some(0));
    assert!(summary["raw"]["channels"].as_u64() > Some(0), "{summary:#}");
    // The app and this test read the same file: they agree on what is in it.
    for eye in ["left", "right"] {
        let topic = format!("/panda-1/camera/{eye}");
        assert_eq!(
            summary["images"][&topic]["frames"].as_u64(),
            Some(on(&messages, &topic).len() as u64)
        );
    }
    assert_eq!(summary["messages"].as_u64(), Some(messages.len() as u64));
    assert_eq!(
        summary["frames"]["panda-1/camera_left"], "panda-1/base",
        "the cameras are placed: {summary:#}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn up_serves_foxglove_live_and_finishes_its_recording_on_sigint() {
    let site = unique_site("foxglove");
    let tmp = tempfile::tempdir().expect("temp dir");
    let dir = tmp.path();
    let config = dir.join("up.toml");
    std::fs::write(
        &config,
        format!(
            "[zenoh]\nlisten = [{:?}]\nconnect = []\n\
             [edge]\nsite = {site:?}\n\
             [cloud]\nsite = {site:?}\nstore = {:?}\n\
             [operator]\nsite = {site:?}\n[operator.console]\nlisten = \"127.0.0.1:0\"\n",
            endpoint(free_port()),
            dir.join("cloud.redb"),
        ),
    )
    .expect("write config");
    let out = dir.join("up.mcap");
    let (out_arg, config_arg) = (
        out.to_string_lossy().into_owned(),
        config.to_string_lossy().into_owned(),
    );
    let mut up = start(
        &[
            "up",
            "--config",
            &config_arg,
            "--record",
            &out_arg,
            "--foxglove",
            "0",
            "--foxglove-origin",
            "https://lichtblick.example:8443",
        ],
        "info,zenoh=warn",
        dir.join("up.log"),
    );
    let url = up
        .until("the live view's address", PATIENCE, |line| {
            line.strip_prefix("foxglove live view: ").map(str::to_owned)
        })
        .await;
    let request = |origin: Option<&'static str>| {
        let mut request = url.as_str().into_client_request().expect("a WebSocket URL");
        let headers = request.headers_mut();
        headers.insert(
            "Sec-WebSocket-Protocol",
            HeaderValue::from_static("foxglove.sdk.v1"),
        );
        if let Some(origin) = origin {
            headers.insert("Origin", HeaderValue::from_static(origin));
        }
        request
    };
    // Any web page the machine's browser shows could open a loopback socket: only Foxglove's
    // app may, and clients that are not browsers (no origin).
    match tokio_tungstenite::connect_async(request(Some("https://evil.example"))).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(refused)) => {
            assert_eq!(refused.status(), 403);
        }
        other => panic!("a page from another origin opened the live view: {other:?}"),
    }
    let (mut app, _) = tokio_tungstenite::connect_async(request(Some("https://app.foxglove.dev")))
        .await
        .expect("Foxglove's app opens the live view");
    app.close(None).await.expect("closed");
    let (mut extra, _) =
        tokio_tungstenite::connect_async(request(Some("https://lichtblick.example:8443")))
            .await
            .expect("the origin let in with --foxglove-origin opens the live view");
    extra.close(None).await.expect("closed");
    let (mut ws, response) = tokio_tungstenite::connect_async(request(None))
        .await
        .expect("connect to the live view");
    assert_eq!(
        response
            .headers()
            .get("Sec-WebSocket-Protocol")
            .and_then(|v| v.to_str().ok()),
        Some("foxglove.sdk.v1")
    );

    let wanted = [
        ("/panda-1/camera/left", "foxglove.CompressedImage"),
        ("/tf", "foxglove.FrameTransform"),
        ("/panda-1/scene", "foxglove.SceneUpdate"),
        ("/panda-1/intent", "atmas.IntentUpdate"),
    ];
    let mut server_info = false;
    let mut advertised: HashMap<String, String> = HashMap::new();
    tokio::time::timeout(RECORD_PATIENCE, async {
        while !(server_info
            && wanted
                .iter()
                .all(|(t, s)| advertised.get(*t).map(String::as_str) == Some(*s)))
        {
            let msg = ws
                .next()
                .await
                .expect("the server keeps the connection")
                .expect("a WebSocket message");
            let Ok(text) = msg.to_text() else { continue };
            let Ok(v) = serde_json::from_str::<serde_json::Value>(text) else {
                continue;
            };
            match v["op"].as_str() {
                Some("serverInfo") => {
                    assert!(advertised.is_empty(), "serverInfo comes first");
                    server_info = true;
                }
                Some("advertise") => {
                    for c in v["channels"].as_array().expect("channels") {
                        if let (Some(t), Some(s)) = (c["topic"].as_str(), c["schemaName"].as_str())
                        {
                            advertised.insert(t.to_owned(), s.to_owned());
                        }
                    }
                }
                _ => {}
            }
        }
    })
    .await
    .unwrap_or_else(|_| panic!("advertised only {advertised:?}: {}", up.log()));
    // Only the Foxglove channels are live; the raw ones are for the file.
    assert!(
        advertised.keys().all(|t| t.starts_with('/')),
        "{advertised:?}"
    );
    drop(ws);

    // Foxglove's own client, offered what the app offers, until both eyes and the markers came.
    let live = foxglove_check(vec![
        "live".into(),
        url.clone(),
        RECORD_PATIENCE.as_secs().to_string(),
        "--until".into(),
        "/panda-1/camera/left,/panda-1/camera/right,/panda-1/camera/left/calibration,\
         /panda-1/camera/right/calibration,/panda-1/markers,/tf"
            .into(),
    ])
    .await;
    assert_eq!(live["subprotocol"], "foxglove.sdk.v1", "{live:#}");
    assert_foxglove_view(&live);

    up.interrupt(PATIENCE);
    let summary = foxglove_check(vec!["file".into(), out_arg.clone()]).await;
    assert_foxglove_view(&summary);
    let messages = read_mcap(&out);
    for (topic, schema) in wanted {
        assert!(
            messages
                .iter()
                .any(|m| m.topic == topic && m.schema == schema),
            "{topic} ({schema}) is in the file"
        );
    }
    let keys = Keys::new(&site).expect("valid site");
    assert!(
        messages
            .iter()
            .any(|m| m.topic == keys.robot("panda-1", Topic::State))
    );
}
