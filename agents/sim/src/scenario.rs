//! Scenario files: a simulated world is a mission plus the truth only the
//! simulator holds (DESIGN.md, "On real robots").
//!
//! A scenario file either names its mission file,
//!
//! ```toml
//! mission_file = "../missions/paper-2d.toml"   # relative to this file
//! [[obstacles]]
//! ...
//! ```
//!
//! or holds the mission's keys itself, beside its own (one file with both;
//! [`bestshot_mission::spec::MISSION_KEYS`]). The shipped scenarios name
//! theirs, so `deploy/missions/` is the one copy of each mission, and the
//! file an agent is given. The scenario's own keys are the truth:
//! `[[obstacles]]`, `[robot]` (start positions, the simulated vehicle, when
//! the simulation ends), `[sensor]` (the simulated depth sensor and its
//! noise) and `[heatmap]` (defaults of `bestshot heatmap`), plus an
//! optional `name` and `description` that override the mission's. Unknown
//! keys are rejected, and every error names the file and the key.

use std::path::{Path, PathBuf};

use bestshot_mission::spec::{absolutize_meshes, parse_error, MeshSpec, MISSION_KEYS};
use bestshot_mission::{MissionSpec, SpecError};
use serde::Deserialize;

/// The keys of a scenario file besides its mission's.
pub const TRUTH_KEYS: [&str; 5] = ["mission_file", "obstacles", "robot", "sensor", "heatmap"];

/// A parsed scenario: the mission and the world's truth.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// The scenario's name: its own `name`, else the mission's.
    pub name: String,
    /// What it reproduces.
    pub description: String,
    /// The mission the robots are given.
    pub mission: MissionSpec,
    /// The file the mission came from: the named mission file, or the
    /// scenario itself when it holds its mission inline (mesh paths are
    /// relative to it).
    pub mission_path: PathBuf,
    /// The mission's raw table (to write the mission file a simulated
    /// robot is given).
    mission_table: toml::Table,
    /// The truth's raw table, and the file it came from (to write the
    /// scenario a simulated robot's process is given).
    truth_table: toml::Table,
    path: PathBuf,
    /// The world's truth.
    pub truth: WorldTruth,
}

/// What only a simulator knows.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldTruth {
    /// Ground-truth obstacles (unknown to the robots until sensed).
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// The simulated robots: starts, vehicle, end of the simulation.
    #[serde(default)]
    pub robot: RobotSpec,
    /// The simulated depth sensor (defaults follow the camera).
    #[serde(default)]
    pub sensor: SensorSpec,
    /// Heatmap defaults.
    #[serde(default)]
    pub heatmap: HeatmapSpec,
}

/// `[robot]`: the simulated vehicle of `bestshot run`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSpec {
    /// Start position; 2 m inside the world's lower corner if absent.
    pub start: Option<Vec<f64>>,
    /// Fleet simulations: robot k starts at `starts[k]`; robots beyond the
    /// list start on free points 2 m apart from `start`.
    pub starts: Vec<Vec<f64>>,
    /// Cruise speed, m/s.
    pub speed: f64,
    /// Control period, s.
    pub tick: f64,
    /// Give up after this much simulated time, s.
    pub max_time: f64,
    /// The judge's ground-truth stop, for experiments only: the mission ends
    /// once the true coverage (fraction of target points) reaches this. Off
    /// by default: a mission ends when every robot has declared itself done
    /// by its own belief (a real robot has no ground truth), and the judge
    /// only measures.
    pub coverage_goal: Option<f64>,
}

impl Default for RobotSpec {
    fn default() -> Self {
        RobotSpec { start: None, starts: Vec::new(), speed: 2.0, tick: 0.5, max_time: 900.0, coverage_goal: None }
    }
}

impl RobotSpec {
    /// Why a simulation ends at time `t` with ground-truth `coverage`: the
    /// coverage goal reached (if one is set), or the time limit; `None`
    /// while it goes on (the robots' own stop is the caller's to see).
    pub fn end_reason(&self, coverage: f64, t: f64) -> Option<String> {
        if self.coverage_goal.is_some_and(|goal| coverage >= goal) {
            Some(format!("target covered ({:.1} %)", 100.0 * coverage))
        } else if t >= self.max_time {
            Some(format!("time limit of {} s reached", self.max_time))
        } else {
            None
        }
    }
}

/// `[sensor]`: the simulated depth sensor.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// Field of view per axis, degrees (default: the camera's).
    pub fov_deg: Option<Vec<f64>>,
    /// Range, metres (default: the camera's).
    pub range: Option<f64>,
    /// Beams per axis (default: 181 in 2D, 48 x 36 in 3D).
    pub beams: Option<Vec<usize>>,
    /// Gaussian range noise, metres.
    pub noise_std: f64,
}

/// One ground-truth obstacle.
#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "shape", rename_all = "lowercase", deny_unknown_fields)]
pub enum ObstacleSpec {
    /// 2D polygon.
    Polygon {
        /// Vertices.
        points: Vec<Vec<f64>>,
    },
    /// Axis-aligned box (2D rectangle or 3D box).
    Box {
        /// Lower corner.
        min: Vec<f64>,
        /// Upper corner.
        max: Vec<f64>,
    },
    /// 2D disc, or in 3D a vertical cylinder over `height`.
    Circle {
        /// Centre (2 coordinates; 3D cylinders use x, y).
        center: Vec<f64>,
        /// Radius.
        radius: f64,
        /// 3D only: `[z_min, z_max]`.
        #[serde(default)]
        height: Option<[f64; 2]>,
    },
    /// 3D triangle mesh.
    Mesh(MeshSpec),
}

/// `[heatmap]`: defaults for `bestshot heatmap`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HeatmapSpec {
    /// Grid step, metres.
    pub step: f64,
    /// 3D: which axis is held fixed (`x`, `y` or `z`).
    pub slice_axis: String,
    /// 3D: the value of the fixed coordinate; the middle of the world if absent.
    pub slice_at: Option<f64>,
}

impl Default for HeatmapSpec {
    fn default() -> Self {
        HeatmapSpec { step: 1.0, slice_axis: "z".into(), slice_at: None }
    }
}

impl Scenario {
    /// Reads and validates a scenario file (and the mission file it names).
    pub fn load(path: &Path) -> Result<Scenario, SpecError> {
        let text = read(path)?;
        Self::parse_with(path, &text, &read)
    }

    /// Parses scenario text (`path` names it in messages and anchors a
    /// named mission file, read from disk).
    pub fn parse(path: &Path, text: &str) -> Result<Scenario, SpecError> {
        Self::parse_with(path, text, &read)
    }

    /// Parses scenario text; `path` names it in messages and anchors the
    /// mission file's path, which `read_mission` reads (the built-in
    /// scenario reads its mission from the binary).
    pub fn parse_with(
        path: &Path,
        text: &str,
        read_mission: &dyn Fn(&Path) -> Result<String, SpecError>,
    ) -> Result<Scenario, SpecError> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| parse_error(path, e))?;
        let name = take_string(path, &mut table, "name")?;
        let description = take_string(path, &mut table, "description")?;
        let mission_file = match table.remove("mission_file") {
            None => None,
            Some(toml::Value::String(f)) => Some(path.parent().unwrap_or(Path::new(".")).join(f)),
            Some(other) => {
                return Err(SpecError::invalid(path, "mission_file", format!("{other} is not a file name")));
            }
        };
        let mut truth_table = toml::Table::new();
        let mut mission_table = toml::Table::new();
        for (key, value) in table {
            if TRUTH_KEYS.contains(&key.as_str()) {
                truth_table.insert(key, value);
            } else if MISSION_KEYS.contains(&key.as_str()) {
                if let Some(f) = &mission_file {
                    return Err(SpecError::invalid(
                        path,
                        key,
                        format!("belongs to the mission file {}, which mission_file names", f.display()),
                    ));
                }
                mission_table.insert(key, value);
            } else {
                return Err(SpecError::Parse {
                    file: path.to_path_buf(),
                    message: format!(
                        "unknown field `{key}`, expected one of the scenario's {TRUTH_KEYS:?} or a mission's {MISSION_KEYS:?}"
                    ),
                });
            }
        }
        let mission_path = match &mission_file {
            Some(f) => {
                let text = read_mission(f)?;
                mission_table = toml::from_str(&text).map_err(|e| parse_error(f, e))?;
                f.clone()
            }
            None => {
                // One file with both: the name and description are the mission's.
                if let Some(n) = &name {
                    mission_table.insert("name".into(), toml::Value::String(n.clone()));
                }
                if let Some(d) = &description {
                    mission_table.insert("description".into(), toml::Value::String(d.clone()));
                }
                path.to_path_buf()
            }
        };
        let mission = MissionSpec::from_table(&mission_path, mission_table.clone())?;
        let truth: WorldTruth = toml::Value::Table(truth_table.clone()).try_into().map_err(|e| parse_error(path, e))?;
        let s = Scenario {
            name: name.unwrap_or_else(|| mission.name.clone()),
            description: description.unwrap_or_else(|| mission.description.clone()),
            mission,
            mission_path,
            mission_table,
            truth_table,
            path: path.to_path_buf(),
            truth,
        };
        s.validate(path)?;
        Ok(s)
    }

    fn validate(&self, path: &Path) -> Result<(), SpecError> {
        let s = &self.truth;
        if !(s.heatmap.step.is_finite() && s.heatmap.step > 0.0) {
            return Err(SpecError::invalid(
                path,
                "heatmap.step",
                format!("{} is not a positive length", s.heatmap.step),
            ));
        }
        let r = &s.robot;
        for (key, v) in [("robot.speed", r.speed), ("robot.tick", r.tick), ("robot.max_time", r.max_time)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SpecError::invalid(path, key, format!("{v} is not positive")));
            }
        }
        if let Some(goal) = r.coverage_goal.filter(|g| !(*g > 0.0 && *g <= 1.0)) {
            return Err(SpecError::invalid(path, "robot.coverage_goal", format!("{goal} is not in (0, 1]")));
        }
        if !(s.sensor.noise_std.is_finite() && s.sensor.noise_std >= 0.0) {
            return Err(SpecError::invalid(path, "sensor.noise_std", format!("{} is negative", s.sensor.noise_std)));
        }
        if !["x", "y", "z"].contains(&s.heatmap.slice_axis.as_str()) {
            return Err(SpecError::invalid(
                path,
                "heatmap.slice_axis",
                format!("{:?} is not one of \"x\", \"y\", \"z\"", s.heatmap.slice_axis),
            ));
        }
        Ok(())
    }

    /// The whole scenario as one file with both the mission and the truth
    /// (TOML, every mesh path made absolute so it can be written anywhere):
    /// what a simulated robot's own process is given.
    pub fn scenario_toml(&self) -> String {
        let mut table = self.mission_table.clone();
        let absolute = |p: &Path| {
            let base = p.parent().unwrap_or(Path::new("."));
            std::fs::canonicalize(base).unwrap_or_else(|_| base.to_path_buf())
        };
        absolutize_meshes(&mut table, &absolute(&self.mission_path));
        let base = absolute(&self.path);
        let mut truth = self.truth_table.clone();
        if let Some(toml::Value::Array(obstacles)) = truth.get_mut("obstacles") {
            for o in obstacles {
                if let Some(toml::Value::String(f)) = o.get_mut("file") {
                    if Path::new(f.as_str()).is_relative() {
                        *f = base.join(&*f).display().to_string();
                    }
                }
            }
        }
        table.extend(truth);
        table.insert("name".into(), toml::Value::String(self.name.clone()));
        toml::to_string(&table).expect("a parsed TOML table serialises")
    }

    /// The mission as a file a simulated robot is given (TOML, mesh paths
    /// made absolute so it can be written anywhere).
    pub fn mission_toml(&self) -> String {
        let mut table = self.mission_table.clone();
        let base = self.mission_path.parent().unwrap_or(Path::new("."));
        let base = std::fs::canonicalize(base).unwrap_or_else(|_| base.to_path_buf());
        absolutize_meshes(&mut table, &base);
        toml::to_string(&table).expect("a parsed TOML table serialises")
    }
}

fn read(path: &Path) -> Result<String, SpecError> {
    std::fs::read_to_string(path).map_err(|source| SpecError::Io { file: path.to_path_buf(), source })
}

fn take_string(path: &Path, table: &mut toml::Table, key: &str) -> Result<Option<String>, SpecError> {
    match table.remove(key) {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(other) => Err(SpecError::invalid(path, key, format!("{other} is not a string"))),
    }
}
