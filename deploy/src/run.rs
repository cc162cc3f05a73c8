//! `bestshot run`: one robot's whole mission in simulation. The simulated
//! world plays the vehicle and the sensors; the agent sees only its pose
//! and depth frames. Writes `report.json`, `photos/*.png` and `map.png`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use bestshot_agent::planning::Decision;
use bestshot_agent::strategy::{BuildAgent, Strategy};
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::rng::Rng;
use bestshot_mission::Mission;
use bestshot_sim::vehicle::{report_photo, Judge, SimVehicle};
use bestshot_sim::World;
use serde::Serialize;
use tracing::info;

use crate::viz::{colors, Canvas};

/// One photo of `bestshot run`'s report.
#[derive(Debug, Clone, Serialize)]
pub struct ReportPhoto {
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
    /// The photographing strategy (bestshot, orbit, frontier).
    pub strategy: String,
    /// Random seed.
    pub seed: u64,
    /// Fraction of target points captured by some photo (ground truth).
    pub coverage: f64,
    /// Target points in the scenario.
    pub target_points: usize,
    /// Every photo, in order.
    pub photos: Vec<ReportPhoto>,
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

/// Runs the mission and writes its outputs under `out`.
pub fn run<const D: usize>(world: &World<D>, strategy: Strategy, seed: u64, out: &Path) -> anyhow::Result<Report>
where
    Mission<D>: BuildAgent<D>,
{
    let started = Instant::now();
    let photos_dir = out.join("photos");
    std::fs::create_dir_all(&photos_dir).with_context(|| format!("cannot create {}", photos_dir.display()))?;
    let spec = &world.scenario.truth.robot;
    let mut agent = world.mission.build_agent(strategy, seed)?;
    let sensor = world.depth_sensor()?;
    let mut rng = Rng::new(seed ^ 0x5eed);
    let mut vehicle = SimVehicle::new(world.robot_start()?);
    let mut judge = Judge::new(world.mission.target.len());
    let mut t = 0.0;
    let mut photos: Vec<ReportPhoto> = Vec::new();
    let mut last_progress = 0.0;
    let end_reason = loop {
        let pose = vehicle.pose;
        let beams = sensor.frame(world, &pose, &vehicle.sensor_forward(&agent.look_at()), &mut rng);
        agent.observe(&pose, &beams)?;
        let coverage = judge.coverage();
        if coverage >= spec.coverage_goal {
            break format!("target covered ({:.1} %)", 100.0 * coverage);
        }
        if t >= spec.max_time {
            break format!("time limit of {} s reached", spec.max_time);
        }
        if t - last_progress >= 30.0 {
            last_progress = t;
            info!(
                "t = {t:.0} s: {} photos, coverage {:.1} %, path {:.0} m",
                photos.len(),
                100.0 * coverage,
                vehicle.path_length
            );
        }
        match agent.decide(&pose, vehicle.heading)? {
            Decision::Done(why) => break why,
            Decision::Capture { .. } if vehicle.travel.is_some() => {
                // Arrived facing the direction of travel: turn to the target
                // first, so the depth frame the agent decides on shows what
                // the photo will (an obstacle beside the path may hide part
                // of the target), then let it confirm or drop the shot.
                vehicle.stop();
                t += spec.tick;
            }
            Decision::Capture { look_at, predicted } => {
                let shot = judge.photograph(world, 0, &mut vehicle, &look_at);
                let (score, _samples) = agent.capture(&pose, &look_at)?;
                let index = photos.len();
                let image = format!("photos/photo_{index:03}.png");
                let p = report_photo(world, &pose, &look_at);
                Canvas::from_rgb(p.width, p.height, p.rgb)?.save_png(&out.join(&image))?;
                info!(
                    "photo {index} at ({}): G {:.2} (gamma_d {:.3}, gamma_s {:.3}), predicted gain {:.1}, shows {} target points, {} new",
                    fmt(&pose),
                    score.g,
                    score.gamma_d,
                    score.gamma_s,
                    predicted.gain,
                    shot.captured.len(),
                    shot.new_points
                );
                photos.push(ReportPhoto {
                    index,
                    position: pose.iter().copied().collect(),
                    look_at: look_at.iter().copied().collect(),
                    time_s: t,
                    gamma_d: score.gamma_d,
                    gamma_s: score.gamma_s,
                    predicted_gain: predicted.gain,
                    captured_points: shot.captured.len(),
                    new_points: shot.new_points,
                    image,
                });
                t += spec.tick;
            }
            Decision::Move(path) => {
                let collided = vehicle.drive(world, &path, spec.speed * spec.tick);
                t += spec.tick;
                if collided {
                    tracing::warn!("collision at ({}), t = {t:.1} s", fmt(&vehicle.pose));
                }
            }
        }
    };
    let coverage = judge.coverage();
    info!("mission ended: {end_reason}; {} photos, coverage {:.1} %", photos.len(), 100.0 * coverage);
    let track = Track { trajectory: vehicle.trajectory.clone(), viewpoints: vehicle.viewpoints.clone() };
    render_map(world, agent.map(), &[track], &judge.covered(), &out.join("map.png"))?;
    let report = Report {
        scenario: world.scenario.name.clone(),
        strategy: strategy.to_string(),
        seed,
        coverage,
        target_points: world.mission.target.len(),
        photos,
        path_length_m: vehicle.path_length,
        mission_time_s: t,
        collisions: vehicle.collisions,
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
    let (nx, ny) = (
        ((world.mission.hi[0] - world.mission.lo[0]) / res).ceil() as usize,
        ((world.mission.hi[1] - world.mission.lo[1]) / res).ceil() as usize,
    );
    let scale = ((800 / nx.max(ny)).max(1)) as i64;
    let (margin, top) = (30i64, 40i64);
    let mut c = Canvas::new(
        nx * scale as usize + 2 * margin as usize,
        ny * scale as usize + (top + margin) as usize,
        colors::WHITE,
    );
    let to_px = |x: f64, y: f64| -> (f64, f64) {
        (
            margin as f64 + (x - world.mission.lo[0]) / res * scale as f64,
            (top as f64) + (world.mission.hi[1] - y) / res * scale as f64,
        )
    };
    let z_levels: Vec<f64> = if D == 3 {
        let n = ((world.mission.hi[2].min(world.mission.lo[2] + 30.0) - world.mission.lo[2]) / res).ceil() as usize;
        (0..n).map(|k| world.mission.lo[2] + (k as f64 + 0.5) * res).collect()
    } else {
        vec![0.0]
    };
    for iy in 0..ny {
        for ix in 0..nx {
            let mut state = CellState::Unknown;
            for &z in &z_levels {
                let mut p = world.mission.lo;
                p[0] += (ix as f64 + 0.5) * res;
                p[1] += (iy as f64 + 0.5) * res;
                if D == 3 {
                    p[2] = z;
                }
                match map.state(&p) {
                    CellState::Occupied => {
                        if D == 2 || z > world.mission.lo[2] + res {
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
            let (x0, y0) = to_px(world.mission.lo[0] + ix as f64 * res, world.mission.lo[1] + (iy + 1) as f64 * res);
            c.fill_rect(x0 as i64, y0 as i64, x0 as i64 + scale, y0 as i64 + scale, col);
        }
    }
    // True obstacles: an orange outline of each occupied ground-truth cell.
    for o in world.truth.occupied_centers() {
        let (x, y) = to_px(o[0], o[1]);
        c.disc(x, y, (scale as f64 * 0.25).max(0.6), [255, 140, 0]);
    }
    for (p, done) in world.mission.target.points.iter().zip(covered) {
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
