//! Dynamic movement primitives, Ginesi–Sansonetto–Fiorini (2021) formulation, in 3-D.
//!
//! Per dimension, with `D = 2√K` by default:
//! `τ v̇ = K(g − x) − D v − K(g − x0) s + K f(s)`, `τ ẋ = v`, `τ ṡ = −α s`, `s(0) = 1`,
//! `f(s) = Σ wᵢ ψᵢ(s) / Σ ψᵢ(s)`.
//!
//! Working in normalised time `t̂ = t/τ` removes τ: `x'' = K(g − x) − D x' − K(g − x0) s + K f`.
//! One DMP is learned from a *set* of demonstrations: each is resampled to a common phase grid,
//! its forcing term is mapped by roto-dilatation into the frame of the mean displacement, the
//! terms are averaged, and one least-squares problem gives the weights. (With a common grid the
//! basis matrix is the same for every demo, so the stacked least squares over all demos and the
//! least squares on their mean target have the same solution; the latter is D times cheaper.)
//! Rolling out to a new start and goal maps the forcing term back by the roto-dilatation from the
//! learned displacement to the new one; a zero displacement maps it to zero, never to NaN.

use atmas_proto::msg::{Basis, DmpParams, TimedPoint};
use nalgebra::{DMatrix, Matrix3, Vector3};

use crate::Error;

/// Learning settings; the defaults are Ginesi's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmpSettings {
    /// Spring constant K.
    pub k: f64,
    /// Damping D; `None` for critical damping `2√K`.
    pub d: Option<f64>,
    /// Canonical decay α.
    pub alpha: f64,
    /// Number of basis functions.
    pub bases: usize,
    /// Basis shape.
    pub basis: Basis,
    /// Points of the common phase grid demos are resampled to.
    pub grid: usize,
}

impl Default for DmpSettings {
    fn default() -> Self {
        Self {
            k: 1050.0,
            d: None,
            alpha: 4.0,
            bases: 50,
            basis: Basis::Gaussian,
            grid: 1000,
        }
    }
}

/// Displacements shorter than this (metres) count as "goal at start".
const MIN_DISPLACEMENT: f64 = 1e-6;

/// A learned 3-D DMP.
#[derive(Debug, Clone, PartialEq)]
pub struct Dmp {
    params: DmpParams,
}

fn vec3(p: [f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

/// The roto-dilatation taking displacement `from` to displacement `to`: the minimal rotation
/// between their directions, scaled by the ratio of their lengths. Zero when `to` is zero.
fn roto_dilatation(from: Vector3<f64>, to: Vector3<f64>) -> Matrix3<f64> {
    let (lf, lt) = (from.norm(), to.norm());
    if lt < MIN_DISPLACEMENT || lf < MIN_DISPLACEMENT {
        return Matrix3::zeros();
    }
    let (a, b) = (from / lf, to / lt);
    let c = a.dot(&b);
    let rotation = if c > -1.0 + 1e-12 {
        let v = a.cross(&b);
        let vx = v.cross_matrix();
        Matrix3::identity() + vx + vx * vx / (1.0 + c)
    } else {
        // Opposite directions: a half turn about any axis perpendicular to `a`.
        let helper = if a.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = a.cross(&helper).normalize();
        2.0 * u * u.transpose() - Matrix3::identity()
    };
    rotation * (lt / lf)
}

/// `exp(A h)` for `A = [[0, 1], [−K, −D]]`, by scaling and squaring a Taylor series.
fn step_matrix(k: f64, d: f64, h: f64) -> [[f64; 2]; 2] {
    let mul = |a: [[f64; 2]; 2], b: [[f64; 2]; 2]| -> [[f64; 2]; 2] {
        [
            [
                a[0][0] * b[0][0] + a[0][1] * b[1][0],
                a[0][0] * b[0][1] + a[0][1] * b[1][1],
            ],
            [
                a[1][0] * b[0][0] + a[1][1] * b[1][0],
                a[1][0] * b[0][1] + a[1][1] * b[1][1],
            ],
        ]
    };
    let norm = (k + d + 1.0) * h;
    let squarings = norm.log2().ceil().max(0.0) as i32 + 1;
    let scaled = h / 2f64.powi(squarings);
    let m = [[0.0, scaled], [-k * scaled, -d * scaled]];
    let mut sum = [[1.0, 0.0], [0.0, 1.0]];
    let mut term = sum;
    for n in 1..=18 {
        term = mul(term, m);
        let inv = 1.0 / n as f64;
        term = term.map(|row| row.map(|t| t * inv));
        for r in 0..2 {
            for c in 0..2 {
                sum[r][c] += term[r][c];
            }
        }
    }
    for _ in 0..squarings {
        sum = mul(sum, sum);
    }
    sum
}

/// The basis weights whose normalised mixture best fits the forcing `target` at each
/// `phase` of the grid, least squares.
fn fit_weights(
    phase: &[f64],
    target: &[Vector3<f64>],
    basis: Basis,
    centers: &[f64],
    widths: &[f64],
) -> Result<Vec<[f64; 3]>, Error> {
    let (m, bases) = (phase.len(), centers.len());
    let mut phi = DMatrix::<f64>::zeros(m, bases);
    for (i, &s) in phase.iter().enumerate() {
        let row: Vec<f64> = (0..bases)
            .map(|j| psi(basis, centers[j], widths[j], s))
            .collect();
        let sum: f64 = row.iter().sum();
        if sum > 0.0 {
            for (j, v) in row.into_iter().enumerate() {
                phi[(i, j)] = v / sum;
            }
        }
    }
    let rhs = DMatrix::from_fn(m, 3, |i, c| target[i][c]);
    let mut normal = phi.transpose() * &phi;
    // A whisper of ridge keeps bases the grid barely touches from making it singular.
    let ridge = 1e-10 * normal.trace().max(1e-300) / bases as f64;
    for j in 0..bases {
        normal[(j, j)] += ridge;
    }
    let weights = normal
        .cholesky()
        .ok_or_else(|| Error::DmpSettings("the basis matrix is singular".into()))?
        .solve(&(phi.transpose() * rhs));
    let weights: Vec<[f64; 3]> = (0..bases)
        .map(|j| [weights[(j, 0)], weights[(j, 1)], weights[(j, 2)]])
        .collect();
    if weights.iter().flatten().any(|w| !w.is_finite()) {
        return Err(Error::DmpSettings(
            "learning produced non-finite weights".into(),
        ));
    }
    Ok(weights)
}

/// Basis centres and widths in phase `s`: centres equally spaced in time from `s = 1` to
/// `s = e^{-α}`.
fn basis_layout(n: usize, alpha: f64, basis: Basis) -> (Vec<f64>, Vec<f64>) {
    let centers: Vec<f64> = (0..n)
        .map(|i| {
            let t = if n > 1 {
                i as f64 / (n - 1) as f64
            } else {
                0.0
            };
            (-alpha * t).exp()
        })
        .collect();
    let gap = |i: usize| -> f64 {
        if n < 2 {
            1.0
        } else if i + 1 < n {
            centers[i] - centers[i + 1]
        } else {
            centers[i - 1] - centers[i]
        }
    };
    let widths = (0..n)
        .map(|i| match basis {
            // Gaussian precision: one gap is one standard-ish width, as in Ginesi's code.
            Basis::Gaussian => 1.0 / (gap(i) * gap(i)),
            // Wendland support radius: wide enough that neighbours always overlap.
            Basis::Wendland => 2.0 * gap(i.saturating_sub(1)).max(gap(i)),
        })
        .collect();
    (centers, widths)
}

/// `ψᵢ(s)`, zero where it is negligible so callers can skip it.
#[inline]
fn psi(basis: Basis, center: f64, width: f64, s: f64) -> f64 {
    match basis {
        Basis::Gaussian => {
            let e = width * (s - center) * (s - center);
            if e > 50.0 { 0.0 } else { (-e).exp() }
        }
        Basis::Wendland => {
            let r = (s - center).abs() / width;
            if r >= 1.0 {
                0.0
            } else {
                let q = 1.0 - r;
                q * q * q * q * (4.0 * r + 1.0)
            }
        }
    }
}

/// Resamples `samples` at `m` points equally spaced in time.
fn resample(samples: &[TimedPoint], m: usize) -> Vec<Vector3<f64>> {
    let (t0, t1) = (samples[0].t, samples[samples.len() - 1].t);
    let mut j = 0;
    (0..m)
        .map(|k| {
            let t = t0 + (t1 - t0) * k as f64 / (m - 1) as f64;
            while j + 2 < samples.len() && samples[j + 1].t <= t {
                j += 1;
            }
            let (a, b) = (&samples[j], &samples[j + 1]);
            let w = ((t - a.t) / (b.t - a.t)).clamp(0.0, 1.0);
            vec3(a.p) * (1.0 - w) + vec3(b.p) * w
        })
        .collect()
}

/// Checks one demonstration for learning: ≥ 3 samples, finite, time strictly increasing,
/// goal away from start.
pub fn check_demo(id: &str, samples: &[TimedPoint]) -> Result<(), Error> {
    let bad = |reason: String| Error::Demo {
        id: id.to_owned(),
        reason,
    };
    if samples.len() < 3 {
        return Err(bad(format!("{} samples, need at least 3", samples.len())));
    }
    for (i, s) in samples.iter().enumerate() {
        if !(s.t.is_finite() && s.p.iter().all(|v| v.is_finite())) {
            return Err(bad(format!("sample {i} is not finite")));
        }
        if i > 0 && s.t <= samples[i - 1].t {
            return Err(bad(format!("time does not increase at sample {i}")));
        }
    }
    let d = vec3(samples[samples.len() - 1].p) - vec3(samples[0].p);
    if d.norm() < MIN_DISPLACEMENT {
        return Err(bad("its goal is its start (g = x0)".into()));
    }
    Ok(())
}

impl Dmp {
    /// Learns one DMP from a set of demonstrations of possibly different length, speed, start
    /// and end.
    pub fn learn(demos: &[(&str, &[TimedPoint])], settings: &DmpSettings) -> Result<Dmp, Error> {
        let DmpSettings {
            k, alpha, bases, ..
        } = *settings;
        let d = settings.d.unwrap_or(2.0 * k.sqrt());
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !(positive(k) && positive(d) && positive(alpha)) || bases == 0 || settings.grid < 3 {
            return Err(Error::DmpSettings(format!("{settings:?}")));
        }
        if demos.is_empty() {
            return Err(Error::NoDemos);
        }
        for (id, samples) in demos {
            check_demo(id, samples)?;
        }
        let m = settings.grid;
        let n = demos.len() as f64;
        let x0_ref = demos
            .iter()
            .map(|(_, s)| vec3(s[0].p))
            .sum::<Vector3<f64>>()
            / n;
        let g_ref = demos
            .iter()
            .map(|(_, s)| vec3(s[s.len() - 1].p))
            .sum::<Vector3<f64>>()
            / n;
        if (g_ref - x0_ref).norm() < MIN_DISPLACEMENT {
            return Err(Error::Demo {
                id: "<mean>".into(),
                reason: "the demonstrations' mean goal is their mean start".into(),
            });
        }
        let tau = demos
            .iter()
            .map(|(_, s)| s[s.len() - 1].t - s[0].t)
            .sum::<f64>()
            / n;

        let h = 1.0 / (m - 1) as f64;
        let phase: Vec<f64> = (0..m).map(|i| (-alpha * i as f64 * h).exp()).collect();
        // Mean forcing target in the reference frame.
        let mut target = vec![Vector3::zeros(); m];
        for (_, samples) in demos {
            let x = resample(samples, m);
            let (x0, g) = (x[0], x[m - 1]);
            let to_ref = roto_dilatation(g - x0, g_ref - x0_ref);
            for i in 0..m {
                let (lo, hi) = (i.saturating_sub(1), (i + 1).min(m - 1));
                let dx = (x[hi] - x[lo]) / ((hi - lo) as f64 * h);
                let ddx = if i == 0 || i == m - 1 {
                    // One-sided at the ends: the second difference of the nearest interior point.
                    let c = i.clamp(1, m - 2);
                    (x[c + 1] - 2.0 * x[c] + x[c - 1]) / (h * h)
                } else {
                    (x[i + 1] - 2.0 * x[i] + x[i - 1]) / (h * h)
                };
                let f = (ddx + d * dx) / k - (g - x[i]) + (g - x0) * phase[i];
                target[i] += to_ref * f / n;
            }
        }

        let (centers, widths) = basis_layout(bases, alpha, settings.basis);
        let weights = fit_weights(&phase, &target, settings.basis, &centers, &widths)?;
        Ok(Dmp {
            params: DmpParams {
                k,
                d,
                alpha,
                tau,
                basis: settings.basis,
                centers,
                widths,
                weights,
                x0: x0_ref.into(),
                goal: g_ref.into(),
            },
        })
    }

    /// A DMP from stored parameters.
    pub fn from_params(params: DmpParams) -> Result<Dmp, Error> {
        let n = params.centers.len();
        if n == 0 || params.widths.len() != n || params.weights.len() != n {
            return Err(Error::DmpSettings(
                "centres, widths and weights differ".into(),
            ));
        }
        Ok(Dmp { params })
    }

    /// Its parameters.
    pub fn params(&self) -> &DmpParams {
        &self.params
    }

    /// The forcing term at phase `s`, in the learned frame.
    fn forcing(&self, s: f64) -> Vector3<f64> {
        let p = &self.params;
        let (mut num, mut den) = (Vector3::zeros(), 0.0);
        for ((&c, &w), weight) in p.centers.iter().zip(&p.widths).zip(&p.weights) {
            let v = psi(p.basis, c, w, s);
            if v > 0.0 {
                num += vec3(*weight) * v;
                den += v;
            }
        }
        if den > 0.0 { num / den } else { num }
    }

    /// Rolls out `steps` samples, equally spaced over the duration τ, from `start` to `goal`.
    ///
    /// Each step is integrated exactly for the spring-damper, with the forcing held at its
    /// mid-step value: `x'' = −K(x − u) − D x'` with `u = g + f(s) − (g − x0)s` has the exact
    /// discrete solution `[x − u, x'] ← Φ [x − u, x']`, `Φ = exp(A h)`, which needs neither
    /// substeps for the stiff default K nor more than one forcing evaluation a step.
    pub fn rollout(&self, start: [f64; 3], goal: [f64; 3], steps: usize) -> Vec<[f64; 3]> {
        let p = &self.params;
        let (x0, g) = (vec3(start), vec3(goal));
        let to_new = roto_dilatation(vec3(p.goal) - vec3(p.x0), g - x0);
        let steps = steps.max(2);
        let h = 1.0 / (steps - 1) as f64;
        let phi = step_matrix(p.k, p.d, h);
        let (mut x, mut v) = (x0, Vector3::zeros());
        let mut out = Vec::with_capacity(steps);
        out.push(start);
        for i in 1..steps {
            let s = (-p.alpha * (i as f64 - 0.5) * h).exp();
            let u = g + to_new * self.forcing(s) - (g - x0) * s;
            let e = x - u;
            x = u + e * phi[0][0] + v * phi[0][1];
            v = e * phi[1][0] + v * phi[1][1];
            out.push(x.into());
        }
        out
    }

    /// Rolls out between the start and goal it was learned with.
    pub fn rollout_learned(&self, steps: usize) -> Vec<[f64; 3]> {
        self.rollout(self.params.x0, self.params.goal, steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn min_jerk(start: [f64; 3], end: [f64; 3], duration: f64, n: usize) -> Vec<TimedPoint> {
        (0..n)
            .map(|i| {
                let tau = i as f64 / (n - 1) as f64;
                let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
                TimedPoint {
                    t: 0.25 + tau * duration,
                    p: std::array::from_fn(|j| start[j] + (end[j] - start[j]) * s),
                }
            })
            .collect()
    }

    fn rmse(a: &[[f64; 3]], b: &[Vector3<f64>]) -> f64 {
        let sum: f64 = a
            .iter()
            .zip(b)
            .map(|(p, q)| (vec3(*p) - q).norm_squared())
            .sum();
        (sum / a.len() as f64).sqrt()
    }

    fn reproduces_min_jerk(settings: DmpSettings) {
        // Different lengths, speeds, starts and ends.
        let demos = [
            min_jerk([0.30, 0.00, 0.45], [0.65, 0.20, 0.40], 2.0, 400),
            min_jerk([0.25, -0.05, 0.50], [0.66, 0.22, 0.38], 2.6, 900),
            min_jerk([0.32, 0.04, 0.42], [0.63, 0.18, 0.41], 1.5, 1300),
        ];
        let named: Vec<(&str, &[TimedPoint])> = demos
            .iter()
            .enumerate()
            .map(|(i, d)| (["a", "b", "c"][i], d.as_slice()))
            .collect();
        let dmp = Dmp::learn(&named, &settings).expect("learns");
        for demo in &demos {
            let (start, end) = (demo[0].p, demo[demo.len() - 1].p);
            let got = dmp.rollout(start, end, 1000);
            let want = resample(demo, 1000);
            let extent = (vec3(end) - vec3(start)).norm();
            let err = rmse(&got, &want);
            assert!(
                err < 0.01 * extent,
                "{:?}: RMSE {err} of extent {extent}",
                settings.basis
            );
            let miss = (vec3(got[999]) - vec3(end)).norm();
            assert!(
                miss < 1e-3,
                "{:?}: endpoint off by {miss} m",
                settings.basis
            );
        }
    }

    #[test]
    fn reproduces_minimum_jerk_demos_gaussian() {
        reproduces_min_jerk(DmpSettings::default());
    }

    #[test]
    fn reproduces_minimum_jerk_demos_wendland() {
        reproduces_min_jerk(DmpSettings {
            basis: Basis::Wendland,
            ..DmpSettings::default()
        });
    }

    #[test]
    fn demos_of_a_known_dmp_give_back_its_rollout() {
        let (centers, widths) = basis_layout(20, 4.0, Basis::Gaussian);
        // Weights `(g − x0)·cᵢ` make f(s) ≈ (g − x0)s, cancelling the `−K(g − x0)s` term so that
        // each rollout ends on its goal, as a demonstration does; a bump that fades out before
        // the end gives the path its shape.
        let (x0, goal) = ([0.3, 0.0, 0.4], [0.6, 0.2, 0.4]);
        let weights = (0..20)
            .map(|i| {
                let x = i as f64;
                let fade = ((16.0 - x) / 16.0).max(0.0);
                let bump = [
                    0.1 * fade * (x * 0.7).sin(),
                    0.08 * fade * (x * 0.3).cos(),
                    -0.05 * fade * (x * 0.5).sin(),
                ];
                std::array::from_fn(|j| (goal[j] - x0[j]) * centers[i] + bump[j])
            })
            .collect();
        let known = Dmp::from_params(DmpParams {
            k: 1050.0,
            d: 2.0 * 1050f64.sqrt(),
            alpha: 4.0,
            tau: 2.0,
            basis: Basis::Gaussian,
            centers,
            widths,
            weights,
            x0,
            goal,
        })
        .expect("valid params");
        let timed = |points: Vec<[f64; 3]>, duration: f64| -> Vec<TimedPoint> {
            let n = points.len();
            points
                .into_iter()
                .enumerate()
                .map(|(i, p)| TimedPoint {
                    t: duration * i as f64 / (n - 1) as f64,
                    p,
                })
                .collect()
        };
        let demos = [
            timed(known.rollout([0.3, 0.0, 0.4], [0.6, 0.2, 0.4], 2000), 2.0),
            timed(
                known.rollout([0.28, 0.02, 0.42], [0.62, 0.18, 0.41], 1500),
                3.0,
            ),
        ];
        let named: Vec<(&str, &[TimedPoint])> =
            vec![("a", demos[0].as_slice()), ("b", demos[1].as_slice())];
        let learned = Dmp::learn(
            &named,
            &DmpSettings {
                bases: 20,
                ..DmpSettings::default()
            },
        )
        .expect("learns");
        let (start, goal) = ([0.35, -0.05, 0.45], [0.55, 0.25, 0.35]);
        let want: Vec<Vector3<f64>> = known
            .rollout(start, goal, 1000)
            .into_iter()
            .map(vec3)
            .collect();
        let err = rmse(&learned.rollout(start, goal, 1000), &want);
        let extent = (vec3(goal) - vec3(start)).norm();
        assert!(err < 2e-3 * extent, "RMSE {err}");
    }

    #[test]
    fn the_step_matrix_is_the_exact_critically_damped_solution() {
        let (k, h) = (1050.0f64, 1e-3);
        let w = k.sqrt();
        let phi = step_matrix(k, 2.0 * w, h);
        let e = (-w * h).exp();
        let exact = [
            [e * (1.0 + w * h), e * h],
            [-e * w * w * h, e * (1.0 - w * h)],
        ];
        for r in 0..2 {
            for c in 0..2 {
                assert!(
                    (phi[r][c] - exact[r][c]).abs() < 1e-12,
                    "{phi:?} vs {exact:?}"
                );
            }
        }
    }

    #[test]
    fn degenerate_demos_are_typed_errors() {
        let still = vec![
            TimedPoint {
                t: 0.0,
                p: [0.1; 3],
            },
            TimedPoint {
                t: 1.0,
                p: [0.1; 3],
            },
            TimedPoint {
                t: 2.0,
                p: [0.1; 3],
            },
        ];
        let one = vec![TimedPoint {
            t: 0.0,
            p: [0.1; 3],
        }];
        let settings = DmpSettings::default();
        for demo in [still, one] {
            match Dmp::learn(&[("d", demo.as_slice())], &settings) {
                Err(Error::Demo { id, .. }) => assert_eq!(id, "d"),
                other => panic!("expected a demo error, got {other:?}"),
            }
        }
        assert!(matches!(Dmp::learn(&[], &settings), Err(Error::NoDemos)));
    }

    #[test]
    fn a_goal_at_the_start_rolls_out_finite_and_still() {
        let demo = min_jerk([0.3, 0.0, 0.4], [0.6, 0.2, 0.4], 2.0, 200);
        let dmp = Dmp::learn(&[("a", demo.as_slice())], &DmpSettings::default()).expect("learns");
        for goal in [[0.5, 0.1, 0.3], [0.5 + 1e-9, 0.1, 0.3]] {
            let path = dmp.rollout([0.5, 0.1, 0.3], goal, 500);
            assert!(path.iter().flatten().all(|v| v.is_finite()));
            assert!(path.iter().all(|p| (vec3(*p) - vec3(goal)).norm() < 1e-6));
        }
        // And a goal opposite to the learned direction still arrives.
        let back = dmp.rollout([0.6, 0.2, 0.4], [0.3, 0.0, 0.4], 1000);
        assert!((vec3(back[999]) - Vector3::new(0.3, 0.0, 0.4)).norm() < 1e-3);
    }
}
