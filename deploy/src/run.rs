//! `bestshot run`: one robot's whole mission in simulation. The simulated
//! world plays the vehicle and the sensors; the agent sees only its pose
//! and depth frames. Writes `report.json`, `photos/*.png` and `map.png`.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use bestshot_agent::planning::Decision;
use bestshot_agent::strategy::{BuildAgent, Strategy};
use bestshot_core::math::Vector;
use bestshot_core::rng::Rng;
use bestshot_mission::Mission;
use bestshot_sim::vehicle::{report_photo, Judge, SimVehicle};
use bestshot_sim::World;
use serde::Serialize;
use tracing::info;

use crate::map::{render_map, Track};
use crate::viz::Canvas;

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
    /// Target points no photo shows (ground truth), in the target's order:
    /// what is left to photograph.
    pub missed_points: Vec<Vec<f64>>,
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
        if let Some(why) = spec.end_reason(coverage, t) {
            break why;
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
        missed_points: missed_points(&world.mission.target.points, &judge.covered()),
        wall_time_s: started.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&report)?;
    std::fs::write(out.join("report.json"), json).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(report)
}

/// The target points `covered` marks as not shown, as coordinates.
pub fn missed_points<const D: usize>(points: &[Vector<D>], covered: &[bool]) -> Vec<Vec<f64>> {
    points.iter().zip(covered).filter(|(_, &c)| !c).map(|(p, _)| p.iter().copied().collect()).collect()
}

fn fmt<const D: usize>(p: &Vector<D>) -> String {
    p.iter().map(|v| format!("{v:.1}")).collect::<Vec<_>>().join(", ")
}
