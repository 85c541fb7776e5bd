//! The replay driver: plays back a recorded end-effector trajectory (`t,x,y,z`).

use atmas_proto::msg::{ControlMode, Gripper, Pose, TimedPoint};

use crate::driver::{Driver, Measurement};

/// Plays back a recorded trajectory, interpolating linearly between samples.
#[derive(Debug, Clone)]
pub struct Replay {
    samples: Vec<TimedPoint>,
    looped: bool,
    clock: f64,
    cursor: usize,
}

/// The recorded reach shipped with ATMAS, used when no trajectory file is configured.
pub const SHIPPED_REACH: &str = include_str!("../../../assets/replay/reach.csv");

impl Replay {
    /// Replays `samples` (at least two, times strictly increasing, as
    /// [`atmas_proto::table::trajectory`] returns them), from its first time on.
    pub fn new(samples: Vec<TimedPoint>, looped: bool) -> Self {
        let clock = samples.first().map_or(0.0, |s| s.t);
        Self {
            samples,
            looped,
            clock,
            cursor: 0,
        }
    }

    /// Parses and replays a `t,x,y,z` CSV text.
    pub fn from_csv(text: &str, looped: bool) -> Result<Self, atmas_proto::Error> {
        Ok(Self::new(atmas_proto::table::trajectory(text)?, looped))
    }

    /// Position at the current replay time.
    fn position(&mut self) -> [f64; 3] {
        let s = &self.samples;
        // Time only moves forward, so the segment search resumes where it left off.
        while self.cursor + 2 < s.len() && s[self.cursor + 1].t <= self.clock {
            self.cursor += 1;
        }
        let (a, b) = (s[self.cursor], s[(self.cursor + 1).min(s.len() - 1)]);
        let span = b.t - a.t;
        let w = if span > 0.0 {
            ((self.clock - a.t) / span).clamp(0.0, 1.0)
        } else {
            1.0
        };
        std::array::from_fn(|i| a.p[i] + (b.p[i] - a.p[i]) * w)
    }
}

impl Driver for Replay {
    fn mode(&self) -> ControlMode {
        ControlMode::Replay
    }

    fn step(&mut self, dt: f64) -> Measurement {
        let (first, last) = (self.samples[0].t, self.samples[self.samples.len() - 1].t);
        self.clock += dt;
        if self.clock > last {
            if self.looped {
                self.clock = first + (self.clock - first) % (last - first);
                self.cursor = 0;
            } else {
                self.clock = last;
            }
        }
        Measurement {
            joints: Vec::new(),
            ee: Pose::at(self.position()),
            gripper: Gripper {
                opening: 1.0,
                holding: None,
            },
            world: None,
        }
    }

    fn arm(&mut self) -> Option<&mut dyn crate::driver::Arm> {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn replay(looped: bool) -> Replay {
        Replay::from_csv("t,x,y,z\n0,0,0,0\n1,1,0,0\n2,1,2,0\n", looped).expect("valid")
    }

    #[test]
    fn interpolates_between_samples() {
        let mut r = replay(false);
        assert_eq!(r.step(0.0).ee.position, [0.0, 0.0, 0.0]);
        assert_eq!(r.step(0.5).ee.position, [0.5, 0.0, 0.0]);
        assert_eq!(r.step(1.0).ee.position, [1.0, 1.0, 0.0]);
        assert_eq!(r.step(0.5).ee.position, [1.0, 2.0, 0.0]);
        // Holds the last sample once done.
        assert_eq!(r.step(10.0).ee.position, [1.0, 2.0, 0.0]);
    }

    #[test]
    fn loops_when_asked() {
        let mut r = replay(true);
        assert_eq!(r.step(2.5).ee.position, [0.5, 0.0, 0.0]);
        assert_eq!(r.step(1.0).ee.position, [1.0, 1.0, 0.0]);
    }

    #[test]
    fn the_shipped_reach_parses() {
        let r = Replay::from_csv(SHIPPED_REACH, true).expect("shipped asset is valid");
        assert!(r.samples.len() > 100);
    }
}
