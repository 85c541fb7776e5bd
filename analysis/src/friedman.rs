//! Friedman's rank test for a within-subject factor, as `scipy.stats.friedmanchisquare`
//! computes it (with its correction for ties): the ordinal companion of the repeated-measures
//! ANOVA, for Likert answers.

use crate::{Error, check_design};

/// A χ² test's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChiSquareTest {
    /// The statistic.
    pub statistic: f64,
    /// Degrees of freedom (conditions − 1).
    pub df: f64,
    /// P(χ² > statistic).
    pub p: f64,
}

/// Tests whether the conditions' rankings differ, with `data[subject][condition]`; needs at
/// least three conditions.
pub fn friedman(data: &[Vec<f64>]) -> Result<ChiSquareTest, Error> {
    const TEST: &str = "Friedman test";
    let (n, k) = check_design(TEST, data, 3)?;
    let mut rank_sums = vec![0.0; k];
    let mut ties = 0.0;
    for row in data {
        let mut order: Vec<usize> = (0..k).collect();
        order.sort_by(|&a, &b| row[a].total_cmp(&row[b]));
        let mut i = 0;
        while i < k {
            let mut j = i;
            while j + 1 < k && row[order[j + 1]] == row[order[i]] {
                j += 1;
            }
            // Tied values share the mean of the ranks they span (1-based).
            let rank = (i + j) as f64 / 2.0 + 1.0;
            for &c in &order[i..=j] {
                rank_sums[c] += rank;
            }
            let t = (j - i + 1) as f64;
            ties += t * t * t - t;
            i = j + 1;
        }
    }
    let (nf, kf) = (n as f64, k as f64);
    let ssbn: f64 = rank_sums.iter().map(|r| r * r).sum();
    let correction = 1.0 - ties / (nf * kf * (kf * kf - 1.0));
    if correction <= 0.0 {
        // Every subject tied every condition.
        return Err(Error::NoVariation { test: TEST });
    }
    let statistic = (12.0 / (nf * kf * (kf + 1.0)) * ssbn - 3.0 * nf * (kf + 1.0)) / correction;
    let df = kf - 1.0;
    Ok(ChiSquareTest {
        statistic,
        df,
        p: crate::dist::chi2_sf(statistic, df)?,
    })
}
