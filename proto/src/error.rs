use std::time::Duration;

/// Everything that can go wrong in the protocol crate: decoding and validating a payload, or
/// moving it over the bus.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The payload is longer than any valid message of its kind: refused before it is copied
    /// or decoded.
    #[error("payload of {len} bytes is more than the {max} a {name} can take")]
    Oversized {
        /// Name of the expected type.
        name: &'static str,
        /// Bytes received.
        len: usize,
        /// The kind's bound, [`crate::wire::Message::MAX_BYTES`].
        max: usize,
    },
    /// The payload is shorter than the wire header.
    #[error("payload of {len} bytes is shorter than the {header}-byte wire header")]
    Truncated {
        /// Bytes received.
        len: usize,
        /// Bytes the header needs.
        header: usize,
    },
    /// The payload was written with another wire-format version.
    #[error("wire-format version {found}, expected {expected}")]
    Version {
        /// Version byte found in the payload.
        found: u8,
        /// Version this build speaks.
        expected: u8,
    },
    /// The payload holds another message type than the key carries.
    #[error("message kind {found}, expected {expected} ({name})")]
    Kind {
        /// Kind byte found in the payload.
        found: u8,
        /// Kind byte of the expected type.
        expected: u8,
        /// Name of the expected type.
        name: &'static str,
    },
    /// The body is not valid postcard for the type.
    #[error("malformed {name} body: {source}")]
    Malformed {
        /// Name of the expected type.
        name: &'static str,
        /// What postcard reported.
        source: postcard::Error,
    },
    /// Bytes were left after the message ended.
    #[error("{count} trailing bytes after a {name}")]
    TrailingBytes {
        /// Name of the decoded type.
        name: &'static str,
        /// Bytes left over.
        count: usize,
    },
    /// A number is NaN or infinite.
    #[error("field `{field}` is not a finite number")]
    NonFinite {
        /// Path of the offending field.
        field: &'static str,
    },
    /// A list or string is longer than the protocol allows.
    #[error("field `{field}` has {len} elements, more than the {max} allowed")]
    TooLong {
        /// Path of the offending field.
        field: &'static str,
        /// Its length.
        len: usize,
        /// The bound.
        max: usize,
    },
    /// A value is out of its allowed range or shape.
    #[error("field `{field}` is invalid: {reason}")]
    Invalid {
        /// Path of the offending field.
        field: &'static str,
        /// Why it was refused.
        reason: String,
    },
    /// Postcard could not encode the value.
    #[error("cannot encode {name}: {source}")]
    Encode {
        /// Name of the type.
        name: &'static str,
        /// What postcard reported.
        source: postcard::Error,
    },
    /// A CSV file is malformed.
    #[error("line {line}: {reason}")]
    Csv {
        /// Line number, from 1.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// Zenoh refused an operation.
    #[error("zenoh: {0}")]
    Zenoh(#[from] zenoh::Error),
    /// The Zenoh configuration could not be built.
    #[error("zenoh configuration: {0}")]
    Config(String),
    /// A query got no reply in time.
    #[error("no reply on `{key}` within {timeout:?}")]
    NoReply {
        /// Key expression queried.
        key: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// The queryable answered with a refusal.
    #[error("request refused: {reason}")]
    Refused {
        /// The reason the replier gave.
        reason: String,
    },
    /// A valid message from a station names another station than the key it came on: the
    /// router vouches for the key's, so the payload's is a lie or a bug.
    #[error("sent on `{key}` but claims to be from station `{claimed}`")]
    Impostor {
        /// The key it came on, which ends in the sending station.
        key: String,
        /// The station its payload names.
        claimed: String,
    },
}

/// What class of rejection an error is, for counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Rejection {
    /// Not decodable at all: truncated, wrong kind, bad postcard, trailing bytes.
    Malformed,
    /// Decodable header, but another wire version.
    Version,
    /// Decodable, but a field broke a rule (non-finite, too long, out of range).
    Invalid,
    /// Longer than any valid message of its kind; never copied nor decoded.
    Oversized,
    /// Valid, but from a station other than the one its key names.
    Impostor,
}

impl Rejection {
    /// Every class, for counters.
    pub const ALL: [Rejection; 5] = [
        Rejection::Malformed,
        Rejection::Version,
        Rejection::Invalid,
        Rejection::Oversized,
        Rejection::Impostor,
    ];

    /// Snake-case name, as in counters (`<prefix>.rejected.<name>`).
    pub const fn as_str(self) -> &'static str {
        match self {
            Rejection::Malformed => "malformed",
            Rejection::Version => "version",
            Rejection::Invalid => "invalid",
            Rejection::Oversized => "oversized",
            Rejection::Impostor => "impostor",
        }
    }
}

impl Error {
    /// Classifies a decode error for rejection counters; `None` for errors that are not about a
    /// payload (transport, configuration, queries).
    pub fn rejection(&self) -> Option<Rejection> {
        match self {
            Error::Truncated { .. }
            | Error::Kind { .. }
            | Error::Malformed { .. }
            | Error::TrailingBytes { .. } => Some(Rejection::Malformed),
            Error::Version { .. } => Some(Rejection::Version),
            Error::Impostor { .. } => Some(Rejection::Impostor),
            Error::Oversized { .. } => Some(Rejection::Oversized),
            Error::NonFinite { .. } | Error::TooLong { .. } | Error::Invalid { .. } => {
                Some(Rejection::Invalid)
            }
            Error::Encode { .. }
            | Error::Csv { .. }
            | Error::Zenoh(_)
            | Error::Config(_)
            | Error::NoReply { .. }
            | Error::Refused { .. } => None,
        }
    }
}
