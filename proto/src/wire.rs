//! The wire format: a two-byte header (format version, message kind) and a postcard body.
//!
//! Every payload on the bus is `[WIRE_VERSION, M::KIND, postcard(M)...]`. Decoding checks the
//! header, refuses trailing bytes and then runs the message's own validation, so a value that
//! comes out of [`decode`] is always finite and within its bounds. Before any of that, a payload
//! longer than [`Message::MAX_BYTES`] is refused as [`Error::Oversized`]: no valid message of
//! the kind is that long, so its bytes need not be copied or parsed to know it is bad.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::Error;

/// The wire-format version this build writes and accepts.
pub const WIRE_VERSION: u8 = 6;
/// Bytes before the postcard body.
pub const HEADER_LEN: usize = 2;

/// A message type that travels on the bus.
pub trait Message: Serialize + DeserializeOwned + Send + 'static {
    /// Kind byte in the header; unique per type.
    const KIND: u8;
    /// Type name for errors and logs.
    const NAME: &'static str;
    /// Longest payload, header included, that a valid message of this type encodes to: the
    /// sum of its fields' bounds. Longer payloads are refused unread.
    const MAX_BYTES: usize;
    /// Checks every number is finite and every length is bounded.
    fn validate(&self) -> Result<(), Error>;
    /// Whether this is a message a station sends its robot, which [`Message::station`] names.
    const FROM_STATION: bool = false;
    /// The station a message a station sends its robot names as its sender; `None` for the
    /// rest. Such messages travel on keys ending in their station
    /// ([`Keys::from_station`](crate::keys::Keys::from_station)), and every receiver refuses
    /// one whose key names another.
    fn station(&self) -> Option<&str> {
        None
    }
}

/// Validates `msg` and encodes it, header included.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, Error> {
    encode_as(WIRE_VERSION, msg)
}

/// Decodes and validates one message of type `M`.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, Error> {
    decode_as(WIRE_VERSION, bytes)
}

/// [`encode`] with another format version in the header: for bytes that outlive a process,
/// such as a store's, whose format changes on its own schedule, not with the wire's.
pub fn encode_as<M: Message>(version: u8, msg: &M) -> Result<Vec<u8>, Error> {
    msg.validate()?;
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&[version, M::KIND]);
    postcard::to_io(msg, &mut out).map_err(|source| Error::Encode {
        name: M::NAME,
        source,
    })?;
    // Validation bounds every field, so this holds unless `MAX_BYTES` is wrong; then the
    // sender learns it here rather than every receiver refusing the message.
    check_len::<M>(out.len())?;
    Ok(out)
}

/// Refuses a payload of `len` bytes as [`Error::Oversized`] when no valid `M` is that long;
/// for receivers that know a payload's length before they have its bytes in one piece.
pub fn check_len<M: Message>(len: usize) -> Result<(), Error> {
    if len > M::MAX_BYTES {
        return Err(Error::Oversized {
            name: M::NAME,
            len,
            max: M::MAX_BYTES,
        });
    }
    Ok(())
}

/// [`decode`] of bytes written by [`encode_as`] with format `expected`.
pub fn decode_as<M: Message>(expected: u8, bytes: &[u8]) -> Result<M, Error> {
    check_len::<M>(bytes.len())?;
    let Some((header, body)) = bytes.split_first_chunk::<HEADER_LEN>() else {
        return Err(Error::Truncated {
            len: bytes.len(),
            header: HEADER_LEN,
        });
    };
    let [version, kind] = *header;
    if version != expected {
        return Err(Error::Version {
            found: version,
            expected,
        });
    }
    if kind != M::KIND {
        return Err(Error::Kind {
            found: kind,
            expected: M::KIND,
            name: M::NAME,
        });
    }
    let (msg, rest) = postcard::take_from_bytes::<M>(body).map_err(|source| Error::Malformed {
        name: M::NAME,
        source,
    })?;
    if !rest.is_empty() {
        return Err(Error::TrailingBytes {
            name: M::NAME,
            count: rest.len(),
        });
    }
    msg.validate()?;
    Ok(msg)
}
