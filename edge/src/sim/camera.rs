//! The edge's stereo camera: what the node captures its frames through, and the simulated
//! camera that renders the scene it is shown.
//!
//! ```
//! use atmas_edge::{Camera, Chain, PANDA_HAND, SimCamera, View, World};
//! use atmas_proto::msg::{Encoding, Eye};
//!
//! let world = World::shelf("panda-1");
//! let scene = world.scene();
//! let panda = Chain::panda(PANDA_HAND)?;
//! let mut arm = Vec::new();
//! panda.bodies(&panda.mid_range(), &mut arm)?;
//!
//! let mut camera = SimCamera::new(*world.camera(), 80);
//! let [left, right] = camera.capture(&View { scene: &scene, arm: &arm, stamp_ns: 42 })?;
//! assert_eq!((left.eye, right.eye), (Eye::Left, Eye::Right));
//! assert_eq!((left.seq, left.stamp_ns, left.encoding), (1, 42, Encoding::Jpeg));
//! # Ok::<(), atmas_edge::Error>(())
//! ```

use atmas_proto::msg::{
    CameraFrame, Encoding, Eye, GoalId, MAX_FRAME_BYTES, Scene, StereoCamera, check_frame_size,
};

use crate::Error;
use crate::kinematics::geometry::Solid;
use crate::sim::render::{self, Renderer};

/// What a camera is shown at one instant. A real camera ignores it; the simulated one renders
/// it.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// The world: shelf, bin and the items where they are now.
    pub scene: &'a Scene,
    /// The arm's collision bodies in the base frame, with the index of their link.
    pub arm: &'a [(usize, Solid)],
    /// Capture time, Unix ns.
    pub stamp_ns: u64,
}

/// A calibrated stereo camera.
pub trait Camera: Send + std::fmt::Debug {
    /// The calibration its frames are taken with.
    fn calibration(&self) -> StereoCamera;

    /// One stereo pair, left then right, sharing one sequence number and the capture time.
    fn capture(&mut self, view: &View<'_>) -> Result<[CameraFrame; 2], Error>;
}

/// A stereo camera that renders the scene, the items and the arm, and encodes each eye's
/// image as JPEG.
///
/// It renders with its own calibration, not the scene's `camera`, which should be the same.
#[derive(Debug)]
pub struct SimCamera {
    calibration: StereoCamera,
    quality: u8,
    eyes: [Renderer; 2],
    seq: u64,
    /// Size of the last JPEG, so the next one's buffer rarely grows.
    jpeg_bytes: usize,
}

impl SimCamera {
    /// The colour of the arm's bodies before shading.
    pub const ARM_COLOUR: [u8; 3] = render::ARM;

    /// A camera with `calibration` encoding at JPEG `quality` (1 to 100; outside, the nearest).
    pub fn new(calibration: StereoCamera, quality: u8) -> Self {
        Self {
            calibration,
            quality: quality.clamp(1, 100),
            eyes: [
                Renderer::new(&calibration, Eye::Left),
                Renderer::new(&calibration, Eye::Right),
            ],
            seq: 0,
            jpeg_bytes: 0,
        }
    }

    /// The colour item `goal` is painted before shading: box (1) red, bottle (2) green, can
    /// (3) blue.
    pub fn item_colour(goal: GoalId) -> [u8; 3] {
        render::item_colour(goal)
    }
}

impl Camera for SimCamera {
    fn calibration(&self) -> StereoCamera {
        self.calibration
    }

    fn capture(&mut self, view: &View<'_>) -> Result<[CameraFrame; 2], Error> {
        // Receivers refuse frames beyond these bounds; better to say so here, once, than to
        // render and send frames nobody will show.
        check_frame_size(
            "camera.width",
            self.calibration.width,
            self.calibration.height,
        )
        .map_err(|e| Error::Camera {
            reason: e.to_string(),
        })?;
        let too_large = |side: u32| Error::Camera {
            reason: format!("a {side} px side is more than JPEG's 65535"),
        };
        let width =
            u16::try_from(self.calibration.width).map_err(|_| too_large(self.calibration.width))?;
        let height = u16::try_from(self.calibration.height)
            .map_err(|_| too_large(self.calibration.height))?;
        self.seq += 1;
        let mut frames = [Eye::Left, Eye::Right].map(|eye| CameraFrame {
            robot: view.scene.robot.clone(),
            eye,
            seq: self.seq,
            stamp_ns: view.stamp_ns,
            encoding: Encoding::Jpeg,
            width: self.calibration.width,
            height: self.calibration.height,
            data: Vec::new(),
        });
        for (frame, renderer) in frames.iter_mut().zip(&mut self.eyes) {
            let rgb = renderer.render(view.scene, view.arm);
            let mut data = Vec::with_capacity(self.jpeg_bytes + self.jpeg_bytes / 4);
            jpeg_encoder::Encoder::new(&mut data, self.quality)
                .encode(rgb, width, height, jpeg_encoder::ColorType::Rgb)
                .map_err(|e| Error::Camera {
                    reason: format!("JPEG encoding: {e}"),
                })?;
            if data.len() > MAX_FRAME_BYTES {
                return Err(Error::Camera {
                    reason: format!(
                        "a {} byte JPEG is more than a frame carries ({MAX_FRAME_BYTES}); \
                         lower the quality",
                        data.len()
                    ),
                });
            }
            self.jpeg_bytes = data.len();
            frame.data = data;
        }
        Ok(frames)
    }
}
