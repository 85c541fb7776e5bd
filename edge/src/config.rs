//! The edge's configuration (the `[edge]` table of a node config file).

use std::path::PathBuf;

use atmas_proto::msg::{MAX_FRAME_SIDE, StereoCamera};
use serde::{Deserialize, Serialize};

use crate::Error;
use crate::driver::Driver;
use crate::replay::{Replay, SHIPPED_REACH};
use crate::world::default_camera;

/// How the edge node runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EdgeConfig {
    /// Site the robot belongs to.
    pub site: String,
    /// Robot id, unique within the site.
    pub robot: String,
    /// Control-loop rate, Hz.
    pub rate_hz: f64,
    /// Seconds between health reports.
    pub health_period_s: f64,
    /// The robot driver.
    pub driver: DriverConfig,
    /// The stereo camera.
    pub camera: CameraConfig,
}

impl Default for EdgeConfig {
    fn default() -> Self {
        Self {
            site: "lab".into(),
            robot: "panda-1".into(),
            rate_hz: 500.0,
            health_period_s: 1.0,
            driver: DriverConfig::default(),
            camera: CameraConfig::default(),
        }
    }
}

/// The edge's stereo camera (the simulated one, for now).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Whether to capture and publish frames at all.
    pub enabled: bool,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Stereo pairs per second.
    pub rate_hz: f64,
    /// JPEG quality, 1 to 100.
    pub jpeg_quality: u8,
}

impl Default for CameraConfig {
    fn default() -> Self {
        let camera = default_camera();
        Self {
            enabled: true,
            width: camera.width,
            height: camera.height,
            rate_hz: 30.0,
            jpeg_quality: 80,
        }
    }
}

impl CameraConfig {
    /// The default camera's calibration at this image size: the same field of view, so the
    /// focal lengths and the principal point scale with the sides.
    pub fn calibration(&self) -> StereoCamera {
        let camera = default_camera();
        let sx = f64::from(self.width) / f64::from(camera.width);
        let sy = f64::from(self.height) / f64::from(camera.height);
        StereoCamera {
            width: self.width,
            height: self.height,
            fx: camera.fx * sx,
            fy: camera.fy * sy,
            cx: camera.cx * sx,
            cy: camera.cy * sy,
            ..camera
        }
    }

    fn validate(&self) -> Result<(), Error> {
        for (field, side) in [("camera.width", self.width), ("camera.height", self.height)] {
            // Also keeps within JPEG's 65535 px.
            if side == 0 || side > MAX_FRAME_SIDE {
                return Err(Error::Config {
                    field,
                    reason: format!("{side} px is outside 1..={MAX_FRAME_SIDE}"),
                });
            }
        }
        if !(self.rate_hz.is_finite() && (0.1..=120.0).contains(&self.rate_hz)) {
            return Err(Error::Config {
                field: "camera.rate_hz",
                reason: format!("{} is outside 0.1..=120 Hz", self.rate_hz),
            });
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return Err(Error::Config {
                field: "camera.jpeg_quality",
                reason: format!("{} is outside 1..=100", self.jpeg_quality),
            });
        }
        Ok(())
    }
}

/// Which robot driver to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DriverConfig {
    /// Replay a recorded end-effector trajectory.
    Replay {
        /// A `t,x,y,z` CSV file; the shipped reach when absent.
        #[serde(default)]
        file: Option<PathBuf>,
        /// Start over at the end.
        #[serde(default = "yes")]
        looped: bool,
    },
}

fn yes() -> bool {
    true
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig::Replay {
            file: None,
            looped: true,
        }
    }
}

impl DriverConfig {
    /// Builds the driver.
    pub fn build(&self) -> Result<Box<dyn Driver>, Error> {
        match self {
            DriverConfig::Replay { file: None, looped } => Ok(Box::new(
                Replay::from_csv(SHIPPED_REACH, *looped).map_err(|source| Error::Trajectory {
                    path: "<shipped reach>".into(),
                    source,
                })?,
            )),
            DriverConfig::Replay {
                file: Some(path),
                looped,
            } => {
                let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
                    path: path.clone(),
                    source,
                })?;
                let replay =
                    Replay::from_csv(&text, *looped).map_err(|source| Error::Trajectory {
                        path: path.clone(),
                        source,
                    })?;
                Ok(Box::new(replay))
            }
        }
    }
}

impl EdgeConfig {
    /// Checks every setting, naming the first bad one.
    pub fn validate(&self) -> Result<(), Error> {
        atmas_proto::validate::id("site", &self.site)?;
        atmas_proto::validate::id("robot", &self.robot)?;
        if !(self.rate_hz.is_finite() && (1.0..=10_000.0).contains(&self.rate_hz)) {
            return Err(Error::Config {
                field: "rate_hz",
                reason: format!("{} is outside 1..=10000 Hz", self.rate_hz),
            });
        }
        if !(self.health_period_s.is_finite() && self.health_period_s >= 0.01) {
            return Err(Error::Config {
                field: "health_period_s",
                reason: format!(
                    "{} is not a period of at least 0.01 s",
                    self.health_period_s
                ),
            });
        }
        self.camera.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_camera_config_gives_the_default_calibration() {
        let config = EdgeConfig::default();
        config.validate().expect("the defaults are valid");
        assert_eq!(config.camera.calibration(), default_camera());
    }

    #[test]
    fn the_calibration_scales_with_the_image_size() {
        let half = CameraConfig {
            width: 320,
            height: 240,
            ..CameraConfig::default()
        };
        let (full, small) = (default_camera(), half.calibration());
        assert_eq!((small.width, small.height), (320, 240));
        assert_eq!(
            [small.fx, small.fy, small.cx, small.cy],
            [full.fx, full.fy, full.cx, full.cy].map(|v| v / 2.0)
        );
        assert_eq!((small.pose, small.baseline_m), (full.pose, full.baseline_m));
    }

    #[test]
    fn bad_camera_settings_name_the_setting() {
        let bad = [
            (
                CameraConfig {
                    width: 0,
                    ..CameraConfig::default()
                },
                "camera.width",
            ),
            (
                CameraConfig {
                    height: MAX_FRAME_SIDE + 1,
                    ..CameraConfig::default()
                },
                "camera.height",
            ),
            (
                CameraConfig {
                    rate_hz: f64::NAN,
                    ..CameraConfig::default()
                },
                "camera.rate_hz",
            ),
            (
                CameraConfig {
                    jpeg_quality: 0,
                    ..CameraConfig::default()
                },
                "camera.jpeg_quality",
            ),
        ];
        for (camera, name) in bad {
            let config = EdgeConfig {
                camera,
                ..EdgeConfig::default()
            };
            match config.validate() {
                Err(Error::Config { field, .. }) => assert_eq!(field, name),
                other => panic!("{name}: {other:?}"),
            }
        }
    }
}
