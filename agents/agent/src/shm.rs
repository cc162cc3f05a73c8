//! Depth frames over iceoryx2 shared memory, within one host: the sensor
//! driver (or, in simulation, the world process) publishes, the agent
//! subscribes. Frames never cross the network; only their products (map
//! deltas, coverage samples) do, over Zenoh.
//!
//! # Service and layout (version [`LAYOUT_VERSION`])
//!
//! One publish-subscribe service per robot and sensor, named by
//! [`depth_service_name`]: `bestshot/<fleet>/<robot>/depth`, with an event
//! service of the same name the publisher notifies after every frame. The
//! payload is a slice of `f32` depths with a [`DepthFrameHeader`] user
//! header; both are `#[repr(C)]` with fixed-size fields, so a driver in C,
//! C++ or Python (iceoryx2's bindings of the same version) can publish them.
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
//! Point clouds ([`Points`]) travel the same way on
//! `bestshot/<fleet>/<robot>/points` ([`points_service_name`]): a
//! [`PointCloudHeader`] over any number of [`CloudPoint`]s, each an offset
//! from the header's origin (world frame) with a flag for a return.
//!
//! # Threads
//!
//! iceoryx2 ports are not `Send` and have no async API, so
//! [`FrameReceiver::spawn`] runs the subscriber on a dedicated thread that
//! sleeps in a `WaitSet` on the event service (woken by each frame, and by
//! an interval to notice shutdown), validates each sample in place, turns
//! its depths into beams, and hands them to the async runtime through a
//! bounded channel: when the agent falls behind, the thread stops taking
//! samples, the subscriber's buffer overwrites the oldest, and the loss
//! shows up as a sequence gap.
//!
//! # Crash safety
//!
//! Every process removes the stale resources of dead nodes (a SIGKILLed
//! publisher or subscriber) before it opens a service ([`clean_up_dead_nodes`]);
//! a subscriber keeps waiting through a publisher's crash and receives from
//! the next publisher that opens the service.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use bestshot_core::bayes::Beam;
use bestshot_core::camera::{Camera, CameraParams};
use bestshot_core::math::{Frame, Vector};
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use serde::Deserialize;
use tokio::sync::mpsc;

/// The layout version this build reads and writes.
pub const LAYOUT_VERSION: u32 = 1;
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
    /// [`LAYOUT_VERSION`].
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

fn invalid(field: &'static str, reason: impl Into<String>) -> FrameError {
    FrameError::Invalid { field, reason: reason.into() }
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
    /// [`LAYOUT_VERSION`].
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

    /// Validates and turns the points into beams from the origin.
    pub fn beams<const D: usize>(&self, points: &[CloudPoint]) -> Result<SensorFrame<D>, FrameError> {
        self.validate::<D>(points)?;
        let position = Vector::<D>::from_fn(|a, _| self.origin[a]);
        let beams = points
            .iter()
            .map(|p| {
                let d = [p.x, p.y, p.z];
                Beam { end: position + Vector::<D>::from_fn(|a, _| f64::from(d[a])), hit: p.flags & POINT_HIT != 0 }
            })
            .collect();
        Ok(SensorFrame {
            sequence: self.sequence,
            tick: self.tick,
            time_s: self.timestamp_ns as f64 * 1e-9,
            position,
            heading: self.heading,
            moving: self.flags & FLAG_MOVING != 0,
            beams,
        })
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

fn check_magic(magic: u32, want: u32, version: u32) -> Result<(), FrameError> {
    if magic != want {
        Err(FrameError::Magic(magic))
    } else if version != LAYOUT_VERSION {
        Err(FrameError::Version { got: version })
    } else {
        Ok(())
    }
}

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

/// `bestshot/<fleet>/<robot>/points`.
pub fn points_service_name(fleet: &str, robot: &str) -> String {
    format!("bestshot/{fleet}/{robot}/points")
}

/// `bestshot/<fleet>/<robot>/depth`.
pub fn depth_service_name(fleet: &str, robot: &str) -> String {
    format!("bestshot/{fleet}/{robot}/depth")
}

/// What a robot's sensor publishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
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

    /// The robot's service for this kind of frame.
    pub fn service_name(self, fleet: &str, robot: &str) -> String {
        match self {
            SensorKind::Depth => depth_service_name(fleet, robot),
            SensorKind::Points => points_service_name(fleet, robot),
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

/// An agent's sensor: the kind of frames and the service's limits
/// (iceoryx2's defaults are 2 publishers, 8 subscribers, 20 nodes and a
/// subscriber buffer of 2). Every process that opens a robot's service must
/// ask for the same limits: the sim writes its own into each agent's
/// configuration (`[sensor]`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Depth images or point clouds.
    pub kind: SensorKind,
    /// Publishers per robot service (the driver, a replay, the simulator).
    pub max_publishers: usize,
    /// Subscribers per robot service (the agent, recorders, monitors).
    pub max_subscribers: usize,
    /// Nodes (processes) that may open one robot's service.
    pub max_nodes: usize,
    /// Frames the subscriber buffers before the oldest is overwritten.
    pub buffer: usize,
    /// Largest frame (width x height) a publisher pre-allocates for.
    pub max_rays: usize,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            kind: SensorKind::Depth,
            max_publishers: 4,
            max_subscribers: 4,
            max_nodes: 8,
            buffer: 8,
            max_rays: 640 * 480,
        }
    }
}

impl SensorConfig {
    /// Limits for a host running `robots` agents and the simulated world:
    /// each robot's service is opened by its agent, the world and, at most,
    /// a few tools (replay, recorder).
    pub fn for_fleet(robots: usize) -> Self {
        let d = SensorConfig::default();
        SensorConfig { max_nodes: d.max_nodes.max(robots + 4), ..d }
    }

    /// Checks the values; errors name `sensor.<key>`.
    pub fn validate(&self) -> Result<(), String> {
        for (key, v, max) in [
            ("max_publishers", self.max_publishers, 64),
            ("max_subscribers", self.max_subscribers, 64),
            ("max_nodes", self.max_nodes, 1024),
            ("buffer", self.buffer, 1024),
            ("max_rays", self.max_rays, (MAX_SIDE * MAX_SIDE) as usize),
        ] {
            if !(1..=max).contains(&v) {
                return Err(format!("sensor.{key}: {v} is not in 1..={max}"));
            }
        }
        Ok(())
    }
}

/// A failure of the shared-memory transport (names the service).
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 service {service}: {what}")]
pub struct ShmError {
    /// The service.
    pub service: String,
    /// What failed.
    pub what: String,
}

fn shm_err(service: &str, what: impl std::fmt::Display) -> ShmError {
    ShmError { service: service.to_string(), what: what.to_string() }
}

/// Removes the stale shared-memory resources of dead nodes on this host
/// (processes that were killed before they could clean up). Returns how
/// many dead nodes were cleaned.
pub fn clean_up_dead_nodes() -> usize {
    let mut cleaned = 0;
    let listed = Node::<ipc::Service>::list(Config::global_config(), |state| {
        if let NodeState::<ipc::Service>::Dead(view) = state {
            match view.try_remove_stale_resources() {
                Ok(()) => cleaned += 1,
                Err(e) => tracing::warn!("could not remove a dead iceoryx2 node's resources: {e:?}"),
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!("could not list iceoryx2 nodes: {e:?}");
    }
    if cleaned > 0 {
        tracing::info!("removed the stale resources of {cleaned} dead iceoryx2 node(s)");
    }
    cleaned
}

/// The iceoryx2 nodes on this host, by name, and whether each is alive
/// (dead: its process ended without cleaning up).
pub fn node_names() -> Vec<(String, bool)> {
    let mut out = Vec::new();
    let _ = Node::<ipc::Service>::list(Config::global_config(), |state| {
        let entry = match &state {
            NodeState::Alive(v) => v.details().as_ref().map(|d| (d.name().to_string(), true)),
            NodeState::Dead(v) => v.details().as_ref().map(|d| (d.name().to_string(), false)),
            _ => None,
        };
        out.extend(entry);
        CallbackProgression::Continue
    });
    out
}

fn node(name: &str) -> Result<Node<ipc::Service>, ShmError> {
    // iceoryx2 logs to the console itself: errors only, unless IOX2_LOG_LEVEL says otherwise.
    set_log_level_from_env_or(LogLevel::Error);
    clean_up_dead_nodes();
    let node_name = NodeName::new(name).map_err(|e| shm_err(name, format!("node name: {e:?}")))?;
    NodeBuilder::new()
        .name(&node_name)
        // Signals belong to the process (tokio's handlers), not to iceoryx2.
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| shm_err(name, format!("cannot create node: {e:?}")))
}

type FrameService<L> = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    ipc::Service,
    [<L as Layout>::Item],
    <L as Layout>::Header,
>;
type EventService = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

fn open_services<L: Layout>(
    node: &Node<ipc::Service>,
    service: &str,
    limits: &SensorConfig,
) -> Result<(FrameService<L>, EventService), ShmError> {
    let name = ServiceName::new(service).map_err(|e| shm_err(service, format!("bad name: {e:?}")))?;
    let frames = node
        .service_builder(&name)
        .publish_subscribe::<[L::Item]>()
        .user_header::<L::Header>()
        .max_publishers(limits.max_publishers)
        .max_subscribers(limits.max_subscribers)
        .max_nodes(limits.max_nodes)
        .subscriber_max_buffer_size(limits.buffer)
        .history_size(1)
        .open_or_create()
        .map_err(|e| shm_err(service, format!("cannot open the frame service: {e:?}")))?;
    let events = node
        .service_builder(&name)
        .event()
        .max_notifiers(limits.max_publishers)
        .max_listeners(limits.max_subscribers)
        .max_nodes(limits.max_nodes)
        .open_or_create()
        .map_err(|e| shm_err(service, format!("cannot open the event service: {e:?}")))?;
    Ok((frames, events))
}

/// Publishes one robot's frames (a driver, a replay, the simulator): depth
/// images by default, point clouds as `FramePublisher<Points>`. Not `Send`:
/// keep it on the thread that made it.
pub struct FramePublisher<L: Layout = Depth> {
    service: String,
    publisher: Publisher<ipc::Service, [L::Item], L::Header>,
    notifier: Notifier<ipc::Service>,
    _events: EventService,
    _frames: FrameService<L>,
    _node: Node<ipc::Service>,
    sent: u64,
}

impl<L: Layout> std::fmt::Debug for FramePublisher<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FramePublisher").field("service", &self.service).field("sent", &self.sent).finish()
    }
}

impl<L: Layout> FramePublisher<L> {
    /// Opens (or creates) `service` as a publisher; `node_name` names this
    /// process's node (unique per process and service).
    pub fn open(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Self, ShmError> {
        let node = node(node_name)?;
        let (frames, events) = open_services::<L>(&node, service, limits)?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(limits.max_rays.min(4096))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| shm_err(service, format!("cannot create a publisher: {e:?}")))?;
        let notifier = events
            .notifier_builder()
            .create()
            .map_err(|e| shm_err(service, format!("cannot create a notifier: {e:?}")))?;
        Ok(FramePublisher {
            service: service.to_string(),
            publisher,
            notifier,
            _events: events,
            _frames: frames,
            _node: node,
            sent: 0,
        })
    }

    /// Writes `depths` (or points) straight into a loaned shared-memory
    /// sample, sends it and wakes the subscribers.
    pub fn publish(&mut self, header: &L::Header, depths: &[L::Item]) -> Result<(), ShmError> {
        let mut sample = self
            .publisher
            .loan_slice_uninit(depths.len())
            .map_err(|e| shm_err(&self.service, format!("cannot loan a sample: {e:?}")))?;
        *sample.user_header_mut() = *header;
        let sample = sample.write_from_slice(depths);
        sample.send().map_err(|e| shm_err(&self.service, format!("cannot send: {e:?}")))?;
        self.notifier.notify().map_err(|e| shm_err(&self.service, format!("cannot notify: {e:?}")))?;
        self.sent += 1;
        Ok(())
    }

    /// Loans a frame of `len` depths in shared memory, to be filled in
    /// place (a driver renders straight into it: zero copies) and sent
    /// with [`Self::send`].
    pub fn loan(&mut self, len: usize) -> Result<LoanedFrame<L>, ShmError> {
        let sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| shm_err(&self.service, format!("cannot loan a sample: {e:?}")))?;
        Ok(LoanedFrame { sample: sample.write_from_fn(|_| L::Item::default()) })
    }

    /// Sends a loaned frame with `header` and wakes the subscribers.
    pub fn send(&mut self, mut frame: LoanedFrame<L>, header: &L::Header) -> Result<(), ShmError> {
        *frame.sample.user_header_mut() = *header;
        frame.sample.send().map_err(|e| shm_err(&self.service, format!("cannot send: {e:?}")))?;
        self.notifier.notify().map_err(|e| shm_err(&self.service, format!("cannot notify: {e:?}")))?;
        self.sent += 1;
        Ok(())
    }

    /// Frames sent.
    pub fn sent(&self) -> u64 {
        self.sent
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

/// A frame in shared memory, loaned from a [`FramePublisher`].
pub struct LoanedFrame<L: Layout = Depth> {
    sample: iceoryx2::sample_mut::SampleMut<ipc::Service, [L::Item], L::Header>,
}

impl<L: Layout> std::fmt::Debug for LoanedFrame<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoanedFrame").field("len", &self.sample.payload().len()).finish()
    }
}

impl<L: Layout> std::fmt::Debug for FrameSubscriber<L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSubscriber").finish_non_exhaustive()
    }
}

impl<L: Layout> LoanedFrame<L> {
    /// The depths (or points), to fill in place (their default until written).
    pub fn depths_mut(&mut self) -> &mut [L::Item] {
        self.sample.payload_mut()
    }
}

/// A subscriber that waits on the calling thread (not `Send`): the
/// building block of [`FrameReceiver`], and for a driver-side tool that
/// wants no extra thread.
pub struct FrameSubscriber<L: Layout = Depth> {
    sub: Subscription<L>,
}

impl<L: Layout> FrameSubscriber<L> {
    /// Opens `service` as a subscriber.
    pub fn open(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Self, ShmError> {
        Ok(FrameSubscriber { sub: subscribe::<L>(node_name, service, limits)? })
    }

    /// Waits up to `timeout` for the publisher's notification (zero: does
    /// not wait), then hands every frame there is to `f`, in place;
    /// returns how many.
    pub fn wait_and_take(&self, timeout: Duration, mut f: impl FnMut(&L::Header, &[L::Item])) -> usize {
        let _ = if timeout.is_zero() {
            self.sub.listener.try_wait(|_| {})
        } else {
            self.sub.listener.timed_wait(|_| {}, timeout)
        };
        let mut n = 0;
        while let Ok(Some(sample)) = self.sub.subscriber.receive() {
            f(sample.user_header(), sample.payload());
            n += 1;
        }
        n
    }
}

/// A frame (depth image or point cloud), validated and turned into beams
/// (world frame).
#[derive(Debug, Clone)]
pub struct SensorFrame<const D: usize> {
    /// The frame's number.
    pub sequence: u64,
    /// The simulation's tick (0 on a real robot).
    pub tick: u64,
    /// When it was taken, s.
    pub time_s: f64,
    /// The sensor origin.
    pub position: Vector<D>,
    /// The vehicle's heading, rad.
    pub heading: f64,
    /// Whether the robot was moving.
    pub moving: bool,
    /// One beam per valid ray.
    pub beams: Vec<Beam<D>>,
}

/// What a receiver counted.
#[derive(Debug, Default)]
pub struct FrameStats {
    /// Frames accepted.
    pub received: AtomicU64,
    /// Frames rejected (bad header or payload).
    pub rejected: AtomicU64,
    /// Frames missing between accepted ones (sequence gaps).
    pub missed: AtomicU64,
    /// Time spent receiving: validating and turning depths into beams, ns.
    pub receive_ns: AtomicU64,
}

impl FrameStats {
    /// (received, rejected, missed, receive time).
    pub fn snapshot(&self) -> (u64, u64, u64, Duration) {
        (
            self.received.load(Ordering::Relaxed),
            self.rejected.load(Ordering::Relaxed),
            self.missed.load(Ordering::Relaxed),
            Duration::from_nanos(self.receive_ns.load(Ordering::Relaxed)),
        )
    }
}

/// What a ray pattern depends on: width, height, and the bits of the two
/// fields of view and of the range.
type PatternKey = (u32, u32, u64, u64, u64);

/// Turns validated depths into beams, caching the ray pattern.
#[derive(Debug, Default)]
pub struct BeamDecoder<const D: usize> {
    pattern: Option<(PatternKey, Camera<D>)>,
    dirs: Vec<Vector<D>>,
}

impl<const D: usize> BeamDecoder<D> {
    /// Validates `header` and `depths`, then computes the beams.
    pub fn decode(&mut self, header: &DepthFrameHeader, depths: &[f32]) -> Result<SensorFrame<D>, FrameError> {
        header.validate::<D>(depths.len())?;
        let key =
            (header.width, header.height, header.fov[0].to_bits(), header.fov[1].to_bits(), header.max_range.to_bits());
        if self.pattern.as_ref().is_none_or(|(k, _)| *k != key) {
            let params = CameraParams {
                fov_deg: header.fov.iter().take(D - 1).map(|f| f.to_degrees()).collect(),
                range: header.max_range,
                rays: if D == 2 {
                    vec![header.width as usize]
                } else {
                    vec![header.width as usize, header.height as usize]
                },
                capture_radius: 1.0,
                obstacle_radius: None,
            };
            let camera = Camera::<D>::new(&params).map_err(|e| invalid("fov", e.to_string()))?;
            self.pattern = Some((key, camera));
        }
        let (_, camera) = self.pattern.as_ref().expect("just set");
        let forward = Vector::<D>::from_fn(|a, _| header.forward[a]);
        let frame = Frame::looking_along(&forward).ok_or_else(|| invalid("forward", "the optical axis is zero"))?;
        camera.ray_directions(&frame, &mut self.dirs);
        let position = Vector::<D>::from_fn(|a, _| header.position[a]);
        let range = header.max_range;
        let beams = self
            .dirs
            .iter()
            .zip(depths)
            .filter_map(|(d, &t)| {
                let t = f64::from(t);
                if t.is_nan() || t <= 0.0 {
                    None
                } else if t.is_finite() && t <= range {
                    Some(Beam { end: position + d * t, hit: true })
                } else {
                    Some(Beam { end: position + d * range, hit: false })
                }
            })
            .collect();
        Ok(SensorFrame {
            sequence: header.sequence,
            tick: header.tick,
            time_s: header.timestamp_ns as f64 * 1e-9,
            position,
            heading: header.heading,
            moving: header.flags & FLAG_MOVING != 0,
            beams,
        })
    }
}

/// Receives one robot's depth frames on a dedicated thread; dropping it
/// stops the thread.
#[derive(Debug)]
pub struct FrameReceiver {
    service: String,
    stats: Arc<FrameStats>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

/// How often the receiving thread wakes without a frame (to notice a stop).
const WAKE_INTERVAL: Duration = Duration::from_millis(100);

impl FrameReceiver {
    /// Opens `service` as a subscriber on a new thread and forwards every
    /// valid frame, in order and as beams of a `D`-dimensional world, into
    /// the returned channel (of `limits.buffer` frames). Returns once the
    /// subscription is up.
    pub fn spawn<const D: usize>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
    ) -> Result<(Self, mpsc::Receiver<SensorFrame<D>>), ShmError> {
        let mut decoder = BeamDecoder::<D>::default();
        Self::spawn_with::<Depth, _>(node_name, service, limits, move |h, d| decoder.decode(h, d))
    }

    /// [`Self::spawn`] for a point cloud service.
    pub fn spawn_points<const D: usize>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
    ) -> Result<(Self, mpsc::Receiver<SensorFrame<D>>), ShmError> {
        Self::spawn_with::<Points, _>(node_name, service, limits, |h, p| h.beams::<D>(p))
    }

    /// [`Self::spawn`] with another conversion of each frame, run on the
    /// receiving thread on the sample in shared memory (e.g. a copy of the
    /// raw depths: `|h, d| Ok((*h, d.to_vec()))`); a conversion error
    /// rejects the frame. Sequence numbers are checked on the header alone.
    pub fn spawn_with<L: Layout, T: Send + 'static>(
        node_name: &str,
        service: &str,
        limits: &SensorConfig,
        convert: impl FnMut(&L::Header, &[L::Item]) -> Result<T, FrameError> + Send + 'static,
    ) -> Result<(Self, mpsc::Receiver<T>), ShmError> {
        let (tx, rx) = mpsc::channel(limits.buffer.max(1));
        let stats = Arc::new(FrameStats::default());
        let stop = Arc::new(AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), ShmError>>();
        let thread = {
            let (node, name, limits) = (node_name.to_string(), service.to_string(), *limits);
            let (stats, stop) = (stats.clone(), stop.clone());
            std::thread::Builder::new()
                .name(format!("frames {service}"))
                .spawn(move || receive_loop::<L, T>(&node, &name, &limits, convert, tx, &stats, &stop, ready_tx))
                .map_err(|e| shm_err(service, format!("cannot start the receiving thread: {e}")))?
        };
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                let _ = thread.join();
                return Err(e);
            }
            Err(_) => return Err(shm_err(service, "the receiving thread ended before it subscribed")),
        }
        Ok((FrameReceiver { service: service.to_string(), stats, stop, thread: Some(thread) }, rx))
    }

    /// What it counted so far.
    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// The service's name.
    pub fn service(&self) -> &str {
        &self.service
    }
}

impl Drop for FrameReceiver {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct Subscription<L: Layout> {
    subscriber: Subscriber<ipc::Service, [L::Item], L::Header>,
    listener: Listener<ipc::Service>,
    _events: EventService,
    _frames: FrameService<L>,
    _node: Node<ipc::Service>,
}

fn subscribe<L: Layout>(node_name: &str, service: &str, limits: &SensorConfig) -> Result<Subscription<L>, ShmError> {
    let node = node(node_name)?;
    let (frames, events) = open_services::<L>(&node, service, limits)?;
    let subscriber = frames
        .subscriber_builder()
        .buffer_size(limits.buffer)
        .create()
        .map_err(|e| shm_err(service, format!("cannot create a subscriber: {e:?}")))?;
    let listener =
        events.listener_builder().create().map_err(|e| shm_err(service, format!("cannot create a listener: {e:?}")))?;
    Ok(Subscription { subscriber, listener, _events: events, _frames: frames, _node: node })
}

#[allow(clippy::too_many_arguments)]
fn receive_loop<L: Layout, T>(
    node_name: &str,
    service: &str,
    limits: &SensorConfig,
    mut convert: impl FnMut(&L::Header, &[L::Item]) -> Result<T, FrameError>,
    tx: mpsc::Sender<T>,
    stats: &FrameStats,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<Result<(), ShmError>>,
) {
    let setup = subscribe::<L>(node_name, service, limits).and_then(|s| {
        let waitset = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| shm_err(service, format!("cannot create a WaitSet: {e:?}")))?;
        Ok((s, waitset))
    });
    let (sub, waitset) = match setup {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(e));
            return;
        }
    };
    let guards =
        waitset.attach_notification(&sub.listener).and_then(|n| waitset.attach_interval(WAKE_INTERVAL).map(|i| (n, i)));
    let _guards = match guards {
        Ok(g) => g,
        Err(e) => {
            let _ = ready.send(Err(shm_err(service, format!("cannot attach to the WaitSet: {e:?}"))));
            return;
        }
    };
    let _ = ready.send(Ok(()));
    let mut last: Option<u64> = None;
    while !stop.load(Ordering::Relaxed) && !tx.is_closed() {
        let waited = waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, WAKE_INTERVAL);
        if let Err(e) = waited {
            tracing::error!("{service}: the WaitSet failed ({e:?}); no more frames");
            return;
        }
        // Consume the notifications, then every sample there is (a frame
        // may have come before its notification, or with a dropped one).
        let _ = sub.listener.try_wait(|_| {});
        loop {
            let sample = match sub.subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!("{service}: receive failed: {e:?}");
                    break;
                }
            };
            let started = Instant::now();
            let header = *sample.user_header();
            // The layout first, whatever the conversion checks.
            let decoded = L::check(&header).and_then(|()| convert(&header, sample.payload()));
            drop(sample);
            match decoded {
                Ok(frame) => {
                    let seq = L::sequence(&header);
                    match last {
                        Some(l) if seq > l + 1 => {
                            stats.missed.fetch_add(seq - l - 1, Ordering::Relaxed);
                            tracing::warn!("{service}: {} frame(s) missed before frame {seq}", seq - l - 1);
                        }
                        Some(l) if seq < l => tracing::info!("{service}: a new publisher (frame {seq} after {l})"),
                        _ => {}
                    }
                    last = Some(seq);
                    stats.received.fetch_add(1, Ordering::Relaxed);
                    stats.receive_ns.fetch_add(started.elapsed().as_nanos() as u64, Ordering::Relaxed);
                    if !hand_over(&tx, frame, stop) {
                        return;
                    }
                }
                Err(e) => {
                    stats.rejected.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!("{service}: rejected a frame: {e}");
                }
            }
        }
    }
}

/// Hands a frame to the agent, waiting while its channel is full (see the
/// module docs); false once the agent is gone or a stop was asked for.
fn hand_over<T>(tx: &mpsc::Sender<T>, mut item: T, stop: &AtomicBool) -> bool {
    loop {
        match tx.try_send(item) {
            Ok(()) => return true,
            Err(mpsc::error::TrySendError::Closed(_)) => return false,
            Err(mpsc::error::TrySendError::Full(back)) => {
                if stop.load(Ordering::Relaxed) {
                    return false;
                }
                item = back;
                std::thread::sleep(Duration::from_millis(1));
            }
        }
    }
}
