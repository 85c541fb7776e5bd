//! The statistics of the paper's evaluation (Section V): a repeated-measures ANOVA on each
//! measure with participant as subject and method as the within factor, Tukey's HSD between
//! the methods, and Friedman's test beside the ANOVA for the ordinal Likert answers.
//!
//! ```
//! use atmas_analysis::{rm_anova, tukey_hsd};
//!
//! // Three participants' mean trial times (s) under FTW, FTM and VA.
//! let times = vec![vec![41.0, 40.2, 44.9], vec![38.5, 40.9, 45.3], vec![39.1, 39.8, 43.0]];
//! let anova = rm_anova(&times)?;
//! assert_eq!((anova.df_num, anova.df_den), (2.0, 4.0));
//! assert!(anova.p < 0.05);
//!
//! let per_method: Vec<Vec<f64>> = (0..3).map(|m| times.iter().map(|t| t[m]).collect()).collect();
//! let groups: Vec<&[f64]> = per_method.iter().map(Vec::as_slice).collect();
//! let pairs = tukey_hsd(&groups, 0.95)?;
//! assert_eq!(pairs.len(), 3);
//! # Ok::<(), atmas_analysis::Error>(())
//! ```

mod anova;
pub mod dist;
mod error;
mod friedman;
mod power;
mod tukey;

pub use anova::{FTest, rm_anova};
pub use error::Error;
pub use friedman::{ChiSquareTest, friedman};
pub use power::{Design, rm_anova_power};
pub use tukey::{Comparison, tukey_hsd};

/// Checks a within-subject design `data[subject][condition]` for `test`: at least two
/// subjects, at least `min_conditions` conditions, every subject a finite value in each.
/// Returns (subjects, conditions).
fn check_design(
    test: &'static str,
    data: &[Vec<f64>],
    min_conditions: usize,
) -> Result<(usize, usize), Error> {
    let n = data.len();
    if n < 2 {
        return Err(Error::TooFewObservations {
            test,
            needed: 2,
            got: n,
        });
    }
    let k = data[0].len();
    if k < min_conditions {
        return Err(Error::TooFewGroups {
            test,
            needed: min_conditions,
            got: k,
        });
    }
    for (subject, row) in data.iter().enumerate() {
        if row.len() != k {
            return Err(Error::Unbalanced {
                subject,
                expected: k,
                got: row.len(),
            });
        }
        check_finite("a cell of the design", row)?;
    }
    Ok((n, k))
}

/// Refuses a non-finite value among `values`, naming it `what`.
fn check_finite(what: &'static str, values: &[f64]) -> Result<(), Error> {
    match values.iter().find(|v| !v.is_finite()) {
        Some(&value) => Err(Error::NonFinite { what, value }),
        None => Ok(()),
    }
}
