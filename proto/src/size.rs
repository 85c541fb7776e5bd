//! Upper bounds of postcard encodings, for each message's [`crate::wire::Message::MAX_BYTES`].
//!
//! Each bound is the length of the canonical encoding (what [`crate::wire::encode`] writes) of
//! the largest value a field may hold once validated, so the sum over a message's fields is the
//! longest payload a valid message of that kind can be. A payload longer than that cannot
//! decode to a valid message, and is refused before anything copies or parses it.

/// Bytes of the canonical (shortest) varint of `max`: seven bits per byte.
pub(crate) const fn varint(max: u64) -> usize {
    let mut bytes = 1;
    let mut rest = max >> 7;
    while rest > 0 {
        bytes += 1;
        rest >>= 7;
    }
    bytes
}

/// A `u64` varint of any value.
pub(crate) const U64: usize = varint(u64::MAX);
/// A `u32` varint of any value.
pub(crate) const U32: usize = varint(u32::MAX as u64);
/// An `f64`: eight bytes, always.
pub(crate) const F64: usize = 8;
/// A `bool`, or an `Option`'s tag, or the variant index of an enum of fewer than 128 variants.
pub(crate) const TAG: usize = 1;

/// A string or byte string of at most `max` bytes.
pub(crate) const fn bytes(max: usize) -> usize {
    varint(max as u64) + max
}

/// A sequence of at most `max` elements of at most `each` bytes.
pub(crate) const fn seq(max: usize, each: usize) -> usize {
    varint(max as u64) + max * each
}

/// The larger of two bounds (an enum's variants, say).
pub(crate) const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varint_lengths_match_postcard() {
        for v in [0u64, 1, 127, 128, 16_383, 16_384, u32::MAX as u64, u64::MAX] {
            let encoded = postcard::to_allocvec(&v).expect("encodes");
            assert_eq!(varint(v), encoded.len(), "{v}");
        }
        let s = "x".repeat(200);
        assert_eq!(
            bytes(200),
            postcard::to_allocvec(&s).expect("encodes").len()
        );
    }
}
