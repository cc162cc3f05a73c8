//! `bestshot run`: one robot's whole mission in simulation. The simulated
//! world plays the vehicle and the sensors; the agent sees only its pose
//! and depth frames. Writes `report.json`, `photos/*.png` and `map.png`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use bestshot_agent::mission::{Agent, Decision, MissionParams, PathPlanner, Strategy};
use bestshot_agent::planners::{HybridAStarPlanner, RrtStarPlanner};
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::plan::{HybridAStarParams, RrtStarParams};
use bestshot_core::rng::Rng;
use bestshot_core::scorer::Method;
use bestshot_sim::photo;
use bestshot_sim::World;
use serde::Serialize;
use tracing::info;

use crate::viz::{colors, Canvas};

/// One photo of the report.
#[derive(Debug, Clone, Serialize)]
pub struct PhotoRecord {
    /// 0-based photo number.
    pub index: usize,
    /// Camera position.
    pub position: Vec<f64>,
    /// Where the camera looked.
    pub look_at: Vec<f64>,
    /// Simulated time of the shot, s.
    pub time_s: f64,
    /// Perspective distortion factor of the view.
    pub gamma_d: f64,
    /// Scale factor of the view.
    pub gamma_s: f64,
    /// The coverage gain the agent predicted, in target points.
    pub predicted_gain: f64,
    /// Target points this photo actually shows (ground truth).
    pub captured_points: usize,
    /// Of those, points no earlier photo showed.
    pub new_points: usize,
    /// The photo, relative to the output directory.
    pub image: String,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Planner used.
    pub planner: String,
    /// Random seed.
    pub seed: u64,
    /// Fraction of target points captured by some photo (ground truth).
    pub coverage: f64,
    /// Target points in the scenario.
    pub target_points: usize,
    /// Every photo, in order.
    pub photos: Vec<PhotoRecord>,
    /// Distance flown or driven, m.
    pub path_length_m: f64,
    /// Simulated mission time, s.
    pub mission_time_s: f64,
    /// Control ticks in which the vehicle stood in a true obstacle or the target.
    pub collisions: usize,
    /// Why the mission ended.
    pub end_reason: String,
    /// Times the agent planned a path.
    pub replans: usize,
    /// Wall-clock time of the simulation, s.
    pub wall_time_s: f64,
}

/// Which photo strategy `bestshot run` uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Policy {
    /// The paper's method.
    Bestshot,
    /// The sampling-based frontier next-best-view baseline.
    Frontier,
    /// The predetermined-orbit baseline.
    Orbit,
}

/// The orbit baseline: 12 photo positions at the distance where the
/// target's largest horizontal extent spans `beta` of the horizontal field
/// of view, plus half its smaller extent. A closed target (a building) gets
/// the whole circle; a target that faces one way (a facade against a wall,
/// whose outward normals do not cancel) gets the half circle in front of
/// it, as an operator would fly it.
fn orbit_for<const D: usize>(world: &World<D>) -> Strategy<D> {
    let (lo, hi) = world.target.bounds();
    let (ex, ey) = (hi[0] - lo[0], hi[1] - lo[1]);
    let half_fov = world.scenario.metric.beta * world.scenario.camera.fov_deg[0].to_radians() / 2.0;
    let radius = (ex.max(ey) / 2.0) / half_fov.tan() + ex.min(ey) / 2.0;
    let n = world.target.len() as f64;
    let facing = world.target.normals.iter().fold((0.0, 0.0), |(x, y), v| (x + v[0] / n, y + v[1] / n));
    let centre = world.target.centroid();
    if facing.0.hypot(facing.1) > 0.3 {
        let toward = facing.1.atan2(facing.0);
        let half = 80f64.to_radians();
        Strategy::orbit_arc(&centre, radius, 12, toward - half, toward + half)
    } else {
        Strategy::orbit(&centre, radius, 12)
    }
}

/// The scenario's `[mission]` section (defaults where absent), validated.
pub fn mission_params<const D: usize>(world: &World<D>) -> anyhow::Result<MissionParams> {
    let params: MissionParams = world.scenario.section(&world.path, "mission")?;
    params.validate().map_err(|e| anyhow::anyhow!("{}: {e}", world.path.display()))?;
    Ok(params)
}

/// Hybrid A* with the scenario's `[planner]` section (2D).
pub fn hybrid_astar_for(world: &World<2>) -> anyhow::Result<HybridAStarPlanner> {
    let params: HybridAStarParams = world.scenario.section(&world.path, "planner")?;
    params.validate().map_err(|e| anyhow::anyhow!("{}: {e}", world.path.display()))?;
    Ok(HybridAStarPlanner(params))
}

/// RRT* with the scenario's `[planner]` section (3D).
pub fn rrt_star_for(world: &World<3>) -> anyhow::Result<RrtStarPlanner> {
    let params: RrtStarParams = world.scenario.section(&world.path, "planner")?;
    params.validate().map_err(|e| anyhow::anyhow!("{}: {e}", world.path.display()))?;
    Ok(RrtStarPlanner(params))
}

/// A wire coordinate list as a vector (missing entries 0).
pub(crate) fn to_vector<const D: usize>(v: &[f64]) -> Vector<D> {
    Vector::<D>::from_fn(|a, _| v.get(a).copied().unwrap_or(0.0))
}

/// A vector as the wire's three coordinates (the third 0 in 2D).
pub(crate) fn to3<const D: usize>(v: &Vector<D>) -> [f64; 3] {
    std::array::from_fn(|a| if a < D { v[a] } else { 0.0 })
}

/// Moves the vehicle along `path` (its first point is the current
/// position) by at most `budget` metres; returns the distance travelled.
/// The heading follows the direction of travel, except that a segment
/// pointing backwards is driven in reverse (the vehicle keeps facing the
/// other way).
pub fn advance<const D: usize>(pose: &mut Vector<D>, heading: &mut f64, path: &[Vector<D>], mut budget: f64) -> f64 {
    let mut travelled = 0.0;
    let mut i = 1;
    while budget > 1e-9 && i < path.len() {
        let seg = path[i] - *pose;
        let len = seg.norm();
        if len <= budget {
            *pose = path[i];
            budget -= len;
            travelled += len;
            i += 1;
        } else {
            *pose += seg * (budget / len);
            travelled += budget;
            budget = 0.0;
        }
        if len > 1e-9 {
            let along = seg[1].atan2(seg[0]);
            *heading = if (along - *heading).cos() < 0.0 { along + std::f64::consts::PI } else { along };
        }
    }
    travelled
}

/// The agent `bestshot run` and `bestshot agent` fly: the scenario's
/// `[mission]` and `[planner]`, the fast scorer, the mission box (in 3D up
/// to 30 m above the ground), and the planner for `policy`.
pub fn build_agent<const D: usize>(
    world: &World<D>,
    planner: Box<dyn PathPlanner<D>>,
    policy: Policy,
    seed: u64,
) -> anyhow::Result<Agent<D>> {
    let scorer = world.scorer(Method::Fast)?;
    let mut lo = world.lo;
    let mut hi = world.hi;
    if D == 3 {
        lo[2] = world.lo[2] + 0.5;
        hi[2] = world.hi[2].min(world.lo[2] + 30.0);
    }
    let strategy = match policy {
        Policy::Bestshot => Strategy::Bestshot,
        Policy::Frontier => {
            let region = match orbit_for(world) {
                Strategy::Orbit { waypoints, .. } => (waypoints[0] - world.target.centroid()).norm() * 1.5,
                _ => unreachable!("orbit_for builds an orbit"),
            };
            Strategy::Frontier {
                view_radius: world.depth_sensor()?.range().min(15.0),
                centre: world.target.centroid(),
                region,
            }
        }
        Policy::Orbit => orbit_for(world),
    };
    Ok(Agent::new(mission_params(world)?, scorer, planner, world.scenario.world.map_resolution, lo, hi, seed)?
        .with_strategy(strategy))
}

/// Runs the mission and writes its outputs under `out`.
pub fn run<const D: usize>(
    world: &World<D>,
    planner: Box<dyn PathPlanner<D>>,
    policy: Policy,
    seed: u64,
    out: &Path,
) -> anyhow::Result<Report> {
    let started = Instant::now();
    let photos_dir = out.join("photos");
    std::fs::create_dir_all(&photos_dir).with_context(|| format!("cannot create {}", photos_dir.display()))?;
    let spec = &world.scenario.robot;
    let mut agent = build_agent(world, planner, policy, seed)?;
    let planner_name = match policy {
        Policy::Bestshot => "bestshot",
        Policy::Frontier => "frontier",
        Policy::Orbit => "orbit",
    };
    let sensor = world.depth_sensor()?;
    let mut rng = Rng::new(seed ^ 0x5eed);
    let mut pose = world.robot_start()?;
    let mut heading: f64 = 0.0;
    let mut trajectory = vec![pose];
    let (mut t, mut path_length, mut collisions) = (0.0, 0.0, 0usize);
    let mut covered = vec![false; world.target.len()];
    let mut photos: Vec<PhotoRecord> = Vec::new();
    let mut viewpoints: Vec<(Vector<D>, Vector<D>)> = Vec::new();
    let mut last_progress = 0.0;
    let mut travel: Option<Vector<D>> = None;
    let end_reason = loop {
        // The depth sensor faces the direction of travel while moving (so
        // the robot sees what is ahead of it), and the target otherwise.
        let look = agent.look_at();
        let forward = match travel {
            Some(d) => d,
            None => look - pose,
        };
        let beams = sensor.frame(world, &pose, &forward, &mut rng);
        agent.observe(&pose, &beams)?;
        let coverage = covered.iter().filter(|c| **c).count() as f64 / covered.len() as f64;
        if coverage >= spec.coverage_goal {
            break format!("target covered ({:.1} %)", 100.0 * coverage);
        }
        if t >= spec.max_time {
            break format!("time limit of {} s reached", spec.max_time);
        }
        if t - last_progress >= 30.0 {
            last_progress = t;
            info!("t = {t:.0} s: {} photos, coverage {:.1} %, path {path_length:.0} m", photos.len(), 100.0 * coverage);
        }
        match agent.decide(&pose, heading)? {
            Decision::Done(why) => break why,
            Decision::Capture { .. } if travel.is_some() => {
                // Arrived facing the direction of travel: turn to the target
                // first, so the depth frame the agent decides on shows what
                // the photo will (an obstacle beside the path may hide part
                // of the target), then let it confirm or drop the shot.
                travel = None;
                t += spec.tick;
            }
            Decision::Capture { look_at, predicted } => {
                let captured = world.captured_points(&pose, &look_at);
                let new_points = captured.iter().filter(|&&j| !covered[j]).count();
                for &j in &captured {
                    covered[j] = true;
                }
                let (score, _samples) = agent.capture(&pose, &look_at)?;
                let index = photos.len();
                let image = format!("photos/photo_{index:03}.png");
                let (w, h) = if D == 2 { (480, 270) } else { (480, 360) };
                let p = photo::render(world, &pose, &look_at, &world.scenario.camera.fov_deg, w, h);
                Canvas::from_rgb(p.width, p.height, p.rgb)?.save_png(&out.join(&image))?;
                info!(
                    "photo {index} at ({}): G {:.2} (gamma_d {:.3}, gamma_s {:.3}), predicted gain {:.1}, shows {} target points, {} new",
                    fmt(&pose),
                    score.g,
                    score.gamma_d,
                    score.gamma_s,
                    predicted.gain,
                    captured.len(),
                    new_points
                );
                photos.push(PhotoRecord {
                    index,
                    position: pose.iter().copied().collect(),
                    look_at: look_at.iter().copied().collect(),
                    time_s: t,
                    gamma_d: score.gamma_d,
                    gamma_s: score.gamma_s,
                    predicted_gain: predicted.gain,
                    captured_points: captured.len(),
                    new_points,
                    image,
                });
                viewpoints.push((pose, look_at));
                travel = None;
                t += spec.tick;
            }
            Decision::Move(path) => {
                let start = pose;
                path_length += advance(&mut pose, &mut heading, &path, spec.speed * spec.tick);
                t += spec.tick;
                travel = ((pose - start).norm() > 1e-6).then(|| pose - start);
                trajectory.push(pose);
                if world.truth.state(&pose) == CellState::Occupied || world.inside_target(&pose) {
                    collisions += 1;
                    tracing::warn!("collision at ({}), t = {t:.1} s", fmt(&pose));
                }
            }
        }
    };
    let coverage = covered.iter().filter(|c| **c).count() as f64 / covered.len() as f64;
    info!("mission ended: {end_reason}; {} photos, coverage {:.1} %", photos.len(), 100.0 * coverage);
    render_map(world, agent.map(), &[Track { trajectory, viewpoints }], &covered, &out.join("map.png"))?;
    let report = Report {
        scenario: world.scenario.name.clone(),
        planner: planner_name.to_string(),
        seed,
        coverage,
        target_points: world.target.len(),
        photos,
        path_length_m: path_length,
        mission_time_s: t,
        collisions,
        end_reason,
        replans: agent.replans(),
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(out.join("report.json"), json).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(report)
}

fn fmt<const D: usize>(p: &Vector<D>) -> String {
    p.iter().map(|v| format!("{v:.1}")).collect::<Vec<_>>().join(", ")
}

/// The map as the robot knew it at the end (top view; in 3D the highest
/// belief in each column), the true obstacles outlined, the target (green
/// where captured, red where not), the trajectory and the photo viewpoints.
/// One robot's track on `map.png`.
#[derive(Debug, Clone)]
pub struct Track<const D: usize> {
    /// Positions, in order.
    pub trajectory: Vec<Vector<D>>,
    /// Photo viewpoints and where they looked.
    pub viewpoints: Vec<(Vector<D>, Vector<D>)>,
}

/// Colours of robots' tracks on `map.png`, by robot index.
pub const TRACK_COLOURS: [[u8; 3]; 6] =
    [[30, 90, 220], [200, 40, 160], [20, 150, 150], [230, 120, 0], [110, 60, 200], [120, 120, 20]];

/// Draws `map.png`: the robots' map (`map`), the true obstacles, the target
/// (green where `covered`), and each robot's track and photos in its colour.
pub fn render_map<const D: usize>(
    world: &World<D>,
    map: &bestshot_core::bayes::BayesMap<D>,
    tracks: &[Track<D>],
    covered: &[bool],
    path: &Path,
) -> anyhow::Result<()> {
    let res = world.truth.resolution_value();
    let (nx, ny) =
        (((world.hi[0] - world.lo[0]) / res).ceil() as usize, ((world.hi[1] - world.lo[1]) / res).ceil() as usize);
    let scale = ((800 / nx.max(ny)).max(1)) as i64;
    let (margin, top) = (30i64, 40i64);
    let mut c = Canvas::new(
        nx * scale as usize + 2 * margin as usize,
        ny * scale as usize + (top + margin) as usize,
        colors::WHITE,
    );
    let to_px = |x: f64, y: f64| -> (f64, f64) {
        (margin as f64 + (x - world.lo[0]) / res * scale as f64, (top as f64) + (world.hi[1] - y) / res * scale as f64)
    };
    let z_levels: Vec<f64> = if D == 3 {
        let n = ((world.hi[2].min(world.lo[2] + 30.0) - world.lo[2]) / res).ceil() as usize;
        (0..n).map(|k| world.lo[2] + (k as f64 + 0.5) * res).collect()
    } else {
        vec![0.0]
    };
    for iy in 0..ny {
        for ix in 0..nx {
            let mut state = CellState::Unknown;
            for &z in &z_levels {
                let mut p = world.lo;
                p[0] += (ix as f64 + 0.5) * res;
                p[1] += (iy as f64 + 0.5) * res;
                if D == 3 {
                    p[2] = z;
                }
                match map.state(&p) {
                    CellState::Occupied => {
                        if D == 2 || z > world.lo[2] + res {
                            state = CellState::Occupied;
                            break;
                        }
                    }
                    CellState::Free => state = CellState::Free,
                    CellState::Unknown => {}
                }
            }
            let col = match state {
                CellState::Occupied => [40, 40, 40],
                CellState::Free => [235, 235, 235],
                CellState::Unknown => [175, 175, 185],
            };
            let (x0, y0) = to_px(world.lo[0] + ix as f64 * res, world.lo[1] + (iy + 1) as f64 * res);
            c.fill_rect(x0 as i64, y0 as i64, x0 as i64 + scale, y0 as i64 + scale, col);
        }
    }
    // True obstacles: an orange outline of each occupied ground-truth cell.
    for o in world.truth.occupied_centers() {
        let (x, y) = to_px(o[0], o[1]);
        c.disc(x, y, (scale as f64 * 0.25).max(0.6), [255, 140, 0]);
    }
    for (p, done) in world.target.points.iter().zip(covered) {
        let (x, y) = to_px(p[0], p[1]);
        c.disc(x, y, 1.5, if *done { [20, 160, 60] } else { colors::TARGET });
    }
    let mut photos = 0;
    for (r, track) in tracks.iter().enumerate() {
        let colour = TRACK_COLOURS[r % TRACK_COLOURS.len()];
        for w in track.trajectory.windows(2) {
            let (a, b) = (to_px(w[0][0], w[0][1]), to_px(w[1][0], w[1][1]));
            c.line(a.0, a.1, b.0, b.1, 2, colour);
        }
        for (p, look) in &track.viewpoints {
            photos += 1;
            let (x, y) = to_px(p[0], p[1]);
            let (lx, ly) = to_px(look[0], look[1]);
            let (dx, dy) = (lx - x, ly - y);
            let n = (dx * dx + dy * dy).sqrt().max(1e-9);
            let marker = if tracks.len() == 1 { colors::MARKER } else { colour };
            c.line(x, y, x + dx / n * 25.0, y + dy / n * 25.0, 2, marker);
            c.marker(x, y, 6.0, marker);
            c.text(x as i64 + 8, y as i64 + 6, &format!("{photos}"), 2, colors::BLACK);
        }
    }
    let captured = covered.iter().filter(|c| **c).count();
    c.text(
        margin,
        12,
        &format!(
            "{}: {} photos, coverage {:.1}%",
            world.scenario.name,
            photos,
            100.0 * captured as f64 / covered.len() as f64
        ),
        2,
        colors::BLACK,
    );
    c.save_png(path)
}
