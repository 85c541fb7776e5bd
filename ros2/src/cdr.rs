//! CDR as ROS 2 puts it on the wire: the 4-byte encapsulation header, then the message in
//! classic little-endian CDR, aligned from the byte after the header (cdr-encoding does the
//! body).

use byteorder::LittleEndian;

use crate::Error;
use crate::msg::Message;

/// The encapsulation header of little-endian plain CDR (CDR_LE), options zero.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// `msg` as a ROS 2 payload.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, Error> {
    let mut out = CDR_LE.to_vec();
    // Serialized after the header, not with it: the body's alignment starts after it.
    cdr_encoding::to_writer::<_, LittleEndian, _>(&mut out, msg).map_err(|e| Error::Cdr {
        type_name: M::TYPE,
        reason: e.to_string(),
    })?;
    Ok(out)
}

/// The message in a ROS 2 payload: at most [`Message::MAX_BYTES`], little-endian CDR (the
/// header's options are ignored, as ROS 2 does), and valid.
pub fn decode<M: Message>(payload: &[u8]) -> Result<M, Error> {
    let bad = |reason: String| Error::Cdr {
        type_name: M::TYPE,
        reason,
    };
    if payload.len() > M::MAX_BYTES {
        return Err(Error::TooBig {
            type_name: M::TYPE,
            len: payload.len(),
            max: M::MAX_BYTES,
        });
    }
    let Some((header, body)) = payload.split_first_chunk::<4>() else {
        return Err(bad(format!("{} bytes is no CDR header", payload.len())));
    };
    if header[..2] != CDR_LE[..2] {
        return Err(bad(format!(
            "encapsulation {:02x}{:02x} is not little-endian CDR",
            header[0], header[1]
        )));
    }
    let (msg, _) =
        cdr_encoding::from_bytes::<M, LittleEndian>(body).map_err(|e| bad(e.to_string()))?;
    msg.validate()?;
    Ok(msg)
}
