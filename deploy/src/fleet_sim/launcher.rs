//! Starts the fleet's processes, each with a configuration serialised
//! from `bestshot_link::config` and the mission file.

use super::*;

/// Starts the fleet's processes.
pub(super) struct Launcher<'a> {
    pub(super) exe: &'a Path,
    pub(super) out: &'a Path,
    pub(super) fleet: &'a Name,
    pub(super) endpoint: String,
    /// The mission file every process is given (`DIR/mission.toml`).
    pub(super) mission: PathBuf,
    pub(super) sensor: SensorConfig,
    /// The world steps in lockstep (not free-running): the agents and the
    /// coordinator keep to its barrier.
    pub(super) lockstep: bool,
}

impl Launcher<'_> {
    /// How every process joins: a client of the world's embedded router.
    pub(super) fn zenoh(&self) -> ZenohParams {
        ZenohParams { mode: "client".into(), connect: vec![self.endpoint.clone()], ..ZenohParams::default() }
    }

    /// Writes `DIR/agents/<id>.toml` and starts `bestshot agent` with it.
    pub(super) fn spawn_agent(&self, id: &Name, seed: u64) -> anyhow::Result<Child> {
        let config = AgentConfig {
            fleet: self.fleet.clone(),
            id: id.clone(),
            mission: self.mission.clone(),
            seed,
            zenoh: self.zenoh(),
            sensor: self.sensor,
            lockstep: self.lockstep,
            // Each robot's disk: a restarted agent resumes from it.
            state_dir: Some(self.out.join("state")),
        };
        self.spawn("agent", id.as_str(), &toml::to_string(&config)?)
    }

    /// Writes `DIR/agents/coordinator.toml` and starts `bestshot coordinator`.
    pub(super) fn spawn_coordinator(&self) -> anyhow::Result<Child> {
        let config = CoordinatorConfig {
            fleet: self.fleet.clone(),
            mission: self.mission.clone(),
            zenoh: self.zenoh(),
            lockstep: self.lockstep,
        };
        self.spawn("coordinator", "coordinator", &toml::to_string(&config)?)
    }

    /// Writes `config` to `DIR/agents/<id>.toml` and starts `bestshot
    /// <command>` with it, its log in `DIR/logs/<id>.log` (appended to: a
    /// restarted process continues it).
    pub(super) fn spawn(&self, command: &str, id: &str, config: &str) -> anyhow::Result<Child> {
        let file = self.out.join("agents").join(format!("{id}.toml"));
        std::fs::write(&file, config).with_context(|| format!("cannot write {}", file.display()))?;
        let log_file = self.out.join("logs").join(format!("{id}.log"));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_file)
            .with_context(|| format!("cannot open {}", log_file.display()))?;
        Command::new(self.exe)
            .arg(command)
            .arg("--config")
            .arg(&file)
            .env_remove("RUST_BACKTRACE")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("cannot start {}", self.exe.display()))
    }
}
