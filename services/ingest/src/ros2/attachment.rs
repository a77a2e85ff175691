//! The attachment rmw_zenoh sends with every sample: sequence number, source timestamp, GID.

use super::{Ros2Error, GID_LEN};

// --- The attachment -----------------------------------------------------------------------------

/// What rmw_zenoh attaches to every sample it publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RmwAttachment {
    /// The publisher's counter, from 1.
    pub sequence_number: i64,
    /// When the publisher sent it (UNIX ns, the publisher's system clock).
    pub source_timestamp_ns: i64,
    /// The publisher's GID.
    pub source_gid: [u8; GID_LEN],
}

/// The smallest attachment: two i64, a one-byte length and the GID.
const ATTACHMENT_LEN: usize = 8 + 8 + 1 + GID_LEN;

/// The attachment as rmw_zenoh_cpp writes it (`src/detail/attachment_helpers.cpp`,
/// `AttachmentData::serialize_to_zbytes`, Jazzy): zenoh-ext's serializer of the sequence number
/// (i64 little endian), the source timestamp (i64 little endian, ns) and the GID, a
/// `std::array<uint8_t, 16>` that zenoh-cpp writes as a sequence: its length as LEB128 (one
/// byte, 0x10) then the 16 bytes. 33 bytes in all.
pub fn rmw_attachment(sequence: i64, source_timestamp_ns: i64, gid: [u8; GID_LEN]) -> Vec<u8> {
    let mut out = Vec::with_capacity(ATTACHMENT_LEN);
    out.extend_from_slice(&sequence.to_le_bytes());
    out.extend_from_slice(&source_timestamp_ns.to_le_bytes());
    out.push(GID_LEN as u8);
    out.extend_from_slice(&gid);
    out
}

/// Reads an rmw_zenoh attachment ([`rmw_attachment`]'s layout). Bytes after the GID are ignored,
/// as rmw_zenoh's own reader ignores them (a later field must not cost us the sequence number).
pub fn parse_rmw_attachment(bytes: &[u8]) -> Result<RmwAttachment, Ros2Error> {
    let truncated = || Ros2Error::AttachmentTruncated {
        need: ATTACHMENT_LEN,
        got: bytes.len(),
    };
    let (sequence, rest) = bytes.split_first_chunk::<8>().ok_or_else(truncated)?;
    let (timestamp, rest) = rest.split_first_chunk::<8>().ok_or_else(truncated)?;
    let (len, rest) = read_leb128(rest).ok_or_else(|| {
        if rest.len() < 10 && rest.iter().all(|b| b & 0x80 != 0) {
            truncated()
        } else {
            Ros2Error::AttachmentVarint
        }
    })?;
    if len != GID_LEN as u64 {
        return Err(Ros2Error::AttachmentGid(len));
    }
    let (gid, _) = rest.split_first_chunk::<GID_LEN>().ok_or_else(truncated)?;
    Ok(RmwAttachment {
        sequence_number: i64::from_le_bytes(*sequence),
        source_timestamp_ns: i64::from_le_bytes(*timestamp),
        source_gid: *gid,
    })
}

/// An unsigned LEB128 number (zenoh-ext's sequence length) of at most 10 bytes, and the rest.
fn read_leb128(bytes: &[u8]) -> Option<(u64, &[u8])> {
    let mut value: u64 = 0;
    for (i, &b) in bytes.iter().enumerate().take(10) {
        let bits = u64::from(b & 0x7f);
        // The tenth byte may only hold the 64th bit.
        if i == 9 && bits > 1 {
            return None;
        }
        value |= bits << (7 * i);
        if b & 0x80 == 0 {
            return Some((value, &bytes[i + 1..]));
        }
    }
    None
}
