//! Wire messages into Foxglove's well-known schemas: the tool's transform and markers from a
//! state, images from JPEG frames with each eye's calibration, the shelf and the camera frames
//! from a scene, the planned line from a plan, and JSON for the goal probabilities and trial
//! results.

use std::collections::HashMap;

use atmas_proto::msg::{
    AutonomyRequest, CameraFrame, Encoding, Eye, IntentUpdate, NodeHealth, Plan, RobotState, Scene,
    StereoCamera, TeleopCommand, TrialResult,
};
use atmas_proto::wire::{self, Message, WIRE_VERSION};
use foxglove::messages as fg;
use foxglove::{Encode, Schema};

use crate::recorder::{Raw, RecordStats, bump};

/// The tool and plan markers are redrawn at most this often: the state comes at the control
/// rate, far faster than a viewer draws.
const MARKER_PERIOD_NS: u64 = 1_000_000_000 / 30;

/// One translated message.
#[derive(Debug)]
pub(crate) struct Out {
    pub(crate) topic: String,
    pub(crate) schema: Schema,
    pub(crate) encoding: String,
    pub(crate) data: Vec<u8>,
    pub(crate) publish_ns: u64,
}

fn protobuf<T: Encode>(topic: String, msg: &T, publish_ns: u64) -> Option<Out> {
    let mut data = Vec::with_capacity(msg.encoded_len().unwrap_or(256));
    msg.encode(&mut data).ok()?;
    Some(Out {
        topic,
        schema: T::get_schema()?,
        encoding: T::get_message_encoding(),
        data,
        publish_ns,
    })
}

fn json(topic: String, schema: Schema, value: &serde_json::Value, publish_ns: u64) -> Option<Out> {
    Some(Out {
        topic,
        schema,
        encoding: "json".into(),
        data: serde_json::to_vec(value).ok()?,
        publish_ns,
    })
}

/// What one sample became.
#[derive(Debug, Default)]
pub(crate) struct Converted {
    /// The message's own time, where it carries one.
    pub(crate) stamp_ns: Option<u64>,
    pub(crate) out: Vec<Out>,
}

/// The state the translation keeps per robot: the latest plan, when markers were last drawn,
/// the camera of the latest scene.
#[derive(Debug, Default)]
pub(crate) struct Translate {
    plans: HashMap<String, Plan>,
    markers_ns: HashMap<String, u64>,
    cameras: HashMap<String, StereoCamera>,
}

impl Translate {
    pub(crate) fn convert(&mut self, raw: &Raw, stats: &RecordStats) -> Converted {
        let [version, kind, ..] = raw.bytes[..] else {
            bump(&stats.malformed);
            return Converted::default();
        };
        if version != WIRE_VERSION {
            bump(&stats.malformed);
            return Converted::default();
        }
        let bytes = &raw.bytes[..];
        let result = match kind {
            RobotState::KIND => decode(bytes).map(|m| {
                bump(&stats.state);
                self.state(&m)
            }),
            CameraFrame::KIND => decode::<CameraFrame>(bytes).map(|m| {
                bump(&stats.camera);
                camera(&m, self.cameras.get(&m.robot))
            }),
            IntentUpdate::KIND => decode(bytes).map(|m| {
                bump(&stats.intent);
                intent(&m, raw.log_ns)
            }),
            Scene::KIND => decode::<Scene>(bytes).map(|m| {
                bump(&stats.scene);
                self.cameras.insert(m.robot.clone(), m.camera);
                scene(&m, raw.log_ns)
            }),
            Plan::KIND => decode(bytes).map(|m| {
                bump(&stats.plan);
                self.plan(m, raw.log_ns)
            }),
            TrialResult::KIND => decode(bytes).map(|m| {
                bump(&stats.trial);
                trial(&m, raw.log_ns)
            }),
            TeleopCommand::KIND => decode::<TeleopCommand>(bytes).map(|m| stamped(m.stamp_ns)),
            AutonomyRequest::KIND => decode::<AutonomyRequest>(bytes).map(|m| stamped(m.stamp_ns)),
            NodeHealth::KIND => decode::<NodeHealth>(bytes).map(|m| stamped(m.stamp_ns)),
            _ => Ok(Converted::default()),
        };
        result.unwrap_or_else(|e| {
            tracing::debug!("recorder: {}: {e}", raw.key);
            bump(&stats.malformed);
            Converted::default()
        })
    }

    fn state(&mut self, s: &RobotState) -> Converted {
        let mut out = Vec::new();
        let tf = fg::FrameTransform {
            timestamp: Some(timestamp(s.stamp_ns)),
            parent_frame_id: base_frame(&s.robot),
            child_frame_id: format!("{}/tool", s.robot),
            translation: Some(vector(s.ee.position)),
            rotation: Some(quaternion(s.ee.orientation)),
        };
        out.extend(protobuf("/tf".into(), &tf, s.stamp_ns));
        let last = self.markers_ns.entry(s.robot.clone()).or_insert(0);
        if s.stamp_ns.saturating_sub(*last) >= MARKER_PERIOD_NS {
            *last = s.stamp_ns;
            let mut entities = vec![entity(&s.robot, "tool", s.stamp_ns, |e| {
                e.spheres.push(fg::SpherePrimitive {
                    pose: Some(pose_at(s.ee.position)),
                    size: Some(vector([0.04; 3])),
                    color: Some(color(0.95, 0.6, 0.1, 0.9)),
                });
            })];
            if let Some(plan) = self.plans.get(&s.robot) {
                entities.push(plan_entity(plan, s.stamp_ns));
            }
            let update = fg::SceneUpdate {
                deletions: vec![],
                entities,
            };
            out.extend(protobuf(markers_topic(&s.robot), &update, s.stamp_ns));
        }
        Converted {
            stamp_ns: Some(s.stamp_ns),
            out,
        }
    }

    fn plan(&mut self, plan: Plan, log_ns: u64) -> Converted {
        let update = fg::SceneUpdate {
            deletions: vec![],
            entities: vec![plan_entity(&plan, log_ns)],
        };
        let out = protobuf(markers_topic(&plan.robot), &update, log_ns);
        self.plans.insert(plan.robot.clone(), plan);
        Converted {
            stamp_ns: None,
            out: out.into_iter().collect(),
        }
    }
}

fn decode<M: Message>(bytes: &[u8]) -> Result<M, atmas_proto::Error> {
    wire::decode(bytes)
}

fn stamped(stamp_ns: u64) -> Converted {
    Converted {
        stamp_ns: Some(stamp_ns),
        out: vec![],
    }
}

/// A JPEG frame as a Foxglove image, and beside it the eye's calibration when the robot's
/// scene gave one of the frame's size: every image carries its own, as a ROS camera sends a
/// `camera_info` with each frame, so a 3-D panel can project any frame it seeks to.
fn camera(f: &CameraFrame, calibrated: Option<&StereoCamera>) -> Converted {
    let eye = match f.eye {
        Eye::Left => "left",
        Eye::Right => "right",
    };
    let topic = format!("/{}/camera/{eye}", f.robot);
    let frame_id = format!("{}/camera_{eye}", f.robot);
    // Foxglove shows compressed images only; raw RGB frames stay on the raw channel.
    if f.encoding != Encoding::Jpeg {
        return stamped(f.stamp_ns);
    }
    let mut out: Vec<Out> = protobuf(
        topic.clone(),
        &fg::CompressedImage {
            timestamp: Some(timestamp(f.stamp_ns)),
            frame_id: frame_id.clone(),
            data: f.data.clone().into(),
            format: "jpeg".into(),
        },
        f.stamp_ns,
    )
    .into_iter()
    .collect();
    if let Some(cam) = calibrated.filter(|c| (c.width, c.height) == (f.width, f.height)) {
        out.extend(protobuf(
            format!("{topic}/calibration"),
            &calibration(cam, f.eye, f.stamp_ns, frame_id),
            f.stamp_ns,
        ));
    }
    Converted {
        stamp_ns: Some(f.stamp_ns),
        out,
    }
}

/// `eye`'s calibration in its own optical frame. The images are rectified pinhole images
/// (what the markers are drawn through), so there is no distortion and no rectifying
/// rotation. The right eye's `P` has Tx = −fx·baseline, the stereo convention of ROS and of
/// the schema; Foxglove ignores it and places each eye by its frame, which `/tf` gives.
fn calibration(
    cam: &StereoCamera,
    eye: Eye,
    stamp_ns: u64,
    frame_id: String,
) -> fg::CameraCalibration {
    let tx = match eye {
        Eye::Left => 0.0,
        Eye::Right => -cam.fx * cam.baseline_m,
    };
    fg::CameraCalibration {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id,
        width: cam.width,
        height: cam.height,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: vec![cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0],
        r: vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        p: vec![
            cam.fx, 0.0, cam.cx, tx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 0.0, 1.0, 0.0,
        ],
    }
}

fn scene(s: &Scene, log_ns: u64) -> Converted {
    let cube = |center: [f64; 3], size: [f64; 3], c: fg::Color| fg::CubePrimitive {
        pose: Some(pose_at(center)),
        size: Some(vector(size)),
        color: Some(c),
    };
    let twice = |h: [f64; 3]| h.map(|x| 2.0 * x);
    let shelf = entity(&s.robot, "shelf", log_ns, |e| {
        e.cubes.extend(
            s.shelf
                .iter()
                .map(|c| cube(c.center, twice(c.half_extents), color(0.55, 0.4, 0.25, 1.0))),
        );
    });
    let items = entity(&s.robot, "items", log_ns, |e| {
        for g in &s.goals {
            e.cubes.push(fg::CubePrimitive {
                pose: Some(pose(g.pose.position, g.pose.orientation)),
                size: Some(vector(g.size)),
                color: Some(color(0.2, 0.5, 0.9, 1.0)),
            });
            e.texts.push(fg::TextPrimitive {
                pose: Some(pose_at([
                    g.pose.position[0],
                    g.pose.position[1],
                    g.pose.position[2] + g.size[2] * 0.5 + 0.03,
                ])),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(color(1.0, 1.0, 1.0, 1.0)),
                text: format!("{} {}", g.id, g.name),
            });
        }
    });
    let bin = entity(&s.robot, "bin", log_ns, |e| {
        e.cubes.push(cube(
            s.bin.center,
            twice(s.bin.half_extents),
            color(0.3, 0.3, 0.3, 0.6),
        ));
    });
    let mut out: Vec<Out> = protobuf(
        format!("/{}/scene", s.robot),
        &fg::SceneUpdate {
            deletions: vec![],
            entities: vec![shelf, items, bin],
        },
        log_ns,
    )
    .into_iter()
    .collect();
    // The cameras' frames, so a 3D panel can place the images.
    let cam = &s.camera;
    let left = fg::FrameTransform {
        timestamp: Some(timestamp(log_ns)),
        parent_frame_id: base_frame(&s.robot),
        child_frame_id: format!("{}/camera_left", s.robot),
        translation: Some(vector(cam.pose.position)),
        rotation: Some(quaternion(cam.pose.orientation)),
    };
    let right = fg::FrameTransform {
        timestamp: Some(timestamp(log_ns)),
        parent_frame_id: format!("{}/camera_left", s.robot),
        child_frame_id: format!("{}/camera_right", s.robot),
        translation: Some(vector([cam.baseline_m, 0.0, 0.0])),
        rotation: Some(quaternion([0.0, 0.0, 0.0, 1.0])),
    };
    out.extend(protobuf("/tf".into(), &left, log_ns));
    out.extend(protobuf("/tf".into(), &right, log_ns));
    Converted {
        stamp_ns: None,
        out,
    }
}

fn plan_entity(plan: &Plan, stamp_ns: u64) -> fg::SceneEntity {
    entity(&plan.robot, "plan", stamp_ns, |e| {
        e.lines.push(fg::LinePrimitive {
            r#type: fg::line_primitive::Type::LineStrip as i32,
            pose: Some(pose_at([0.0; 3])),
            thickness: 4.0,
            scale_invariant: true,
            points: (0..=16)
                .map(|i| point(plan.segment.position_at_phase(f64::from(i) / 16.0)))
                .collect(),
            color: Some(color(0.1, 0.9, 0.3, 1.0)),
            colors: vec![],
            indices: vec![],
        });
    })
}

fn intent(i: &IntentUpdate, log_ns: u64) -> Converted {
    let probability: serde_json::Map<String, serde_json::Value> = i
        .beliefs
        .iter()
        .map(|b| (format!("goal_{}", b.goal), b.probability.into()))
        .collect();
    let mut value = serde_json::json!({
        "robot": i.robot,
        "seq": i.seq,
        "state_seq": i.state_seq,
        "state_stamp_ns": i.state_stamp_ns,
        "library_version": i.library_version,
        "predicted": i.predicted,
        "confidence": i.confidence,
        "probability": probability,
        "beliefs": i.beliefs.iter().map(|b| serde_json::json!({
            "goal": b.goal, "probability": b.probability, "cost": b.cost,
        })).collect::<Vec<_>>(),
    });
    drop_nulls(&mut value);
    let out = json(
        format!("/{}/intent", i.robot),
        json_schema("atmas.IntentUpdate", INTENT_SCHEMA),
        &value,
        log_ns,
    );
    Converted {
        stamp_ns: None,
        out: out.into_iter().collect(),
    }
}

fn trial(t: &TrialResult, log_ns: u64) -> Converted {
    let out = serde_json::to_value(t).ok().and_then(|mut value| {
        drop_nulls(&mut value);
        json(
            "/trials".into(),
            json_schema("atmas.TrialResult", TRIAL_SCHEMA),
            &value,
            log_ns,
        )
    });
    Converted {
        stamp_ns: None,
        out: out.into_iter().collect(),
    }
}

/// Foxglove reads a JSON schema into the fields its panels offer, and refuses the whole channel
/// at a type it does not know, such as `"null"` or a list of types: a field with no value is left
/// out instead.
fn drop_nulls(value: &mut serde_json::Value) {
    if let serde_json::Value::Object(map) = value {
        map.retain(|_, v| !v.is_null());
    }
}

// Foxglove also needs every object's `properties`, even where the keys vary
// (`additionalProperties` alone makes it refuse the channel).
const INTENT_SCHEMA: &str = r#"{
  "title": "atmas.IntentUpdate",
  "description": "The cloud's goal posterior for one robot; probability is keyed goal_<id>",
  "type": "object",
  "properties": {
    "robot": {"type": "string"},
    "seq": {"type": "integer"},
    "state_seq": {"type": "integer"},
    "state_stamp_ns": {"type": "integer"},
    "library_version": {"type": "integer"},
    "predicted": {"type": "integer", "description": "absent while no goal is predicted"},
    "confidence": {"type": "number"},
    "probability": {"type": "object", "properties": {}, "additionalProperties": {"type": "number"}},
    "beliefs": {"type": "array", "items": {"type": "object", "properties": {
      "goal": {"type": "integer"}, "probability": {"type": "number"}, "cost": {"type": "number"}
    }}}
  }
}"#;

const TRIAL_SCHEMA: &str = r#"{
  "title": "atmas.TrialResult",
  "description": "One finished study trial",
  "type": "object",
  "properties": {
    "operator": {"type": "string"},
    "robot": {"type": "string"},
    "trial": {"type": "integer"},
    "method": {"type": "string", "enum": ["ftw", "ftm", "va"]},
    "target": {"type": "integer"},
    "target_name": {"type": "string"},
    "duration_s": {"type": "number"},
    "collisions": {"type": "integer"},
    "success": {"type": "boolean"},
    "predicted_at_half": {"type": "boolean", "description": "absent when no prediction had arrived by half the reach"},
    "changed_mind": {"type": "boolean"},
    "autonomous": {"type": "boolean"},
    "answers": {"type": "object", "description": "the participant's 7-point Likert answers; absent until given", "properties": {
      "q1": {"type": "integer"}, "q2": {"type": "integer"}, "q3": {"type": "integer"}
    }}
  }
}"#;

fn json_schema(name: &str, text: &'static str) -> Schema {
    Schema::new(name, "jsonschema", text.as_bytes())
}

fn base_frame(robot: &str) -> String {
    format!("{robot}/base")
}

fn markers_topic(robot: &str) -> String {
    format!("/{robot}/markers")
}

fn entity(
    robot: &str,
    id: &str,
    stamp_ns: u64,
    fill: impl FnOnce(&mut fg::SceneEntity),
) -> fg::SceneEntity {
    let mut e = fg::SceneEntity {
        timestamp: Some(timestamp(stamp_ns)),
        frame_id: base_frame(robot),
        id: id.into(),
        ..fg::SceneEntity::default()
    };
    fill(&mut e);
    e
}

fn timestamp(ns: u64) -> fg::Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    // Below 10⁹, so it fits.
    let nsec = (ns % 1_000_000_000) as u32;
    fg::Timestamp::new(sec, nsec)
}

fn vector([x, y, z]: [f64; 3]) -> fg::Vector3 {
    fg::Vector3 { x, y, z }
}

fn point([x, y, z]: [f64; 3]) -> fg::Point3 {
    fg::Point3 { x, y, z }
}

fn quaternion([x, y, z, w]: [f64; 4]) -> fg::Quaternion {
    fg::Quaternion { x, y, z, w }
}

fn pose(position: [f64; 3], orientation: [f64; 4]) -> fg::Pose {
    fg::Pose {
        position: Some(vector(position)),
        orientation: Some(quaternion(orientation)),
    }
}

fn pose_at(position: [f64; 3]) -> fg::Pose {
    pose(position, [0.0, 0.0, 0.0, 1.0])
}

fn color(r: f64, g: f64, b: f64, a: f64) -> fg::Color {
    fg::Color { r, g, b, a }
}

#[cfg(test)]
mod tests {
    use atmas_proto::minjerk::MinJerk;
    use foxglove::Decode;

    use super::*;

    /// What translating `msg`, logged at `log_ns`, gives, and the counts it leaves.
    fn translate<M: Message>(
        t: &mut Translate,
        msg: &M,
        log_ns: u64,
    ) -> (Converted, serde_json::Value) {
        let stats = RecordStats::default();
        let raw = Raw {
            key: "atmas/s/robot/panda-1/x".into(),
            bytes: wire::encode(msg).expect("a valid message encodes"),
            log_ns,
        };
        let converted = t.convert(&raw, &stats);
        (converted, stats.to_json())
    }

    fn topics(c: &Converted) -> Vec<&str> {
        c.out.iter().map(|o| o.topic.as_str()).collect()
    }

    fn json_of(out: &Out) -> serde_json::Value {
        assert_eq!(
            (out.encoding.as_str(), out.schema.encoding.as_str()),
            ("json", "jsonschema")
        );
        serde_json::from_slice(&out.data).expect("JSON")
    }

    const AT_5S: u64 = 5_000_000_000;

    #[test]
    fn a_state_is_the_tool_transform_and_its_markers_at_most_thirty_times_a_second() {
        let mut t = Translate::default();
        let state = |seq, stamp_ns| {
            atmas_testkit::robot_state("panda-1")
                .seq(seq)
                .stamp_ns(stamp_ns)
                .ee_at([0.4, -0.1, 0.5])
                .build()
        };
        let (c, stats) = translate(&mut t, &state(1, AT_5S + 250), 7);
        assert_eq!(stats["state"], 1);
        assert_eq!(c.stamp_ns, Some(AT_5S + 250));
        assert_eq!(topics(&c), ["/tf", "/panda-1/markers"]);
        let out = &c.out[0];
        assert_eq!(out.schema.name, "foxglove.FrameTransform");
        assert_eq!(out.encoding, "protobuf");
        assert_eq!(
            out.publish_ns,
            AT_5S + 250,
            "published at the state's own time"
        );
        let tf = fg::FrameTransform::decode(&out.data[..]).expect("a transform");
        assert_eq!(tf.timestamp, Some(fg::Timestamp::new(5, 250)));
        assert_eq!(tf.parent_frame_id, "panda-1/base");
        assert_eq!(tf.child_frame_id, "panda-1/tool");
        assert_eq!(tf.translation, Some(vector([0.4, -0.1, 0.5])));
        assert_eq!(tf.rotation, Some(quaternion([0.0, 0.0, 0.0, 1.0])));
        let update = fg::SceneUpdate::decode(&c.out[1].data[..]).expect("a scene update");
        assert_eq!(c.out[1].schema.name, "foxglove.SceneUpdate");
        let [tool] = &update.entities[..] else {
            panic!("the tool alone while there is no plan: {update:?}");
        };
        assert_eq!(
            (tool.id.as_str(), tool.frame_id.as_str()),
            ("tool", "panda-1/base")
        );
        assert_eq!(tool.spheres.len(), 1);
        assert_eq!(tool.spheres[0].pose, Some(pose_at([0.4, -0.1, 0.5])));

        // Sooner than a 30 Hz frame later only the transform moves.
        let soon = state(2, AT_5S + 250 + MARKER_PERIOD_NS - 1);
        assert_eq!(topics(&translate(&mut t, &soon, 8).0), ["/tf"]);
        let later = state(3, AT_5S + 250 + MARKER_PERIOD_NS);
        assert_eq!(
            topics(&translate(&mut t, &later, 9).0),
            ["/tf", "/panda-1/markers"]
        );
    }

    #[test]
    fn a_plan_is_a_line_on_the_markers_and_stays_with_the_robot_s_later_markers() {
        let mut t = Translate::default();
        let plan = Plan {
            robot: "panda-1".into(),
            seq: 1,
            goal: 2,
            library_version: 3,
            segment: MinJerk {
                start: [0.25, 0.0, 0.5],
                end: [0.5, 0.125, 0.25],
                duration_s: 2.0,
                start_ns: AT_5S,
            },
        };
        let (c, stats) = translate(&mut t, &plan, AT_5S + 9);
        assert_eq!(stats["plan"], 1);
        assert_eq!(c.stamp_ns, None, "a plan has no stamp of its own");
        assert_eq!(topics(&c), ["/panda-1/markers"]);
        assert_eq!(c.out[0].publish_ns, AT_5S + 9);
        let update = fg::SceneUpdate::decode(&c.out[0].data[..]).expect("a scene update");
        let [line_entity] = &update.entities[..] else {
            panic!("one entity: {update:?}");
        };
        assert_eq!(line_entity.id, "plan");
        assert_eq!(line_entity.timestamp, Some(fg::Timestamp::new(5, 9)));
        let [line] = &line_entity.lines[..] else {
            panic!("one line: {line_entity:?}");
        };
        assert_eq!(line.r#type, fg::line_primitive::Type::LineStrip as i32);
        assert_eq!(line.points.len(), 17);
        assert_eq!(line.points[0], point([0.25, 0.0, 0.5]));
        assert_eq!(line.points[16], point([0.5, 0.125, 0.25]));

        let state = atmas_testkit::robot_state("panda-1")
            .stamp_ns(AT_5S)
            .build();
        let (c, _) = translate(&mut t, &state, AT_5S);
        let update = fg::SceneUpdate::decode(&c.out[1].data[..]).expect("a scene update");
        let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["tool", "plan"]);
    }

    #[test]
    fn a_jpeg_frame_is_a_compressed_image_and_a_raw_one_stays_raw() {
        let mut t = Translate::default();
        let frame = CameraFrame {
            robot: "panda-1".into(),
            eye: Eye::Right,
            seq: 4,
            stamp_ns: AT_5S + 1,
            encoding: Encoding::Jpeg,
            width: 2,
            height: 1,
            data: vec![0xff, 0xd8, 0xff, 0xd9],
        };
        let (c, stats) = translate(&mut t, &frame, 3);
        assert_eq!(stats["camera"], 1);
        assert_eq!(c.stamp_ns, Some(AT_5S + 1));
        assert_eq!(topics(&c), ["/panda-1/camera/right"]);
        assert_eq!(c.out[0].schema.name, "foxglove.CompressedImage");
        let image = fg::CompressedImage::decode(&c.out[0].data[..]).expect("an image");
        assert_eq!(image.timestamp, Some(fg::Timestamp::new(5, 1)));
        assert_eq!(image.frame_id, "panda-1/camera_right");
        assert_eq!(image.format, "jpeg");
        assert_eq!(&image.data[..], &frame.data[..]);

        let rgb = CameraFrame {
            encoding: Encoding::Rgb8,
            data: vec![0; 6],
            ..frame
        };
        let (c, stats) = translate(&mut t, &rgb, 3);
        assert_eq!(stats["camera"], 1);
        assert!(c.out.is_empty(), "Foxglove shows compressed images only");
        assert_eq!(c.stamp_ns, Some(AT_5S + 1));
    }

    #[test]
    fn a_frame_after_a_scene_of_its_size_carries_its_eye_s_calibration() {
        let mut t = Translate::default();
        let scene = atmas_testkit::shelf_scene("panda-1");
        let camera = scene.camera;
        let frame = |eye, width| CameraFrame {
            robot: "panda-1".into(),
            eye,
            seq: 4,
            stamp_ns: AT_5S + 1,
            encoding: Encoding::Jpeg,
            width,
            height: camera.height,
            data: vec![0xff, 0xd8, 0xff, 0xd9],
        };
        let (c, _) = translate(&mut t, &frame(Eye::Left, camera.width), 3);
        assert_eq!(
            topics(&c),
            ["/panda-1/camera/left"],
            "no scene, no calibration"
        );
        translate(&mut t, &scene, 2);
        let (c, _) = translate(&mut t, &frame(Eye::Left, camera.width), 3);
        assert_eq!(
            topics(&c),
            ["/panda-1/camera/left", "/panda-1/camera/left/calibration"]
        );
        assert_eq!(c.out[1].schema.name, "foxglove.CameraCalibration");
        let left = fg::CameraCalibration::decode(&c.out[1].data[..]).expect("a calibration");
        assert_eq!(left.timestamp, Some(fg::Timestamp::new(5, 1)));
        assert_eq!(left.frame_id, "panda-1/camera_left", "the image's frame");
        assert_eq!((left.width, left.height), (camera.width, camera.height));
        assert_eq!(
            left.k,
            [
                camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0
            ]
        );
        assert_eq!(
            (left.p[0], left.p[2], left.p[3]),
            (camera.fx, camera.cx, 0.0)
        );
        assert_eq!(
            (left.p[5], left.p[6], left.p[10]),
            (camera.fy, camera.cy, 1.0)
        );
        let (c, _) = translate(&mut t, &frame(Eye::Right, camera.width), 3);
        let right = fg::CameraCalibration::decode(&c.out[1].data[..]).expect("a calibration");
        assert_eq!(right.frame_id, "panda-1/camera_right");
        assert!((right.p[3] + camera.fx * camera.baseline_m).abs() < 1e-12);
        let (c, _) = translate(&mut t, &frame(Eye::Right, camera.width / 2), 3);
        assert_eq!(
            topics(&c),
            ["/panda-1/camera/right"],
            "a frame of another size than the scene's camera has no calibration"
        );
    }

    #[test]
    fn an_intent_is_json_keyed_by_goal_without_nulls() {
        let mut t = Translate::default();
        let intent = IntentUpdate {
            robot: "panda-1".into(),
            seq: 8,
            state_seq: 7,
            state_stamp_ns: 6,
            library_version: 2,
            beliefs: vec![
                atmas_proto::msg::GoalBelief {
                    goal: 1,
                    probability: 0.75,
                    cost: 0.5,
                },
                atmas_proto::msg::GoalBelief {
                    goal: 3,
                    probability: 0.25,
                    cost: 1.5,
                },
            ],
            predicted: None,
            confidence: 0.5,
        };
        let (c, stats) = translate(&mut t, &intent, AT_5S);
        assert_eq!(stats["intent"], 1);
        assert_eq!(topics(&c), ["/panda-1/intent"]);
        assert_eq!(c.out[0].schema.name, "atmas.IntentUpdate");
        assert_eq!(c.out[0].publish_ns, AT_5S);
        let schema: serde_json::Value =
            serde_json::from_slice(&c.out[0].schema.data).expect("the schema is JSON");
        assert_eq!(schema["title"], "atmas.IntentUpdate");
        assert_eq!(
            json_of(&c.out[0]),
            serde_json::json!({
                "robot": "panda-1",
                "seq": 8,
                "state_seq": 7,
                "state_stamp_ns": 6,
                "library_version": 2,
                "confidence": 0.5,
                "probability": {"goal_1": 0.75, "goal_3": 0.25},
                "beliefs": [
                    {"goal": 1, "probability": 0.75, "cost": 0.5},
                    {"goal": 3, "probability": 0.25, "cost": 1.5},
                ],
            }),
            "no `predicted` while none is"
        );
        let predicted = IntentUpdate {
            predicted: Some(1),
            ..intent
        };
        assert_eq!(
            json_of(&translate(&mut t, &predicted, 0).0.out[0])["predicted"],
            1
        );
    }

    #[test]
    fn a_trial_is_json_on_one_topic_for_every_robot() {
        let mut t = Translate::default();
        let trial = TrialResult {
            operator: "operator-1".into(),
            robot: "panda-1".into(),
            trial: 2,
            method: atmas_proto::msg::Method::Va,
            target: 3,
            target_name: "bottle".into(),
            duration_s: 4.5,
            collisions: 1,
            success: true,
            predicted_at_half: None,
            changed_mind: false,
            autonomous: true,
            answers: None,
        };
        let (c, stats) = translate(&mut t, &trial, AT_5S);
        assert_eq!(stats["trial"], 1);
        assert_eq!(topics(&c), ["/trials"]);
        assert_eq!(c.out[0].schema.name, "atmas.TrialResult");
        assert_eq!(
            json_of(&c.out[0]),
            serde_json::json!({
                "operator": "operator-1",
                "robot": "panda-1",
                "trial": 2,
                "method": "va",
                "target": 3,
                "target_name": "bottle",
                "duration_s": 4.5,
                "collisions": 1,
                "success": true,
                "changed_mind": false,
                "autonomous": true,
            })
        );
    }

    #[test]
    fn a_scene_is_the_shelf_the_items_the_bin_and_the_camera_frames() {
        let mut t = Translate::default();
        let goals = atmas_proto::layout::shelf_goals();
        let camera = atmas_proto::layout::default_camera();
        let cuboid = |center: [f64; 3]| atmas_proto::msg::Cuboid {
            center,
            half_extents: [0.1, 0.2, 0.3],
        };
        let scene = Scene {
            robot: "panda-1".into(),
            goals: goals.clone(),
            shelf: vec![cuboid([0.5, 0.0, 0.1])],
            bin: cuboid([0.0, 0.4, 0.0]),
            camera,
        };
        let (c, stats) = translate(&mut t, &scene, AT_5S);
        assert_eq!(stats["scene"], 1);
        assert_eq!(topics(&c), ["/panda-1/scene", "/tf", "/tf"]);
        let update = fg::SceneUpdate::decode(&c.out[0].data[..]).expect("a scene update");
        let ids: Vec<&str> = update.entities.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["shelf", "items", "bin"]);
        let shelf = &update.entities[0].cubes[0];
        assert_eq!(shelf.pose, Some(pose_at([0.5, 0.0, 0.1])));
        assert_eq!(shelf.size, Some(vector([0.2, 0.4, 0.6])), "full extents");
        let items = &update.entities[1];
        assert_eq!(
            (items.cubes.len(), items.texts.len()),
            (goals.len(), goals.len())
        );
        let g = &goals[0];
        assert_eq!(
            items.cubes[0].pose,
            Some(pose(g.pose.position, g.pose.orientation))
        );
        assert_eq!(items.cubes[0].size, Some(vector(g.size)));
        assert_eq!(items.texts[0].text, format!("{} {}", g.id, g.name));
        assert_eq!(
            update.entities[2].cubes[0].pose,
            Some(pose_at([0.0, 0.4, 0.0]))
        );
        let left = fg::FrameTransform::decode(&c.out[1].data[..]).expect("a transform");
        assert_eq!(
            (left.parent_frame_id.as_str(), left.child_frame_id.as_str()),
            ("panda-1/base", "panda-1/camera_left")
        );
        assert_eq!(left.translation, Some(vector(camera.pose.position)));
        assert_eq!(left.rotation, Some(quaternion(camera.pose.orientation)));
        let right = fg::FrameTransform::decode(&c.out[2].data[..]).expect("a transform");
        assert_eq!(
            (
                right.parent_frame_id.as_str(),
                right.child_frame_id.as_str()
            ),
            ("panda-1/camera_left", "panda-1/camera_right")
        );
        assert_eq!(
            right.translation,
            Some(vector([camera.baseline_m, 0.0, 0.0]))
        );
    }

    #[test]
    fn a_sample_of_another_version_or_broken_is_counted_and_left_out() {
        let mut t = Translate::default();
        let stats = RecordStats::default();
        let state = atmas_testkit::robot_state("panda-1").build();
        let mut bytes = wire::encode(&state).expect("encodes");
        bytes[0] = WIRE_VERSION.wrapping_add(1);
        let sample = |bytes: Vec<u8>| Raw {
            key: "atmas/s/robot/panda-1/state".into(),
            bytes,
            log_ns: 0,
        };
        assert!(t.convert(&sample(bytes), &stats).out.is_empty());
        assert!(
            t.convert(&sample(vec![WIRE_VERSION, RobotState::KIND, 0xff]), &stats)
                .out
                .is_empty()
        );
        assert!(t.convert(&sample(vec![]), &stats).out.is_empty());
        let counts = stats.to_json();
        assert_eq!(
            (counts["malformed"].as_u64(), counts["state"].as_u64()),
            (Some(3), Some(0))
        );
    }

    #[test]
    fn commands_and_health_keep_their_own_stamp_and_translate_to_nothing() {
        use atmas_proto::msg::{Heartbeat, Origin};
        let mut t = Translate::default();
        let beat = Heartbeat {
            robot: "panda-1".into(),
            origin: Origin::new("s1"),
            seq: 4,
            stamp_ns: AT_5S,
        };
        let (c, stats) = translate(&mut t, &beat, 3);
        assert_eq!(c.stamp_ns, None, "a heartbeat is kept raw, at its log time");
        assert!(c.out.is_empty());
        assert_eq!(stats["malformed"], 0);
        let command = TeleopCommand {
            robot: "panda-1".into(),
            origin: Origin::new("s1"),
            seq: 1,
            stamp_ns: AT_5S + 1,
            hand: atmas_proto::msg::Pose::at([0.0; 3]),
            clutch: true,
            grip: false,
            view_age_ms: 0,
        };
        let (c, stats) = translate(&mut t, &command, 3);
        assert_eq!(c.stamp_ns, Some(AT_5S + 1));
        assert!(c.out.is_empty());
        assert_eq!(stats["malformed"], 0);
    }
}
