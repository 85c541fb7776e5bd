//! The wire format: a two-byte header (format version, message kind) and a postcard body.
//!
//! Every payload on the bus is `[WIRE_VERSION, M::KIND, postcard(M)...]`. Decoding checks the
//! header, refuses trailing bytes and then runs the message's own validation, so a value that
//! comes out of [`decode`] is always finite and within its bounds.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::Error;

/// The wire-format version this build writes and accepts.
pub const WIRE_VERSION: u8 = 4;
/// Bytes before the postcard body.
pub const HEADER_LEN: usize = 2;

/// A message type that travels on the bus.
pub trait Message: Serialize + DeserializeOwned + Send + 'static {
    /// Kind byte in the header; unique per type.
    const KIND: u8;
    /// Type name for errors and logs.
    const NAME: &'static str;
    /// Checks every number is finite and every length is bounded.
    fn validate(&self) -> Result<(), Error>;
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
    Ok(out)
}

/// [`decode`] of bytes written by [`encode_as`] with format `expected`.
pub fn decode_as<M: Message>(expected: u8, bytes: &[u8]) -> Result<M, Error> {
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
