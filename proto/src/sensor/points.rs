//! Point clouds: [`PointCloudHeader`] over [`CloudPoint`]s.

use super::{check_magic, invalid, FrameError, ZeroCopySend, MAX_SIDE};

/// `b"BSPC"`, little-endian: the first field of every point cloud header.
pub const CLOUD_MAGIC: u32 = u32::from_le_bytes(*b"BSPC");
/// `CloudPoint::flags` bit: the point is a return (a surface); otherwise
/// it is the free end of a ray that returned nothing.
pub const POINT_HIT: u32 = 1;

/// One point of a point cloud: its offset from the header's `origin`,
/// world frame, m (`z` = 0 in 2D).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("bestshot::CloudPoint")]
#[repr(C)]
pub struct CloudPoint {
    /// Offset along x.
    pub x: f32,
    /// Offset along y.
    pub y: f32,
    /// Offset along z.
    pub z: f32,
    /// Bit set of `POINT_*`.
    pub flags: u32,
}

/// The header of a point cloud (a variable number of [`CloudPoint`]s).
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("bestshot::PointCloudHeader")]
#[repr(C)]
pub struct PointCloudHeader {
    /// [`CLOUD_MAGIC`].
    pub magic: u32,
    /// [`LAYOUT_VERSION`](super::LAYOUT_VERSION).
    pub layout_version: u32,
    /// 2 or 3.
    pub dimension: u32,
    /// Bit set of `FLAG_*`.
    pub flags: u32,
    /// Number of points (the slice's length).
    pub points: u32,
    /// Unused, 0.
    pub reserved: u32,
    /// Frame number, increasing by one.
    pub sequence: u64,
    /// When it was taken, ns.
    pub timestamp_ns: u64,
    /// The simulation's tick (0 on a real robot).
    pub tick: u64,
    /// Sensor origin, world frame, m.
    pub origin: [f64; 3],
    /// The vehicle's heading, rad.
    pub heading: f64,
    /// Maximum range, m: no point lies farther from the origin.
    pub max_range: f64,
}

impl PointCloudHeader {
    /// Checks the header and `points` against a world of dimension `D`.
    pub fn validate<const D: usize>(&self, points: &[CloudPoint]) -> Result<(), FrameError> {
        check_magic(self.magic, CLOUD_MAGIC, self.layout_version)?;
        if self.dimension as usize != D {
            return Err(invalid("dimension", format!("{}, this agent is {D}D", self.dimension)));
        }
        if self.points as usize != points.len() || points.len() > (MAX_SIDE * MAX_SIDE) as usize {
            return Err(invalid("points", format!("{} announced, {} in the slice", self.points, points.len())));
        }
        if !self.origin.iter().all(|v| v.is_finite()) || !self.heading.is_finite() {
            return Err(invalid("origin", "a coordinate is not finite"));
        }
        if !(self.max_range.is_finite() && self.max_range > 0.0) {
            return Err(invalid("max_range", format!("{} is not a positive length", self.max_range)));
        }
        let reach = self.max_range * (1.0 + 1e-6) + 1e-6;
        for (i, p) in points.iter().enumerate() {
            let d = [f64::from(p.x), f64::from(p.y), f64::from(p.z)];
            if !d.iter().all(|v| v.is_finite()) || (D == 2 && d[2] != 0.0) {
                return Err(invalid("points", format!("point {i} is not a finite {D}D offset")));
            }
            if d.iter().map(|v| v * v).sum::<f64>().sqrt() > reach {
                return Err(invalid("points", format!("point {i} lies beyond max_range {}", self.max_range)));
            }
        }
        Ok(())
    }
}
