//! The power of the repeated-measures ANOVA: the chance that a study of this many
//! participants detects an effect of a given size, as G*Power's "ANOVA: repeated measures,
//! within factors" computes it (sphericity assumed).

use statrs::distribution::{ContinuousCDF, FisherSnedecor};
use statrs::function::beta::beta_reg;

use crate::Error;

/// The design a power is computed for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Design {
    /// Participants.
    pub subjects: usize,
    /// Conditions each is measured under (the methods).
    pub conditions: usize,
    /// Correlation between a participant's measures under two conditions.
    pub correlation: f64,
    /// The significance level.
    pub alpha: f64,
}

/// The power of the one-way repeated-measures ANOVA of `design` to detect an effect of
/// Cohen's `f` (0.25 medium, 0.40 large): P(F > F_crit) under the noncentral F with
/// λ = f² · subjects · conditions / (1 − correlation).
pub fn rm_anova_power(design: &Design, f: f64) -> Result<f64, Error> {
    let Design {
        subjects,
        conditions,
        correlation,
        alpha,
    } = *design;
    if subjects < 2 || conditions < 2 {
        return Err(Error::TooFewObservations {
            test: "repeated-measures ANOVA power",
            needed: 2,
            got: subjects.min(conditions),
        });
    }
    for (what, value, ok) in [
        ("effect size f", f, f.is_finite() && f >= 0.0),
        (
            "correlation",
            correlation,
            (-1.0..1.0).contains(&correlation),
        ),
        ("alpha", alpha, alpha > 0.0 && alpha < 1.0),
    ] {
        if !ok {
            return Err(Error::Domain {
                what,
                must: "in its range (f ≥ 0, −1 ≤ correlation < 1, 0 < alpha < 1)",
                value,
            });
        }
    }
    let d1 = (conditions - 1) as f64;
    let d2 = ((subjects - 1) * (conditions - 1)) as f64;
    let lambda = f * f * (subjects * conditions) as f64 / (1.0 - correlation);
    let critical = FisherSnedecor::new(d1, d2)
        .map_err(|_| Error::Domain {
            what: "F degrees of freedom",
            must: "positive",
            value: d1.min(d2),
        })?
        .inverse_cdf(1.0 - alpha);
    Ok(noncentral_f_sf(critical, d1, d2, lambda))
}

/// P(F' > x) for the noncentral F with (`d1`, `d2`) degrees of freedom and noncentrality
/// `lambda`: the Poisson mixture of central betas, summed outwards from its largest term until
/// the terms left cannot change the result.
fn noncentral_f_sf(x: f64, d1: f64, d2: f64, lambda: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let y = d1 * x / (d1 * x + d2);
    let half = lambda / 2.0;
    let weight = |j: f64| (j * half.ln() - half - ln_factorial(j)).exp();
    let term = |j: f64| {
        let w = if half == 0.0 {
            if j == 0.0 { 1.0 } else { 0.0 }
        } else {
            weight(j)
        };
        w * beta_reg(d1 / 2.0 + j, d2 / 2.0, y)
    };
    let peak = half.floor();
    let mut cdf = term(peak);
    let mut mass = if half == 0.0 { 1.0 } else { weight(peak) };
    let mut j = peak + 1.0;
    while 1.0 - mass > 1e-15 && j < peak + 10_000.0 {
        let w = weight(j);
        cdf += term(j);
        mass += w;
        j += 1.0;
        if w < 1e-17 && j > half {
            break;
        }
    }
    let mut j = peak - 1.0;
    while j >= 0.0 {
        let w = weight(j);
        cdf += term(j);
        if w < 1e-17 {
            break;
        }
        j -= 1.0;
    }
    (1.0 - cdf).clamp(0.0, 1.0)
}

fn ln_factorial(j: f64) -> f64 {
    statrs::function::gamma::ln_gamma(j + 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(got: f64, expected: f64) {
        assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    }

    /// Against scipy 1.17.1: `ncf.sf(x, d1, d2, nc)`, and
    /// `ncf.sf(f.ppf(0.95, k-1, (n-1)(k-1)), k-1, (n-1)(k-1), f²·n·k/(1-0.5))`.
    #[test]
    fn the_noncentral_f_and_the_power_match_scipy() {
        close(noncentral_f_sf(3.5, 2.0, 12.0, 6.0), 0.524333475993249);
        close(noncentral_f_sf(1.2, 4.0, 30.0, 0.5), 0.39109737658378085);
        close(noncentral_f_sf(10.0, 2.0, 12.0, 40.0), 0.9324589467690343);
        let design = |subjects| Design {
            subjects,
            conditions: 3,
            correlation: 0.5,
            alpha: 0.05,
        };
        close(
            rm_anova_power(&design(7), 0.25).expect("power"),
            0.2304091549059364,
        );
        close(
            rm_anova_power(&design(7), 0.40).expect("power"),
            0.5215781980885767,
        );
        close(
            rm_anova_power(&design(30), 0.25).expect("power"),
            0.8414051380799844,
        );
        close(
            rm_anova_power(&design(30), 0.40).expect("power"),
            0.99823440394634,
        );
        let none = rm_anova_power(&design(7), 0.0).expect("power");
        assert!(
            (none - 0.05).abs() < 1e-6,
            "no effect is found as often as α: {none}"
        );
        assert!(rm_anova_power(&design(1), 0.25).is_err());
        assert!(
            rm_anova_power(
                &Design {
                    correlation: 1.0,
                    ..design(7)
                },
                0.25
            )
            .is_err()
        );
    }
}
