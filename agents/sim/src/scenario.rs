//! Scenario files: the schema, loading and validation.
//!
//! A scenario is a TOML file (see `deploy/scenarios/`); the schema is the
//! [`Scenario`] struct. Unknown keys are rejected, and every semantic check
//! names the key, e.g. `camera.fov_deg[0]: 0 is not in (0, 360) degrees`.

use std::path::{Path, PathBuf};

use bestshot_core::camera::CameraParams;
use bestshot_core::gp::{FitBounds, GpParams};
use bestshot_core::metric::MetricParams;
use bestshot_core::CoreError;
use serde::Deserialize;
use thiserror::Error;

/// A scenario that could not be loaded.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("{file}: cannot read: {source}")]
    Io {
        /// The scenario (or mesh) file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML or does not match the schema.
    #[error("{file}: {message}")]
    Parse {
        /// The scenario file.
        file: PathBuf,
        /// The parser's message (it names the line and key).
        message: String,
    },
    /// A value is out of its domain.
    #[error("{file}: {key}: {reason}")]
    Invalid {
        /// The scenario file.
        file: PathBuf,
        /// The offending key.
        key: String,
        /// What is wrong with it.
        reason: String,
    },
}

impl ScenarioError {
    pub(crate) fn invalid(file: &Path, key: impl Into<String>, reason: impl Into<String>) -> Self {
        ScenarioError::Invalid { file: file.to_path_buf(), key: key.into(), reason: reason.into() }
    }

    pub(crate) fn from_core(file: &Path, e: CoreError) -> Self {
        match e {
            CoreError::Invalid { field, reason } => {
                ScenarioError::Invalid { file: file.to_path_buf(), key: field, reason }
            }
            other => {
                ScenarioError::Invalid { file: file.to_path_buf(), key: "target".into(), reason: other.to_string() }
            }
        }
    }
}

/// The root of a scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in output file names and logs.
    pub name: String,
    /// What the scenario reproduces.
    #[serde(default)]
    pub description: String,
    /// 2 or 3.
    pub dimension: usize,
    /// The world box and map resolution.
    pub world: WorldSpec,
    /// The target to photograph.
    pub target: TargetSpec,
    /// Ground-truth obstacles (unknown to the robot until sensed).
    #[serde(default)]
    pub obstacles: Vec<ObstacleSpec>,
    /// Camera and ray pattern.
    pub camera: CameraParams,
    /// Metric parameters; the paper's by default.
    #[serde(default)]
    pub metric: MetricParams,
    /// GP parameters.
    #[serde(default)]
    pub gp: GpSpec,
    /// Heatmap defaults.
    #[serde(default)]
    pub heatmap: HeatmapSpec,
    /// The robot of a mission.
    #[serde(default)]
    pub robot: RobotSpec,
    /// The depth sensor (defaults follow the camera).
    #[serde(default)]
    pub sensor: SensorSpec,
    /// `[mission]`: the agent's mission parameters. The agent crate owns
    /// their schema, so the table is kept raw here and read with
    /// [`Scenario::section`].
    #[serde(default)]
    pub mission: toml::Table,
    /// `[planner]`: path planner parameters (hybrid A* in 2D, RRT* in 3D),
    /// kept raw like `[mission]`.
    #[serde(default)]
    pub planner: toml::Table,
}

impl Scenario {
    /// Reads a raw section (`mission` or `planner`) as `T`; absent keys take
    /// `T`'s defaults. An error names the file and the section.
    pub fn section<T: serde::de::DeserializeOwned>(&self, file: &Path, name: &str) -> Result<T, ScenarioError> {
        let table = match name {
            "mission" => &self.mission,
            "planner" => &self.planner,
            other => return Err(ScenarioError::invalid(file, other, "not a raw section of the scenario")),
        };
        toml::Value::Table(table.clone()).try_into().map_err(|e: toml::de::Error| {
            ScenarioError::invalid(file, name, e.message().trim_end_matches('.').to_string())
        })
    }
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
    /// Coverage (fraction of target points, ground truth) that ends the mission.
    pub coverage_goal: f64,
}

impl Default for RobotSpec {
    fn default() -> Self {
        RobotSpec { start: None, starts: Vec::new(), speed: 2.0, tick: 0.5, max_time: 900.0, coverage_goal: 0.95 }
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

/// `[world]`.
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
    pub fn face_normals(&self, file: &Path, key: &str) -> Result<Option<Vec<[f64; 3]>>, ScenarioError> {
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
                    return Err(ScenarioError::invalid(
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
            return Err(ScenarioError::invalid(file, format!("{key}.faces"), "lists no face"));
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
    /// Parses scenario text; `path` is used in messages.
    pub fn parse(path: &Path, text: &str) -> Result<Scenario, ScenarioError> {
        let s: Scenario = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: path.to_path_buf(),
            message: e.to_string().trim_end().replace('\n', " | "),
        })?;
        if s.dimension != 2 && s.dimension != 3 {
            return Err(ScenarioError::invalid(path, "dimension", format!("{} is not 2 or 3", s.dimension)));
        }
        s.metric.validate().map_err(|e| ScenarioError::from_core(path, e))?;
        s.gp.params.validate().map_err(|e| ScenarioError::from_core(path, e))?;
        s.gp.fit_bounds.validate().map_err(|e| ScenarioError::from_core(path, e))?;
        if !(s.heatmap.step.is_finite() && s.heatmap.step > 0.0) {
            return Err(ScenarioError::invalid(
                path,
                "heatmap.step",
                format!("{} is not a positive length", s.heatmap.step),
            ));
        }
        let r = &s.robot;
        for (key, v) in [("robot.speed", r.speed), ("robot.tick", r.tick), ("robot.max_time", r.max_time)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ScenarioError::invalid(path, key, format!("{v} is not positive")));
            }
        }
        if !(r.coverage_goal > 0.0 && r.coverage_goal <= 1.0) {
            return Err(ScenarioError::invalid(
                path,
                "robot.coverage_goal",
                format!("{} is not in (0, 1]", r.coverage_goal),
            ));
        }
        if !(s.sensor.noise_std.is_finite() && s.sensor.noise_std >= 0.0) {
            return Err(ScenarioError::invalid(
                path,
                "sensor.noise_std",
                format!("{} is negative", s.sensor.noise_std),
            ));
        }
        if !["x", "y", "z"].contains(&s.heatmap.slice_axis.as_str()) {
            return Err(ScenarioError::invalid(
                path,
                "heatmap.slice_axis",
                format!("{:?} is not one of \"x\", \"y\", \"z\"", s.heatmap.slice_axis),
            ));
        }
        Ok(s)
    }
}
