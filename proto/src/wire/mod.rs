//! Messages on zenoh and their codec: bincode 2 over serde, fixed-width little-endian integers,
//! so that every `Vec<f64>` is a u64 length followed by the numbers, which a Python client reads
//! with one `numpy.frombuffer`. Matrices travel flat and row-major with their sizes beside
//! them. Every payload carries a schema name with a version (`Message::SCHEMA`), sent as the
//! zenoh encoding's schema; decoding checks it. `proto/WIRE.md` documents the bytes.
//!
//! Here the codec and the error reply; the messages by who sends them: `trainer` (demos,
//! training, jobs, models), `robot` (frames, control, status, telemetry, loop figures),
//! `reproduce` (the trainer's plans); `shape` the checked conversions between the flat wire
//! arrays and the files' rows.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

pub use crate::lifecycle::ReproducerState;

mod reproduce;
mod robot;
mod shape;
mod trainer;

pub use reproduce::*;
pub use robot::*;
pub use shape::ShapeError;
pub use trainer::*;

/// The zenoh encoding every payload is sent with; its schema is the message's `SCHEMA`.
pub const ENCODING: &str = "application/octet-stream";

/// A message type of the wire protocol.
pub trait Message: Serialize + DeserializeOwned {
    /// `skillspring/<Name>/<version>`: a receiver refuses any other.
    const SCHEMA: &'static str;
}

/// The full encoding string of a message, as zenoh prints it: `application/octet-stream;<schema>`.
pub fn encoding_of<M: Message>() -> String {
    format!("{ENCODING};{}", M::SCHEMA)
}

fn config() -> impl bincode::config::Config {
    bincode::config::standard()
        .with_little_endian()
        .with_fixed_int_encoding()
}

/// Encodes a message.
pub fn encode<M: Message>(message: &M) -> Vec<u8> {
    // Serialising plain data into a Vec cannot fail.
    bincode::serde::encode_to_vec(message, config()).expect("bincode encoding of plain data")
}

/// Why a payload was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error(
        "expected a {expected} payload (encoding `{ENCODING};{expected}`), got encoding `{got}`"
    )]
    WrongSchema { expected: &'static str, got: String },
    #[error("malformed {schema} payload: {detail}")]
    Malformed {
        schema: &'static str,
        detail: String,
    },
    #[error("malformed {schema} payload: {extra} bytes after the message")]
    TrailingBytes { schema: &'static str, extra: usize },
}

/// Decodes a message after checking the encoding it came with (`encoding_of::<M>()`).
pub fn decode<M: Message>(encoding: &str, bytes: &[u8]) -> Result<M, DecodeError> {
    if encoding != encoding_of::<M>() {
        return Err(DecodeError::WrongSchema {
            expected: M::SCHEMA,
            got: encoding.to_string(),
        });
    }
    decode_bytes(bytes)
}

/// Decodes the bytes of a message whose schema is already known. Bounded by the payload:
/// no claimed length is believed before its bytes are there (`decoder`).
pub fn decode_bytes<M: Message>(bytes: &[u8]) -> Result<M, DecodeError> {
    let (m, used) =
        crate::decoder::decode_prefix::<M>(bytes).map_err(|e| DecodeError::Malformed {
            schema: M::SCHEMA,
            detail: e.to_string(),
        })?;
    if used != bytes.len() {
        return Err(DecodeError::TrailingBytes {
            schema: M::SCHEMA,
            extra: bytes.len() - used,
        });
    }
    Ok(m)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ErrorCode {
    /// The request is malformed or invalid (the message says what and where).
    BadRequest,
    NotFound,
    /// It conflicts with the current state (e.g. a training already running).
    Conflict,
    TooLarge,
    /// The service cannot do it now (e.g. shutting down, disk full).
    Unavailable,
    Internal,
}

/// Every error reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ErrorReply {
    pub code: ErrorCode,
    pub message: String,
}
impl Message for ErrorReply {
    const SCHEMA: &'static str = "skillspring/ErrorReply/1";
}
