//! The scripted hand: an input device that plays hand poses from a CSV file.
//!
//! Columns `t,x,y,z` (seconds, metres in the operator's tracking frame) are required;
//! `qx,qy,qz,qw` (orientation) and `clutch` (1 held, 0 released) are optional, defaulting to no
//! rotation and held.

use atmas_proto::Error;
use atmas_proto::msg::Pose;
use atmas_proto::table::Table;

/// The hand script shipped with ATMAS, used when no file is configured.
pub const SHIPPED_HAND: &str = include_str!("../../assets/operator/hand.csv");

/// One scripted hand sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandSample {
    /// Seconds from the script's start.
    pub t: f64,
    /// Hand pose.
    pub hand: Pose,
    /// Clutch held.
    pub clutch: bool,
}

/// A parsed hand script.
#[derive(Debug, Clone, PartialEq)]
pub struct HandScript {
    samples: Vec<HandSample>,
}

impl HandScript {
    /// Parses a script; times must strictly increase, quaternions be unit, clutch be 0 or 1.
    pub fn from_csv(text: &str) -> Result<Self, Error> {
        let table = Table::parse(text, &["t", "x", "y", "z"])?;
        let rotated = ["qx", "qy", "qz", "qw"].iter().all(|c| table.has(c));
        let mut samples: Vec<HandSample> = Vec::with_capacity(table.len());
        for r in table.records() {
            let bad = |reason: String| Error::Csv {
                line: r.line(),
                reason,
            };
            let t = r.number("t")?;
            if samples.last().is_some_and(|s| t <= s.t) {
                return Err(bad(format!("t = {t} does not increase")));
            }
            let orientation = if rotated {
                let q = [
                    r.number("qx")?,
                    r.number("qy")?,
                    r.number("qz")?,
                    r.number("qw")?,
                ];
                let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
                if (norm - 1.0).abs() > 1e-3 {
                    return Err(bad(format!("quaternion norm {norm} is not 1")));
                }
                q
            } else {
                [0.0, 0.0, 0.0, 1.0]
            };
            let clutch = if table.has("clutch") {
                match r.text("clutch")? {
                    "1" => true,
                    "0" => false,
                    other => return Err(bad(format!("clutch = {other:?} is not 0 or 1"))),
                }
            } else {
                true
            };
            samples.push(HandSample {
                t,
                hand: Pose {
                    position: r.point()?,
                    orientation,
                },
                clutch,
            });
        }
        if samples.is_empty() {
            return Err(Error::Csv {
                line: 1,
                reason: "no samples".into(),
            });
        }
        Ok(Self { samples })
    }

    /// The samples, in time order.
    pub fn samples(&self) -> &[HandSample] {
        &self.samples
    }

    /// Seconds from the first sample to the last.
    pub fn duration(&self) -> f64 {
        self.samples[self.samples.len() - 1].t - self.samples[0].t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_optional_columns() {
        let s =
            HandScript::from_csv("t,x,y,z,qx,qy,qz,qw,clutch\n0,1,2,3,0,0,1,0,0\n").expect("valid");
        assert_eq!(s.samples()[0].hand.orientation, [0.0, 0.0, 1.0, 0.0]);
        assert!(!s.samples()[0].clutch);
        let plain = HandScript::from_csv("t,x,y,z\n0,1,2,3\n").expect("valid");
        assert!(plain.samples()[0].clutch);
    }

    #[test]
    fn refuses_bad_scripts() {
        assert!(HandScript::from_csv("t,x,y,z\n").is_err());
        assert!(HandScript::from_csv("t,x,y,z,clutch\n0,0,0,0,2\n").is_err());
        assert!(HandScript::from_csv("t,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,0\n").is_err());
        assert!(HandScript::from_csv("t,x,y,z\n1,0,0,0\n1,0,0,0\n").is_err());
    }

    #[test]
    fn the_shipped_script_parses() {
        let s = HandScript::from_csv(SHIPPED_HAND).expect("shipped asset is valid");
        assert!(s.duration() > 1.0);
    }
}
