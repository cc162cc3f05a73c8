//! The fleet file (`deploy/fleets/*.toml`): the hosts of a real fleet, what
//! runs on each, and how they reach each other. `bestshot certs` and
//! `bestshot deploy` read it; every bad value is rejected, naming the file
//! and the key, before anything is written.

use std::collections::BTreeSet;
use std::net::IpAddr;
use std::path::{Path, PathBuf};

use bestshot_proto::keys::{is_reserved, Name};
use serde::Deserialize;

/// A fleet file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetFile {
    /// The fleet's name: the root of its key space.
    pub fleet: Name,
    /// The mission every robot and the coordinator are given (relative to
    /// the fleet file).
    pub mission: PathBuf,
    /// Days a node certificate is valid (re-issue before; see the README).
    #[serde(default = "cert_days")]
    pub cert_days: u32,
    /// Days the fleet CA is valid.
    #[serde(default = "ca_days")]
    pub ca_days: u32,
    /// Link lease, ms: how soon a silent node is declared lost.
    #[serde(default = "lease_ms")]
    pub lease_ms: u64,
    /// The base station: the fleet's router and the coordinator.
    pub base: Base,
    /// The robots.
    pub robots: Vec<Robot>,
    /// Read-only viewers (dashboards, operators' tools).
    #[serde(default)]
    pub viewers: Vec<Viewer>,
    /// Robots whose certificates must no longer be honoured (removed from
    /// the access control: see the README on revoking a robot).
    #[serde(default)]
    pub revoked: Vec<Name>,
    /// Where the `bestshot` binary is installed on every host (for the
    /// systemd units).
    #[serde(default = "binary")]
    pub binary: PathBuf,
    /// Where `bestshot deploy`'s files for a host are installed on it;
    /// `{host}` in it is replaced by the host's name (hosts that share a
    /// file system, as the network-namespace test's do).
    #[serde(default = "install_dir")]
    pub install_dir: PathBuf,
}

/// The base station.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Base {
    /// Its host name (a directory of `bestshot deploy`'s output).
    pub host: String,
    /// The address robots and viewers reach its router at.
    pub address: IpAddr,
    /// The router's TLS port.
    #[serde(default = "port")]
    pub port: u16,
}

/// One robot: its own host.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    /// Its id (the agent's, the vehicle's, its certificate's common name).
    pub id: Name,
    /// Its host name.
    pub host: String,
    /// Its address on the fleet's network.
    pub address: IpAddr,
    /// The PSO and planner seed of its agent.
    #[serde(default = "seed")]
    pub seed: u64,
    /// CPUs its sensor driver and agent are pinned to (together: see
    /// `BENCHMARKS.md` on frame latency); empty: not pinned.
    #[serde(default)]
    pub cores: Vec<u32>,
    /// Also run a Zenoh router on the robot (its drivers and agent then
    /// talk locally, and only the fleet's data crosses the radio).
    #[serde(default)]
    pub router: bool,
}

/// A read-only viewer.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Viewer {
    /// Its id (its certificate's common name).
    pub id: Name,
}

fn cert_days() -> u32 {
    365
}
fn ca_days() -> u32 {
    3650
}
fn lease_ms() -> u64 {
    3000
}
fn port() -> u16 {
    7447
}
fn seed() -> u64 {
    1
}
fn binary() -> PathBuf {
    PathBuf::from("/usr/local/bin/bestshot")
}
fn install_dir() -> PathBuf {
    PathBuf::from("/etc/bestshot")
}

/// The id of the base station's router (its certificate's common name).
pub const ROUTER_ID: &str = "router";

/// A fleet file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{file}: {key}: {reason}")]
pub struct FleetFileError {
    /// The file.
    pub file: PathBuf,
    /// The key (`robots[1].id`).
    pub key: String,
    /// What is wrong.
    pub reason: String,
}

impl FleetFile {
    /// Reads and validates a fleet file.
    pub fn load(path: &Path) -> Result<Self, FleetFileError> {
        let err = |key: &str, reason: String| FleetFileError { file: path.to_path_buf(), key: key.into(), reason };
        let text = std::fs::read_to_string(path).map_err(|e| err("(file)", format!("cannot read: {e}")))?;
        let mut f: FleetFile = toml::from_str(&text).map_err(|e| {
            let msg = e.to_string();
            // toml names the line and the key; keep its first lines.
            err("(parse)", msg.trim_end().replace('\n', " | "))
        })?;
        if f.mission.is_relative() {
            f.mission = path.parent().unwrap_or(Path::new(".")).join(&f.mission);
        }
        bestshot_mission::AnyMission::load(&f.mission).map_err(|e| err("mission", e.to_string()))?;
        if f.robots.is_empty() {
            return Err(err("robots", "a fleet needs at least one robot".into()));
        }
        if !(1..=3650).contains(&f.cert_days) {
            return Err(err("cert_days", format!("{} is not in 1..=3650", f.cert_days)));
        }
        if !(1..=36500).contains(&f.ca_days) || f.ca_days < f.cert_days {
            return Err(err("ca_days", format!("{} is not in cert_days..=36500", f.ca_days)));
        }
        if !(200..=120_000).contains(&f.lease_ms) {
            return Err(err("lease_ms", format!("{} is not in 200..=120000", f.lease_ms)));
        }
        for (key, p) in [("install_dir", &f.install_dir), ("binary", &f.binary)] {
            if p.is_relative() {
                return Err(err(
                    key,
                    format!("{}: must be an absolute path (the configurations name files by it)", p.display()),
                ));
            }
        }
        if f.base.port == 0 {
            return Err(err("base.port", "0 is not a port".into()));
        }
        let mut ids: BTreeSet<String> = [ROUTER_ID.to_string()].into();
        let mut hosts: BTreeSet<String> = BTreeSet::new();
        let host_ok =
            |h: &str| !h.is_empty() && h.len() <= 63 && h.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-');
        if !host_ok(&f.base.host) {
            return Err(err("base.host", format!("{:?} is not a host name (A-Z a-z 0-9 -)", f.base.host)));
        }
        hosts.insert(f.base.host.clone());
        for (k, r) in f.robots.iter().enumerate() {
            if is_reserved(&r.id) || r.id.as_str() == ROUTER_ID {
                return Err(err(&format!("robots[{k}].id"), format!("{:?} is reserved", r.id.as_str())));
            }
            if !ids.insert(r.id.to_string()) {
                return Err(err(&format!("robots[{k}].id"), format!("{:?} is used twice", r.id.as_str())));
            }
            if !host_ok(&r.host) {
                return Err(err(&format!("robots[{k}].host"), format!("{:?} is not a host name", r.host)));
            }
            if !hosts.insert(r.host.clone()) {
                return Err(err(&format!("robots[{k}].host"), format!("{:?} runs another node already", r.host)));
            }
            if r.address == f.base.address {
                return Err(err(&format!("robots[{k}].address"), "the base station's address".into()));
            }
        }
        for (k, v) in f.viewers.iter().enumerate() {
            if is_reserved(&v.id) || !ids.insert(v.id.to_string()) {
                return Err(err(&format!("viewers[{k}].id"), format!("{:?} is reserved or used twice", v.id.as_str())));
            }
        }
        for (k, r) in f.revoked.iter().enumerate() {
            if f.robots.iter().any(|x| x.id == *r) {
                return Err(err(
                    &format!("revoked[{k}]"),
                    format!("{:?} is still among the robots: remove it there to revoke it", r.as_str()),
                ));
            }
        }
        Ok(f)
    }

    /// Every node that gets a certificate: (id, role).
    pub fn nodes(&self) -> Vec<(String, NodeRole)> {
        let mut out = vec![(ROUTER_ID.to_string(), NodeRole::Router), ("coordinator".into(), NodeRole::Coordinator)];
        out.extend(self.robots.iter().map(|r| (r.id.to_string(), NodeRole::Robot)));
        out.extend(self.viewers.iter().map(|v| (v.id.to_string(), NodeRole::Viewer)));
        out
    }

    /// The router's endpoint, as the fleet reaches it.
    pub fn router_endpoint(&self) -> String {
        match self.base.address {
            IpAddr::V4(a) => format!("tls/{a}:{}", self.base.port),
            IpAddr::V6(a) => format!("tls/[{a}]:{}", self.base.port),
        }
    }
}

/// What a node is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeRole {
    /// The base station's router.
    Router,
    /// The coordinator.
    Coordinator,
    /// A robot (its agent, vehicle and sensor drivers share its identity).
    Robot,
    /// A read-only viewer.
    Viewer,
}
