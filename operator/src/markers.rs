//! AR markers: the assistive plan drawn into the operator's stereo view (paper Section III-C,
//! Fig. 3), and, while the robot picks on its own, the path it executes.
//!
//! A path is a list of minimum-jerk segments ([`PathOverlay`]): the cloud's plan is one, the
//! edge's own path ([`atmas_proto::msg::EdgePath`]) the remaining legs of its pick;
//! [`PathOverlay::choose`] says which the operator is shown.
//!
//! The markers are burnt into each eye's frame rather than drawn by the console on top, so
//! that any viewer (a web page, an HMD) shows the same guidance, and so that both eyes get a
//! marker at its own projection: fused, the markers sit at the path's depth instead of floating
//! on the screen. Every point goes through [`atmas_proto::camera`], the projection the edge
//! renders its simulated frames with, so a marker on the goal lands on the goal's pixels.
//!
//! The module is pure (frames in, frames out) so that its geometry is testable to the pixel
//! and its cost benchmarkable without a bus.
//!
//! ```
//! use atmas_operator::markers::{Image, MarkerStyle, Overlay, draw};
//! use atmas_proto::minjerk::MinJerk;
//! use atmas_proto::msg::{Cuboid, Eye, Plan, Pose, Scene, StereoCamera};
//!
//! let camera = StereoCamera {
//!     width: 64,
//!     height: 48,
//!     fx: 50.0,
//!     fy: 50.0,
//!     cx: 32.0,
//!     cy: 24.0,
//!     baseline_m: 0.06,
//!     pose: Pose::at([0.0; 3]),
//! };
//! let scene = Scene {
//!     robot: "panda-1".into(),
//!     goals: Vec::new(),
//!     shelf: Vec::new(),
//!     bin: Cuboid { center: [0.0, 0.0, 3.0], half_extents: [0.1; 3] },
//!     camera,
//! };
//! // A reach straight away from the camera, 1 m to 1.2 m in front of it.
//! let plan = Plan {
//!     robot: "panda-1".into(),
//!     seq: 1,
//!     goal: 2,
//!     library_version: 1,
//!     segment: MinJerk { start: [0.0, 0.0, 1.0], end: [0.0, 0.0, 1.2], duration_s: 2.0, start_ns: 0 },
//! };
//! let overlay = Overlay { scene: &scene, plan: Some(&plan), intent: None, now_ns: 0 };
//! let mut image = Image::filled(64, 48, [128; 3]);
//! draw(&mut image, &overlay, Eye::Left, &MarkerStyle::default());
//! // Every marker of this plan projects onto the principal point.
//! assert_eq!(image.pixel(32, 24), Some(MarkerStyle::default().low_colour));
//! ```

use atmas_proto::camera::{depth, project, rotate};
use atmas_proto::minjerk::MinJerk;
use atmas_proto::msg::{
    CameraFrame, ControlMode, EdgePath, Encoding, Eye, Goal, GoalId, IntentUpdate, PathSource,
    Plan, RobotState, Scene, StereoCamera, check_frame_size,
};
use serde::{Deserialize, Serialize};

use crate::Error;

/// Remaining distance under which a plan counts as done (m): below a tenth of a millimetre a
/// marker would only cover the gripper that is already there.
pub const DONE_WITHIN_M: f64 = 1e-4;

/// Most markers any style may ask for: beyond this the path is a solid line and drawing costs
/// grow for nothing.
pub const MAX_MARKERS: usize = 256;

/// An RGB8 image, row-major, no padding: what a frame is drawn on.
#[derive(Clone, PartialEq, Eq)]
pub struct Image {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// `3 · width · height` bytes, red, green, blue per pixel, rows top to bottom.
    pub rgb: Vec<u8>,
}

impl std::fmt::Debug for Image {
    // The pixels would drown any log line the image appears in.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Image")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("rgb_bytes", &self.rgb.len())
            .finish()
    }
}

impl Image {
    /// A `width` × `height` image of one colour.
    pub fn filled(width: u32, height: u32, colour: [u8; 3]) -> Self {
        let pixels = width as usize * height as usize;
        Self {
            width,
            height,
            rgb: colour.repeat(pixels),
        }
    }

    /// The image a frame carries. Frames come off the network, so anything that is not the
    /// image the frame's header claims is an [`Error::Decode`], never a panic: a broken or
    /// truncated JPEG, raw bytes of the wrong length, a JPEG of another size than the frame.
    pub fn decode(frame: &CameraFrame) -> Result<Self, Error> {
        let bad = |reason: String| Error::Decode {
            eye: frame.eye,
            seq: frame.seq,
            reason,
        };
        // Before any buffer is sized by the header: a frame that skipped validation must not
        // have the decoder allocate for 65535×65535.
        check_frame_size("width", frame.width, frame.height).map_err(|e| bad(e.to_string()))?;
        let expected = (frame.width as usize)
            .checked_mul(frame.height as usize)
            .and_then(|p| p.checked_mul(3))
            .ok_or_else(|| bad(format!("{}×{} px is too large", frame.width, frame.height)))?;
        let rgb = match frame.encoding {
            Encoding::Rgb8 => {
                if frame.data.len() != expected {
                    return Err(bad(format!(
                        "{} bytes of RGB8, {}×{} px needs {expected}",
                        frame.data.len(),
                        frame.width,
                        frame.height
                    )));
                }
                frame.data.clone()
            }
            Encoding::Jpeg => {
                let mut decoder = jpeg_decoder::Decoder::new(frame.data.as_slice());
                // The header first: a JPEG claiming a huge image must not get its buffers.
                decoder
                    .read_info()
                    .map_err(|e| bad(format!("JPEG header: {e}")))?;
                let info = decoder
                    .info()
                    .ok_or_else(|| bad("JPEG without a frame header".into()))?;
                if (u32::from(info.width), u32::from(info.height)) != (frame.width, frame.height) {
                    return Err(bad(format!(
                        "the JPEG is {}×{} px, the frame says {}×{}",
                        info.width, info.height, frame.width, frame.height
                    )));
                }
                decoder.set_max_decoding_buffer_size(expected);
                let pixels = decoder.decode().map_err(|e| bad(format!("JPEG: {e}")))?;
                match info.pixel_format {
                    jpeg_decoder::PixelFormat::RGB24 => pixels,
                    jpeg_decoder::PixelFormat::L8 => pixels.iter().flat_map(|&l| [l; 3]).collect(),
                    other => return Err(bad(format!("unsupported JPEG pixel format {other:?}"))),
                }
            }
        };
        if rgb.len() != expected {
            return Err(bad(format!(
                "decoded {} bytes, {}×{} px RGB needs {expected}",
                rgb.len(),
                frame.width,
                frame.height
            )));
        }
        Ok(Self {
            width: frame.width,
            height: frame.height,
            rgb,
        })
    }

    /// The image as a baseline JPEG at `quality` (1 to 100; outside, the nearest), with the
    /// edge camera's encoder settings, so a composed frame looks like the frame it came from.
    pub fn encode_jpeg(&self, quality: u8) -> Result<Vec<u8>, Error> {
        let side = |s: u32| {
            u16::try_from(s).map_err(|_| Error::Encode {
                format: "JPEG",
                reason: format!("a {s} px side is more than JPEG's 65535"),
            })
        };
        let (width, height) = (side(self.width)?, side(self.height)?);
        if self.rgb.len() != 3 * usize::from(width) * usize::from(height) {
            return Err(Error::Encode {
                format: "JPEG",
                reason: format!("{} bytes of RGB for {width}×{height} px", self.rgb.len()),
            });
        }
        // Roughly what the edge's frames take, so the buffer rarely grows.
        let mut data = Vec::with_capacity(self.rgb.len() / 8);
        jpeg_encoder::Encoder::new(&mut data, quality.clamp(1, 100))
            .encode(&self.rgb, width, height, jpeg_encoder::ColorType::Rgb)
            .map_err(|e| Error::Encode {
                format: "JPEG",
                reason: e.to_string(),
            })?;
        Ok(data)
    }

    /// The image as an 8-bit RGB PNG.
    pub fn encode_png(&self) -> Result<Vec<u8>, Error> {
        let failed = |e: png::EncodingError| Error::Encode {
            format: "PNG",
            reason: e.to_string(),
        };
        let mut data = Vec::new();
        let mut encoder = png::Encoder::new(&mut data, self.width, self.height);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(failed)?;
        writer.write_image_data(&self.rgb).map_err(failed)?;
        writer.finish().map_err(failed)?;
        Ok(data)
    }

    /// `images` next to each other, left to right, on the height of the tallest.
    pub fn side_by_side(images: &[Image]) -> Image {
        let width: u32 = images.iter().map(|i| i.width).sum();
        let height = images.iter().map(|i| i.height).max().unwrap_or(0);
        let mut out = Image::filled(width, height, [0, 0, 0]);
        let mut x0 = 0usize;
        for image in images {
            let (w, h) = (image.width as usize, image.height as usize);
            for y in 0..h {
                let src = &image.rgb[y * w * 3..(y + 1) * w * 3];
                let at = (y * width as usize + x0) * 3;
                out.rgb[at..at + w * 3].copy_from_slice(src);
            }
            x0 += w;
        }
        out
    }

    /// Pixel (`x`, `y`), `None` outside the image.
    pub fn pixel(&self, x: u32, y: u32) -> Option<[u8; 3]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = 3 * (y as usize * self.width as usize + x as usize);
        self.rgb.get(i..i + 3).map(|p| [p[0], p[1], p[2]])
    }

    /// The pixel that pixel coordinates `at` fall in (see [`atmas_proto::camera`] for the
    /// convention), `None` outside the image.
    pub fn pixel_at(&self, at: [f64; 2]) -> Option<[u8; 3]> {
        if !(at[0] >= 0.0 && at[1] >= 0.0) {
            return None;
        }
        // Saturating casts: a huge coordinate is simply outside.
        self.pixel(at[0] as u32, at[1] as u32)
    }

    /// Paints pixel (`x`, `y`); outside the image (or a short buffer) nothing happens, which is
    /// what lets shapes run off the edges.
    fn put(&mut self, x: i64, y: i64, colour: [u8; 3]) {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return;
        }
        let i = 3 * (y as usize * self.width as usize + x as usize);
        if let Some(p) = self.rgb.get_mut(i..i + 3) {
            p.copy_from_slice(&colour);
        }
    }
}

/// How markers look. Read from the operator's config, so unknown keys are refused and missing
/// ones take the defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MarkerStyle {
    /// Distance between markers along the remaining path, m. The count is the remaining
    /// distance over this, rounded up, so markers thin out as the hand closes in (the paper's
    /// "number of markers adjusts according to the remaining distance").
    pub spacing_m: f64,
    /// Most markers on one path; a longer path spaces them further apart.
    pub max_markers: usize,
    /// Physical radius of a marker, m: its image radius is `radius_m · fx / depth`, so nearer
    /// markers are bigger, as a real ball on the path would be.
    pub radius_m: f64,
    /// Smallest image radius, pixels, so a far marker stays visible. At least
    /// `outline_px + 1`, so the pixel under a marker's centre always shows its colour.
    pub min_radius_px: f64,
    /// Largest image radius, pixels, so a marker right in front of the lens does not hide
    /// the scene.
    pub max_radius_px: f64,
    /// Width of the dark ring around each marker, pixels: it keeps a marker visible over a
    /// background of its own colour.
    pub outline_px: f64,
    /// Colour of the ring.
    pub outline_colour: [u8; 3],
    /// Colour below `medium_from` confidence: the prediction may still change.
    pub low_colour: [u8; 3],
    /// Colour from `medium_from` up to `high_from` confidence.
    pub medium_colour: [u8; 3],
    /// Colour from `high_from` confidence up: the prediction is settled (VA's autonomy switch
    /// wants a confident prediction, so green also tells the operator it may hand over).
    pub high_colour: [u8; 3],
    /// Confidence (the predicted goal's posterior) from which markers turn `medium_colour`.
    pub medium_from: f64,
    /// Confidence from which markers turn `high_colour`.
    pub high_from: f64,
    /// Line width of the rectangle around the predicted item, pixels.
    pub box_line_px: u32,
    /// Gap between the item's projected bounding box and the rectangle, pixels, so the
    /// rectangle frames the item instead of covering its edges.
    pub box_margin_px: u32,
}

impl Default for MarkerStyle {
    fn default() -> Self {
        Self {
            spacing_m: 0.04,
            max_markers: 12,
            radius_m: 0.008,
            min_radius_px: 3.0,
            max_radius_px: 16.0,
            outline_px: 1.0,
            outline_colour: [20, 20, 20],
            low_colour: [220, 40, 40],
            medium_colour: [245, 170, 20],
            high_colour: [40, 200, 70],
            medium_from: 0.5,
            high_from: 0.8,
            box_line_px: 2,
            box_margin_px: 4,
        }
    }
}

impl MarkerStyle {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        let bad = |field, reason: String| Err(Error::Style { field, reason });
        if !(self.spacing_m.is_finite() && self.spacing_m > 0.0) {
            return bad(
                "spacing_m",
                format!("{} is not a positive distance", self.spacing_m),
            );
        }
        if !(1..=MAX_MARKERS).contains(&self.max_markers) {
            return bad(
                "max_markers",
                format!("{} is outside 1..={MAX_MARKERS}", self.max_markers),
            );
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0) {
            return bad(
                "radius_m",
                format!("{} is not a positive radius", self.radius_m),
            );
        }
        if !(self.outline_px.is_finite() && self.outline_px >= 0.0) {
            return bad("outline_px", format!("{} is not a width", self.outline_px));
        }
        if !(self.min_radius_px.is_finite() && self.min_radius_px >= self.outline_px + 1.0) {
            return bad(
                "min_radius_px",
                format!(
                    "{} is less than outline_px + 1 = {}",
                    self.min_radius_px,
                    self.outline_px + 1.0
                ),
            );
        }
        if !(self.max_radius_px.is_finite()
            && (self.min_radius_px..=1000.0).contains(&self.max_radius_px))
        {
            return bad(
                "max_radius_px",
                format!(
                    "{} is outside min_radius_px..=1000 ({}..=1000)",
                    self.max_radius_px, self.min_radius_px
                ),
            );
        }
        if !(0.0..=1.0).contains(&self.medium_from) {
            return bad(
                "medium_from",
                format!("{} is outside [0, 1]", self.medium_from),
            );
        }
        if !(self.medium_from..=1.0).contains(&self.high_from) {
            return bad(
                "high_from",
                format!(
                    "{} is outside medium_from..=1 ({}..=1)",
                    self.high_from, self.medium_from
                ),
            );
        }
        if !(1..=64).contains(&self.box_line_px) {
            return bad(
                "box_line_px",
                format!("{} is outside 1..=64", self.box_line_px),
            );
        }
        if self.box_margin_px > 256 {
            return bad(
                "box_margin_px",
                format!("{} is more than 256", self.box_margin_px),
            );
        }
        Ok(())
    }

    /// The colour that shows `confidence`: `low_colour` below `medium_from`, `medium_colour`
    /// below `high_from`, `high_colour` from there up (defaults: red below 0.5, amber below
    /// 0.8, green). Steps rather than a blend, so the operator reads a state, not a shade; a
    /// confidence that is not a number is low.
    pub fn colour(&self, confidence: f64) -> [u8; 3] {
        if confidence >= self.high_from {
            self.high_colour
        } else if confidence >= self.medium_from {
            self.medium_colour
        } else {
            self.low_colour
        }
    }
}

/// One marker in one eye's image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Marker {
    /// Centre, pixel coordinates.
    pub center: [f64; 2],
    /// Radius, pixels.
    pub radius_px: f64,
    /// Depth of the path point it marks, m; nearer markers are drawn over farther ones.
    pub depth_m: f64,
    /// Fill colour.
    pub color: [u8; 3],
}

/// What to draw over one frame: the scene (for the camera and the items), and the cloud's plan
/// and prediction the operator is shown, if any. The one-plan form of a [`PathOverlay`], which
/// [`Overlay::path`] gives.
#[derive(Debug, Clone, Copy)]
pub struct Overlay<'a> {
    /// The scene; its `camera` projects everything.
    pub scene: &'a Scene,
    /// The plan whose remaining path becomes markers.
    pub plan: Option<&'a Plan>,
    /// The prediction: its confidence colours the markers, its predicted item is framed.
    pub intent: Option<&'a IntentUpdate>,
    /// The instant drawn, Unix ns: how much of the plan remains.
    pub now_ns: u64,
}

impl<'a> Overlay<'a> {
    /// Confidence the overlay shows: the intent's, or 0 without one (a plan nobody vouches
    /// for is shown as unsure).
    pub fn confidence(&self) -> f64 {
        self.intent.map_or(0.0, |i| i.confidence)
    }

    /// The predicted item, if the intent names one the scene has.
    pub fn predicted(&self) -> Option<&'a Goal> {
        let id = self.intent?.predicted?;
        self.scene.goals.iter().find(|g| g.id == id)
    }

    /// The same drawing as a path of the plan's one segment.
    pub fn path(&self) -> PathOverlay<'a> {
        PathOverlay {
            scene: self.scene,
            segments: self
                .plan
                .map_or(&[][..], |p| std::slice::from_ref(&p.segment)),
            confidence: self.confidence(),
            framed: self.intent.and_then(|i| i.predicted),
            now_ns: self.now_ns,
        }
    }
}

/// Whose path the markers show.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathShown {
    /// The edge's: the remaining legs of the pick the robot executes on its own.
    Robot,
    /// The cloud's plan: guidance towards the predicted item while the operator drives.
    Cloud,
}

impl PathShown {
    /// Its name in the console's status: `robot` or `cloud`.
    pub const fn as_str(self) -> &'static str {
        match self {
            PathShown::Robot => "robot",
            PathShown::Cloud => "cloud",
        }
    }
}

/// What to draw over one frame: a path of consecutive minimum-jerk segments, the colour of
/// its markers and the item framed.
#[derive(Debug, Clone, Copy)]
pub struct PathOverlay<'a> {
    /// The scene; its `camera` projects everything.
    pub scene: &'a Scene,
    /// The path, the segment under way (or next) first; what remains of it from `now_ns`
    /// becomes markers.
    pub segments: &'a [MinJerk],
    /// Confidence in the prediction, which colours the markers ([`MarkerStyle::colour`]).
    pub confidence: f64,
    /// The item framed, if the scene has it.
    pub framed: Option<GoalId>,
    /// The instant drawn, Unix ns: how much of the path remains.
    pub now_ns: u64,
}

impl<'a> PathOverlay<'a> {
    /// What the operator is shown, and whose path it is (none when there is none to draw).
    ///
    /// While `state` has the robot autonomous, the edge's `path`: the legs it is executing,
    /// with the item it picks framed. The cloud's plan is guidance for a hand and the cloud no
    /// longer refreshes it during a pick, so showing it then would show a path the arm does
    /// not take; an autonomous robot without a path yet shows no markers rather than that.
    /// Otherwise the cloud's `plan`, with the predicted item framed, as the operator drives.
    /// The intent's confidence colours either (none: unsure).
    pub fn choose(
        scene: &'a Scene,
        state: Option<&RobotState>,
        path: Option<&'a EdgePath>,
        plan: Option<&'a Plan>,
        intent: Option<&IntentUpdate>,
        now_ns: u64,
    ) -> (Self, Option<PathShown>) {
        let predicted = intent.and_then(|i| i.predicted);
        let mut overlay = Self {
            scene,
            segments: &[],
            confidence: intent.map_or(0.0, |i| i.confidence),
            framed: predicted,
            now_ns,
        };
        let shown = if state.is_some_and(|s| s.mode == ControlMode::Autonomous) {
            let path = path.filter(|p| !p.segments.is_empty());
            if let Some(path) = path {
                overlay.segments = &path.segments;
                if let PathSource::Pick { goal } = path.source {
                    overlay.framed = Some(goal);
                }
            }
            path.map(|_| PathShown::Robot)
        } else {
            if let Some(plan) = plan {
                overlay.segments = std::slice::from_ref(&plan.segment);
            }
            plan.map(|_| PathShown::Cloud)
        };
        (overlay, shown)
    }

    /// The framed item, if the scene has it.
    pub fn framed_goal(&self) -> Option<&'a Goal> {
        let id = self.framed?;
        self.scene.goals.iter().find(|g| g.id == id)
    }
}

/// The markers of `plan`'s remaining path in `eye`'s image, from the hand to the goal: the
/// [`path_markers`] of its one segment.
///
/// The remaining path runs from where the segment is at `now_ns` to its end. A minimum-jerk
/// segment is a straight line, so the markers are evenly spaced on that line, not in time:
/// evenly in phase would bunch them at both ends, where the motion is slow. With `n` =
/// ⌈remaining / spacing⌉ (at least 1, at most `max_markers`) they sit at k/n of the way,
/// k = 1..=n, so the last marks the goal itself and the hand's own position is not covered.
/// A done plan (less than [`DONE_WITHIN_M`] left) or a zero-length one gives none. Points
/// behind the camera or outside the image are dropped.
pub fn markers(
    camera: &StereoCamera,
    eye: Eye,
    plan: &Plan,
    confidence: f64,
    now_ns: u64,
    style: &MarkerStyle,
) -> Vec<Marker> {
    path_markers(
        camera,
        eye,
        std::slice::from_ref(&plan.segment),
        confidence,
        now_ns,
        style,
    )
}

/// The markers of what remains of a path of consecutive `segments` in `eye`'s image, in path
/// order.
///
/// What remains of each segment runs from where it is at `now_ns` (its start if it has not
/// begun) to its end; segments done by then (less than [`DONE_WITHIN_M`] left) give none.
/// The count is ⌈total remaining / spacing⌉, at most `max_markers`, and at least one per
/// segment left, so that every corner of the path, the grasp among them, is marked. Each
/// segment takes one and a share of the rest in proportion to its length; its `n` sit at k/n
/// of its remaining line, k = 1..=n, evenly in distance (a minimum-jerk segment is straight,
/// and even in phase would bunch them where the motion is slow), the last on its end, the
/// tool's own position not covered. Beyond `max_markers` segments the later ones are not
/// marked. One segment gives exactly the markers of a plan ([`markers`]). Points behind the
/// camera or outside the image are dropped.
pub fn path_markers(
    camera: &StereoCamera,
    eye: Eye,
    segments: &[MinJerk],
    confidence: f64,
    now_ns: u64,
    style: &MarkerStyle,
) -> Vec<Marker> {
    // An unvalidated style must not panic: the bounds are constants in order, and no more
    // legs are kept than markers.
    let most = style.max_markers.clamp(1, MAX_MARKERS);
    let legs: Vec<([f64; 3], [f64; 3], f64)> = segments
        .iter()
        .filter_map(|s| {
            let here = s.position(now_ns);
            let remaining = atmas_proto::vec3::distance(here, s.end);
            // Written so that a NaN remaining distance is done too.
            (remaining >= DONE_WITHIN_M).then_some((here, s.end, remaining))
        })
        .take(most)
        .collect();
    if legs.is_empty() {
        return Vec::new();
    }
    let total: f64 = legs.iter().map(|l| l.2).sum();
    let count = ((total / style.spacing_m).ceil().min(most as f64).max(0.0) as usize)
        .clamp(legs.len(), most);
    let lengths: Vec<f64> = legs.iter().map(|l| l.2).collect();
    let color = style.colour(confidence);
    let (width, height) = (f64::from(camera.width), f64::from(camera.height));
    legs.iter()
        .zip(share(count, &lengths))
        .flat_map(|(&(here, end, _), n)| {
            (1..=n).map(move |k| {
                let f = k as f64 / n as f64;
                // This form lands exactly on `end` at f = 1.
                let point: [f64; 3] = std::array::from_fn(|i| here[i] * (1.0 - f) + end[i] * f);
                point
            })
        })
        .filter_map(|point| {
            let center = project(camera, eye, point)?;
            if !((0.0..width).contains(&center[0]) && (0.0..height).contains(&center[1])) {
                return None;
            }
            let depth_m = depth(camera, point);
            let radius_px = (style.radius_m * camera.fx / depth_m)
                .min(style.max_radius_px)
                .max(style.min_radius_px);
            Some(Marker {
                center,
                radius_px,
                depth_m,
                color,
            })
        })
        .collect()
}

/// `count` markers shared between segments of these (positive) `lengths`: one each, the rest
/// in proportion to length, by largest remainder so the shares add up. `count` is at least
/// the number of segments.
fn share(count: usize, lengths: &[f64]) -> Vec<usize> {
    let total: f64 = lengths.iter().sum();
    let spare = count.saturating_sub(lengths.len());
    let ideal: Vec<f64> = lengths.iter().map(|l| spare as f64 * l / total).collect();
    let mut shares: Vec<usize> = ideal.iter().map(|x| x.floor() as usize).collect();
    let left = spare.saturating_sub(shares.iter().sum());
    let mut order: Vec<usize> = (0..lengths.len()).collect();
    let remainder = |i: usize| ideal[i] - ideal[i].floor();
    // Stable: of equal remainders, the earlier segment, nearer in time, gets the marker.
    order.sort_by(|&a, &b| remainder(b).total_cmp(&remainder(a)));
    for &i in order.iter().take(left) {
        shares[i] += 1;
    }
    shares.iter().map(|n| n + 1).collect()
}

/// The rectangle `[x_min, y_min, x_max, y_max]` (pixel coordinates) around the projection of
/// `goal`'s bounding box (its `size` centred on its pose, turned with it) in `eye`'s image;
/// `None` if any corner is behind the camera, as a rectangle around the rest would frame the
/// wrong thing.
pub fn item_box(camera: &StereoCamera, eye: Eye, goal: &Goal) -> Option<[f64; 4]> {
    let mut rect = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for corner in 0..8 {
        let half: [f64; 3] = std::array::from_fn(|i| {
            let sign = if corner & (1 << i) == 0 { -0.5 } else { 0.5 };
            sign * goal.size[i]
        });
        let offset = rotate(goal.pose.orientation, half);
        let point: [f64; 3] = std::array::from_fn(|i| goal.pose.position[i] + offset[i]);
        let [x, y] = project(camera, eye, point)?;
        rect = [
            rect[0].min(x),
            rect[1].min(y),
            rect[2].max(x),
            rect[3].max(y),
        ];
    }
    Some(rect)
}

/// Draws `overlay` over `image`, which is `eye`'s view through `overlay.scene.camera`: the
/// [`draw_path`] of [`Overlay::path`]. Without a plan there are no markers and without a
/// prediction no frame; whether a mode shows them (FTW does not) is the caller's decision.
pub fn draw(image: &mut Image, overlay: &Overlay<'_>, eye: Eye, style: &MarkerStyle) {
    draw_path(image, &overlay.path(), eye, style);
}

/// Draws `overlay` over `image`, which is `eye`'s view through `overlay.scene.camera`: a frame
/// around the framed item, then the path's markers on top, far ones first so near ones cover
/// them. Hard-edged discs (no anti-aliasing) with a dark ring, so they stay crisp through the
/// JPEG that follows and a test can find their colour at their centre. Without segments there
/// are no markers and without an item no frame.
pub fn draw_path(image: &mut Image, overlay: &PathOverlay<'_>, eye: Eye, style: &MarkerStyle) {
    let camera = &overlay.scene.camera;
    let colour = style.colour(overlay.confidence);
    if let Some(rect) = overlay.framed_goal().and_then(|g| item_box(camera, eye, g)) {
        draw_rectangle(image, rect, style, colour);
    }
    if !overlay.segments.is_empty() {
        let markers = path_markers(
            camera,
            eye,
            overlay.segments,
            overlay.confidence,
            overlay.now_ns,
            style,
        );
        draw_markers(image, markers, style);
    }
}

/// `frame` with `overlay` drawn on it, JPEG-encoded at `quality`: the [`compose_path`] of
/// [`Overlay::path`].
pub fn compose(
    frame: &CameraFrame,
    overlay: &Overlay<'_>,
    style: &MarkerStyle,
    quality: u8,
) -> Result<CameraFrame, Error> {
    compose_path(frame, &overlay.path(), style, quality)
}

/// `frame` with `overlay` drawn on it, JPEG-encoded at `quality`, for the operator to see.
/// Robot, eye, sequence number and capture stamp are the frame's, so the viewer's latency
/// still measures from capture. A frame of another size than the scene's camera is an
/// [`Error::FrameSize`]: its markers would be misplaced.
pub fn compose_path(
    frame: &CameraFrame,
    overlay: &PathOverlay<'_>,
    style: &MarkerStyle,
    quality: u8,
) -> Result<CameraFrame, Error> {
    let camera = &overlay.scene.camera;
    if (frame.width, frame.height) != (camera.width, camera.height) {
        return Err(Error::FrameSize {
            eye: frame.eye,
            seq: frame.seq,
            width: frame.width,
            height: frame.height,
            camera_width: camera.width,
            camera_height: camera.height,
        });
    }
    let mut image = Image::decode(frame)?;
    draw_path(&mut image, overlay, frame.eye, style);
    Ok(CameraFrame {
        robot: frame.robot.clone(),
        eye: frame.eye,
        seq: frame.seq,
        stamp_ns: frame.stamp_ns,
        encoding: Encoding::Jpeg,
        width: frame.width,
        height: frame.height,
        data: image.encode_jpeg(quality)?,
    })
}

/// Paints `markers` far to near, so that where they overlap the nearer one is in front, as
/// it would be in the scene.
fn draw_markers(image: &mut Image, mut markers: Vec<Marker>, style: &MarkerStyle) {
    markers.sort_by(|a, b| b.depth_m.total_cmp(&a.depth_m));
    for marker in &markers {
        draw_disc(image, marker, style);
    }
}

/// Paints the pixels whose centres lie within the marker's radius: the outer `outline_px` of
/// it dark, the rest its colour.
fn draw_disc(image: &mut Image, marker: &Marker, style: &MarkerStyle) {
    let [cx, cy] = marker.center;
    let r = marker.radius_px;
    let inner = (r - style.outline_px).max(0.0);
    let (r2, inner2) = (r * r, inner * inner);
    // `put` skips what falls outside.
    let (x0, x1) = (pixel_index((cx - r).floor()), pixel_index((cx + r).ceil()));
    let (y0, y1) = (pixel_index((cy - r).floor()), pixel_index((cy + r).ceil()));
    let x0 = x0.max(0);
    let y0 = y0.max(0);
    let x1 = x1.min(i64::from(image.width));
    let y1 = y1.min(i64::from(image.height));
    for y in y0..y1 {
        let dy = y as f64 + 0.5 - cy;
        for x in x0..x1 {
            let dx = x as f64 + 0.5 - cx;
            let d2 = dx * dx + dy * dy;
            if d2 <= inner2 {
                image.put(x, y, marker.color);
            } else if d2 <= r2 {
                image.put(x, y, style.outline_colour);
            }
        }
    }
}

/// Paints a `box_line_px` wide outline whose inner edge is `box_margin_px` outside `rect`.
fn draw_rectangle(image: &mut Image, rect: [f64; 4], style: &MarkerStyle, colour: [u8; 3]) {
    let margin = f64::from(style.box_margin_px);
    let line = i64::from(style.box_line_px);
    // Inner edge: the pixels just outside the margin.
    let left = pixel_index((rect[0] - margin).floor()) - 1;
    let top = pixel_index((rect[1] - margin).floor()) - 1;
    let right = pixel_index((rect[2] + margin).floor()) + 1;
    let bottom = pixel_index((rect[3] + margin).floor()) + 1;
    let (w, h) = (i64::from(image.width), i64::from(image.height));
    let (outer_left, outer_right) = (
        left.saturating_sub(line - 1),
        right.saturating_add(line - 1),
    );
    let (outer_top, outer_bottom) = (
        top.saturating_sub(line - 1),
        bottom.saturating_add(line - 1),
    );
    let rows = outer_top.max(0)..=outer_bottom.min(h - 1);
    let columns = outer_left.max(0)..=outer_right.min(w - 1);
    for y in rows.clone() {
        let horizontal = y <= top || y >= bottom;
        if horizontal {
            for x in columns.clone() {
                image.put(x, y, colour);
            }
        } else {
            for x in outer_left.max(0)..=left.min(w - 1) {
                image.put(x, y, colour);
            }
            for x in right.max(0)..=outer_right.min(w - 1) {
                image.put(x, y, colour);
            }
        }
    }
}

/// A pixel coordinate as an index, bounded far outside any image so that the arithmetic
/// around it cannot overflow however wild the projection (NaN gives 0).
fn pixel_index(v: f64) -> i64 {
    v.clamp(-1e9, 1e9) as i64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_add_up_give_every_leg_one_and_follow_the_lengths() {
        assert_eq!(share(9, &[0.32]), vec![9]);
        assert_eq!(share(3, &[0.5, 0.01, 0.01]), vec![1, 1, 1]);
        assert_eq!(share(12, &[0.4, 0.1, 0.2]), vec![6, 2, 4]);
        for (count, lengths) in [
            (12, vec![0.3, 0.02, 0.25, 0.001]),
            (5, vec![1.0, 1.0, 1.0, 1.0, 1.0]),
            (7, vec![0.1, 0.1, 0.1]),
        ] {
            let shares = share(count, &lengths);
            assert_eq!(shares.iter().sum::<usize>(), count, "{lengths:?}");
            assert!(shares.iter().all(|&n| n >= 1), "{shares:?}");
        }
        // Equal remainders go to the nearer leg.
        assert_eq!(share(7, &[0.1, 0.1, 0.1]), vec![3, 2, 2]);
    }

    #[test]
    fn the_colour_steps_at_the_documented_thresholds() {
        let s = MarkerStyle::default();
        assert_eq!((s.medium_from, s.high_from), (0.5, 0.8));
        for (c, colour) in [
            (0.0, s.low_colour),
            (0.4999, s.low_colour),
            (0.5, s.medium_colour),
            (0.7999, s.medium_colour),
            (0.8, s.high_colour),
            (1.0, s.high_colour),
            (f64::NAN, s.low_colour),
        ] {
            assert_eq!(s.colour(c), colour, "{c}");
        }
    }

    #[test]
    fn validate_names_the_bad_setting() {
        assert!(MarkerStyle::default().validate().is_ok());
        let d = MarkerStyle::default;
        let cases: [(MarkerStyle, &str); 13] = [
            (
                MarkerStyle {
                    spacing_m: 0.0,
                    ..d()
                },
                "spacing_m",
            ),
            (
                MarkerStyle {
                    spacing_m: f64::NAN,
                    ..d()
                },
                "spacing_m",
            ),
            (
                MarkerStyle {
                    max_markers: 0,
                    ..d()
                },
                "max_markers",
            ),
            (
                MarkerStyle {
                    max_markers: MAX_MARKERS + 1,
                    ..d()
                },
                "max_markers",
            ),
            (
                MarkerStyle {
                    radius_m: -0.01,
                    ..d()
                },
                "radius_m",
            ),
            (
                MarkerStyle {
                    outline_px: f64::INFINITY,
                    ..d()
                },
                "outline_px",
            ),
            (
                MarkerStyle {
                    min_radius_px: 1.5,
                    ..d()
                },
                "min_radius_px",
            ),
            (
                MarkerStyle {
                    max_radius_px: 2.0,
                    ..d()
                },
                "max_radius_px",
            ),
            (
                MarkerStyle {
                    medium_from: 1.5,
                    ..d()
                },
                "medium_from",
            ),
            (
                MarkerStyle {
                    high_from: 0.4,
                    ..d()
                },
                "high_from",
            ),
            (
                MarkerStyle {
                    high_from: f64::NAN,
                    ..d()
                },
                "high_from",
            ),
            (
                MarkerStyle {
                    box_line_px: 0,
                    ..d()
                },
                "box_line_px",
            ),
            (
                MarkerStyle {
                    box_margin_px: 1000,
                    ..d()
                },
                "box_margin_px",
            ),
        ];
        for (style, name) in cases {
            match style.validate() {
                Err(Error::Style { field, .. }) => assert_eq!(field, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }

    #[test]
    fn a_style_reads_from_toml_with_defaults_and_refuses_unknown_keys() {
        let text = toml::to_string(&MarkerStyle::default()).expect("serialises");
        let back: MarkerStyle = toml::from_str(&text).expect("parses");
        assert_eq!(back, MarkerStyle::default());
        let partial: MarkerStyle =
            toml::from_str("spacing_m = 0.02\nhigh_colour = [0, 255, 0]").expect("parses");
        assert_eq!(
            partial,
            MarkerStyle {
                spacing_m: 0.02,
                high_colour: [0, 255, 0],
                ..MarkerStyle::default()
            }
        );
        assert!(toml::from_str::<MarkerStyle>("spacing = 0.02").is_err());
    }

    #[test]
    fn shapes_off_the_edges_and_short_buffers_are_clipped_not_panics() {
        let style = MarkerStyle::default();
        let mut image = Image::filled(20, 10, [0; 3]);
        let marker = |center| Marker {
            center,
            radius_px: 6.0,
            depth_m: 1.0,
            color: [255; 3],
        };
        for center in [[0.0, 0.0], [19.9, 9.9], [-5.0, 5.0], [1e300, -1e300]] {
            draw_disc(&mut image, &marker(center), &style);
        }
        assert_eq!(image.pixel(0, 0), Some([255; 3]));
        assert_eq!(image.pixel(19, 9), Some([255; 3]));
        draw_rectangle(&mut image, [-1e300, 2.0, 1e300, 1e300], &style, [9; 3]);
        draw_rectangle(&mut image, [f64::NAN, f64::NAN, 3.0, 3.0], &style, [9; 3]);
        // A buffer shorter than its size claims.
        let mut short = Image {
            width: 20,
            height: 10,
            rgb: vec![0; 30],
        };
        draw_disc(&mut short, &marker([10.0, 5.0]), &style);
        draw_disc(&mut short, &marker([2.0, 0.0]), &style);
        assert_eq!(short.rgb.len(), 30);
        assert_eq!(short.pixel(15, 5), None);
        assert!(matches!(short.encode_jpeg(80), Err(Error::Encode { .. })));
        let wide = Image::filled(70_000, 1, [0; 3]);
        assert!(matches!(wide.encode_jpeg(80), Err(Error::Encode { .. })));
        assert_eq!(image.pixel_at([20.0, 0.0]), None);
        assert_eq!(image.pixel_at([-0.5, 0.0]), None);
        assert_eq!(image.pixel_at([f64::NAN, 0.0]), None);
        assert_eq!(image.pixel_at([19.99, 9.99]), Some([255; 3]));
    }

    #[test]
    fn a_disc_is_its_colour_inside_and_dark_at_its_rim() {
        let style = MarkerStyle::default();
        let mut image = Image::filled(40, 40, [128; 3]);
        let m = Marker {
            center: [20.0, 20.0],
            radius_px: 8.0,
            depth_m: 1.0,
            color: [1, 2, 3],
        };
        draw_disc(&mut image, &m, &style);
        assert_eq!(image.pixel(20, 20), Some([1, 2, 3]));
        assert_eq!(image.pixel(25, 20), Some([1, 2, 3]));
        // Pixel 27's centre is 7.5 px out: within the 1 px rim.
        assert_eq!(image.pixel(27, 20), Some(style.outline_colour));
        assert_eq!(image.pixel(28, 20), Some([128; 3]));
        assert_eq!(image.pixel(26, 26), Some([128; 3]));
    }

    #[test]
    fn nearer_markers_cover_farther_ones_whatever_the_order() {
        let style = MarkerStyle::default();
        let disc = |x, depth_m, color| Marker {
            center: [x, 10.0],
            radius_px: 6.0,
            depth_m,
            color,
        };
        let (near, far) = (disc(12.0, 0.5, [1; 3]), disc(8.0, 2.0, [2; 3]));
        for order in [vec![near, far], vec![far, near]] {
            let mut image = Image::filled(20, 20, [0; 3]);
            draw_markers(&mut image, order, &style);
            // Pixel 10 is inside both: the near one shows.
            assert_eq!(image.pixel(10, 10), Some([1; 3]));
            assert_eq!(image.pixel(4, 10), Some([2; 3]));
        }
    }

    #[test]
    fn a_grey_jpeg_decodes_to_rgb() {
        let mut data = Vec::new();
        jpeg_encoder::Encoder::new(&mut data, 90)
            .encode(&[77; 16 * 8], 16, 8, jpeg_encoder::ColorType::Luma)
            .expect("encodes");
        let frame = CameraFrame {
            robot: "r".into(),
            eye: Eye::Left,
            seq: 1,
            stamp_ns: 0,
            encoding: Encoding::Jpeg,
            width: 16,
            height: 8,
            data,
        };
        let image = Image::decode(&frame).expect("decodes");
        assert_eq!(image.rgb.len(), 16 * 8 * 3);
        assert!(image.rgb.iter().all(|&v| v.abs_diff(77) <= 1));
    }

    #[test]
    fn a_small_jpeg_claiming_a_huge_image_is_refused_before_decoding() {
        let mut data = Vec::new();
        jpeg_encoder::Encoder::new(&mut data, 90)
            .encode(&[77; 16 * 8 * 3], 16, 8, jpeg_encoder::ColorType::Rgb)
            .expect("encodes");
        // The baseline frame header: marker, length, precision, height, width.
        let sof = data
            .windows(2)
            .position(|w| w == [0xFF, 0xC0])
            .expect("a baseline JPEG has an SOF0");
        data[sof + 5..sof + 9].copy_from_slice(&[0xFF; 4]);
        let mut frame = CameraFrame {
            robot: "r".into(),
            eye: Eye::Right,
            seq: 9,
            stamp_ns: 0,
            encoding: Encoding::Jpeg,
            width: 16,
            height: 8,
            data,
        };
        // The frame says 16×8, the JPEG 65535×65535: refused on the JPEG's header.
        let err = Image::decode(&frame).expect_err("the sizes differ");
        assert!(
            matches!(&err, Error::Decode { seq: 9, reason, .. } if reason.contains("65535×65535")),
            "{err}"
        );
        // Both say 65535×65535: refused on the frame's header, past the cap.
        (frame.width, frame.height) = (65535, 65535);
        let err = Image::decode(&frame).expect_err("past the cap");
        assert!(
            matches!(&err, Error::Decode { reason, .. } if reason.contains("4096")),
            "{err}"
        );
    }
}
