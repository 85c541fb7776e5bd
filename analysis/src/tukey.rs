//! Tukey's honestly significant difference between every pair of groups, as
//! `scipy.stats.tukey_hsd` computes it (Tukey–Kramer for unequal sizes).

use crate::dist::StudentizedRange;
use crate::{Error, check_finite};

/// One pair's comparison.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Comparison {
    /// The first group's index.
    pub a: usize,
    /// The second group's index.
    pub b: usize,
    /// mean(a) − mean(b).
    pub difference: f64,
    /// The family-wise p-value of the difference.
    pub p: f64,
    /// The simultaneous confidence interval of the difference.
    pub ci: (f64, f64),
}

/// Every pair `a < b` of `groups`, with simultaneous intervals at `confidence` (0.95).
pub fn tukey_hsd(groups: &[&[f64]], confidence: f64) -> Result<Vec<Comparison>, Error> {
    const TEST: &str = "Tukey HSD";
    let k = groups.len();
    if k < 2 {
        return Err(Error::TooFewGroups {
            test: TEST,
            needed: 2,
            got: k,
        });
    }
    for g in groups {
        if g.is_empty() {
            return Err(Error::TooFewObservations {
                test: TEST,
                needed: 1,
                got: 0,
            });
        }
        check_finite("an observation", g)?;
    }
    let total: usize = groups.iter().map(|g| g.len()).sum();
    let df = (total - k) as f64;
    if df < 1.0 {
        return Err(Error::TooFewObservations {
            test: TEST,
            needed: 2,
            got: 1,
        });
    }
    let means: Vec<f64> = groups
        .iter()
        .map(|g| g.iter().sum::<f64>() / g.len() as f64)
        .collect();
    let within: f64 = groups
        .iter()
        .zip(&means)
        .map(|(g, m)| g.iter().map(|x| (x - m).powi(2)).sum::<f64>())
        .sum();
    let mse = within / df;
    if mse <= 0.0 {
        return Err(Error::NoVariation { test: TEST });
    }
    let dist = StudentizedRange::new(k, df)?;
    let critical = dist.quantile(confidence)?;
    let mut out = Vec::with_capacity(k * (k - 1) / 2);
    for a in 0..k {
        for b in a + 1..k {
            let difference = means[a] - means[b];
            let se =
                (mse / 2.0 * (1.0 / groups[a].len() as f64 + 1.0 / groups[b].len() as f64)).sqrt();
            let half = critical * se;
            out.push(Comparison {
                a,
                b,
                difference,
                p: dist.sf(difference.abs() / se),
                ci: (difference - half, difference + half),
            });
        }
    }
    Ok(out)
}
