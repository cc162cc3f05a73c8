//! Dashboard replies: JSON, so any Zenoh client can read them. The
//! coordinator answers `bestshot/<fleet>/status/<what>` queries with one of
//! these; each carries `protocol_version`. The README documents the schemas.

use serde::{Deserialize, Serialize};

use crate::{LinkStats, Mode, PeerDigest, PhotoRecord, PROTOCOL_VERSION};

/// Reply to `status/fleet`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetStatus {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// The fleet's name.
    pub fleet: String,
    /// Target points of the mission.
    pub target_points: usize,
    /// Target points some photo of the fleet covered (the fleet's belief).
    pub covered_points: usize,
    /// `covered_points / target_points`.
    pub coverage: f64,
    /// Photos the fleet took.
    pub photos: usize,
    /// Every agent the coordinator knows of.
    pub agents: Vec<AgentStatus>,
    /// Whether every live agent holds all that every other live agent
    /// published (map deltas and photos, by their states): their fused
    /// maps and coverage are then equal.
    pub converged: bool,
    /// What the coordinator's own link counted.
    pub link: LinkStats,
    /// Copies of the newest state or assignment of an agent that the
    /// coordinator's link ignored: not drops, as nothing was lost with
    /// them (an agent answering a repeated tick or camera answer, or a
    /// flood of replays under an agent's name).
    #[serde(default)]
    pub copies: u64,
}

/// One agent in a [`FleetStatus`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentStatus {
    /// Agent id.
    pub id: String,
    /// Whether its liveliness token is present.
    pub alive: bool,
    /// Its last reported mode.
    pub mode: Mode,
    /// Its last reported position.
    pub position: Vec<f64>,
    /// The region assigned to it, if any.
    pub region: Option<u32>,
    /// Photos it took.
    pub photos: u32,
    /// Distance it travelled, m.
    pub path_length_m: f64,
    /// The epoch of the last assignment it applied.
    pub assignment_epoch: u64,
    /// Its newest map delta's sequence.
    pub map_seq: u64,
    /// How much of each peer it holds.
    pub heard: Vec<PeerDigest>,
    /// What its fleet link counted (reconnects, gaps, snapshots, drops).
    pub link: LinkStats,
}

/// Reply to `status/coverage`: the fleet's belief per target point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageReply {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// Per target point, in the scenario's order, the believed coverage in `[0, 1]`.
    pub coverage: Vec<f64>,
}

/// Reply to `status/map`: a summary of the fused occupancy map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapSummary {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// 2 or 3.
    pub dimension: u8,
    /// Cell edge, m.
    pub resolution: f64,
    /// Cells with any evidence.
    pub known_cells: usize,
    /// Cells believed occupied.
    pub occupied_cells: usize,
    /// Per source agent, the last map sequence number merged.
    pub sources: Vec<(String, u64)>,
}

/// Reply to `status/photos`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhotoList {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// Every photo record, by source then photo number.
    pub photos: Vec<PhotoRecord>,
}

/// Reply to `status/target`: what a dashboard draws the fleet on. It
/// changes only when the mission does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetReply {
    /// [`PROTOCOL_VERSION`].
    pub protocol_version: u16,
    /// 2 or 3.
    pub dimension: u8,
    /// The mission's world box: lower corner (2 or 3 coordinates).
    pub world_min: Vec<f64>,
    /// Its upper corner.
    pub world_max: Vec<f64>,
    /// Occupancy cell edge, m: map cell `[i, j, k]` spans
    /// `[i, i + 1) * resolution` along each axis.
    pub map_resolution: f64,
    /// Every target point, `[x, y, z]`, in the order of `status/coverage`.
    pub points: Vec<[f64; 3]>,
    /// The region of each point (`regions[k].id`).
    pub region_of: Vec<u32>,
    /// The coordinator's regions.
    pub regions: Vec<RegionInfo>,
    /// The camera's field of view, degrees: horizontal (and vertical in 3D).
    pub fov_deg: Vec<f64>,
    /// The camera's range, m.
    pub range_m: f64,
}

/// One region of a [`TargetReply`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionInfo {
    /// Region id (as in assignments and agents' `region`).
    pub id: u32,
    /// Centroid of its points.
    pub centroid: Vec<f64>,
    /// How many target points it holds.
    pub points: usize,
}

/// A dashboard reply that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum JsonError {
    /// Not JSON of the expected schema.
    #[error("malformed reply: {0}")]
    Malformed(#[from] serde_json::Error),
    /// Another protocol version.
    #[error("reply of protocol version {got}, this build speaks {PROTOCOL_VERSION}")]
    Version {
        /// The reply's version.
        got: u16,
    },
}

/// Encodes a reply as JSON.
pub fn to_json<T: Serialize>(reply: &T) -> Vec<u8> {
    serde_json::to_vec(reply).expect("dashboard replies serialize: plain data, string keys")
}

/// Decodes a reply, checking its `protocol_version` first.
pub fn from_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, JsonError> {
    #[derive(Deserialize)]
    struct Versioned {
        protocol_version: u16,
    }
    let v: Versioned = serde_json::from_slice(bytes)?;
    if v.protocol_version != PROTOCOL_VERSION {
        return Err(JsonError::Version { got: v.protocol_version });
    }
    Ok(serde_json::from_slice(bytes)?)
}
