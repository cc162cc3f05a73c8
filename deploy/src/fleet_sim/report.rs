//! `report.json` of `bestshot sim`.

use super::*;

/// One photo of the fleet report.
#[derive(Debug, Clone, Serialize)]
pub struct FleetPhoto {
    /// The robot that took it.
    pub robot: String,
    /// Its number at that robot.
    pub photo: u32,
    /// Camera position.
    pub position: Vec<f64>,
    /// Where it looked.
    pub look_at: Vec<f64>,
    /// Simulated time, s.
    pub time_s: f64,
    /// Target points it shows (ground truth).
    pub captured_points: usize,
    /// Of those, points no earlier photo (of any robot) showed.
    pub new_points: usize,
    /// Of those it shows, points another robot had already photographed.
    pub already_by_others: usize,
    /// The PNG, relative to the output directory.
    pub image: String,
}

/// Per-robot statistics.
#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    /// Robot id.
    pub id: String,
    /// Photos taken.
    pub photos: usize,
    /// Distance travelled, m.
    pub path_length_m: f64,
    /// Ticks spent inside a true obstacle or the target.
    pub collisions: usize,
    /// Why it stopped.
    pub end_reason: String,
    /// Bytes of fleet messages (state, map deltas, coverage, photo records;
    /// encoded, without Zenoh's framing) it published that reached the
    /// world: each photo record once, however often it was sent, and not
    /// the snapshots it served to catch-up queries.
    pub fleet_bytes: usize,
    /// `fleet_bytes` per simulated second of the mission.
    pub fleet_bytes_per_s: f64,
    /// When the world saw its liveliness token go (crash, hang, exit), s.
    pub lost_at_s: Option<f64>,
    /// Depth frames the world published on the robot's iceoryx2 service
    /// (re-sends included).
    pub frames_published: u64,
    /// That service's name.
    pub frame_service: String,
}

/// `report.json` of `bestshot sim`.
#[derive(Debug, Clone, Serialize)]
pub struct FleetReport {
    /// Scenario name.
    pub scenario: String,
    /// The fleet's name on the network.
    pub fleet: String,
    /// Fraction of target points some photo shows (ground truth).
    pub coverage: f64,
    /// Target points.
    pub target_points: usize,
    /// Every photo, in the order taken.
    pub photos: Vec<FleetPhoto>,
    /// Photos most of whose target points another robot had already photographed.
    pub duplicate_photos: usize,
    /// Per robot.
    pub robots: Vec<RobotReport>,
    /// Total distance travelled, m.
    pub path_length_m: f64,
    /// Simulated mission time, s.
    pub mission_time_s: f64,
    /// Ticks any robot spent in collision.
    pub collisions: usize,
    /// Why the simulation ended.
    pub end_reason: String,
    /// Photo records the world received over Zenoh from the agents.
    pub photo_records_received: usize,
    /// Every assignment the coordinator published, in order.
    pub assignments: Vec<AssignmentRecord>,
    /// Target points no photo shows (ground truth), in the target's order:
    /// what is left to photograph.
    pub missed_points: Vec<Vec<f64>>,
    /// Wall-clock time, s.
    pub wall_time_s: f64,
}

/// One assignment, as the world heard it.
#[derive(Debug, Clone, Serialize)]
pub struct AssignmentRecord {
    /// Simulated time when it arrived, s (0 before the mission starts).
    pub time_s: f64,
    /// The coordinator's epoch.
    pub epoch: u64,
    /// The agent.
    pub agent: String,
    /// The region now held (`None`: no region).
    pub region: Option<u32>,
}

impl AssignmentRecord {
    pub(super) fn from_message(m: &Message, time_s: f64) -> Option<Self> {
        match m {
            Message::Assignment(a) => Some(AssignmentRecord {
                time_s,
                epoch: a.epoch,
                agent: a.agent.to_string(),
                region: a.region.as_ref().map(|r| r.id),
            }),
            _ => None,
        }
    }
}
