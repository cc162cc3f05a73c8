//! Ground truth built from a scenario: target, obstacles, occupancy.

use std::path::{Path, PathBuf};

use bestshot_core::math::{vector_from_slice, Vector};
use bestshot_core::occupancy::StaticOccupancy;
use bestshot_mission::mission::{lift_vec, load_mesh, points2};
use bestshot_mission::{Mission, Shape, SpecError};

use crate::scenario::{ObstacleSpec, Scenario};

/// The ground truth of a scenario in `D` dimensions.
#[derive(Debug, Clone)]
pub struct World<const D: usize> {
    /// The parsed scenario.
    pub scenario: Scenario,
    /// Where the scenario was loaded from (obstacle mesh paths are relative to it).
    pub path: PathBuf,
    /// The mission the robots are given: target, area, parameters.
    pub mission: Mission<D>,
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
    pub fn load(path: &Path) -> Result<AnyWorld, SpecError> {
        Self::from_scenario(Scenario::load(path)?, path)
    }

    /// Parses scenario text (`path` names it in messages and anchors
    /// relative paths) and builds its ground truth.
    pub fn parse(path: &Path, text: &str) -> Result<AnyWorld, SpecError> {
        Self::from_scenario(Scenario::parse(path, text)?, path)
    }

    /// Builds the ground truth of a parsed scenario (`path` names it in
    /// messages and anchors relative obstacle mesh paths).
    pub fn from_scenario(scenario: Scenario, path: &Path) -> Result<AnyWorld, SpecError> {
        Ok(match scenario.mission.dimension {
            2 => AnyWorld::D2(World::from_scenario(scenario, path)?),
            _ => AnyWorld::D3(World::from_scenario(scenario, path)?),
        })
    }

    /// Sets (or, with `None`, clears) the judge's ground-truth stop,
    /// `robot.coverage_goal` (a fraction in (0, 1]: the caller validates).
    pub fn set_coverage_goal(&mut self, goal: Option<f64>) {
        match self {
            AnyWorld::D2(w) => w.scenario.truth.robot.coverage_goal = goal,
            AnyWorld::D3(w) => w.scenario.truth.robot.coverage_goal = goal,
        }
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
    pub fn from_scenario(scenario: Scenario, path: &Path) -> Result<Self, SpecError> {
        let mission = Mission::<D>::from_spec(scenario.mission.clone(), &scenario.mission_path)?;
        let (lo, hi) = (mission.lo, mission.hi);
        let vec = |key: &str, v: &[f64]| vector_from_slice::<D>(key, v).map_err(|e| SpecError::from_core(path, e));
        let vec2 = |key: &str, v: &[f64]| vector_from_slice::<2>(key, v).map_err(|e| SpecError::from_core(path, e));
        let truth = StaticOccupancy::new(lo, hi, scenario.mission.world.map_resolution)
            .map_err(|e| SpecError::from_core(path, e))?;
        let mut obstacles = Vec::new();
        for (k, o) in scenario.truth.obstacles.iter().enumerate() {
            let key = format!("obstacles[{k}]");
            obstacles.push(match o {
                ObstacleSpec::Polygon { points } => {
                    if D != 2 {
                        return Err(SpecError::invalid(
                            path,
                            key,
                            "polygon obstacles are 2D only; use box, circle or mesh",
                        ));
                    }
                    let pts = points2(path, &format!("{key}.points"), points)?;
                    if pts.len() < 3 {
                        return Err(SpecError::invalid(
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
                        return Err(SpecError::invalid(path, key, "max must exceed min on every axis"));
                    }
                    Shape::Box(lo, hi)
                }
                ObstacleSpec::Circle { center, radius, height } => {
                    let c = vec2(&format!("{key}.center"), center)?;
                    if !(radius.is_finite() && *radius > 0.0) {
                        return Err(SpecError::invalid(
                            path,
                            format!("{key}.radius"),
                            format!("{radius} is not positive"),
                        ));
                    }
                    let height = match (D, height) {
                        (2, None) => (0.0, 0.0),
                        (2, Some(_)) => {
                            return Err(SpecError::invalid(path, format!("{key}.height"), "2D circles have no height"))
                        }
                        (_, Some([z0, z1])) if z1 > z0 && z0.is_finite() && z1.is_finite() => (*z0, *z1),
                        (_, Some(h)) => {
                            return Err(SpecError::invalid(
                                path,
                                format!("{key}.height"),
                                format!("{h:?} is not [z_min, z_max]"),
                            ))
                        }
                        (_, None) => {
                            return Err(SpecError::invalid(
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
                        return Err(SpecError::invalid(path, key, "mesh obstacles are 3D only"));
                    }
                    Shape::Mesh(load_mesh(path, &key, m)?)
                }
            });
        }
        let mut world = World { scenario, path: path.to_path_buf(), mission, obstacles, truth };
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
        self.mission.inside_target(x)
    }
}

impl<const D: usize> World<D> {
    /// The robot's start position (validated against the world box).
    pub fn robot_start(&self) -> Result<Vector<D>, SpecError> {
        match &self.scenario.truth.robot.start {
            Some(v) => {
                let p = vector_from_slice::<D>("robot.start", v).map_err(|e| SpecError::from_core(&self.path, e))?;
                if (0..D).any(|a| p[a] < self.mission.lo[a] || p[a] > self.mission.hi[a]) {
                    return Err(SpecError::invalid(&self.path, "robot.start", "outside the world box"));
                }
                Ok(p)
            }
            None => {
                let mut p = self.mission.lo + Vector::<D>::repeat(2.0);
                if D == 3 {
                    p[2] = self.mission.lo[2] + 2.0;
                }
                Ok(p)
            }
        }
    }

    /// The depth sensor the scenario describes.
    pub fn depth_sensor(&self) -> Result<crate::sensor::DepthSensor<D>, SpecError> {
        let (s, camera) = (&self.scenario.truth, &self.mission.spec.camera);
        let fov = s.sensor.fov_deg.clone().unwrap_or_else(|| camera.fov_deg.clone());
        let range = s.sensor.range.unwrap_or(camera.range);
        let beams = s.sensor.beams.clone().unwrap_or_else(|| if D == 2 { vec![181] } else { vec![48, 36] });
        crate::sensor::DepthSensor::new(&fov, range, &beams, s.sensor.noise_std)
            .map_err(|e| SpecError::from_core(&self.path, e))
    }

    /// The target points a camera at `origin` looking at `look_at` really
    /// captures: inside the field of view and range, and not hidden (the
    /// ground-truth ray to the point meets the target there first).
    pub fn captured_points(&self, origin: &Vector<D>, look_at: &Vector<D>) -> Vec<usize> {
        let cam = &self.mission.spec.camera;
        let Some(frame) = bestshot_core::math::Frame::looking_along(&(look_at - origin)) else { return Vec::new() };
        let tol = (self.mission.target.resolution * 0.75).max(cam.capture_radius);
        let mut out = Vec::new();
        for (j, t) in self.mission.target.points.iter().enumerate() {
            let v = t - origin;
            let dist = v.norm();
            if dist > cam.range || dist < 1e-9 || self.mission.target.normals[j].dot(&v) >= 0.0 {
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

    /// A scorer for the mission's target, camera, metric and GP settings,
    /// with no obstacles known (the robot's view at start).
    pub fn scorer(&self, method: bestshot_core::scorer::Method) -> Result<bestshot_core::scorer::Scorer<D>, SpecError> {
        self.mission.scorer(method)
    }
}
