//! The distributions the tests need: F and χ² from `statrs`, and the studentized range, which
//! no maintained crate has, by numerical integration of its definition.
//!
//! The studentized range `Q = R / S` is the range `R` of `k` independent standard normals over
//! an independent `S = √(χ²_ν / ν)`. Its CDF is
//!
//! ```text
//! P(Q ≤ q) = ∫₀^∞ f_ν(s) · W(q·s) ds,   W(w) = k ∫ φ(z) [Φ(z) − Φ(z − w)]^(k−1) dz
//! ```
//!
//! with `W` the CDF of the range of `k` normals and `f_ν` the density of `S`; both integrals
//! are taken by composite 16-point Gauss–Legendre over the region where the integrands are
//! above 10⁻¹⁴. For `ν = ∞`, `S = 1` and the CDF is `W(q)`.

use statrs::distribution::{ChiSquared, ContinuousCDF, FisherSnedecor};
use statrs::function::erf::erfc;
use statrs::function::gamma::ln_gamma;

use crate::Error;

/// Positive nodes of 16-point Gauss–Legendre on [−1, 1] (the rule is symmetric).
const GL_X: [f64; 8] = [
    0.095_012_509_837_637_44,
    0.281_603_550_779_258_9,
    0.458_016_777_657_227_4,
    0.617_876_244_402_643_7,
    0.755_404_408_355_003,
    0.865_631_202_387_831_8,
    0.944_575_023_073_232_6,
    0.989_400_934_991_649_9,
];
/// Their weights.
const GL_W: [f64; 8] = [
    0.189_450_610_455_068_5,
    0.182_603_415_044_923_6,
    0.169_156_519_395_002_5,
    0.149_595_988_816_576_7,
    0.124_628_971_255_533_9,
    0.095_158_511_682_492_8,
    0.062_253_523_938_647_9,
    0.027_152_459_411_754_1,
];

/// ∫ₐᵇ f over `panels` equal panels, 16 points each.
fn integrate(f: impl Fn(f64) -> f64, a: f64, b: f64, panels: usize) -> f64 {
    let h = (b - a) / panels as f64;
    let mut sum = 0.0;
    for p in 0..panels {
        let mid = a + h * (p as f64 + 0.5);
        let half = h / 2.0;
        for (x, w) in GL_X.iter().zip(GL_W) {
            sum += w * (f(mid - half * x) + f(mid + half * x));
        }
    }
    sum * h / 2.0
}

fn normal_cdf(x: f64) -> f64 {
    0.5 * erfc(-x / std::f64::consts::SQRT_2)
}

fn normal_pdf(x: f64) -> f64 {
    (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt()
}

/// P(range of `k` standard normals ≤ `w`).
fn range_cdf(w: f64, k: f64) -> f64 {
    if w <= 0.0 {
        return 0.0;
    }
    // φ(z) < 10⁻¹⁴ outside ±8.
    let inner = |z: f64| normal_pdf(z) * (normal_cdf(z) - normal_cdf(z - w)).powf(k - 1.0);
    (k * integrate(inner, -8.0, 8.0, 32)).clamp(0.0, 1.0)
}

/// The studentized range distribution of `k` means and `ν` error degrees of freedom
/// (`f64::INFINITY` for a known variance).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StudentizedRange {
    k: f64,
    df: f64,
}

impl StudentizedRange {
    /// The distribution for `k ≥ 2` groups and `df > 0` (possibly infinite).
    pub fn new(k: usize, df: f64) -> Result<Self, Error> {
        if k < 2 {
            return Err(Error::Domain {
                what: "k",
                must: "at least 2",
                value: k as f64,
            });
        }
        if df.is_nan() || df <= 0.0 {
            return Err(Error::Domain {
                what: "df",
                must: "positive",
                value: df,
            });
        }
        Ok(Self { k: k as f64, df })
    }

    /// P(Q ≤ q).
    pub fn cdf(&self, q: f64) -> f64 {
        if q.is_nan() {
            return f64::NAN;
        }
        if q <= 0.0 {
            return 0.0;
        }
        if q == f64::INFINITY {
            return 1.0;
        }
        if self.df.is_infinite() {
            return range_cdf(q, self.k);
        }
        let nu = self.df;
        let log_norm = std::f64::consts::LN_2 + nu / 2.0 * (nu / 2.0).ln() - ln_gamma(nu / 2.0);
        let density = |s: f64| {
            if s <= 0.0 {
                return 0.0;
            }
            (log_norm + (nu - 1.0) * s.ln() - nu * s * s / 2.0).exp()
        };
        // S has mean ≈ 1 and sd ≈ 1/√(2ν); its density is below 10⁻¹⁴ of its peak beyond ten
        // of those.
        let spread = 10.0 / (2.0 * nu).sqrt();
        let (lo, hi) = ((1.0 - spread).max(0.0), 1.0 + spread);
        integrate(|s| density(s) * range_cdf(q * s, self.k), lo, hi, 32).clamp(0.0, 1.0)
    }

    /// P(Q > q): the p-value of an observed studentized range `q`.
    pub fn sf(&self, q: f64) -> f64 {
        (1.0 - self.cdf(q)).clamp(0.0, 1.0)
    }

    /// The `p`-quantile, `0 < p < 1`.
    pub fn quantile(&self, p: f64) -> Result<f64, Error> {
        if !(p > 0.0 && p < 1.0) {
            return Err(Error::Domain {
                what: "p",
                must: "strictly between 0 and 1",
                value: p,
            });
        }
        let f = |q: f64| self.cdf(q) - p;
        let (mut a, mut b) = (0.0, 4.0);
        let (mut fa, mut fb) = (-p, f(b));
        while fb < 0.0 {
            (a, fa) = (b, fb);
            b *= 2.0;
            fb = f(b);
            if b > 1e6 {
                return Err(Error::Domain {
                    what: "p",
                    must: "a probability the distribution reaches",
                    value: p,
                });
            }
        }
        // Regula falsi, Illinois variant: the bracket always holds the root, and halving the
        // stale end's value keeps it from converging one-sidedly.
        let mut side = 0;
        for _ in 0..100 {
            let c = (a * fb - b * fa) / (fb - fa);
            let fc = f(c);
            if fc.abs() < 1e-13 || (b - a).abs() < 1e-12 * c.abs().max(1.0) {
                return Ok(c);
            }
            if fc * fb > 0.0 {
                (b, fb) = (c, fc);
                if side == -1 {
                    fa /= 2.0;
                }
                side = -1;
            } else {
                (a, fa) = (c, fc);
                if side == 1 {
                    fb /= 2.0;
                }
                side = 1;
            }
        }
        Ok((a * fb - b * fa) / (fb - fa))
    }
}

/// P(F > f) for F with (`d1`, `d2`) degrees of freedom: an ANOVA's p-value.
pub fn f_sf(f: f64, d1: f64, d2: f64) -> Result<f64, Error> {
    let dist = FisherSnedecor::new(d1, d2).map_err(|_| Error::Domain {
        what: "F degrees of freedom",
        must: "positive",
        value: d1.min(d2),
    })?;
    Ok(dist.sf(f))
}

/// P(χ² > x) for `df` degrees of freedom: Friedman's p-value.
pub fn chi2_sf(x: f64, df: f64) -> Result<f64, Error> {
    let dist = ChiSquared::new(df).map_err(|_| Error::Domain {
        what: "χ² degrees of freedom",
        must: "positive",
        value: df,
    })?;
    Ok(dist.sf(x))
}

#[cfg(test)]
mod tests {
    use super::*;
    use statrs::distribution::StudentsT;

    #[test]
    fn the_quadrature_is_exact_for_polynomials_up_to_degree_31() {
        assert!((integrate(|_| 1.0, -1.0, 1.0, 1) - 2.0).abs() < 1e-14);
        assert!((integrate(|x| x * x, -1.0, 1.0, 1) - 2.0 / 3.0).abs() < 1e-14);
        assert!((integrate(|x| x.powi(30), -1.0, 1.0, 1) - 2.0 / 31.0).abs() < 1e-13);
        assert!((integrate(f64::exp, 0.0, 1.0, 4) - (1f64.exp() - 1.0)).abs() < 1e-14);
    }

    /// Two means: Q = √2·|t|, so its quantiles are √2 times Student's t's.
    #[test]
    fn with_two_groups_it_is_a_scaled_t() {
        for df in [2.0, 5.0, 10.0, 20.0, 60.0, 200.0] {
            let q = StudentizedRange::new(2, df)
                .expect("valid")
                .quantile(0.95)
                .expect("q");
            let t = StudentsT::new(0.0, 1.0, df)
                .expect("valid")
                .inverse_cdf(0.975);
            assert!(
                (q - 2f64.sqrt() * t).abs() < 1e-6,
                "df {df}: {q} vs {}",
                2f64.sqrt() * t
            );
        }
        let z = 2f64.sqrt() * 1.959_963_984_540_054;
        let q = StudentizedRange::new(2, f64::INFINITY)
            .expect("valid")
            .quantile(0.95)
            .expect("q");
        assert!((q - z).abs() < 1e-6, "{q} vs {z}");
    }

    /// Upper 5 % and 1 % points of the studentized range from the published tables (Harter,
    /// 1960, as reprinted in Kirk's and Montgomery's texts), to their 3 decimals.
    #[test]
    fn quantiles_match_the_published_tables() {
        let table = [
            (0.95, 3, 10.0, 3.877),
            (0.95, 3, 20.0, 3.578),
            (0.95, 3, 60.0, 3.399),
            (0.95, 3, f64::INFINITY, 3.314),
            (0.95, 4, 12.0, 4.199),
            (0.95, 5, 30.0, 4.102),
            (0.95, 10, 20.0, 5.008),
            (0.99, 3, 10.0, 5.270),
            (0.99, 4, 24.0, 4.907),
        ];
        for (p, k, df, expected) in table {
            let q = StudentizedRange::new(k, df)
                .expect("valid")
                .quantile(p)
                .expect("q");
            assert!(
                (q - expected).abs() < 0.0015,
                "q({p}; {k}, {df}) = {q:.4}, the table has {expected}"
            );
        }
    }

    #[test]
    fn cdf_and_quantile_invert_each_other() {
        let d = StudentizedRange::new(3, 12.0).expect("valid");
        for p in [0.01, 0.3, 0.5, 0.9, 0.999] {
            let q = d.quantile(p).expect("q");
            assert!((d.cdf(q) - p).abs() < 1e-9);
        }
        assert_eq!(d.cdf(0.0), 0.0);
        assert_eq!(d.sf(f64::INFINITY), 0.0);
        assert!(d.quantile(1.0).is_err());
        assert!(StudentizedRange::new(1, 5.0).is_err());
        assert!(StudentizedRange::new(3, 0.0).is_err());
    }
}
