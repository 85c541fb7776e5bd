/// Why a statistic could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A value is NaN or infinite.
    #[error("{what} is not a finite number ({value})")]
    NonFinite {
        /// Which value.
        what: &'static str,
        /// The value.
        value: f64,
    },
    /// Fewer groups (methods) than the test needs.
    #[error("{test} needs at least {needed} groups, got {got}")]
    TooFewGroups {
        /// The test.
        test: &'static str,
        /// Groups it needs.
        needed: usize,
        /// Groups given.
        got: usize,
    },
    /// Fewer observations (participants) than the test needs.
    #[error("{test} needs at least {needed} observations per group, got {got}")]
    TooFewObservations {
        /// The test.
        test: &'static str,
        /// Observations it needs.
        needed: usize,
        /// Observations given.
        got: usize,
    },
    /// The subjects do not all have a value for every condition.
    #[error(
        "subject {subject} has {got} values, the first subject {expected}: the design must be balanced"
    )]
    Unbalanced {
        /// Index of the subject.
        subject: usize,
        /// Values the first subject has.
        expected: usize,
        /// Values this one has.
        got: usize,
    },
    /// The data has no variation the test could measure against (all errors zero).
    #[error("{test}: no variation within the data, the statistic is undefined")]
    NoVariation {
        /// The test.
        test: &'static str,
    },
    /// A distribution parameter is out of its domain.
    #[error("{what} must be {must}, got {value}")]
    Domain {
        /// Which parameter.
        what: &'static str,
        /// Its domain.
        must: &'static str,
        /// The value.
        value: f64,
    },
}
