//! The mission file's schema: what a fleet shares and a real deployment
//! ships. TOML; unknown keys are rejected, and every semantic check names
//! the key, e.g. `camera.fov_deg[0]: 0 is not in (0, 360) degrees`.
//!
//! A mission holds the target model, the camera, the metric, the GP, the
//! agent's `[mission]` and `[planner]` parameters, the coordinator's
//! `[regions]`, and the operating area (`[world]`: the box the robots may
//! move in and the map's grid). It never holds obstacles, start positions
//! or sensor noise: those are the simulated world's truth
//! (`bestshot_sim::Scenario`).

use std::path::{Path, PathBuf};

use bestshot_core::camera::CameraParams;
use bestshot_core::gp::{FitBounds, GpParams};
use bestshot_core::metric::MetricParams;
use serde::Deserialize;

use crate::error::SpecError;
use crate::params::{MissionParams, RegionParams};

/// The root of a mission file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MissionSpec {
    /// Short name, used in output file names and logs.
    pub name: String,
    /// What the mission photographs.
    #[serde(default)]
    pub description: String,
    /// 2 or 3.
    pub dimension: usize,
    /// The operating area and the map's resolution.
    pub world: WorldSpec,
    /// The target to photograph.
    pub target: TargetSpec,
    /// Camera and ray pattern.
    pub camera: CameraParams,
    /// Metric parameters; the paper's by default.
    #[serde(default)]
    pub metric: MetricParams,
    /// GP parameters.
    #[serde(default)]
    pub gp: GpSpec,
    /// `[mission]`: the agent's parameters.
    #[serde(default)]
    pub mission: MissionParams,
    /// `[planner]`: path planner parameters (hybrid A* in 2D, RRT* in 3D);
    /// their schema depends on the dimension, so the table is kept raw here
    /// and checked when the mission is built ([`crate::Mission`]).
    #[serde(default)]
    pub planner: toml::Table,
    /// `[regions]`: how the coordinator splits the target.
    #[serde(default)]
    pub regions: RegionParams,
}

/// The top-level keys of a mission file (a scenario that holds its mission
/// inline has these beside its own).
pub const MISSION_KEYS: [&str; 11] =
    ["name", "description", "dimension", "world", "target", "camera", "metric", "gp", "mission", "planner", "regions"];

/// `[world]`: the operating area (robots and the swarm stay inside it) and
/// the occupancy map's grid.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSpec {
    /// Lower corner.
    pub min: Vec<f64>,
    /// Upper corner.
    pub max: Vec<f64>,
    /// Occupancy cell edge, metres.
    pub map_resolution: f64,
}

/// `[target]`: any mix of shapes of the scenario's dimension.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSpec {
    /// Spacing of target points, metres.
    pub resolution: f64,
    /// 2D polygons (vertex lists).
    #[serde(default)]
    pub polygons: Vec<Vec<Vec<f64>>>,
    /// 2D open polylines (facades); normals on the right-hand side of
    /// travel: list vertices left to right as seen from the front.
    #[serde(default)]
    pub facades: Vec<Vec<Vec<f64>>>,
    /// 3D axis-aligned boxes.
    #[serde(default)]
    pub boxes: Vec<BoxSpec>,
    /// 3D triangle meshes (OBJ or STL).
    #[serde(default)]
    pub meshes: Vec<MeshSpec>,
    /// 3D: height of the ground; downward faces at or below it are dropped.
    #[serde(default)]
    pub ground: Option<f64>,
}

/// An axis-aligned box.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxSpec {
    /// Lower corner.
    pub min: Vec<f64>,
    /// Upper corner.
    pub max: Vec<f64>,
    /// Target boxes only: the faces to photograph, by outward normal
    /// (`"-x"`, `"+x"`, `"-y"`, `"+y"`, `"-z"`, `"+z"`); all of them if
    /// absent. The box stays solid either way: faces left out still block
    /// rays and the robot, they just carry no target points.
    #[serde(default)]
    pub faces: Option<Vec<String>>,
}

impl BoxSpec {
    /// The outward normals the `faces` list names, or `None` for all.
    pub fn face_normals(&self, file: &Path, key: &str) -> Result<Option<Vec<[f64; 3]>>, SpecError> {
        let Some(faces) = &self.faces else { return Ok(None) };
        let mut normals = Vec::new();
        for (k, f) in faces.iter().enumerate() {
            let (sign, axis) = match f.as_str() {
                "-x" => (-1.0, 0),
                "+x" => (1.0, 0),
                "-y" => (-1.0, 1),
                "+y" => (1.0, 1),
                "-z" => (-1.0, 2),
                "+z" => (1.0, 2),
                other => {
                    return Err(SpecError::invalid(
                        file,
                        format!("{key}.faces[{k}]"),
                        format!("{other:?} is not one of \"-x\", \"+x\", \"-y\", \"+y\", \"-z\", \"+z\""),
                    ))
                }
            };
            let mut n = [0.0; 3];
            n[axis] = sign;
            normals.push(n);
        }
        if normals.is_empty() {
            return Err(SpecError::invalid(file, format!("{key}.faces"), "lists no face"));
        }
        Ok(Some(normals))
    }
}

/// A mesh file, resolved relative to the scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshSpec {
    /// Path to an `.obj` or `.stl` file.
    pub file: PathBuf,
    /// Uniform scale applied first.
    #[serde(default = "one")]
    pub scale: f64,
    /// Translation applied after scaling.
    #[serde(default)]
    pub offset: Option<Vec<f64>>,
}

fn one() -> f64 {
    1.0
}

/// `[gp]`: hyperparameters and whether to fit them.
#[derive(Debug, Clone, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct GpSpec {
    /// Hyperparameters (`sigma_n`, `sigma_l`, `sigma_f`, `cutoff`).
    #[serde(flatten)]
    pub params: GpParams,
    /// Refit `sigma_l`, `sigma_f` by NLL after each capture.
    #[serde(default)]
    pub fit: bool,
    /// Bounds of the fit.
    #[serde(default)]
    pub fit_bounds: FitBounds,
}

impl MissionSpec {
    /// Reads and validates a mission file.
    pub fn load(path: &Path) -> Result<MissionSpec, SpecError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| SpecError::Io { file: path.to_path_buf(), source })?;
        Self::parse(path, &text)
    }

    /// Parses mission text; `path` names it in messages.
    pub fn parse(path: &Path, text: &str) -> Result<MissionSpec, SpecError> {
        let table: toml::Table = toml::from_str(text).map_err(|e| parse_error(path, e))?;
        Self::from_table(path, table)
    }

    /// Builds a mission from a parsed TOML table and validates it.
    pub fn from_table(path: &Path, table: toml::Table) -> Result<MissionSpec, SpecError> {
        let s: MissionSpec = toml::Value::Table(table).try_into().map_err(|e| parse_error(path, e))?;
        if s.dimension != 2 && s.dimension != 3 {
            return Err(SpecError::invalid(path, "dimension", format!("{} is not 2 or 3", s.dimension)));
        }
        s.metric.validate().map_err(|e| SpecError::from_core(path, e))?;
        s.gp.params.validate().map_err(|e| SpecError::from_core(path, e))?;
        s.gp.fit_bounds.validate().map_err(|e| SpecError::from_core(path, e))?;
        s.mission.validate().map_err(|e| SpecError::from_core(path, e))?;
        s.regions.validate().map_err(|e| SpecError::from_core(path, e))?;
        Ok(s)
    }
}

/// A TOML error as a [`SpecError::Parse`] naming `path`.
pub fn parse_error(path: &Path, e: toml::de::Error) -> SpecError {
    SpecError::Parse { file: path.to_path_buf(), message: e.to_string().trim_end().replace('\n', " | ") }
}

/// Makes every relative mesh `file` of a raw mission table absolute,
/// against `base` (the directory of the file it came from), so the table
/// can be written elsewhere and still name its meshes.
pub fn absolutize_meshes(table: &mut toml::Table, base: &Path) {
    let Some(toml::Value::Table(target)) = table.get_mut("target") else { return };
    let Some(toml::Value::Array(meshes)) = target.get_mut("meshes") else { return };
    for m in meshes {
        if let Some(toml::Value::String(f)) = m.get_mut("file") {
            let p = PathBuf::from(&*f);
            if p.is_relative() {
                *f = base.join(p).display().to_string();
            }
        }
    }
}
