//! The agent's state file: what it has published (its own map evidence,
//! its photos' coverage samples and records), kept on the robot so that a
//! restarted agent (a crash, a reboot, an update) resumes its mission
//! instead of starting it again.
//!
//! Why a file and not the fleet: a peer holds what it merged of this
//! agent, but not its photo records, and none may be reachable when the
//! agent comes back. And a restart that started its photo numbers at 0
//! again would collide with its earlier photos in every peer's
//! grow-only set, keyed by (source, photo), and in the base station's
//! records: one of the two photos' coverage would be lost.
//!
//! The file `<dir>/<id>.state` is a header line (UTF-8: format, version,
//! fleet, agent, mission name, dimension, target points) and the agent's
//! [`Snapshot`] in the wire codec (validated on load like any message). It
//! is replaced atomically (written beside, synced, then renamed), so a
//! crash or a power loss while writing leaves the previous one. A file of another fleet, agent or
//! mission is refused with an error naming the file: the operator removes
//! it to start that robot afresh.

use std::path::{Path, PathBuf};

use bestshot_proto::keys::Name;
use bestshot_proto::{Message, Snapshot};

/// The header's first word.
const FORMAT: &str = "bestshot-agent-state";
/// The header's version.
const VERSION: u32 = 1;

/// Which mission a state file belongs to.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// The fleet.
    pub fleet: Name,
    /// The agent.
    pub agent: Name,
    /// The mission's name (`name` in the mission file).
    pub mission: String,
    /// 2 or 3.
    pub dimension: u8,
    /// The target's point count (the indices its coverage samples use).
    pub target_points: usize,
}

impl Identity {
    fn header(&self) -> String {
        // The mission's name is free text: quoted, so the line splits.
        format!(
            "{FORMAT} {VERSION} fleet={} agent={} dimension={} target_points={} mission={:?}",
            self.fleet, self.agent, self.dimension, self.target_points, self.mission
        )
    }
}

/// A state file that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("{}: {reason}", file.display())]
pub struct StateError {
    /// The file.
    pub file: PathBuf,
    /// What is wrong with it.
    pub reason: String,
}

/// One agent's state file.
#[derive(Debug, Clone)]
pub struct StateFile {
    path: PathBuf,
    identity: Identity,
}

impl StateFile {
    /// The state file of `identity.agent` in `dir` (created if missing).
    pub fn new(dir: &Path, identity: Identity) -> Result<Self, StateError> {
        std::fs::create_dir_all(dir).map_err(|e| StateError {
            file: dir.to_path_buf(),
            reason: format!("cannot create the state directory: {e}"),
        })?;
        Ok(StateFile { path: dir.join(format!("{}.state", identity.agent)), identity })
    }

    /// Where it is.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn error(&self, reason: impl std::fmt::Display) -> StateError {
        StateError { file: self.path.clone(), reason: reason.to_string() }
    }

    /// The snapshot saved by an earlier run of this agent, if there is one.
    /// A file of another fleet, agent or mission, or a damaged one, is an
    /// error.
    pub fn load(&self) -> Result<Option<Snapshot>, StateError> {
        let bytes = match std::fs::read(&self.path) {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(self.error(format!("cannot read: {e}"))),
        };
        let Some(split) = bytes.iter().position(|&b| b == b'\n') else {
            return Err(self.error(format!("not a {FORMAT} file (no header line)")));
        };
        let header = std::str::from_utf8(&bytes[..split])
            .map_err(|_| self.error(format!("not a {FORMAT} file (the header is not UTF-8)")))?;
        let expected = self.identity.header();
        if header != expected {
            let mut words = header.splitn(3, ' ');
            if words.next() != Some(FORMAT) {
                return Err(self.error(format!("not a {FORMAT} file")));
            }
            if words.next() != Some(&VERSION.to_string()) {
                return Err(self.error(format!("header {header:?}: this agent reads version {VERSION}")));
            }
            return Err(self.error(format!(
                "it holds another mission's state ({header:?}; this agent is {expected:?}): remove it to start \
                 this robot's mission afresh"
            )));
        }
        match bestshot_proto::decode(&bytes[split + 1..]) {
            Ok(Message::Snapshot(s)) if s.source == self.identity.agent => Ok(Some(s)),
            Ok(Message::Snapshot(s)) => Err(self.error(format!("the snapshot is {}'s", s.source))),
            Ok(m) => Err(self.error(format!("holds a {} message, not a snapshot", m.kind()))),
            Err(e) => Err(self.error(format!("damaged snapshot: {e}"))),
        }
    }

    /// Replaces the file with `snapshot`, atomically.
    pub fn save(&self, snapshot: &Snapshot) -> Result<(), StateError> {
        let body = bestshot_proto::encode(&Message::Snapshot(snapshot.clone()))
            .map_err(|e| self.error(format!("cannot encode the snapshot: {e}")))?;
        let mut bytes = self.identity.header().into_bytes();
        bytes.push(b'\n');
        bytes.extend_from_slice(&body);
        let tmp = self.path.with_extension("state.tmp");
        let written = || -> std::io::Result<()> {
            use std::io::Write;
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&bytes)?;
            // On disk before it replaces the old one: a robot loses power.
            f.sync_all()
        };
        written().map_err(|e| self.error(format!("cannot write {}: {e}", tmp.display())))?;
        std::fs::rename(&tmp, &self.path).map_err(|e| self.error(format!("cannot replace: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use bestshot_proto::{Cell, CoverageSample, CoverageSamples, MapDelta};

    fn name(s: &str) -> Name {
        Name::new("agent", s).unwrap()
    }

    fn identity(mission: &str) -> Identity {
        Identity { fleet: name("f"), agent: name("r0"), mission: mission.into(), dimension: 2, target_points: 100 }
    }

    fn snapshot(source: &str) -> Snapshot {
        let map = MapDelta {
            source: name(source),
            seq: 7,
            dimension: 2,
            resolution: 1.0,
            cells: vec![Cell { key: [1, 2, 0], log_odds: 0.85 }],
        };
        let coverage = vec![CoverageSamples {
            source: name(source),
            photo: 0,
            dimension: 2,
            samples: vec![CoverageSample { point: [1.0, 2.0, 0.0], value: 1.0, site: Some(3) }],
        }];
        Snapshot { source: name(source), map, coverage, photos: Vec::new() }
    }

    fn dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("bestshot-state-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn a_saved_state_loads_back_and_a_missing_one_is_none() {
        let d = dir("roundtrip");
        let f = StateFile::new(&d, identity("my mission")).unwrap();
        assert_eq!(f.load().unwrap(), None);
        f.save(&snapshot("r0")).unwrap();
        assert_eq!(f.load().unwrap(), Some(snapshot("r0")));
        assert!(!f.path().with_extension("state.tmp").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn another_missions_or_a_damaged_state_is_refused_naming_the_file() {
        let d = dir("refused");
        StateFile::new(&d, identity("old")).unwrap().save(&snapshot("r0")).unwrap();
        let f = StateFile::new(&d, identity("new")).unwrap();
        let e = f.load().unwrap_err().to_string();
        assert!(
            e.contains(&*f.path().to_string_lossy()) && e.contains("another mission") && e.contains("remove it"),
            "{e}"
        );
        // A truncated snapshot.
        let mut bytes = std::fs::read(f.path()).unwrap();
        bytes.truncate(bytes.len() - 3);
        std::fs::write(f.path(), &bytes).unwrap();
        let e = StateFile::new(&d, identity("old")).unwrap().load().unwrap_err().to_string();
        assert!(e.contains("damaged snapshot"), "{e}");
        std::fs::write(f.path(), b"garbage").unwrap();
        assert!(f.load().unwrap_err().to_string().contains("no header line"));
        std::fs::remove_dir_all(&d).unwrap();
    }
}
