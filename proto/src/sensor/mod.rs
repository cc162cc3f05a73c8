//! The sensor data a robot's driver hands its agent over iceoryx2 shared
//! memory, within one host: the layouts, their validation, the record file
//! of recorded frames, and the service names. This is vocabulary only; the
//! transport (nodes, publishers, the receiving thread) is
//! `bestshot_link::shm`.
//!
//! # Service and layout (version [`LAYOUT_VERSION`])
//!
//! One publish-subscribe service per robot and sensor, named by
//! [`service_name`]: `bestshot/<fleet>/<robot>/depth` or
//! `bestshot/<fleet>/<robot>/points`, with an event service of the same name
//! the publisher notifies after every frame. A depth image is a slice of
//! `f32` depths with a [`DepthFrameHeader`] user header; a point cloud a
//! slice of [`CloudPoint`]s with a [`PointCloudHeader`]. All are
//! `#[repr(C)]` with fixed-size fields, so a driver in C, C++ or Python
//! (iceoryx2's bindings of the same version) can publish them.
//!
//! - `depths[row * width + column]`: the range along the ray, metres;
//!   `+inf`: no return within `max_range` (free space up to it); NaN or a
//!   value <= 0: no measurement (the ray is skipped).
//! - Ray directions (the pattern of `bestshot_core::camera::Camera`): with
//!   `f` = `forward`, `right` = `normalize(f x z)` and `up` = `right x f` in
//!   3D (`right` = `(f.y, -f.x)` in 2D), column `c` is at angle
//!   `a = -fov[0]/2 + fov[0] c / (width - 1)` and row `r` at
//!   `b = -fov[1]/2 + fov[1] r / (height - 1)`; the ray is
//!   `normalize(f + tan(a) right + tan(b) up)` in 3D and
//!   `cos(a) f + sin(a) right` in 2D (`height` = 1).
//! - `sequence` increases by one per frame; a publisher that re-sends a
//!   frame keeps its number. A jump is counted as a gap and logged; a
//!   smaller number means a new publisher and restarts the count.
//!
//! A frame whose `magic`, `layout_version`, dimensions, slice length or pose
//! is wrong is rejected (counted, logged) and never reaches the agent.
//!
//! Point clouds: a [`PointCloudHeader`] over any number of [`CloudPoint`]s,
//! each an offset from the header's origin (world frame) with a flag for a
//! return.
//!
//! Recorded depth frames (`.bsdf` files, [`record`]) keep the header's fields
//! in order, little-endian, then the depths.

use iceoryx2_bb_derive_macros::ZeroCopySend;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use serde::{Deserialize, Serialize};

use crate::keys::{Name, ROOT};

mod depth;
mod points;
pub mod record;

pub use depth::{DepthFrameHeader, FLAG_MOVING, MAGIC, MAX_SIDE};
pub use points::{CloudPoint, PointCloudHeader, CLOUD_MAGIC, POINT_HIT};

/// The layout version this build reads and writes.
pub const LAYOUT_VERSION: u32 = 1;

/// Why a frame was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    /// Not a bestshot frame.
    #[error("bad magic {0:#010x} (expected \"BSDF\")")]
    Magic(u32),
    /// Another layout version.
    #[error("layout version {got}, this build reads {LAYOUT_VERSION}")]
    Version {
        /// The frame's version.
        got: u32,
    },
    /// A field out of range.
    #[error("{field}: {reason}")]
    Invalid {
        /// The header field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

pub(crate) fn invalid(field: &'static str, reason: impl Into<String>) -> FrameError {
    FrameError::Invalid { field, reason: reason.into() }
}

pub(crate) fn check_magic(magic: u32, want: u32, version: u32) -> Result<(), FrameError> {
    if magic != want {
        Err(FrameError::Magic(magic))
    } else if version != LAYOUT_VERSION {
        Err(FrameError::Version { got: version })
    } else {
        Ok(())
    }
}

/// What travels on a sensor service: a `repr(C)` header (the service's
/// user header) over a slice of items. [`Depth`] images and [`Points`].
pub trait Layout: 'static {
    /// The header.
    type Header: std::fmt::Debug + Copy + Default + ZeroCopySend + 'static;
    /// The slice's element.
    type Item: std::fmt::Debug + Copy + Default + ZeroCopySend + 'static;
    /// The header's magic and layout version (checked before anything else).
    fn check(header: &Self::Header) -> Result<(), FrameError>;
    /// The header's frame number.
    fn sequence(header: &Self::Header) -> u64;
}

/// Depth images: [`DepthFrameHeader`] over `f32` depths.
#[derive(Debug)]
pub enum Depth {}

/// Point clouds: [`PointCloudHeader`] over [`CloudPoint`]s.
#[derive(Debug)]
pub enum Points {}

impl Layout for Depth {
    type Header = DepthFrameHeader;
    type Item = f32;
    fn check(h: &DepthFrameHeader) -> Result<(), FrameError> {
        check_magic(h.magic, MAGIC, h.layout_version)
    }
    fn sequence(h: &DepthFrameHeader) -> u64 {
        h.sequence
    }
}

impl Layout for Points {
    type Header = PointCloudHeader;
    type Item = CloudPoint;
    fn check(h: &PointCloudHeader) -> Result<(), FrameError> {
        check_magic(h.magic, CLOUD_MAGIC, h.layout_version)
    }
    fn sequence(h: &PointCloudHeader) -> u64 {
        h.sequence
    }
}

/// What a robot's sensor publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SensorKind {
    /// Depth images on `bestshot/<fleet>/<robot>/depth` ([`Depth`]).
    #[default]
    Depth,
    /// Point clouds on `bestshot/<fleet>/<robot>/points` ([`Points`]).
    Points,
}

impl SensorKind {
    /// `depth` or `points`, as in `[sensor] kind` (and the service's last
    /// name segment).
    pub fn as_str(self) -> &'static str {
        match self {
            SensorKind::Depth => "depth",
            SensorKind::Points => "points",
        }
    }
}

impl std::fmt::Display for SensorKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for SensorKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "depth" => Ok(SensorKind::Depth),
            "points" => Ok(SensorKind::Points),
            other => Err(format!("{other:?} is neither \"depth\" nor \"points\"")),
        }
    }
}

/// The robot's shared-memory service for `kind`:
/// `bestshot/<fleet>/<robot>/depth` or `bestshot/<fleet>/<robot>/points`.
/// Built from validated names, like every Zenoh key ([`crate::keys`]).
pub fn service_name(fleet: &Name, robot: &Name, kind: SensorKind) -> String {
    format!("{ROOT}/{fleet}/{robot}/{}", kind.as_str())
}

/// The iceoryx2 node name an agent opens its sensor service with
/// (`bestshot-agent-<fleet>-<robot>`): a driver that waits for its agent
/// looks for this node.
pub fn agent_node_name(fleet: &Name, robot: &Name) -> String {
    format!("{ROOT}-agent-{fleet}-{robot}")
}

/// The node name the simulated world publishes a robot's frames from.
pub fn world_node_name(fleet: &Name, robot: &Name) -> String {
    format!("{ROOT}-world-{fleet}-{robot}")
}
