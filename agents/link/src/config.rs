//! The configuration files of bestshot's processes (TOML): what an agent
//! or the coordinator needs to join a fleet, and the mission file it works
//! from. A process is given a *mission*, never a scenario: the mission
//! holds the target, camera and parameters the fleet shares and no ground
//! truth (invariant 2). Every error names the file and the key.
//!
//! The types serialise as well as parse, so a launcher writes them with
//! serde (`toml::to_string`) rather than by hand.

use std::path::{Path, PathBuf};

use bestshot_proto::keys::{Name, RESERVED_IDS};
use serde::{Deserialize, Serialize};

use crate::fleet::ZenohParams;
use crate::shm::SensorConfig;

/// A configuration file that could not be used.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {reason}")]
pub struct ConfigError {
    /// The file.
    pub file: PathBuf,
    /// What is wrong, naming the key.
    pub reason: String,
}

fn error(file: &Path, reason: impl std::fmt::Display) -> ConfigError {
    ConfigError { file: file.to_path_buf(), reason: reason.to_string() }
}

/// `bestshot agent --config FILE`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// The fleet's name (the root of its key space).
    pub fleet: Name,
    /// This agent's id (not one of the reserved ids).
    pub id: Name,
    /// The mission file (relative paths are relative to this file).
    pub mission: PathBuf,
    /// PSO and planner seed.
    #[serde(default = "one")]
    pub seed: u64,
    /// How to join the fleet's network.
    #[serde(default)]
    pub zenoh: ZenohParams,
    /// The depth sensor's shared-memory service limits.
    #[serde(default)]
    pub sensor: SensorConfig,
    /// In `bestshot sim`'s lockstep: before it decides on a tick, wait for
    /// the world's barrier of the tick before and the coordinator's answer
    /// to it, and merge exactly what they list, in a canonical order (one
    /// seed, one mission). Off on a real robot.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub lockstep: bool,
    /// A directory on the robot where the agent keeps its state file
    /// (`<id>.state`: what it published, its map, its photos' coverage and
    /// records), written after every photo and every few seconds of
    /// mapping, so a restarted agent resumes: it numbers its next photo
    /// after the last one, keeps what it captured in its belief, and serves
    /// its whole history to peers again. Relative to this file. Without
    /// it, a restarted agent starts afresh (and warns).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub state_dir: Option<PathBuf>,
}

/// `bestshot coordinator --config FILE`. The coordinator's id is always
/// `coordinator`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CoordinatorConfig {
    /// The fleet's name.
    pub fleet: Name,
    /// The mission file (relative paths are relative to this file).
    pub mission: PathBuf,
    /// How to join the fleet's network.
    #[serde(default)]
    pub zenoh: ZenohParams,
    /// In `bestshot sim`'s lockstep: decide on the agents' states once per
    /// tick, at the world's barrier, in a canonical order, on mission time,
    /// and answer the barrier (one seed, one mission). Off on a real fleet.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub lockstep: bool,
}

fn one() -> u64 {
    1
}

/// Reads `path` as TOML into `T`, with a pointed message for the key that
/// older configurations used for a scenario.
fn read<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, ConfigError> {
    let text = std::fs::read_to_string(path).map_err(|e| error(path, format!("cannot read: {e}")))?;
    let table: toml::Table = toml::from_str(&text).map_err(|e| error(path, e.to_string().trim_end()))?;
    if table.contains_key("scenario") {
        return Err(error(
            path,
            "scenario: a process is given a mission file (`mission = \"...\"`, see deploy/missions/), \
             never a scenario with the world's ground truth",
        ));
    }
    // From the text, not the table: the error then shows the line and key.
    toml::from_str(&text).map_err(|e| error(path, e.to_string().trim_end().replace('\n', " | ")))
}

fn resolve(config: &Path, file: &Path) -> PathBuf {
    if file.is_relative() {
        config.parent().unwrap_or(Path::new(".")).join(file)
    } else {
        file.to_path_buf()
    }
}

impl AgentConfig {
    /// Reads and validates an agent's configuration; errors name the file
    /// and key.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut c: AgentConfig = read(path)?;
        if let Some(tls) = c.zenoh.tls.as_mut() {
            tls.resolve(path.parent().unwrap_or(Path::new(".")));
        }
        if RESERVED_IDS.contains(&c.id.as_str()) {
            return Err(error(
                path,
                format!(
                    "id: {:?} is reserved for the fleet's services ({RESERVED_IDS:?}), not an agent",
                    c.id.as_str()
                ),
            ));
        }
        c.zenoh.to_config().map_err(|e| error(path, e))?;
        c.sensor.validate().map_err(|e| error(path, e))?;
        c.mission = resolve(path, &c.mission);
        c.state_dir = c.state_dir.map(|d| resolve(path, &d));
        Ok(c)
    }
}

impl CoordinatorConfig {
    /// Reads and validates the coordinator's configuration.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut c: CoordinatorConfig = read(path)?;
        if let Some(tls) = c.zenoh.tls.as_mut() {
            tls.resolve(path.parent().unwrap_or(Path::new(".")));
        }
        c.zenoh.to_config().map_err(|e| error(path, e))?;
        c.mission = resolve(path, &c.mission);
        Ok(c)
    }
}
