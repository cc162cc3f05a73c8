//! Ground truth built from a scenario: target, obstacles, occupancy.

use std::path::{Path, PathBuf};

use bestshot_core::math::{vector_from_slice, Vector};
use bestshot_core::mesh::{parse_obj, parse_stl, TriangleMesh};
use bestshot_core::occupancy::StaticOccupancy;
use bestshot_core::target::Target;
use nalgebra::{Vector2, Vector3};

use crate::scenario::{MeshSpec, ObstacleSpec, Scenario, ScenarioError};

/// A ground-truth obstacle shape.
#[derive(Debug, Clone)]
pub enum Shape<const D: usize> {
    /// 2D polygon.
    Polygon(Vec<Vector2<f64>>),
    /// Axis-aligned box.
    Box(Vector<D>, Vector<D>),
    /// Disc (2D) or vertical cylinder from `z0` to `z1` (3D).
    Circle {
        /// Centre in the ground plane.
        center: Vector2<f64>,
        /// Radius.
        radius: f64,
        /// 3D height range.
        height: (f64, f64),
    },
    /// Triangle mesh (3D).
    Mesh(TriangleMesh),
    /// An open polyline (a 2D facade target): walls without an inside.
    Facade(Vec<Vector2<f64>>),
}

impl<const D: usize> Shape<D> {
    /// Whether `x` lies inside the shape (meshes: never; they are rasterized
    /// by their surface).
    pub fn contains(&self, x: &Vector<D>) -> bool {
        match self {
            Shape::Polygon(poly) => point_in_polygon(poly, &Vector2::new(x[0], x[1])),
            Shape::Box(lo, hi) => (0..D).all(|a| x[a] >= lo[a] && x[a] <= hi[a]),
            Shape::Circle { center, radius, height } => {
                let inside = (Vector2::new(x[0], x[1]) - center).norm() <= *radius;
                inside && (D == 2 || (x[2] >= height.0 && x[2] <= height.1))
            }
            Shape::Mesh(_) | Shape::Facade(_) => false,
        }
    }
}

/// Even-odd point-in-polygon test.
pub fn point_in_polygon(poly: &[Vector2<f64>], p: &Vector2<f64>) -> bool {
    let mut inside = false;
    let n = poly.len();
    let mut j = n - 1;
    for i in 0..n {
        let (a, b) = (poly[i], poly[j]);
        if (a.y > p.y) != (b.y > p.y) && p.x < (b.x - a.x) * (p.y - a.y) / (b.y - a.y) + a.x {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// The ground truth of a scenario in `D` dimensions.
#[derive(Debug, Clone)]
pub struct World<const D: usize> {
    /// The parsed scenario.
    pub scenario: Scenario,
    /// Where the scenario was loaded from (mesh paths are relative to it).
    pub path: PathBuf,
    /// World box.
    pub lo: Vector<D>,
    /// World box.
    pub hi: Vector<D>,
    /// The discretized target.
    pub target: Target<D>,
    /// Target shapes, for inside tests and drawing.
    pub target_shapes: Vec<Shape<D>>,
    /// True obstacles.
    pub obstacles: Vec<Shape<D>>,
    /// True obstacles rasterized at the map resolution.
    pub truth: StaticOccupancy<D>,
}

/// A world of either dimension.
#[derive(Debug, Clone)]
pub enum AnyWorld {
    /// A 2D world.
    D2(World<2>),
    /// A 3D world.
    D3(World<3>),
}

impl AnyWorld {
    /// Loads and validates a scenario file, building its ground truth.
    pub fn load(path: &Path) -> Result<AnyWorld, ScenarioError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| ScenarioError::Io { file: path.to_path_buf(), source })?;
        Self::parse(path, &text)
    }

    /// Parses scenario text (`path` names it in messages and anchors
    /// relative mesh paths) and builds its ground truth.
    pub fn parse(path: &Path, text: &str) -> Result<AnyWorld, ScenarioError> {
        let scenario = Scenario::parse(path, text)?;
        Ok(match scenario.dimension {
            2 => AnyWorld::D2(World::from_scenario(scenario, path)?),
            _ => AnyWorld::D3(World::from_scenario(scenario, path)?),
        })
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        match self {
            AnyWorld::D2(w) => &w.scenario,
            AnyWorld::D3(w) => &w.scenario,
        }
    }
}

impl<const D: usize> World<D> {
    /// Builds the ground truth; every error names the file and key.
    pub fn from_scenario(scenario: Scenario, path: &Path) -> Result<Self, ScenarioError> {
        if scenario.dimension != D {
            return Err(ScenarioError::invalid(path, "dimension", format!("expected {D}, got {}", scenario.dimension)));
        }
        bestshot_core::camera::Camera::<D>::new(&scenario.camera).map_err(|e| ScenarioError::from_core(path, e))?;
        let vec = |key: &str, v: &[f64]| vector_from_slice::<D>(key, v).map_err(|e| ScenarioError::from_core(path, e));
        let vec2 = |key: &str, v: &[f64]| vector_from_slice::<2>(key, v).map_err(|e| ScenarioError::from_core(path, e));
        let lo = vec("world.min", &scenario.world.min)?;
        let hi = vec("world.max", &scenario.world.max)?;
        for a in 0..D {
            if hi[a] <= lo[a] {
                return Err(ScenarioError::invalid(path, "world.max", format!("must exceed world.min on axis {a}")));
            }
        }
        let truth = StaticOccupancy::new(lo, hi, scenario.world.map_resolution)
            .map_err(|e| ScenarioError::from_core(path, e))?;
        let t = &scenario.target;
        let mut target: Option<Target<D>> = None;
        let mut target_shapes = Vec::new();
        let mut add = |part: Target<D>| match &mut target {
            Some(t) => t.merge(part),
            None => target = Some(part),
        };
        if D == 2 {
            if !t.boxes.is_empty() || !t.meshes.is_empty() {
                return Err(ScenarioError::invalid(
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
                return Err(ScenarioError::invalid(
                    path,
                    "target",
                    "the target is empty: give at least one polygon or facade",
                ));
            }
            if !polys.is_empty() {
                let part =
                    Target::<2>::from_polygons(&polys, t.resolution).map_err(|e| ScenarioError::from_core(path, e))?;
                add(lift::<D, 2>(part));
            }
            if !lines.is_empty() {
                let part =
                    Target::<2>::from_polylines(&lines, t.resolution).map_err(|e| ScenarioError::from_core(path, e))?;
                add(lift::<D, 2>(part));
            }
        } else {
            if !t.polygons.is_empty() || !t.facades.is_empty() {
                return Err(ScenarioError::invalid(
                    path,
                    "target",
                    "a 3D target takes boxes and meshes, not polygons or facades",
                ));
            }
            for (k, b) in t.boxes.iter().enumerate() {
                let lo = vector_from_slice::<3>(&format!("target.boxes[{k}].min"), &b.min)
                    .map_err(|e| ScenarioError::from_core(path, e))?;
                let hi = vector_from_slice::<3>(&format!("target.boxes[{k}].max"), &b.max)
                    .map_err(|e| ScenarioError::from_core(path, e))?;
                target_shapes.push(Shape::Box(lift_vec::<D, 3>(&lo), lift_vec::<D, 3>(&hi)));
                let faces = b.face_normals(path, &format!("target.boxes[{k}]"))?;
                let part = Target::<3>::from_boxes(&[(lo, hi)], t.resolution, t.ground)
                    .map_err(|e| ScenarioError::from_core(path, e))?;
                let part = match faces {
                    None => part,
                    Some(faces) => {
                        let keep: Vec<usize> = (0..part.len())
                            .filter(|&i| faces.iter().any(|n| (0..3).all(|a| part.normals[i][a] == n[a])))
                            .collect();
                        if keep.is_empty() {
                            return Err(ScenarioError::invalid(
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
                        .map_err(|e| ScenarioError::from_core(path, e))?
                    }
                };
                add(lift::<D, 3>(part));
            }
            for (k, m) in t.meshes.iter().enumerate() {
                let mesh = load_mesh(path, &format!("target.meshes[{k}]"), m)?;
                let part = Target::<3>::from_mesh(&mesh, t.resolution, t.ground)
                    .map_err(|e| ScenarioError::from_core(path, e))?;
                target_shapes.push(Shape::Mesh(mesh));
                add(lift::<D, 3>(part));
            }
        }
        let target = target
            .ok_or_else(|| ScenarioError::invalid(path, "target", "the target is empty: give boxes or meshes"))?;

        let mut obstacles = Vec::new();
        for (k, o) in scenario.obstacles.iter().enumerate() {
            let key = format!("obstacles[{k}]");
            obstacles.push(match o {
                ObstacleSpec::Polygon { points } => {
                    if D != 2 {
                        return Err(ScenarioError::invalid(
                            path,
                            key,
                            "polygon obstacles are 2D only; use box, circle or mesh",
                        ));
                    }
                    let pts = points2(path, &format!("{key}.points"), points)?;
                    if pts.len() < 3 {
                        return Err(ScenarioError::invalid(
                            path,
                            format!("{key}.points"),
                            "a polygon needs at least 3 vertices",
                        ));
                    }
                    Shape::Polygon(pts)
                }
                ObstacleSpec::Box { min, max } => {
                    let lo = vec(&format!("{key}.min"), min)?;
                    let hi = vec(&format!("{key}.max"), max)?;
                    if (0..D).any(|a| hi[a] <= lo[a]) {
                        return Err(ScenarioError::invalid(path, key, "max must exceed min on every axis"));
                    }
                    Shape::Box(lo, hi)
                }
                ObstacleSpec::Circle { center, radius, height } => {
                    let c = vec2(&format!("{key}.center"), center)?;
                    if !(radius.is_finite() && *radius > 0.0) {
                        return Err(ScenarioError::invalid(
                            path,
                            format!("{key}.radius"),
                            format!("{radius} is not positive"),
                        ));
                    }
                    let height = match (D, height) {
                        (2, None) => (0.0, 0.0),
                        (2, Some(_)) => {
                            return Err(ScenarioError::invalid(
                                path,
                                format!("{key}.height"),
                                "2D circles have no height",
                            ))
                        }
                        (_, Some([z0, z1])) if z1 > z0 && z0.is_finite() && z1.is_finite() => (*z0, *z1),
                        (_, Some(h)) => {
                            return Err(ScenarioError::invalid(
                                path,
                                format!("{key}.height"),
                                format!("{h:?} is not [z_min, z_max]"),
                            ))
                        }
                        (_, None) => {
                            return Err(ScenarioError::invalid(
                                path,
                                format!("{key}.height"),
                                "a 3D circle (cylinder) needs a height",
                            ))
                        }
                    };
                    Shape::Circle { center: c, radius: *radius, height }
                }
                ObstacleSpec::Mesh(m) => {
                    if D != 3 {
                        return Err(ScenarioError::invalid(path, key, "mesh obstacles are 3D only"));
                    }
                    Shape::Mesh(load_mesh(path, &key, m)?)
                }
            });
        }
        let mut world = World { scenario, path: path.to_path_buf(), lo, hi, target, target_shapes, obstacles, truth };
        world.rasterize();
        Ok(world)
    }

    /// Marks every map cell that overlaps an obstacle (tested at 3 sample
    /// points per axis inside the cell, so thin obstacles are not lost).
    fn rasterize(&mut self) {
        let res = self.truth.resolution_value();
        let solids: Vec<&Shape<D>> = self.obstacles.iter().filter(|s| !matches!(s, Shape::Mesh(_))).collect();
        if !solids.is_empty() {
            let offsets: Vec<Vector<D>> = (0..3usize.pow(D as u32))
                .map(|mut k| {
                    let mut o = Vector::<D>::zeros();
                    for a in 0..D {
                        o[a] = ((k % 3) as f64 - 1.0) * res / 3.0;
                        k /= 3;
                    }
                    o
                })
                .collect();
            self.truth.fill_where(|c| solids.iter().any(|s| offsets.iter().any(|o| s.contains(&(c + o)))));
        }
        for s in &self.obstacles {
            if let Shape::Mesh(m) = s {
                for tri in &m.triangles {
                    let [a, b, c] = tri.map(|i| m.vertices[i]);
                    let longest = (b - a).norm().max((c - b).norm()).max((a - c).norm());
                    let n = ((longest / (res * 0.5)).ceil() as usize).max(1);
                    for i in 0..=n {
                        for j in 0..=(n - i) {
                            let p = a + (b - a) * (i as f64 / n as f64) + (c - a) * (j as f64 / n as f64);
                            self.truth.mark(&lift_vec::<D, 3>(&p));
                        }
                    }
                }
            }
        }
    }

    /// Whether `x` lies inside (or on) a target shape with a volume.
    pub fn inside_target(&self, x: &Vector<D>) -> bool {
        self.target_shapes.iter().any(|s| s.contains(x))
    }
}

/// Parses a list of 2D points, naming `key[i]` on error.
fn points2(path: &Path, key: &str, points: &[Vec<f64>]) -> Result<Vec<Vector2<f64>>, ScenarioError> {
    points
        .iter()
        .enumerate()
        .map(|(i, p)| vector_from_slice::<2>(&format!("{key}[{i}]"), p).map_err(|e| ScenarioError::from_core(path, e)))
        .collect()
}

fn load_mesh(scenario: &Path, key: &str, m: &MeshSpec) -> Result<TriangleMesh, ScenarioError> {
    let file = scenario.parent().unwrap_or(Path::new(".")).join(&m.file);
    let bytes = std::fs::read(&file).map_err(|source| ScenarioError::Io { file: file.clone(), source })?;
    let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let mut mesh = match ext.as_str() {
        "obj" => {
            let text = String::from_utf8(bytes).map_err(|_| {
                ScenarioError::invalid(scenario, format!("{key}.file"), format!("{} is not UTF-8 text", file.display()))
            })?;
            parse_obj(&text)
        }
        "stl" => parse_stl(&bytes),
        _ => {
            return Err(ScenarioError::invalid(
                scenario,
                format!("{key}.file"),
                format!("{} is neither .obj nor .stl", file.display()),
            ))
        }
    }
    .map_err(|e| ScenarioError::invalid(scenario, format!("{key}.file"), format!("{}: {e}", file.display())))?;
    if !(m.scale.is_finite() && m.scale > 0.0) {
        return Err(ScenarioError::invalid(scenario, format!("{key}.scale"), format!("{} is not positive", m.scale)));
    }
    let offset = match &m.offset {
        Some(o) => {
            vector_from_slice::<3>(&format!("{key}.offset"), o).map_err(|e| ScenarioError::from_core(scenario, e))?
        }
        None => Vector3::zeros(),
    };
    mesh.transform(m.scale, offset);
    Ok(mesh)
}

/// Reinterprets a `Vector<E>` as a `Vector<D>` when `D == E` (checked by
/// the callers' dimension branches).
fn lift_vec<const D: usize, const E: usize>(v: &Vector<E>) -> Vector<D> {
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

impl<const D: usize> World<D> {
    /// The robot's start position (validated against the world box).
    pub fn robot_start(&self) -> Result<Vector<D>, ScenarioError> {
        match &self.scenario.robot.start {
            Some(v) => {
                let p =
                    vector_from_slice::<D>("robot.start", v).map_err(|e| ScenarioError::from_core(&self.path, e))?;
                if (0..D).any(|a| p[a] < self.lo[a] || p[a] > self.hi[a]) {
                    return Err(ScenarioError::invalid(&self.path, "robot.start", "outside the world box"));
                }
                Ok(p)
            }
            None => {
                let mut p = self.lo + Vector::<D>::repeat(2.0);
                if D == 3 {
                    p[2] = self.lo[2] + 2.0;
                }
                Ok(p)
            }
        }
    }

    /// The depth sensor the scenario describes.
    pub fn depth_sensor(&self) -> Result<crate::sensor::DepthSensor<D>, ScenarioError> {
        let s = &self.scenario;
        let fov = s.sensor.fov_deg.clone().unwrap_or_else(|| s.camera.fov_deg.clone());
        let range = s.sensor.range.unwrap_or(s.camera.range);
        let beams = s.sensor.beams.clone().unwrap_or_else(|| if D == 2 { vec![181] } else { vec![48, 36] });
        crate::sensor::DepthSensor::new(&fov, range, &beams, s.sensor.noise_std)
            .map_err(|e| ScenarioError::from_core(&self.path, e))
    }

    /// The target points a camera at `origin` looking at `look_at` really
    /// captures: inside the field of view and range, and not hidden (the
    /// ground-truth ray to the point meets the target there first).
    pub fn captured_points(&self, origin: &Vector<D>, look_at: &Vector<D>) -> Vec<usize> {
        let cam = &self.scenario.camera;
        let Some(frame) = bestshot_core::math::Frame::looking_along(&(look_at - origin)) else { return Vec::new() };
        let tol = (self.target.resolution * 0.75).max(cam.capture_radius);
        let mut out = Vec::new();
        for (j, t) in self.target.points.iter().enumerate() {
            let v = t - origin;
            let dist = v.norm();
            if dist > cam.range || dist < 1e-9 || self.target.normals[j].dot(&v) >= 0.0 {
                continue;
            }
            let fwd = v.dot(&frame.forward);
            if fwd <= 0.0 {
                continue;
            }
            let in_view = (0..D - 1)
                .all(|i| (v.dot(&frame.axes[i]) / fwd).atan().abs() <= cam.fov_deg[i].to_radians() / 2.0 + 1e-9);
            if !in_view {
                continue;
            }
            match self.raycast(origin, &(v / dist), dist + tol) {
                Some(hit) if matches!(hit.surface, crate::truth::Surface::Target) && hit.t >= dist - tol => out.push(j),
                _ => {}
            }
        }
        out
    }

    /// A scorer for this world's target, camera, metric and GP settings,
    /// with no obstacles known (the robot's view at start).
    pub fn scorer(
        &self,
        method: bestshot_core::scorer::Method,
    ) -> Result<bestshot_core::scorer::Scorer<D>, ScenarioError> {
        let s = &self.scenario;
        let mut scorer =
            bestshot_core::scorer::Scorer::new(self.target.clone(), &s.camera, s.metric.clone(), s.gp.params, method)
                .map_err(|e| ScenarioError::from_core(&self.path, e))?;
        scorer.set_hyperparameter_fit(s.gp.fit.then_some(s.gp.fit_bounds));
        Ok(scorer)
    }
}
