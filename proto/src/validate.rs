//! Field checks shared by every message's `validate`.

use crate::Error;

/// Longest robot, operator, demonstration or node id, in bytes.
pub const MAX_ID_LEN: usize = 64;
/// Longest free-text field (names, reasons), in bytes.
pub const MAX_TEXT_LEN: usize = 256;

pub(crate) fn finite(field: &'static str, value: f64) -> Result<(), Error> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(Error::NonFinite { field })
    }
}

pub(crate) fn finite_all(field: &'static str, values: &[f64]) -> Result<(), Error> {
    values.iter().try_for_each(|&v| finite(field, v))
}

pub(crate) fn positive(field: &'static str, value: f64) -> Result<(), Error> {
    finite(field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(Error::Invalid {
            field,
            reason: format!("{value} is not positive"),
        })
    }
}

pub(crate) fn unit_interval(field: &'static str, value: f64) -> Result<(), Error> {
    finite(field, value)?;
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(Error::Invalid {
            field,
            reason: format!("{value} is outside [0, 1]"),
        })
    }
}

pub(crate) fn max_len(field: &'static str, len: usize, max: usize) -> Result<(), Error> {
    if len <= max {
        Ok(())
    } else {
        Err(Error::TooLong { field, len, max })
    }
}

pub(crate) fn text(field: &'static str, value: &str) -> Result<(), Error> {
    max_len(field, value.len(), MAX_TEXT_LEN)
}

/// Checks an id that also appears as a key-expression chunk: 1 to [`MAX_ID_LEN`] bytes of ASCII
/// letters, digits, `-` and `_`, so it can never smuggle `/`, `*` or `$` into a key.
pub fn id(field: &'static str, value: &str) -> Result<(), Error> {
    max_len(field, value.len(), MAX_ID_LEN)?;
    if value.is_empty() {
        return Err(Error::Invalid {
            field,
            reason: "empty".into(),
        });
    }
    match value
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || *c == '-' || *c == '_'))
    {
        None => Ok(()),
        Some(c) => Err(Error::Invalid {
            field,
            reason: format!("character {c:?} is not a letter, digit, '-' or '_'"),
        }),
    }
}
