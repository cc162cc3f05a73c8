//! Depth images: [`DepthFrameHeader`] over `f32` depths.

use super::{check_magic, invalid, FrameError, ZeroCopySend};

/// `b"BSDF"`, little-endian: the first field of every frame header.
pub const MAGIC: u32 = u32::from_le_bytes(*b"BSDF");
/// Largest image side accepted.
pub const MAX_SIDE: u32 = 4096;
/// `flags` bit: the robot was moving when the frame was taken.
pub const FLAG_MOVING: u32 = 1;

/// The header of a depth frame (the service's user header).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("bestshot::DepthFrameHeader")]
#[repr(C)]
pub struct DepthFrameHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`LAYOUT_VERSION`](super::LAYOUT_VERSION).
    pub layout_version: u32,
    /// Rays per row.
    pub width: u32,
    /// Rows (1 in 2D).
    pub height: u32,
    /// 2 or 3: the world the frame lives in.
    pub dimension: u32,
    /// Bit set of `FLAG_*`.
    pub flags: u32,
    /// Frame number, increasing by one.
    pub sequence: u64,
    /// When it was taken, ns (the sensor's clock; simulated time in `bestshot sim`).
    pub timestamp_ns: u64,
    /// The simulation's tick (0 on a real robot).
    pub tick: u64,
    /// Sensor origin, world frame, m (z = 0 in 2D).
    pub position: [f64; 3],
    /// Optical axis, world frame (need not be unit; z = 0 in 2D).
    pub forward: [f64; 3],
    /// The vehicle's heading, rad.
    pub heading: f64,
    /// Field of view per image axis, rad (the second unused in 2D).
    pub fov: [f64; 2],
    /// Maximum range, m.
    pub max_range: f64,
}

impl DepthFrameHeader {
    /// Checks the header against a world of dimension `D` and a payload of
    /// `depths` values.
    pub fn validate<const D: usize>(&self, depths: usize) -> Result<(), FrameError> {
        check_magic(self.magic, MAGIC, self.layout_version)?;
        if self.dimension as usize != D {
            return Err(invalid("dimension", format!("{}, this agent is {D}D", self.dimension)));
        }
        if !(2..=MAX_SIDE).contains(&self.width) {
            return Err(invalid("width", format!("{} is not in 2..={MAX_SIDE}", self.width)));
        }
        let height_ok = if D == 2 { self.height == 1 } else { (2..=MAX_SIDE).contains(&self.height) };
        if !height_ok {
            let want = if D == 2 { "1 in 2D".to_string() } else { format!("in 2..={MAX_SIDE}") };
            return Err(invalid("height", format!("{} is not {want}", self.height)));
        }
        let n = self.width as usize * self.height as usize;
        if depths != n {
            return Err(invalid("depths", format!("{depths} values for {} x {}", self.width, self.height)));
        }
        if !self.position.iter().chain(&self.forward).all(|v| v.is_finite()) || !self.heading.is_finite() {
            return Err(invalid("position", "a coordinate is not finite"));
        }
        if self.forward[..D].iter().map(|v| v * v).sum::<f64>() < 1e-18 {
            return Err(invalid("forward", "the optical axis is zero"));
        }
        let max_fov = if D == 2 { std::f64::consts::TAU } else { 179f64.to_radians() };
        for (k, f) in self.fov.iter().take(D - 1).enumerate() {
            if !(f.is_finite() && *f > 0.0 && *f < max_fov) {
                return Err(invalid("fov", format!("fov[{k}] = {f} rad is not in (0, {max_fov:.3})")));
            }
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return Err(invalid("max_range", format!("{} is not a positive length", self.max_range)));
        }
        Ok(())
    }
}
