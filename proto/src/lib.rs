//! `bestshot-proto`: the only crate that defines what crosses the network
//! (architecture invariant 3): the wire messages ([`Message`]), every key
//! expression ([`keys`]), the dashboard replies ([`dashboard`]), and the one
//! versioned codec.
//!
//! # Binary codec
//!
//! High-rate data (agent state, map deltas, coverage samples, photo
//! records, assignments) travels as
//!
//! ```text
//! b"BS"  version: u16 little-endian  body: postcard(Message)
//! ```
//!
//! The body is [postcard](https://postcard.jamesmunns.com/wire-format)
//! 1.0: integers as LEB128 varints (signed ones zig-zagged), `f32`/`f64`
//! as little-endian IEEE 754, sequences and strings length-prefixed, enum
//! variants by their index in declaration order. [`decode`] rejects, with a
//! typed [`DecodeError`]: a message over [`MAX_MESSAGE_BYTES`], a wrong
//! magic or version, a body that does not parse, trailing bytes, and any
//! field that fails validation (non-finite numbers, wrong dimensions,
//! oversized collections, values out of range). It never panics.
//!
//! # JSON
//!
//! Dashboard replies are JSON ([`dashboard`]), so any Zenoh client (the
//! Python binding, the command-line tools) can read them; each carries the
//! protocol version. So is the robot-side contract ([`robot`]: pose,
//! motion, camera), so a robot's bridge in any language can implement it.

pub mod dashboard;
pub mod keys;
mod messages;
pub mod region_ids;
pub mod robot;
pub mod sensor;

pub use messages::{
    AgentState, Assignment, AssignmentEpoch, Cell, CoverageSample, CoverageSamples, LinkStats, MapDelta, Message, Mode,
    PeerDigest, PhotoAck, PhotoRecord, Region, Snapshot, TickAgent, TickBarrier, TickDecided, MAX_CELLS, MAX_PEERS,
    MAX_PHOTOS, MAX_REGION_POINTS, MAX_SAMPLES, MAX_TEXT,
};

/// The wire protocol version every encoded message carries.
pub const PROTOCOL_VERSION: u16 = 5;

/// The first two bytes of every binary message.
pub const MAGIC: [u8; 2] = *b"BS";

/// The largest binary message accepted, bytes.
pub const MAX_MESSAGE_BYTES: usize = 16 << 20;

const HEADER: usize = 4;

/// Why bytes from the network were rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// Fewer bytes than the header.
    #[error("message of {0} bytes is shorter than the 4-byte header")]
    TooShort(usize),
    /// Over [`MAX_MESSAGE_BYTES`].
    #[error("message of {0} bytes exceeds the {MAX_MESSAGE_BYTES}-byte cap")]
    TooLarge(usize),
    /// Not a bestshot message.
    #[error("bad magic {0:02x?}, expected \"BS\"")]
    BadMagic([u8; 2]),
    /// Another protocol version.
    #[error("protocol version {got}, this build speaks {PROTOCOL_VERSION}")]
    Version {
        /// The version in the message.
        got: u16,
    },
    /// The body does not parse as a message.
    #[error("malformed body: {0}")]
    Malformed(String),
    /// Bytes left after the message.
    #[error("{0} trailing bytes after the message")]
    Trailing(usize),
    /// A field is out of its domain.
    #[error("field {field}: {reason}")]
    Invalid {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A message of another kind than the key carries.
    #[error("a {got} message where {expected} was expected")]
    WrongKind {
        /// What arrived.
        got: &'static str,
        /// What the key carries.
        expected: &'static str,
    },
}

/// Encodes a message (header and body). Messages are validated first, so a
/// process never sends what its peers would reject.
pub fn encode(message: &Message) -> Result<Vec<u8>, DecodeError> {
    message.validate()?;
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    let out = postcard::to_extend(message, out).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if out.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge(out.len()));
    }
    Ok(out)
}

/// Decodes and validates a message.
pub fn decode(bytes: &[u8]) -> Result<Message, DecodeError> {
    if bytes.len() < HEADER {
        return Err(DecodeError::TooShort(bytes.len()));
    }
    if bytes.len() > MAX_MESSAGE_BYTES {
        return Err(DecodeError::TooLarge(bytes.len()));
    }
    let magic = [bytes[0], bytes[1]];
    if magic != MAGIC {
        return Err(DecodeError::BadMagic(magic));
    }
    let version = u16::from_le_bytes([bytes[2], bytes[3]]);
    if version != PROTOCOL_VERSION {
        return Err(DecodeError::Version { got: version });
    }
    let (message, rest): (Message, &[u8]) =
        postcard::take_from_bytes(&bytes[HEADER..]).map_err(|e| DecodeError::Malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(DecodeError::Trailing(rest.len()));
    }
    message.validate()?;
    Ok(message)
}

/// Decodes a message and checks it is of the kind `expected` (what its key
/// carries, e.g. `"map"` under `agent/<id>/map`).
pub fn decode_kind(bytes: &[u8], expected: &'static str) -> Result<Message, DecodeError> {
    let m = decode(bytes)?;
    if m.kind() != expected {
        return Err(DecodeError::WrongKind { got: m.kind(), expected });
    }
    Ok(m)
}
