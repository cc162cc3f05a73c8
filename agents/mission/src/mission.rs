//! A mission built from its file: the discretized target (points with
//! outward normals), the target's solid shapes, the operating area and the
//! validated parameters, in `D` dimensions. This is everything an agent or
//! the coordinator knows of the world before its sensors see anything.

use std::path::{Path, PathBuf};

use bestshot_core::math::{vector_from_slice, Vector};
use bestshot_core::mesh::{parse_obj, parse_stl, TriangleMesh};
use bestshot_core::plan::{HybridAStarParams, RrtStarParams};
use bestshot_core::scorer::{Method, Scorer};
use bestshot_core::target::Target;
use nalgebra::{Vector2, Vector3};

use crate::error::SpecError;
use crate::shape::Shape;
use crate::spec::{MeshSpec, MissionSpec};

/// A mission in `D` dimensions.
#[derive(Debug, Clone)]
pub struct Mission<const D: usize> {
    /// The parsed file.
    pub spec: MissionSpec,
    /// Where it was loaded from (mesh paths are relative to it).
    pub path: PathBuf,
    /// The operating area's lower corner.
    pub lo: Vector<D>,
    /// The operating area's upper corner.
    pub hi: Vector<D>,
    /// The discretized target.
    pub target: Target<D>,
    /// The target's shapes (for inside tests, ray casting and drawing).
    pub target_shapes: Vec<Shape<D>>,
}

/// A mission of either dimension.
#[derive(Debug, Clone)]
pub enum AnyMission {
    /// A 2D mission.
    D2(Mission<2>),
    /// A 3D mission.
    D3(Mission<3>),
}

impl AnyMission {
    /// Loads, validates and builds a mission file.
    pub fn load(path: &Path) -> Result<AnyMission, SpecError> {
        Self::from_spec(MissionSpec::load(path)?, path)
    }

    /// Builds a parsed mission (`path` names it in messages and anchors
    /// relative mesh paths).
    pub fn from_spec(spec: MissionSpec, path: &Path) -> Result<AnyMission, SpecError> {
        Ok(match spec.dimension {
            2 => AnyMission::D2(Mission::from_spec(spec, path)?),
            _ => AnyMission::D3(Mission::from_spec(spec, path)?),
        })
    }

    /// The parsed file.
    pub fn spec(&self) -> &MissionSpec {
        match self {
            AnyMission::D2(m) => &m.spec,
            AnyMission::D3(m) => &m.spec,
        }
    }
}

impl<const D: usize> Mission<D> {
    /// Builds the target and checks every parameter; errors name the file
    /// and key.
    pub fn from_spec(spec: MissionSpec, path: &Path) -> Result<Self, SpecError> {
        if spec.dimension != D {
            return Err(SpecError::invalid(path, "dimension", format!("expected {D}, got {}", spec.dimension)));
        }
        bestshot_core::camera::Camera::<D>::new(&spec.camera).map_err(|e| SpecError::from_core(path, e))?;
        let vec = |key: &str, v: &[f64]| vector_from_slice::<D>(key, v).map_err(|e| SpecError::from_core(path, e));
        let lo = vec("world.min", &spec.world.min)?;
        let hi = vec("world.max", &spec.world.max)?;
        for a in 0..D {
            if hi[a] <= lo[a] {
                return Err(SpecError::invalid(path, "world.max", format!("must exceed world.min on axis {a}")));
            }
        }
        let t = &spec.target;
        let mut target: Option<Target<D>> = None;
        let mut target_shapes = Vec::new();
        let mut add = |part: Target<D>| match &mut target {
            Some(t) => t.merge(part),
            None => target = Some(part),
        };
        if D == 2 {
            if !t.boxes.is_empty() || !t.meshes.is_empty() {
                return Err(SpecError::invalid(
                    path,
                    "target",
                    "a 2D target takes polygons and facades, not boxes or meshes",
                ));
            }
            let mut polys = Vec::new();
            for (k, poly) in t.polygons.iter().enumerate() {
                let pts = points2(path, &format!("target.polygons[{k}]"), poly)?;
                target_shapes.push(Shape::Polygon(pts.clone()));
                polys.push(pts);
            }
            let mut lines = Vec::new();
            for (k, line) in t.facades.iter().enumerate() {
                let pts = points2(path, &format!("target.facades[{k}]"), line)?;
                target_shapes.push(Shape::Facade(pts.clone()));
                lines.push(pts);
            }
            if polys.is_empty() && lines.is_empty() {
                return Err(SpecError::invalid(
                    path,
                    "target",
                    "the target is empty: give at least one polygon or facade",
                ));
            }
            if !polys.is_empty() {
                let part =
                    Target::<2>::from_polygons(&polys, t.resolution).map_err(|e| SpecError::from_core(path, e))?;
                add(lift::<D, 2>(part));
            }
            if !lines.is_empty() {
                let part =
                    Target::<2>::from_polylines(&lines, t.resolution).map_err(|e| SpecError::from_core(path, e))?;
                add(lift::<D, 2>(part));
            }
        } else {
            if !t.polygons.is_empty() || !t.facades.is_empty() {
                return Err(SpecError::invalid(
                    path,
                    "target",
                    "a 3D target takes boxes and meshes, not polygons or facades",
                ));
            }
            for (k, b) in t.boxes.iter().enumerate() {
                let lo = vector_from_slice::<3>(&format!("target.boxes[{k}].min"), &b.min)
                    .map_err(|e| SpecError::from_core(path, e))?;
                let hi = vector_from_slice::<3>(&format!("target.boxes[{k}].max"), &b.max)
                    .map_err(|e| SpecError::from_core(path, e))?;
                target_shapes.push(Shape::Box(lift_vec::<D, 3>(&lo), lift_vec::<D, 3>(&hi)));
                let faces = b.face_normals(path, &format!("target.boxes[{k}]"))?;
                let part = Target::<3>::from_boxes(&[(lo, hi)], t.resolution, t.ground)
                    .map_err(|e| SpecError::from_core(path, e))?;
                let part = match faces {
                    None => part,
                    Some(faces) => {
                        let keep: Vec<usize> = (0..part.len())
                            .filter(|&i| faces.iter().any(|n| (0..3).all(|a| part.normals[i][a] == n[a])))
                            .collect();
                        if keep.is_empty() {
                            return Err(SpecError::invalid(
                                path,
                                format!("target.boxes[{k}].faces"),
                                "leaves no target point (a floor on the ground is never a target)",
                            ));
                        }
                        Target::from_points(
                            keep.iter().map(|&i| part.points[i]).collect(),
                            keep.iter().map(|&i| part.normals[i]).collect(),
                            t.resolution,
                        )
                        .map_err(|e| SpecError::from_core(path, e))?
                    }
                };
                add(lift::<D, 3>(part));
            }
            for (k, m) in t.meshes.iter().enumerate() {
                let mesh = load_mesh(path, &format!("target.meshes[{k}]"), m)?;
                let part =
                    Target::<3>::from_mesh(&mesh, t.resolution, t.ground).map_err(|e| SpecError::from_core(path, e))?;
                target_shapes.push(Shape::Mesh(mesh));
                add(lift::<D, 3>(part));
            }
        }
        let target =
            target.ok_or_else(|| SpecError::invalid(path, "target", "the target is empty: give boxes or meshes"))?;

        let mission = Mission { spec, path: path.to_path_buf(), lo, hi, target, target_shapes };
        // The planner's section is typed by the dimension: check it now.
        if D == 2 {
            mission.planner_section::<HybridAStarParams>()?.validate().map_err(|e| SpecError::from_core(path, e))?;
        } else {
            mission.planner_section::<RrtStarParams>()?.validate().map_err(|e| SpecError::from_core(path, e))?;
        }
        Ok(mission)
    }

    fn planner_section<T: serde::de::DeserializeOwned>(&self) -> Result<T, SpecError> {
        toml::Value::Table(self.spec.planner.clone()).try_into().map_err(|e: toml::de::Error| {
            SpecError::invalid(&self.path, "planner", e.message().trim_end_matches('.').to_string())
        })
    }

    /// A scorer for the mission's target, camera, metric and GP settings,
    /// with no obstacles known (the robot's view at start).
    pub fn scorer(&self, method: Method) -> Result<Scorer<D>, SpecError> {
        let s = &self.spec;
        let mut scorer = Scorer::new(self.target.clone(), &s.camera, s.metric.clone(), s.gp.params, method)
            .map_err(|e| SpecError::from_core(&self.path, e))?;
        scorer.set_hyperparameter_fit(s.gp.fit.then_some(s.gp.fit_bounds));
        Ok(scorer)
    }

    /// Whether `x` lies inside (or on) a target shape with a volume.
    pub fn inside_target(&self, x: &Vector<D>) -> bool {
        self.target_shapes.iter().any(|s| s.contains(x))
    }
}

impl Mission<2> {
    /// Hybrid A* with the mission's `[planner]` section.
    pub fn hybrid_astar(&self) -> Result<HybridAStarParams, SpecError> {
        self.planner_section()
    }
}

impl Mission<3> {
    /// RRT* with the mission's `[planner]` section.
    pub fn rrt_star(&self) -> Result<RrtStarParams, SpecError> {
        self.planner_section()
    }
}

/// Parses a list of 2D points, naming `key[i]` on error.
pub fn points2(path: &Path, key: &str, points: &[Vec<f64>]) -> Result<Vec<Vector2<f64>>, SpecError> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| vector_from_slice::<2>(&format!("{key}[{i}]"), p).map_err(|e| SpecError::from_core(path, e)))
        .collect()
}

pub fn load_mesh(base: &Path, key: &str, m: &MeshSpec) -> Result<TriangleMesh, SpecError> {
    let file = base.parent().unwrap_or(Path::new(".")).join(&m.file);
    let scenario = base;
    let bytes = std::fs::read(&file).map_err(|source| SpecError::Io { file: file.clone(), source })?;
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let mut mesh = match ext.as_str() {
        "obj" => {
            let text = String::from_utf8(bytes).map_err(|_| {
                SpecError::invalid(scenario, format!("{key}.file"), format!("{} is not UTF-8 text", file.display()))
            })?;
            parse_obj(&text)
        }
        "stl" => parse_stl(&bytes),
        _ => {
            return Err(SpecError::invalid(
                scenario,
                format!("{key}.file"),
                format!("{} is neither .obj nor .stl", file.display()),
            ))
        }
    }
    .map_err(|e| SpecError::invalid(scenario, format!("{key}.file"), format!("{}: {e}", file.display())))?;
    if !(m.scale.is_finite() && m.scale > 0.0) {
        return Err(SpecError::invalid(scenario, format!("{key}.scale"), format!("{} is not positive", m.scale)));
    }
    let offset = match &m.offset {
        Some(o) => {
            vector_from_slice::<3>(&format!("{key}.offset"), o).map_err(|e| SpecError::from_core(scenario, e))?
        }
        None => Vector3::zeros(),
    };
    mesh.transform(m.scale, offset);
    Ok(mesh)
}

/// Reinterprets a `Vector<E>` as a `Vector<D>` when `D == E` (checked by
/// the callers' dimension branches).
pub fn lift_vec<const D: usize, const E: usize>(v: &Vector<E>) -> Vector<D> {
    debug_assert_eq!(D, E);
    Vector::<D>::from_fn(|i, _| v[i])
}

fn lift<const D: usize, const E: usize>(t: Target<E>) -> Target<D> {
    Target {
        points: t.points.iter().map(lift_vec::<D, E>).collect(),
        normals: t.normals.iter().map(lift_vec::<D, E>).collect(),
        resolution: t.resolution,
    }
}
