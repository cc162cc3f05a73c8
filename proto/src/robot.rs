//! The robot-side contract: what an agent needs from its robot and gives
//! to it, beside the sensor frames of [`crate::sensor`].
//!
//! | key (under `bestshot/<fleet>/robot/<id>/`) | message | from | to |
//! |---|---|---|---|
//! | `pose` | [`Pose`]: where the vehicle is, when | vehicle | agent |
//! | `motion/goal` | [`Goal`]: a path to follow (or hold), where to face | agent | vehicle |
//! | `motion/status` | [`MotionStatus`]: moving, arrived, holding, failed | vehicle | agent |
//! | `camera/trigger` | [`PhotoRequest`]: take a photo now, looking there | agent | camera |
//! | `camera/photo` | [`PhotoTaken`]: the photo's id, time, pose and image (or why not) | camera | agent |
//!
//! # Why Zenoh and JSON
//!
//! These messages are few (a pose at the vehicle's rate, a goal per plan,
//! a trigger per photo), so they travel over Zenoh, where an agent already
//! is, rather than over iceoryx2, which would tie the vehicle's bridge to
//! the agent's host and to iceoryx2's bindings. Their payload is JSON
//! (UTF-8, one object per sample), so a ROS 2 node with `zenoh-python` or
//! `rclpy` plus `zenoh-bridge-ros2dds`, a MAVLink bridge with `pymavlink`,
//! or a shell with `z_put` can implement the contract without linking our
//! Rust code or knowing postcard. The high-rate, high-volume data (depth
//! frames, point clouds) stays on iceoryx2 shared memory within the host.
//!
//! # Frames, units, time
//!
//! Every coordinate is in the mission's world frame ([`MISSION_FRAME`]):
//! metres, x and y as in the mission file's `[world]` box, z up (0 in 2D),
//! so a robot transforms its odometry (an ENU origin, a `map` frame) into
//! the mission's before it publishes. A heading is in radians,
//! counter-clockwise from +x. Points are always three numbers `[x, y, z]`.
//! `stamp_ns` is the sender's clock in nanoseconds: a robot's
//! (`CLOCK_REALTIME` or the simulator's). The agent compares stamps only
//! with stamps from the same robot, never with its own clock.
//!
//! # Versions and validation
//!
//! Every message carries `"contract": 1` ([`CONTRACT_VERSION`]) and the
//! `robot` id its key names. A receiver rejects, naming the field: another
//! version, an id that does not match the key, unknown fields, non-finite
//! or out-of-range numbers, over-long paths and strings ([`decode`]).

use serde::{Deserialize, Serialize};

use crate::keys::Name;

/// The contract's version, carried by every message.
pub const CONTRACT_VERSION: u16 = 1;

/// The only frame coordinates are given in.
pub const MISSION_FRAME: &str = "mission";

/// Most waypoints in one [`Goal`].
pub const MAX_PATH: usize = 1 << 14;

/// Longest text field (reasons, photo ids, image locations), bytes.
pub const MAX_TEXT: usize = 1024;

/// Largest message accepted, bytes (a full path of [`MAX_PATH`] points fits).
pub const MAX_BYTES: usize = 1 << 20;

/// Where a robot message travels: the last chunks of its key.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RobotTopic {
    /// `pose`.
    Pose,
    /// `motion/goal`.
    Goal,
    /// `motion/status`.
    Status,
    /// `camera/trigger`.
    Trigger,
    /// `camera/photo`.
    Photo,
}

impl RobotTopic {
    /// Every topic.
    pub const ALL: [RobotTopic; 5] =
        [RobotTopic::Pose, RobotTopic::Goal, RobotTopic::Status, RobotTopic::Trigger, RobotTopic::Photo];
    /// What the robot (vehicle, camera) publishes.
    pub const FROM_ROBOT: [RobotTopic; 3] = [RobotTopic::Pose, RobotTopic::Status, RobotTopic::Photo];
    /// What the agent publishes.
    pub const FROM_AGENT: [RobotTopic; 2] = [RobotTopic::Goal, RobotTopic::Trigger];

    /// The key's last chunks.
    pub fn as_str(self) -> &'static str {
        match self {
            RobotTopic::Pose => "pose",
            RobotTopic::Goal => "motion/goal",
            RobotTopic::Status => "motion/status",
            RobotTopic::Trigger => "camera/trigger",
            RobotTopic::Photo => "camera/photo",
        }
    }

    /// Parses the key's last chunks.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.as_str() == s)
    }
}

/// Where the vehicle is. Published at the vehicle's rate (a few Hz at
/// least); the latest wins.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    /// [`CONTRACT_VERSION`].
    pub contract: u16,
    /// The robot (its key's id).
    pub robot: Name,
    /// When the pose was measured, ns of the robot's clock.
    pub stamp_ns: u64,
    /// [`MISSION_FRAME`].
    pub frame: String,
    /// `[x, y, z]`, m.
    pub position: [f64; 3],
    /// Heading, rad, counter-clockwise from +x.
    pub heading: f64,
    /// Whether the vehicle is moving.
    pub moving: bool,
}

/// A path to follow. A new goal replaces the one before; an empty path
/// means: stop and hold here. The vehicle follows the waypoints in order,
/// at its own speed, from where it is, and reports on
/// [`RobotTopic::Status`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    /// [`CONTRACT_VERSION`].
    pub contract: u16,
    /// The robot.
    pub robot: Name,
    /// The goal's number (a status names it): increasing, across restarts
    /// of the agent too (a run numbers from its start time, microseconds
    /// since the Unix epoch, under 2^53), so a vehicle may ignore a goal
    /// numbered below the last it took (a late copy).
    pub goal: u64,
    /// When the agent decided it, ns of the clock of the robot's frames.
    pub stamp_ns: u64,
    /// [`MISSION_FRAME`].
    pub frame: String,
    /// Waypoints `[x, y, z]` after the current position; empty: hold.
    pub path: Vec<[f64; 3]>,
    /// Once standing (holding, or arrived), turn the sensor and camera
    /// towards this point; `None`: keep the heading.
    pub face: Option<[f64; 3]>,
}

/// Where a vehicle is with its goal.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionState {
    /// No goal yet (just started) or the goal was to hold: standing.
    Holding,
    /// On its way along the goal's path.
    Moving,
    /// At the goal's last waypoint, standing.
    Arrived,
    /// It cannot go on (blocked, refused, a fault): `reason` says why.
    Failed,
}

/// The vehicle's report on its goal. Published when the state changes and
/// at least once a second while moving.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionStatus {
    /// [`CONTRACT_VERSION`].
    pub contract: u16,
    /// The robot.
    pub robot: Name,
    /// The goal it reports on (0: none received yet).
    pub goal: u64,
    /// When, ns of the robot's clock.
    pub stamp_ns: u64,
    /// Where it is with the goal.
    pub state: MotionState,
    /// Path length still ahead, m (0 when standing).
    pub remaining_m: f64,
    /// Why it failed (empty otherwise).
    #[serde(default)]
    pub reason: String,
}

/// Take a photo now. The camera answers on [`RobotTopic::Photo`] with the
/// same `request`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotoRequest {
    /// [`CONTRACT_VERSION`].
    pub contract: u16,
    /// The robot.
    pub robot: Name,
    /// The request's number: increasing, across restarts of the agent too
    /// (as a [`Goal`]'s).
    pub request: u64,
    /// When, ns of the clock of the robot's frames.
    pub stamp_ns: u64,
    /// [`MISSION_FRAME`].
    pub frame: String,
    /// Where the agent believes the camera is, `[x, y, z]`.
    pub position: [f64; 3],
    /// The point the camera must look at, `[x, y, z]`.
    pub look_at: [f64; 3],
}

/// Whether a photo was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PhotoStatus {
    /// Taken: `id`, `position`, `look_at` and `image` describe it.
    Taken,
    /// Not taken: `reason` says why.
    Failed,
}

/// The camera's answer to a [`PhotoRequest`]. An answer sent again (a
/// driver that cannot tell whether the first arrived) is taken in once:
/// the agent answers the repeat with its state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhotoTaken {
    /// [`CONTRACT_VERSION`].
    pub contract: u16,
    /// The robot.
    pub robot: Name,
    /// The request it answers.
    pub request: u64,
    /// When the shutter opened, ns of the robot's clock.
    pub stamp_ns: u64,
    /// Taken or failed.
    pub status: PhotoStatus,
    /// The camera's id of the photo (a file name, a counter).
    #[serde(default)]
    pub id: String,
    /// [`MISSION_FRAME`].
    pub frame: String,
    /// Where the camera was, `[x, y, z]`.
    pub position: [f64; 3],
    /// The point it looked at, `[x, y, z]`.
    pub look_at: [f64; 3],
    /// Where the image is stored: a path on the robot, or a URI.
    #[serde(default)]
    pub image: String,
    /// Why it failed (empty otherwise).
    #[serde(default)]
    pub reason: String,
}

/// One robot-side message.
#[derive(Debug, Clone, PartialEq)]
pub enum RobotMessage {
    /// [`Pose`].
    Pose(Pose),
    /// [`Goal`].
    Goal(Goal),
    /// [`MotionStatus`].
    Status(MotionStatus),
    /// [`PhotoRequest`].
    Trigger(PhotoRequest),
    /// [`PhotoTaken`].
    Photo(PhotoTaken),
}

/// Why a robot-side message was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ContractError {
    /// Over [`MAX_BYTES`].
    #[error("message of {0} bytes exceeds the {MAX_BYTES}-byte cap")]
    TooLarge(usize),
    /// Not JSON of the topic's message (names the field where it can).
    #[error("not a {topic} message: {reason}")]
    Malformed {
        /// The topic's key suffix.
        topic: &'static str,
        /// serde's message (it names the field and the position).
        reason: String,
    },
    /// A field is out of its domain.
    #[error("{topic}: field {field}: {reason}")]
    Invalid {
        /// The topic's key suffix.
        topic: &'static str,
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
}

impl RobotMessage {
    /// The topic it travels on.
    pub fn topic(&self) -> RobotTopic {
        match self {
            RobotMessage::Pose(_) => RobotTopic::Pose,
            RobotMessage::Goal(_) => RobotTopic::Goal,
            RobotMessage::Status(_) => RobotTopic::Status,
            RobotMessage::Trigger(_) => RobotTopic::Trigger,
            RobotMessage::Photo(_) => RobotTopic::Photo,
        }
    }

    /// The robot it names.
    pub fn robot(&self) -> &Name {
        match self {
            RobotMessage::Pose(m) => &m.robot,
            RobotMessage::Goal(m) => &m.robot,
            RobotMessage::Status(m) => &m.robot,
            RobotMessage::Trigger(m) => &m.robot,
            RobotMessage::Photo(m) => &m.robot,
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<(), ContractError> {
        let topic = self.topic().as_str();
        let bad = |field, reason: String| ContractError::Invalid { topic, field, reason };
        let check_version = |v: u16| {
            if v == CONTRACT_VERSION {
                Ok(())
            } else {
                Err(bad("contract", format!("version {v}, this build speaks {CONTRACT_VERSION}")))
            }
        };
        let check_frame = |f: &str| {
            if f == MISSION_FRAME {
                Ok(())
            } else {
                Err(bad("frame", format!("{f:?}: coordinates must be in the {MISSION_FRAME:?} frame")))
            }
        };
        let check_point = |field, p: &[f64; 3]| {
            if p.iter().all(|v| v.is_finite() && v.abs() <= 1e7) {
                Ok(())
            } else {
                Err(bad(field, format!("{p:?} is not a finite point within 10000 km")))
            }
        };
        let check_text = |field, s: &str| {
            if s.len() <= MAX_TEXT {
                Ok(())
            } else {
                Err(bad(field, format!("{} bytes, at most {MAX_TEXT}", s.len())))
            }
        };
        match self {
            RobotMessage::Pose(m) => {
                check_version(m.contract)?;
                check_frame(&m.frame)?;
                check_point("position", &m.position)?;
                if !m.heading.is_finite() {
                    return Err(bad("heading", format!("{} is not finite", m.heading)));
                }
            }
            RobotMessage::Goal(m) => {
                check_version(m.contract)?;
                check_frame(&m.frame)?;
                if m.path.len() > MAX_PATH {
                    return Err(bad("path", format!("{} waypoints, at most {MAX_PATH}", m.path.len())));
                }
                m.path.iter().try_for_each(|p| check_point("path", p))?;
                if let Some(f) = &m.face {
                    check_point("face", f)?;
                }
            }
            RobotMessage::Status(m) => {
                check_version(m.contract)?;
                if !(m.remaining_m.is_finite() && m.remaining_m >= 0.0) {
                    return Err(bad("remaining_m", format!("{} is not a length", m.remaining_m)));
                }
                check_text("reason", &m.reason)?;
            }
            RobotMessage::Trigger(m) => {
                check_version(m.contract)?;
                check_frame(&m.frame)?;
                check_point("position", &m.position)?;
                check_point("look_at", &m.look_at)?;
            }
            RobotMessage::Photo(m) => {
                check_version(m.contract)?;
                check_frame(&m.frame)?;
                check_point("position", &m.position)?;
                check_point("look_at", &m.look_at)?;
                check_text("id", &m.id)?;
                check_text("image", &m.image)?;
                check_text("reason", &m.reason)?;
                if m.status == PhotoStatus::Taken && m.image.is_empty() {
                    return Err(bad("image", "a photo taken must say where its image is".into()));
                }
            }
        }
        Ok(())
    }
}

/// Encodes a message as JSON, after validating it.
pub fn encode(m: &RobotMessage) -> Result<Vec<u8>, ContractError> {
    m.validate()?;
    let topic = m.topic().as_str();
    let json = match m {
        RobotMessage::Pose(x) => serde_json::to_vec(x),
        RobotMessage::Goal(x) => serde_json::to_vec(x),
        RobotMessage::Status(x) => serde_json::to_vec(x),
        RobotMessage::Trigger(x) => serde_json::to_vec(x),
        RobotMessage::Photo(x) => serde_json::to_vec(x),
    }
    .map_err(|e| ContractError::Malformed { topic, reason: e.to_string() })?;
    if json.len() > MAX_BYTES {
        return Err(ContractError::TooLarge(json.len()));
    }
    Ok(json)
}

/// Decodes and validates the JSON of a message on `topic`.
pub fn decode(topic: RobotTopic, bytes: &[u8]) -> Result<RobotMessage, ContractError> {
    if bytes.len() > MAX_BYTES {
        return Err(ContractError::TooLarge(bytes.len()));
    }
    let malformed = |e: serde_json::Error| ContractError::Malformed { topic: topic.as_str(), reason: e.to_string() };
    let m = match topic {
        RobotTopic::Pose => RobotMessage::Pose(serde_json::from_slice(bytes).map_err(malformed)?),
        RobotTopic::Goal => RobotMessage::Goal(serde_json::from_slice(bytes).map_err(malformed)?),
        RobotTopic::Status => RobotMessage::Status(serde_json::from_slice(bytes).map_err(malformed)?),
        RobotTopic::Trigger => RobotMessage::Trigger(serde_json::from_slice(bytes).map_err(malformed)?),
        RobotTopic::Photo => RobotMessage::Photo(serde_json::from_slice(bytes).map_err(malformed)?),
    };
    m.validate()?;
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r0() -> Name {
        Name::new("robot", "r0").unwrap()
    }

    fn examples() -> Vec<RobotMessage> {
        vec![
            RobotMessage::Pose(Pose {
                contract: 1,
                robot: r0(),
                stamp_ns: 5,
                frame: "mission".into(),
                position: [1.0, 2.0, 0.0],
                heading: 0.5,
                moving: true,
            }),
            RobotMessage::Goal(Goal {
                contract: 1,
                robot: r0(),
                goal: 3,
                stamp_ns: 5,
                frame: "mission".into(),
                path: vec![[1.0, 2.0, 0.0], [3.0, 2.0, 0.0]],
                face: Some([10.0, 10.0, 0.0]),
            }),
            RobotMessage::Status(MotionStatus {
                contract: 1,
                robot: r0(),
                goal: 3,
                stamp_ns: 6,
                state: MotionState::Moving,
                remaining_m: 2.0,
                reason: String::new(),
            }),
            RobotMessage::Trigger(PhotoRequest {
                contract: 1,
                robot: r0(),
                request: 1,
                stamp_ns: 7,
                frame: "mission".into(),
                position: [1.0, 2.0, 0.0],
                look_at: [10.0, 10.0, 0.0],
            }),
            RobotMessage::Photo(PhotoTaken {
                contract: 1,
                robot: r0(),
                request: 1,
                stamp_ns: 8,
                status: PhotoStatus::Taken,
                id: "r0_000".into(),
                frame: "mission".into(),
                position: [1.0, 2.0, 0.0],
                look_at: [10.0, 10.0, 0.0],
                image: "photos/r0_000.png".into(),
                reason: String::new(),
            }),
        ]
    }

    #[test]
    fn every_message_round_trips_through_json() {
        for m in examples() {
            let bytes = encode(&m).unwrap();
            assert_eq!(decode(m.topic(), &bytes).unwrap(), m);
        }
    }

    #[test]
    fn a_hand_written_pose_decodes() {
        // What a Python bridge would send: no Rust involved.
        let json = br#"{"contract": 1, "robot": "r0", "stamp_ns": 1700000000000000000,
                        "frame": "mission", "position": [12.5, 3.0, 0.0], "heading": 1.57, "moving": false}"#;
        let RobotMessage::Pose(p) = decode(RobotTopic::Pose, json).unwrap() else { panic!() };
        assert_eq!(p.position, [12.5, 3.0, 0.0]);
        // Optional fields of a status may be left out.
        let json = br#"{"contract":1,"robot":"r0","goal":2,"stamp_ns":1,"state":"arrived","remaining_m":0}"#;
        assert!(decode(RobotTopic::Status, json).is_ok());
    }

    #[test]
    fn bad_messages_are_rejected_naming_the_field() {
        let cases: [(RobotTopic, &str, &str); 8] = [
            (
                RobotTopic::Pose,
                r#"{"contract":2,"robot":"r0","stamp_ns":1,"frame":"mission","position":[0,0,0],"heading":0,"moving":false}"#,
                "contract",
            ),
            (
                RobotTopic::Pose,
                r#"{"contract":1,"robot":"r0","stamp_ns":1,"frame":"odom","position":[0,0,0],"heading":0,"moving":false}"#,
                "frame",
            ),
            (
                RobotTopic::Pose,
                r#"{"contract":1,"robot":"r0","stamp_ns":1,"frame":"mission","position":[0,0],"heading":0,"moving":false}"#,
                "not a pose message",
            ),
            (
                RobotTopic::Pose,
                r#"{"contract":1,"robot":"r0","stamp_ns":1,"frame":"mission","position":[0,0,0],"heading":0,"moving":false,"speed":3}"#,
                "unknown field `speed`",
            ),
            (
                RobotTopic::Pose,
                r#"{"contract":1,"robot":"r/0","stamp_ns":1,"frame":"mission","position":[0,0,0],"heading":0,"moving":false}"#,
                "not a valid name",
            ),
            (
                RobotTopic::Goal,
                r#"{"contract":1,"robot":"r0","goal":1,"stamp_ns":1,"frame":"mission","path":[[0,0,1e9]],"face":null}"#,
                "path",
            ),
            (
                RobotTopic::Status,
                r#"{"contract":1,"robot":"r0","goal":1,"stamp_ns":1,"state":"lost","remaining_m":0}"#,
                "unknown variant `lost`",
            ),
            (
                RobotTopic::Photo,
                r#"{"contract":1,"robot":"r0","request":1,"stamp_ns":1,"status":"taken","frame":"mission","position":[0,0,0],"look_at":[1,0,0]}"#,
                "image",
            ),
        ];
        for (topic, json, needle) in cases {
            let e = decode(topic, json.as_bytes()).unwrap_err().to_string();
            assert!(e.contains(needle), "{json}: {e}");
        }
        assert!(matches!(decode(RobotTopic::Pose, &vec![b' '; MAX_BYTES + 1]), Err(ContractError::TooLarge(_))));
    }

    #[test]
    fn topics_parse_back() {
        for t in RobotTopic::ALL {
            assert_eq!(RobotTopic::parse(t.as_str()), Some(t));
        }
        assert_eq!(RobotTopic::parse("camera"), None);
    }
}
