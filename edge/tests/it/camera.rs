//! The simulated camera's frames decode and show the items where the shared calibration
//! projects them, in both eyes, and the arm hides what it stands in front of.

use atmas_edge::{Camera, Chain, Shape, SimCamera, Solid, View, World};
use atmas_proto::camera::{depth, disparity, project};
use atmas_proto::msg::{CameraFrame, Encoding, Eye, Scene, StereoCamera};
use nalgebra::{Isometry3, Vector3};

/// The arm swung round behind the robot and folded low, clear of the items in both eyes.
const AWAY: [f64; 7] = [2.4, -0.3, 0.0, -2.6, 0.0, 2.3, 0.8];

fn arm_at(q: &[f64]) -> Vec<(usize, Solid)> {
    let panda = Chain::panda("panda_tcp").expect("shipped Panda");
    let mut bodies = Vec::new();
    panda.bodies(q, &mut bodies).expect("7 joints in range");
    bodies
}

/// A decoded RGB frame.
struct Image {
    width: usize,
    rgb: Vec<u8>,
}

impl Image {
    fn decode(frame: &CameraFrame) -> Self {
        assert_eq!(frame.encoding, Encoding::Jpeg);
        let mut decoder = jpeg_decoder::Decoder::new(frame.data.as_slice());
        let rgb = decoder.decode().expect("a valid JPEG");
        let info = decoder.info().expect("decoded, so the header is known");
        assert_eq!(info.pixel_format, jpeg_decoder::PixelFormat::RGB24);
        assert_eq!(
            (u32::from(info.width), u32::from(info.height)),
            (frame.width, frame.height)
        );
        Self {
            width: usize::from(info.width),
            rgb,
        }
    }

    /// The pixel that pixel coordinates `at` fall in.
    fn at(&self, at: [f64; 2]) -> [u8; 3] {
        let i = 3 * (at[1] as usize * self.width + at[0] as usize);
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    fn at_col(&self, row: usize, col: usize) -> [u8; 3] {
        self.at([col as f64, row as f64])
    }
}

/// Whether `pixel` has the hue of `colour`: shading scales all three channels alike, so the
/// direction of the RGB vector survives it, within what JPEG's chroma subsampling blurs.
fn looks_like(pixel: [u8; 3], colour: [u8; 3]) -> bool {
    let (p, c) = (pixel.map(f64::from), colour.map(f64::from));
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let bright = p.iter().sum::<f64>() >= 60.0;
    bright && dot(p, c) >= 0.97 * (dot(p, p) * dot(c, c)).sqrt()
}

fn capture(
    camera: &mut SimCamera,
    scene: &Scene,
    arm: &[(usize, Solid)],
    stamp_ns: u64,
) -> [CameraFrame; 2] {
    camera
        .capture(&View {
            scene,
            arm,
            stamp_ns,
        })
        .expect("the frames encode")
}

/// Midpoint of the run of `colour` pixels through column `col` of `row`.
fn run_middle(image: &Image, row: usize, col: usize, colour: [u8; 3]) -> f64 {
    let mut lo = col;
    while lo > 0 && looks_like(image.at_col(row, lo - 1), colour) {
        lo -= 1;
    }
    let mut hi = col;
    while hi + 1 < image.width && looks_like(image.at_col(row, hi + 1), colour) {
        hi += 1;
    }
    0.5 * (lo + hi + 1) as f64
}

#[test]
fn the_frames_show_the_items_where_the_calibration_projects_them() {
    let world = World::shelf("r1");
    let scene = world.scene();
    let calibration: StereoCamera = *world.camera();
    let mut camera = SimCamera::new(calibration, 80);
    assert_eq!(camera.calibration(), calibration);
    let arm = arm_at(&AWAY);

    let frames = capture(&mut camera, &scene, &arm, 1_234_567_890);
    for (frame, eye) in frames.iter().zip([Eye::Left, Eye::Right]) {
        assert_eq!(frame.robot, "r1");
        assert_eq!(frame.eye, eye);
        assert_eq!((frame.seq, frame.stamp_ns), (1, 1_234_567_890));
        assert_eq!((frame.width, frame.height), (640, 480));
        atmas_proto::wire::encode(frame).expect("a valid frame");
    }
    let [left, right] = frames.each_ref().map(Image::decode);

    for item in &scene.goals {
        let colour = SimCamera::item_colour(item.id);
        let centre = item.pose.position;
        let l = project(&calibration, Eye::Left, centre).expect("in front");
        let r = project(&calibration, Eye::Right, centre).expect("in front");
        for (image, at, eye) in [(&left, l, "left"), (&right, r, "right")] {
            let pixel = image.at(at);
            assert!(
                looks_like(pixel, colour),
                "{} in the {eye} image at {at:?}: {pixel:?}",
                item.name
            );
        }
        // Rectified: the same row in both eyes, shifted left in the right one by the disparity.
        let row = l[1] as usize;
        assert_eq!(row, r[1] as usize);
        let shift = run_middle(&left, row, l[0] as usize, colour)
            - run_middle(&right, row, r[0] as usize, colour);
        let expected = disparity(&calibration, depth(&calibration, centre));
        assert!(
            (shift - expected).abs() <= 1.5,
            "{}: shifted {shift} px, disparity {expected} px",
            item.name
        );
    }

    // The floor before the bin is no item.
    let floor = project(&calibration, Eye::Left, [0.25, -0.55, 0.0]).expect("in front");
    let pixel = left.at(floor);
    for item in &scene.goals {
        assert!(
            !looks_like(pixel, SimCamera::item_colour(item.id)),
            "{pixel:?}"
        );
    }

    let again = capture(&mut camera, &scene, &arm, 1_234_600_000);
    assert_eq!(
        again.each_ref().map(|f| (f.seq, f.stamp_ns)),
        [(2, 1_234_600_000); 2]
    );
}

#[test]
fn the_arm_in_front_of_an_item_hides_it() {
    let world = World::shelf("r1");
    let scene = world.scene();
    let calibration = *world.camera();
    let eye = Vector3::from(calibration.pose.position);
    // One body of each shape, 40 % of the way from the left eye to each item.
    let shapes = [
        Shape::Sphere { radius: 0.03 },
        Shape::Capsule {
            radius: 0.02,
            half_length: 0.03,
        },
        Shape::Box {
            half: [0.02, 0.02, 0.02],
        },
    ];
    let arm: Vec<(usize, Solid)> = scene
        .goals
        .iter()
        .zip(shapes)
        .map(|(item, shape)| {
            let between = eye + (Vector3::from(item.pose.position) - eye) * 0.4;
            let pose = Isometry3::translation(between.x, between.y, between.z);
            (0, Solid { shape, pose })
        })
        .collect();
    let mut camera = SimCamera::new(calibration, 80);
    let [left, _] = capture(&mut camera, &scene, &arm, 0);
    let left = Image::decode(&left);
    for item in &scene.goals {
        let at = project(&calibration, Eye::Left, item.pose.position).expect("in front");
        let pixel = left.at(at);
        assert!(
            !looks_like(pixel, SimCamera::item_colour(item.id)),
            "{}: {pixel:?}",
            item.name
        );
        assert!(
            looks_like(pixel, SimCamera::ARM_COLOUR),
            "{}: {pixel:?}",
            item.name
        );
    }
}

#[test]
fn a_point_behind_the_camera_does_not_project() {
    let calibration = *World::shelf("r1").camera();
    let eye = Vector3::from(calibration.pose.position);
    let item = Vector3::new(0.62, 0.0, 0.40);
    assert!(project(&calibration, Eye::Left, item.into()).is_some());
    let behind = eye - (item - eye);
    assert_eq!(project(&calibration, Eye::Left, behind.into()), None);
    assert_eq!(project(&calibration, Eye::Right, behind.into()), None);
}
