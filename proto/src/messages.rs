//! The messages agents and the coordinator exchange, and their validation.
//!
//! Positions are in world metres, with 2 or 3 coordinates (the scenario's
//! dimension). Occupancy cells and coverage samples use fixed 3-element
//! arrays; a 2D fleet leaves the third entry 0.
//!
//! Merge semantics (DESIGN.md, "Wire and merge semantics"; the receivers
//! implement them):
//! * a [`MapDelta`] carries the sender's own current log-odds of the cells
//!   it lists, stamped with its per-source sequence number; a receiver keeps,
//!   per (source, cell), the value of the highest sequence it has seen, so a
//!   duplicate, late or reordered delta changes nothing;
//! * [`CoverageSamples`] and [`PhotoRecord`]s form grow-only sets keyed by
//!   (source, photo);
//! * an [`AgentState`] is latest-value by (source, sequence);
//! * an [`Assignment`] is latest-value by `epoch`;
//! * a [`Snapshot`] is everything one source has published: its map cells
//!   stamped with its newest map sequence, and its photos' samples and
//!   records, so it merges by the same rules as the messages it repeats
//!   (a snapshot of what was already heard changes nothing);
//! * a [`PhotoAck`] is latest-value by its count (it only grows).

use serde::{Deserialize, Serialize};

use crate::keys::Name;
use crate::DecodeError;

/// Most occupancy cells in one [`MapDelta`].
pub const MAX_CELLS: usize = 1 << 20;
/// Most samples in one [`CoverageSamples`].
pub const MAX_SAMPLES: usize = 1 << 18;
/// Most target indices in one [`Region`].
pub const MAX_REGION_POINTS: usize = 1 << 20;
/// Longest free-text field (a photo's image path), bytes.
pub const MAX_TEXT: usize = 512;
/// Most photos in one [`Snapshot`].
pub const MAX_PHOTOS: usize = 4096;
/// Most peers in one [`AgentState::heard`].
pub const MAX_PEERS: usize = 1024;

/// Every message of the binary codec.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Message {
    /// An agent's state.
    State(AgentState),
    /// Occupancy evidence.
    Map(MapDelta),
    /// A photo's coverage samples.
    Coverage(CoverageSamples),
    /// A photo's record.
    Photo(PhotoRecord),
    /// The coordinator's assignment to one agent.
    Assignment(Assignment),
    /// Everything one agent has published (a reply to a catch-up query).
    Snapshot(Snapshot),
    /// The photo records of one agent the coordinator holds.
    Ack(PhotoAck),
    /// The lockstep simulator's barrier at the end of a tick.
    Tick(TickBarrier),
    /// The coordinator's answer to a [`TickBarrier`].
    Decided(TickDecided),
}

impl Message {
    /// The message's kind, for logs and counters.
    pub fn kind(&self) -> &'static str {
        match self {
            Message::State(_) => "state",
            Message::Map(_) => "map",
            Message::Coverage(_) => "coverage",
            Message::Photo(_) => "photo",
            Message::Assignment(_) => "assignment",
            Message::Snapshot(_) => "snapshot",
            Message::Ack(_) => "ack",
            Message::Tick(_) => "tick",
            Message::Decided(_) => "decided",
        }
    }

    /// Checks every field: finite numbers, dimensions, sizes, ranges.
    pub fn validate(&self) -> Result<(), DecodeError> {
        match self {
            Message::State(m) => m.validate(),
            Message::Map(m) => m.validate(),
            Message::Coverage(m) => m.validate(),
            Message::Photo(m) => m.validate(),
            Message::Assignment(m) => m.validate(),
            Message::Snapshot(m) => m.validate(),
            Message::Ack(_) => Ok(()),
            Message::Tick(m) => m.validate(),
            Message::Decided(m) => m.validate(),
        }
    }
}

/// What an agent is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// Started, no decision yet.
    Starting,
    /// Flying or driving to a viewpoint.
    Moving,
    /// At a viewpoint, taking the photo.
    Capturing,
    /// Nothing assigned or nothing worth a photo in its region.
    Idle,
    /// Finished: the mission ended for this agent.
    Done,
}

/// An agent's state, published at a steady rate (latest value wins).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentState {
    /// The agent.
    pub agent: Name,
    /// Per-agent sequence number, increasing.
    pub seq: u64,
    /// Mission time, s.
    pub time_s: f64,
    /// Position (2 or 3 coordinates).
    pub position: Vec<f64>,
    /// Heading, radians.
    pub heading: f64,
    /// What it is doing.
    pub mode: Mode,
    /// The region it works on, if any.
    pub region: Option<u32>,
    /// The target points of `region` its belief holds uncovered (sorted):
    /// what is left there, for the coordinator's splits.
    pub region_left: Vec<u32>,
    /// Photos taken so far.
    pub photos: u32,
    /// Distance travelled so far, m.
    pub path_length_m: f64,
    /// Regions it has finished (grow-only): how a coordinator, even a
    /// restarted one, learns what is done.
    pub finished: Vec<u32>,
    /// Epoch of the last assignment it applied (0: none): a restarted
    /// coordinator continues above the highest one it hears.
    pub assignment_epoch: u64,
    /// The sequence number of the newest sensor frame it decided on (0:
    /// none yet). In lockstep the simulated world waits for it.
    pub frame: u64,
    /// Why it is done (empty unless `mode` is [`Mode::Done`]).
    pub note: String,
    /// The sequence of its newest map delta (0: none yet).
    pub map_seq: u64,
    /// How much of each peer it holds: a peer that hears less of this
    /// agent than it published fetches a snapshot, and when every agent
    /// holds of every other what that one published, their fused maps and
    /// coverage are equal.
    pub heard: Vec<PeerDigest>,
    /// What its fleet link counted.
    pub link: LinkStats,
}

/// How much of one source's publications an agent holds.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct PeerDigest {
    /// The source.
    pub source: Name,
    /// Every map delta of the source up to this sequence is merged.
    pub map_seq: u64,
    /// The source's photos 0 to `photos - 1` are merged.
    pub photos: u32,
}

/// What a process's fleet link counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LinkStats {
    /// Times its session lost every router or peer and found one again.
    pub reconnects: u32,
    /// Gaps in a peer's sequences (or a peer that was ahead of what it
    /// held) that made it ask for a snapshot.
    pub gaps: u64,
    /// Snapshots fetched and merged.
    pub snapshots: u64,
    /// Messages dropped: invalid, stale, or for a full queue. A copy of
    /// the state or assignment delivered last (sent again, or delivered
    /// twice) loses nothing and is not counted.
    pub dropped: u64,
}

/// Everything one agent has published, as a catch-up query's reply.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// The agent.
    pub source: Name,
    /// Every cell it has published, with its value in the newest delta that
    /// listed it, all stamped with the newest delta's sequence: merged by
    /// the same rule as a delta.
    pub map: MapDelta,
    /// Its photos' coverage samples, by photo number.
    pub coverage: Vec<CoverageSamples>,
    /// Its photos' records, by photo number.
    pub photos: Vec<PhotoRecord>,
}

/// The coordinator holds agent `agent`'s photo records 0 to `received - 1`:
/// the agent sends again those from `received` on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhotoAck {
    /// The agent.
    pub agent: Name,
    /// How many of its records, from photo 0 on, are on record.
    pub received: u32,
}

/// The lockstep simulator's barrier (`world/tick`), published once every
/// robot's agent has answered tick `tick` (its photos included): what each
/// agent in the lockstep had published by then. An agent merges, before it
/// decides on tick `tick + 1`, exactly its peers' messages up to these
/// bounds, in a canonical order (by source and sequence), whatever order
/// they arrived in; the coordinator decides on exactly these states. So one
/// seed gives one mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickBarrier {
    /// The tick that ended.
    pub tick: u64,
    /// Mission time at the start of that tick, s.
    pub time_s: f64,
    /// Every agent of the lockstep (done ones too, not lost ones), by id.
    pub agents: Vec<TickAgent>,
}

/// What one agent had published when a tick ended.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TickAgent {
    /// The agent.
    pub agent: Name,
    /// The sequence of its newest state.
    pub state_seq: u64,
    /// The sequence of its newest map delta (0: none).
    pub map_seq: u64,
    /// Its photos (their coverage) 0 to `photos - 1`.
    pub photos: u32,
}

impl TickBarrier {
    /// The bounds of `agent`, if it is in the lockstep.
    pub fn agent(&self, agent: &Name) -> Option<&TickAgent> {
        self.agents.iter().find(|a| a.agent == *agent)
    }

    /// Checks its time and its list (at most [`MAX_PEERS`], each agent once).
    pub fn validate(&self) -> Result<(), DecodeError> {
        if !(self.time_s.is_finite() && self.time_s >= 0.0) {
            return Err(DecodeError::Invalid { field: "time_s", reason: format!("{} is not a time", self.time_s) });
        }
        unique("agents", self.agents.iter().map(|a| &a.agent), self.agents.len())
    }
}

/// The coordinator's answer to a [`TickBarrier`] (`coordinator/tick`): it
/// has decided on the states the barrier lists and published what it
/// decided; each agent's newest assignment epoch, so that an agent applies
/// exactly the assignments decided up to this tick.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TickDecided {
    /// The barrier's tick.
    pub tick: u64,
    /// Each agent's newest assignment epoch (agents never assigned are not
    /// listed).
    pub epochs: Vec<AssignmentEpoch>,
}

/// An agent's newest assignment epoch.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct AssignmentEpoch {
    /// The agent.
    pub agent: Name,
    /// Its newest assignment's epoch.
    pub epoch: u64,
}

impl TickDecided {
    /// The newest epoch decided for `agent` (0: none).
    pub fn epoch(&self, agent: &Name) -> u64 {
        self.epochs.iter().find(|e| e.agent == *agent).map_or(0, |e| e.epoch)
    }

    /// Checks its list (at most [`MAX_PEERS`], each agent once).
    pub fn validate(&self) -> Result<(), DecodeError> {
        unique("epochs", self.epochs.iter().map(|e| &e.agent), self.epochs.len())
    }
}

fn unique<'a>(field: &'static str, names: impl Iterator<Item = &'a Name>, len: usize) -> Result<(), DecodeError> {
    if len > MAX_PEERS {
        return Err(DecodeError::Invalid { field, reason: format!("{len} entries, at most {MAX_PEERS}") });
    }
    let mut seen = std::collections::BTreeSet::new();
    for n in names {
        if !seen.insert(n) {
            return Err(DecodeError::Invalid { field, reason: format!("{n} is listed twice") });
        }
    }
    Ok(())
}

/// One occupancy cell: its integer key (`floor(x / resolution)` per axis)
/// and the sender's current log-odds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Cell index per axis (the third is 0 in 2D).
    pub key: [i32; 3],
    /// Log-odds of occupancy.
    pub log_odds: f32,
}

/// Occupancy evidence from one source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MapDelta {
    /// The agent whose map this is.
    pub source: Name,
    /// Per-source sequence number, increasing with every delta.
    pub seq: u64,
    /// 2 or 3.
    pub dimension: u8,
    /// Cell edge, m.
    pub resolution: f64,
    /// Cells that changed since the source's previous delta.
    pub cells: Vec<Cell>,
}

/// One coverage observation: a point the camera's ray ended on and whether
/// it was target (`value = 1`) or not (`value = 0`): the GP's `(x, y)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CoverageSample {
    /// The ray's end point (the third coordinate is 0 in 2D).
    pub point: [f64; 3],
    /// The observation `y`, in `[0, 1]`.
    pub value: f32,
    /// The index of the target point `point` is (a target hit), if any; fleet
    /// members share the target model, and receivers check the index against
    /// theirs.
    pub site: Option<u32>,
}

/// Every coverage sample of one photo: enough for a peer to add the photo
/// to its own GP prior.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CoverageSamples {
    /// The agent that took the photo.
    pub source: Name,
    /// The photo's number at its source.
    pub photo: u32,
    /// 2 or 3.
    pub dimension: u8,
    /// The samples.
    pub samples: Vec<CoverageSample>,
}

/// A photo's record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PhotoRecord {
    /// The agent that took it.
    pub source: Name,
    /// Its number at the source.
    pub photo: u32,
    /// Mission time, s.
    pub time_s: f64,
    /// Camera position.
    pub position: Vec<f64>,
    /// Where the camera looked.
    pub look_at: Vec<f64>,
    /// Perspective distortion factor, eq. (2).
    pub gamma_d: f64,
    /// Scale factor, eq. (3).
    pub gamma_s: f64,
    /// The coverage gain the agent predicted, target points.
    pub predicted_gain: f64,
    /// The region it was taken for, if any.
    pub region: Option<u32>,
    /// Where the image is stored (a path on the agent's host).
    pub image: String,
}

/// A part of the target assigned to one agent.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Region {
    /// Region id, unique within an assignment epoch.
    pub id: u32,
    /// Indices of its target points, sorted and unique.
    pub target_indices: Vec<u32>,
    /// Its centroid.
    pub centroid: Vec<f64>,
}

/// The coordinator's assignment to one agent (latest `epoch` wins).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assignment {
    /// The agent.
    pub agent: Name,
    /// Assignment epoch, increasing with every reassignment.
    pub epoch: u64,
    /// The region, or `None` to stand by.
    pub region: Option<Region>,
}

fn finite(field: &'static str, v: f64) -> Result<(), DecodeError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(DecodeError::Invalid { field, reason: format!("{v} is not finite") })
    }
}

fn position(field: &'static str, v: &[f64]) -> Result<(), DecodeError> {
    if !(v.len() == 2 || v.len() == 3) {
        return Err(DecodeError::Invalid { field, reason: format!("{} coordinates, expected 2 or 3", v.len()) });
    }
    v.iter().try_for_each(|&x| finite(field, x))
}

fn dimension(v: u8) -> Result<(), DecodeError> {
    if v == 2 || v == 3 {
        Ok(())
    } else {
        Err(DecodeError::Invalid { field: "dimension", reason: format!("{v} is not 2 or 3") })
    }
}

fn at_most(field: &'static str, len: usize, max: usize) -> Result<(), DecodeError> {
    if len <= max {
        Ok(())
    } else {
        Err(DecodeError::Invalid { field, reason: format!("{len} entries, at most {max} allowed") })
    }
}

fn unit(field: &'static str, v: f64) -> Result<(), DecodeError> {
    if (0.0..=1.0).contains(&v) {
        Ok(())
    } else {
        Err(DecodeError::Invalid { field, reason: format!("{v} is not in [0, 1]") })
    }
}

impl AgentState {
    fn validate(&self) -> Result<(), DecodeError> {
        finite("time_s", self.time_s)?;
        position("position", &self.position)?;
        finite("heading", self.heading)?;
        finite("path_length_m", self.path_length_m)?;
        at_most("finished", self.finished.len(), 4096)?;
        at_most("region_left", self.region_left.len(), MAX_REGION_POINTS)?;
        if self.region_left.windows(2).any(|w| w[0] >= w[1]) {
            return Err(DecodeError::Invalid { field: "region_left", reason: "not sorted and unique".into() });
        }
        if self.region.is_none() && !self.region_left.is_empty() {
            return Err(DecodeError::Invalid { field: "region_left", reason: "points left of no region".into() });
        }
        at_most("heard", self.heard.len(), MAX_PEERS)?;
        at_most("note", self.note.len(), MAX_TEXT)
    }
}

impl Snapshot {
    fn validate(&self) -> Result<(), DecodeError> {
        self.map.validate()?;
        at_most("coverage", self.coverage.len(), MAX_PHOTOS)?;
        at_most("photos", self.photos.len(), MAX_PHOTOS)?;
        let other = |field: &'static str, s: &Name| DecodeError::Invalid {
            field,
            reason: format!("from {s}, not from the snapshot's source {}", self.source),
        };
        if self.map.source != self.source {
            return Err(other("map.source", &self.map.source));
        }
        for c in &self.coverage {
            c.validate()?;
            if c.source != self.source {
                return Err(other("coverage.source", &c.source));
            }
        }
        for p in &self.photos {
            p.validate()?;
            if p.source != self.source {
                return Err(other("photos.source", &p.source));
            }
        }
        Ok(())
    }
}

impl MapDelta {
    fn validate(&self) -> Result<(), DecodeError> {
        dimension(self.dimension)?;
        if !(self.resolution.is_finite() && self.resolution > 0.0) {
            return Err(DecodeError::Invalid {
                field: "resolution",
                reason: format!("{} is not positive", self.resolution),
            });
        }
        at_most("cells", self.cells.len(), MAX_CELLS)?;
        for c in &self.cells {
            if !c.log_odds.is_finite() {
                return Err(DecodeError::Invalid {
                    field: "cells.log_odds",
                    reason: format!("{} is not finite", c.log_odds),
                });
            }
            if self.dimension == 2 && c.key[2] != 0 {
                return Err(DecodeError::Invalid { field: "cells.key", reason: "a 2D cell has a third index".into() });
            }
        }
        Ok(())
    }
}

impl CoverageSamples {
    fn validate(&self) -> Result<(), DecodeError> {
        dimension(self.dimension)?;
        at_most("samples", self.samples.len(), MAX_SAMPLES)?;
        for s in &self.samples {
            s.point.iter().try_for_each(|&x| finite("samples.point", x))?;
            if self.dimension == 2 && s.point[2] != 0.0 {
                return Err(DecodeError::Invalid {
                    field: "samples.point",
                    reason: "a 2D sample has a third coordinate".into(),
                });
            }
            unit("samples.value", f64::from(s.value))?;
        }
        Ok(())
    }
}

impl PhotoRecord {
    fn validate(&self) -> Result<(), DecodeError> {
        finite("time_s", self.time_s)?;
        position("position", &self.position)?;
        position("look_at", &self.look_at)?;
        if self.look_at.len() != self.position.len() {
            return Err(DecodeError::Invalid { field: "look_at", reason: "not of the position's dimension".into() });
        }
        unit("gamma_d", self.gamma_d)?;
        unit("gamma_s", self.gamma_s)?;
        finite("predicted_gain", self.predicted_gain)?;
        at_most("image", self.image.len(), MAX_TEXT)
    }
}

impl Assignment {
    fn validate(&self) -> Result<(), DecodeError> {
        let Some(region) = &self.region else { return Ok(()) };
        at_most("region.target_indices", region.target_indices.len(), MAX_REGION_POINTS)?;
        if region.target_indices.windows(2).any(|w| w[0] >= w[1]) {
            return Err(DecodeError::Invalid {
                field: "region.target_indices",
                reason: "not sorted and unique".into(),
            });
        }
        position("region.centroid", &region.centroid)
    }

    /// Checks the region's indices against the receiver's target of
    /// `n_target_points` points (the codec cannot know it).
    pub fn check_indices(&self, n_target_points: usize) -> Result<(), DecodeError> {
        match self.region.as_ref().and_then(|r| r.target_indices.last()) {
            Some(&last) if last as usize >= n_target_points => Err(DecodeError::Invalid {
                field: "region.target_indices",
                reason: format!("index {last} is out of range for {n_target_points} target points"),
            }),
            _ => Ok(()),
        }
    }
}
