//! The record file of depth frames (`.bsdf`): [`RECORD_MAGIC`], then per
//! frame the header's fields in order ([`HEADER_BYTES`], little-endian), a
//! `u32` depth count and the depths (`f32`, little-endian). Written by
//! `bestshot sim --record-frames`, read by `examples/replay_frames.rs`.

use super::{DepthFrameHeader, MAX_SIDE};

/// The first bytes of a recorded frame file.
pub const RECORD_MAGIC: &[u8; 8] = b"BSDFREC1";
/// Bytes of a [`DepthFrameHeader`] in a record.
pub const HEADER_BYTES: usize = 6 * 4 + 3 * 8 + 3 * 8 + 3 * 8 + 8 + 2 * 8 + 8;

impl DepthFrameHeader {
    /// The header's fields in order, little-endian ([`HEADER_BYTES`]).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(HEADER_BYTES);
        for v in [self.magic, self.layout_version, self.width, self.height, self.dimension, self.flags] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in [self.sequence, self.timestamp_ns, self.tick] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in
            self.position.iter().chain(&self.forward).chain([&self.heading]).chain(&self.fov).chain([&self.max_range])
        {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    /// Reads [`Self::to_bytes`]' layout back (not validated).
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        if b.len() != HEADER_BYTES {
            return None;
        }
        let u32_at = |i: usize| u32::from_le_bytes(b[4 * i..4 * i + 4].try_into().expect("4 bytes"));
        let u64_at = |o: usize| u64::from_le_bytes(b[o..o + 8].try_into().expect("8 bytes"));
        let f64_at = |k: usize| f64::from_bits(u64_at(48 + 8 * k));
        Some(DepthFrameHeader {
            magic: u32_at(0),
            layout_version: u32_at(1),
            width: u32_at(2),
            height: u32_at(3),
            dimension: u32_at(4),
            flags: u32_at(5),
            sequence: u64_at(24),
            timestamp_ns: u64_at(32),
            tick: u64_at(40),
            position: [f64_at(0), f64_at(1), f64_at(2)],
            forward: [f64_at(3), f64_at(4), f64_at(5)],
            heading: f64_at(6),
            fov: [f64_at(7), f64_at(8)],
            max_range: f64_at(9),
        })
    }
}

/// Starts a recorded frame file: [`RECORD_MAGIC`], then [`write_record`]s.
pub fn write_record_magic(w: &mut impl std::io::Write) -> std::io::Result<()> {
    w.write_all(RECORD_MAGIC)
}

/// Appends one frame to a recorded frame file: the header
/// ([`DepthFrameHeader::to_bytes`]), a `u32` depth count, the depths (`f32`),
/// all little-endian.
pub fn write_record(w: &mut impl std::io::Write, header: &DepthFrameHeader, depths: &[f32]) -> std::io::Result<()> {
    w.write_all(&header.to_bytes())?;
    let n = u32::try_from(depths.len()).map_err(|_| std::io::Error::other("too many depths"))?;
    w.write_all(&n.to_le_bytes())?;
    for d in depths {
        w.write_all(&d.to_le_bytes())?;
    }
    Ok(())
}

/// Reads a recorded frame file; errors give the byte offset.
pub fn read_records(bytes: &[u8]) -> Result<Vec<(DepthFrameHeader, Vec<f32>)>, String> {
    if !bytes.starts_with(RECORD_MAGIC) {
        return Err("not a recorded frame file (no BSDFREC1 at offset 0)".into());
    }
    let mut at = RECORD_MAGIC.len();
    let mut out = Vec::new();
    while at < bytes.len() {
        let end = at + HEADER_BYTES + 4;
        if end > bytes.len() {
            return Err(format!("offset {at}: a truncated frame header"));
        }
        let header = DepthFrameHeader::from_bytes(&bytes[at..at + HEADER_BYTES]).expect("length checked");
        let n = u32::from_le_bytes(bytes[end - 4..end].try_into().expect("4 bytes")) as usize;
        if n > (MAX_SIDE * MAX_SIDE) as usize || end + 4 * n > bytes.len() {
            return Err(format!("offset {at}: {n} depths do not fit the file"));
        }
        let depths = bytes[end..end + 4 * n]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes")))
            .collect();
        out.push((header, depths));
        at = end + 4 * n;
    }
    Ok(out)
}
