//! One-way repeated-measures ANOVA: every subject measured under every condition, as
//! statsmodels' `AnovaRM` computes it for one within factor.

use crate::{Error, check_design};

/// An F test's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FTest {
    /// The F statistic.
    pub f: f64,
    /// Numerator degrees of freedom (conditions − 1).
    pub df_num: f64,
    /// Denominator degrees of freedom ((conditions − 1)(subjects − 1)).
    pub df_den: f64,
    /// P(F > f) under the null hypothesis of equal condition means.
    pub p: f64,
}

/// Tests whether the condition means differ, with `data[subject][condition]` one value per
/// cell (a subject's trials under a condition averaged first, as `AnovaRM` with
/// `aggregate_func='mean'` does). The subjects' own levels are taken out of the error.
pub fn rm_anova(data: &[Vec<f64>]) -> Result<FTest, Error> {
    const TEST: &str = "repeated-measures ANOVA";
    let (n, k) = check_design(TEST, data, 2)?;
    let (nf, kf) = (n as f64, k as f64);
    let grand = data.iter().flatten().sum::<f64>() / (nf * kf);
    let condition_mean = |j: usize| data.iter().map(|row| row[j]).sum::<f64>() / nf;
    let ss_conditions: f64 = (0..k)
        .map(|j| (condition_mean(j) - grand).powi(2))
        .sum::<f64>()
        * nf;
    let ss_subjects: f64 = data
        .iter()
        .map(|row| (row.iter().sum::<f64>() / kf - grand).powi(2))
        .sum::<f64>()
        * kf;
    let ss_total: f64 = data.iter().flatten().map(|x| (x - grand).powi(2)).sum();
    let ss_error = (ss_total - ss_conditions - ss_subjects).max(0.0);
    let df_num = kf - 1.0;
    let df_den = (kf - 1.0) * (nf - 1.0);
    // A relative floor: rounding leaves ~1e-16 of the total where the error is truly zero.
    if ss_error <= 1e-12 * ss_total.max(f64::MIN_POSITIVE) {
        return Err(Error::NoVariation { test: TEST });
    }
    let f = (ss_conditions / df_num) / (ss_error / df_den);
    Ok(FTest {
        f,
        df_num,
        df_den,
        p: crate::dist::f_sf(f, df_num, df_den)?,
    })
}
