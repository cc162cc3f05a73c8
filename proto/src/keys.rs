//! Every Zenoh key expression of bestshot, built here and nowhere else
//! (STYLE.md, 4). All keys are rooted at `bestshot/<fleet>`, so two fleets,
//! or two test runs, on one network never see each other's data.
//!
//! | key | what | published by |
//! |---|---|---|
//! | `bestshot/<fleet>/agent/<id>/state` | [`crate::AgentState`], steady rate | agent |
//! | `bestshot/<fleet>/agent/<id>/map` | [`crate::MapDelta`], reliable | agent |
//! | `bestshot/<fleet>/agent/<id>/coverage` | [`crate::CoverageSamples`], reliable | agent |
//! | `bestshot/<fleet>/agent/<id>/photo` | [`crate::PhotoRecord`], reliable | agent |
//! | `bestshot/<fleet>/agent/<id>/snapshot` | [`crate::Snapshot`] of all it published (queryable) | agent |
//! | `bestshot/<fleet>/agent/<id>/photo/<n>/image` | photo `n`'s image, PNG bytes (queryable) | agent |
//! | `bestshot/<fleet>/coordinator/assignment/<id>` | [`crate::Assignment`] | coordinator |
//! | `bestshot/<fleet>/coordinator/ack/<id>` | [`crate::PhotoAck`]: the agent's photo records on record | coordinator |
//! | `bestshot/<fleet>/alive/<id>` | liveliness token | agent |
//! | `bestshot/<fleet>/alive/coordinator` | liveliness token | coordinator |
//! | `bestshot/<fleet>/status/<what>` | JSON dashboard replies (queryable) | coordinator |
//! | `bestshot/<fleet>/robot/<id>/pose` | [`crate::robot::Pose`], JSON | the robot's vehicle |
//! | `bestshot/<fleet>/robot/<id>/motion/goal` | [`crate::robot::Goal`], JSON | agent |
//! | `bestshot/<fleet>/robot/<id>/motion/status` | [`crate::robot::MotionStatus`], JSON | the robot's vehicle |
//! | `bestshot/<fleet>/robot/<id>/camera/trigger` | [`crate::robot::PhotoRequest`], JSON | agent |
//! | `bestshot/<fleet>/robot/<id>/camera/photo` | [`crate::robot::PhotoTaken`], JSON | the robot's camera |
//!
//! The `robot/<id>/**` keys are the robot-side contract ([`crate::robot`]):
//! a real robot's drivers and the simulator implement the same.
//!
//! Depth frames never travel over Zenoh: within a host they use iceoryx2
//! shared memory (`bestshot_link::shm`, service `bestshot/<fleet>/<id>/depth`).
//!
//! Names (fleets and agent ids) are 1 to 64 characters of `A-Z a-z 0-9 _ -`,
//! so they can never inject `/`, wildcards (`*`, `$`), or a leading `@`
//! (reserved by Zenoh) into a key.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::robot::RobotTopic;

/// The first chunk of every key.
pub const ROOT: &str = "bestshot";

/// Longest fleet name or agent id.
pub const MAX_NAME_LEN: usize = 64;

/// A name that is safe as one key chunk: a fleet name or an agent id.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
pub struct Name(String);

/// A name that cannot be used in a key expression.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{what} {value:?} is not a valid name: {reason}")]
pub struct NameError {
    /// What the name was for (`fleet`, `agent id`).
    pub what: &'static str,
    /// The rejected value (truncated to 80 characters).
    pub value: String,
    /// Why.
    pub reason: &'static str,
}

impl Name {
    /// Validates `value` as a name for `what` (used in the error).
    pub fn new(what: &'static str, value: &str) -> Result<Self, NameError> {
        let err = |reason| NameError { what, value: value.chars().take(80).collect(), reason };
        if value.is_empty() {
            return Err(err("it is empty"));
        }
        if value.len() > MAX_NAME_LEN {
            return Err(err("it is longer than 64 characters"));
        }
        if !value.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-') {
            return Err(err("only A-Z, a-z, 0-9, '_' and '-' are allowed"));
        }
        Ok(Name(value.to_string()))
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl TryFrom<String> for Name {
    type Error = NameError;
    fn try_from(value: String) -> Result<Self, NameError> {
        Name::new("name", &value)
    }
}

impl From<Name> for String {
    fn from(n: Name) -> String {
        n.0
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// What an agent publishes under `agent/<id>/<topic>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AgentTopic {
    /// [`crate::AgentState`].
    State,
    /// [`crate::MapDelta`].
    Map,
    /// [`crate::CoverageSamples`].
    Coverage,
    /// [`crate::PhotoRecord`].
    Photo,
}

impl AgentTopic {
    /// Every topic.
    pub const ALL: [AgentTopic; 4] = [AgentTopic::State, AgentTopic::Map, AgentTopic::Coverage, AgentTopic::Photo];

    /// The key chunk.
    pub fn as_str(self) -> &'static str {
        match self {
            AgentTopic::State => "state",
            AgentTopic::Map => "map",
            AgentTopic::Coverage => "coverage",
            AgentTopic::Photo => "photo",
        }
    }

    fn parse(s: &str) -> Option<Self> {
        AgentTopic::ALL.into_iter().find(|t| t.as_str() == s)
    }
}

/// The dashboard queryables under `status/<what>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StatusTopic {
    /// Fleet status: agents, their state, assignments, coverage, photo count.
    Fleet,
    /// Coverage per target point.
    Coverage,
    /// A summary of the fused occupancy map.
    Map,
    /// Every photo record.
    Photos,
    /// The mission's target, regions, bounds and camera: what a dashboard
    /// draws the rest on.
    Target,
}

impl StatusTopic {
    /// Every status topic.
    pub const ALL: [StatusTopic; 5] =
        [StatusTopic::Fleet, StatusTopic::Coverage, StatusTopic::Map, StatusTopic::Photos, StatusTopic::Target];

    /// The key chunk.
    pub fn as_str(self) -> &'static str {
        match self {
            StatusTopic::Fleet => "fleet",
            StatusTopic::Coverage => "coverage",
            StatusTopic::Map => "map",
            StatusTopic::Photos => "photos",
            StatusTopic::Target => "target",
        }
    }

    /// Parses a key chunk.
    pub fn parse(s: &str) -> Option<Self> {
        StatusTopic::ALL.into_iter().find(|t| t.as_str() == s)
    }
}

/// `bestshot/<fleet>`: the root of a fleet's key space.
pub fn fleet_root(fleet: &Name) -> String {
    format!("{ROOT}/{fleet}")
}

/// `bestshot/<fleet>/agent/<id>/<topic>`: what one agent publishes.
pub fn agent(fleet: &Name, id: &Name, topic: AgentTopic) -> String {
    format!("{ROOT}/{fleet}/agent/{id}/{}", topic.as_str())
}

/// `bestshot/<fleet>/agent/*/<topic>`: one topic of every agent.
pub fn all_agents(fleet: &Name, topic: AgentTopic) -> String {
    format!("{ROOT}/{fleet}/agent/*/{}", topic.as_str())
}

/// `bestshot/<fleet>/coordinator/assignment/<id>`: one agent's assignment.
pub fn assignment(fleet: &Name, id: &Name) -> String {
    format!("{ROOT}/{fleet}/coordinator/assignment/{id}")
}

/// `bestshot/<fleet>/agent/<id>/snapshot`: the queryable that serves
/// everything one agent has published ([`crate::Snapshot`]).
pub fn snapshot(fleet: &Name, id: &Name) -> String {
    format!("{ROOT}/{fleet}/agent/{id}/snapshot")
}

/// `bestshot/<fleet>/agent/<id>/photo/<n>/image`: the queryable that
/// serves the image of the agent's photo `n` (the bytes of the camera's
/// file: PNG from the simulator).
pub fn photo_image(fleet: &Name, id: &Name, n: u32) -> String {
    format!("{ROOT}/{fleet}/agent/{id}/photo/{n}/image")
}

/// `bestshot/<fleet>/agent/<id>/photo/*/image`: every photo image of one
/// agent (what it declares its queryable on).
pub fn photo_images(fleet: &Name, id: &Name) -> String {
    format!("{ROOT}/{fleet}/agent/{id}/photo/*/image")
}

/// `bestshot/<fleet>/coordinator/ack/<id>`: which of an agent's photo
/// records the coordinator holds ([`crate::PhotoAck`]).
pub fn photo_ack(fleet: &Name, id: &Name) -> String {
    format!("{ROOT}/{fleet}/coordinator/ack/{id}")
}

/// `bestshot/<fleet>/world/tick`: the lockstep simulator's barrier at the
/// end of each tick ([`crate::TickBarrier`]).
pub fn world_tick(fleet: &Name) -> String {
    format!("{ROOT}/{fleet}/world/tick")
}

/// `bestshot/<fleet>/coordinator/tick`: the coordinator's answer to each
/// barrier ([`crate::TickDecided`]).
pub fn coordinator_tick(fleet: &Name) -> String {
    format!("{ROOT}/{fleet}/coordinator/tick")
}

/// `bestshot/<fleet>/coordinator/assignment/*`: every assignment.
pub fn all_assignments(fleet: &Name) -> String {
    format!("{ROOT}/{fleet}/coordinator/assignment/*")
}

/// `bestshot/<fleet>/alive/<id>`: an agent's (or `coordinator`'s)
/// liveliness token.
pub fn alive(fleet: &Name, id: &Name) -> String {
    format!("{ROOT}/{fleet}/alive/{id}")
}

/// Ids that are not agents' (the coordinator's, and the simulated
/// world's): an agent may not take them, and a coordinator does not wait
/// for their states.
pub const RESERVED_IDS: [&str; 2] = ["coordinator", "world"];

/// Whether `id` is one of [`RESERVED_IDS`].
pub fn is_reserved(id: &Name) -> bool {
    RESERVED_IDS.contains(&id.as_str())
}

/// `bestshot/<fleet>/alive/*`: every liveliness token of the fleet.
pub fn all_alive(fleet: &Name) -> String {
    format!("{ROOT}/{fleet}/alive/*")
}

/// `bestshot/<fleet>/status/<what>`: one dashboard queryable.
pub fn status(fleet: &Name, what: StatusTopic) -> String {
    format!("{ROOT}/{fleet}/status/{}", what.as_str())
}

/// `bestshot/<fleet>/status/**`: every dashboard queryable.
pub fn all_status(fleet: &Name) -> String {
    format!("{ROOT}/{fleet}/status/**")
}

/// `bestshot/<fleet>/robot/<id>/<topic>`: one message of the robot-side contract.
pub fn robot(fleet: &Name, id: &Name, topic: RobotTopic) -> String {
    format!("{ROOT}/{fleet}/robot/{id}/{}", topic.as_str())
}

/// `bestshot/<fleet>/robot/*/<topic>`: one topic of every robot.
pub fn all_robots(fleet: &Name, topic: RobotTopic) -> String {
    format!("{ROOT}/{fleet}/robot/*/{}", topic.as_str())
}

/// A parsed concrete key of a fleet.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Key {
    /// `agent/<id>/<topic>`.
    Agent(Name, AgentTopic),
    /// `coordinator/assignment/<id>`.
    Assignment(Name),
    /// `agent/<id>/snapshot`.
    Snapshot(Name),
    /// `coordinator/ack/<id>`.
    PhotoAck(Name),
    /// `agent/<id>/photo/<n>/image`.
    PhotoImage(Name, u32),
    /// `alive/<id>`.
    Alive(Name),
    /// `status/<what>`.
    Status(StatusTopic),
    /// `robot/<id>/<topic>`: the robot-side contract.
    Robot(Name, RobotTopic),
    /// `world/tick`: the lockstep barrier.
    WorldTick,
    /// `coordinator/tick`: the coordinator's answer to it.
    CoordinatorTick,
}

/// Parses a concrete key of `fleet`; `None` for anything else (another
/// fleet, an unknown shape, an invalid name).
pub fn parse(fleet: &Name, key: &str) -> Option<Key> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix('/')?.strip_prefix(fleet.as_str())?.strip_prefix('/')?;
    let parts: Vec<&str> = rest.split('/').collect();
    match parts.as_slice() {
        ["agent", id, "snapshot"] => Some(Key::Snapshot(Name::new("agent id", id).ok()?)),
        ["agent", id, "photo", n, "image"] => {
            // Digits only: no sign, no leading `+`, at most u32.
            let n = n.bytes().all(|b| b.is_ascii_digit()).then(|| n.parse().ok()).flatten()?;
            Some(Key::PhotoImage(Name::new("agent id", id).ok()?, n))
        }
        ["coordinator", "ack", id] => Some(Key::PhotoAck(Name::new("agent id", id).ok()?)),
        ["world", "tick"] => Some(Key::WorldTick),
        ["coordinator", "tick"] => Some(Key::CoordinatorTick),
        ["agent", id, topic] => Some(Key::Agent(Name::new("agent id", id).ok()?, AgentTopic::parse(topic)?)),
        ["coordinator", "assignment", id] => Some(Key::Assignment(Name::new("agent id", id).ok()?)),
        ["alive", id] => Some(Key::Alive(Name::new("agent id", id).ok()?)),
        ["status", what] => Some(Key::Status(StatusTopic::parse(what)?)),
        ["robot", id, a, b] => {
            Some(Key::Robot(Name::new("robot id", id).ok()?, RobotTopic::parse(&format!("{a}/{b}"))?))
        }
        ["robot", id, a] => Some(Key::Robot(Name::new("robot id", id).ok()?, RobotTopic::parse(a)?)),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn n(s: &str) -> Name {
        Name::new("test", s).unwrap()
    }

    #[test]
    fn keys_are_rooted_at_the_fleet_and_parse_back() {
        let (f, a) = (n("site-7"), n("uav_2"));
        assert_eq!(agent(&f, &a, AgentTopic::Map), "bestshot/site-7/agent/uav_2/map");
        assert_eq!(all_agents(&f, AgentTopic::Photo), "bestshot/site-7/agent/*/photo");
        assert_eq!(assignment(&f, &a), "bestshot/site-7/coordinator/assignment/uav_2");
        assert_eq!(alive(&f, &a), "bestshot/site-7/alive/uav_2");
        assert_eq!(status(&f, StatusTopic::Fleet), "bestshot/site-7/status/fleet");
        assert_eq!(all_status(&f), "bestshot/site-7/status/**");
        for topic in AgentTopic::ALL {
            assert_eq!(parse(&f, &agent(&f, &a, topic)), Some(Key::Agent(a.clone(), topic)));
        }
        assert_eq!(parse(&f, &assignment(&f, &a)), Some(Key::Assignment(a.clone())));
        assert_eq!(parse(&f, &alive(&f, &a)), Some(Key::Alive(a.clone())));
        assert_eq!(parse(&f, &snapshot(&f, &a)), Some(Key::Snapshot(a.clone())));
        assert_eq!(parse(&f, &photo_ack(&f, &a)), Some(Key::PhotoAck(a.clone())));
        assert_eq!(world_tick(&f), "bestshot/site-7/world/tick");
        assert_eq!(parse(&f, &world_tick(&f)), Some(Key::WorldTick));
        assert_eq!(parse(&f, &coordinator_tick(&f)), Some(Key::CoordinatorTick));
        assert_eq!(photo_image(&f, &a, 7), "bestshot/site-7/agent/uav_2/photo/7/image");
        assert_eq!(parse(&f, &photo_image(&f, &a, 7)), Some(Key::PhotoImage(a.clone(), 7)));
        for bad in ["-1", "+1", "x", "", "4294967296"] {
            assert_eq!(parse(&f, &format!("bestshot/site-7/agent/uav_2/photo/{bad}/image")), None, "{bad}");
        }
        for topic in RobotTopic::ALL {
            assert_eq!(parse(&f, &robot(&f, &a, topic)), Some(Key::Robot(a.clone(), topic)));
        }
        assert_eq!(robot(&f, &a, RobotTopic::Goal), "bestshot/site-7/robot/uav_2/motion/goal");
        assert_eq!(parse(&f, "bestshot/site-7/robot/uav_2/motion/photo"), None);
        for what in StatusTopic::ALL {
            assert_eq!(parse(&f, &status(&f, what)), Some(Key::Status(what)));
        }
        // Another fleet's keys, even one whose name extends ours, are not ours.
        assert_eq!(parse(&f, &agent(&n("site-77"), &a, AgentTopic::Map)), None);
        assert_eq!(parse(&f, "bestshot/site-7/agent/uav_2/unknown"), None);
        assert_eq!(parse(&f, "bestshot/site-7/agent/uav 2/map"), None);
    }

    #[test]
    fn names_that_would_break_a_key_are_rejected() {
        for bad in ["", "a/b", "*", "$*", "@admin", "a b", "é", &"x".repeat(65)] {
            let e = Name::new("fleet", bad).unwrap_err();
            assert_eq!(e.what, "fleet");
            assert!(e.to_string().starts_with("fleet "), "{e}");
        }
        assert!(Name::new("fleet", &"x".repeat(64)).is_ok());
    }
}
