//! What stops the thin faces of `paper-3d-all-faces` from being
//! photographed: the camera's fixed look-at, the metric, or the belief?
//!
//! With the two 10 x 10 m faces captured (every point on them observed, as
//! after bestshot's first photos), every free viewpoint on a 2 m grid is
//! scored with its best orientation on a 7 x 7 grid of offsets, with the
//! paper's plain RBF kernel and with the normal gate (`gp.normal_gate`),
//! the camera fixed on the look-at point and free to turn. Prints what the
//! belief holds captured, the best view of each, and the threshold a photo
//! must reach (`G >= 2 %` of the target points). With a mission's
//! `report.json` as argument, its photos are replayed (as an agent records
//! them) instead of the two faces.
//!
//! Run: `cargo run --release -p bestshot --example aim_study [-- REPORT.json]`.

use bestshot_core::aim::AimParams;
use bestshot_core::gp::{GpParams, Sample};
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::scorer::{Method, Score, Scorer};
use bestshot_sim::AnyWorld;
use nalgebra::Vector3;
use rayon::prelude::*;

fn main() -> anyhow::Result<()> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper-3d-all-faces.toml");
    let AnyWorld::D3(world) = AnyWorld::load(&path)? else { anyhow::bail!("paper-3d-all-faces is 3D") };
    let mission = &world.mission;
    let threshold = mission.spec.mission.min_score_fraction * mission.target.len() as f64;
    let keep_out = mission.spec.mission.collision.margin + 0.5;
    let mut positions = Vec::new();
    for i in 0..14 {
        for j in 0..14 {
            for k in 0..10 {
                let p = Vector3::new(1.5 + 2.0 * i as f64, 1.5 + 2.0 * j as f64, 1.0 + 2.0 * k as f64);
                let near = mission.target.points.iter().any(|t| (t - p).norm() < keep_out);
                if !near && world.truth.state(&p) != CellState::Occupied && !world.inside_target(&p) {
                    positions.push(p);
                }
            }
        }
    }
    // `aim_study REPORT.json`: replay that mission's photos instead.
    let replay: Option<Vec<(Vector<3>, Vector<3>)>> = match std::env::args().nth(1) {
        None => None,
        Some(file) => {
            let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(file)?)?;
            let v = |x: &serde_json::Value| {
                Vector3::new(x[0].as_f64().unwrap(), x[1].as_f64().unwrap(), x[2].as_f64().unwrap())
            };
            Some(r["photos"].as_array().unwrap().iter().map(|p| (v(&p["position"]), v(&p["look_at"]))).collect())
        }
    };
    println!("{} free viewpoints; a photo needs G >= {threshold:.2}", positions.len());
    println!("| GP normal gate | orientation | belief after the faces | best G | gamma_d | gamma_s | gain | at | looking along |");
    println!("|---|---|---|---|---|---|---|---|---|");
    let turn = AimParams::searched();
    let configs = [(None, AimParams::fixed()), (None, turn), (Some(0.5), AimParams::fixed()), (Some(0.5), turn)];
    for (gate, aim) in configs {
        let metric = mission.spec.metric.clone();
        let gp = GpParams { normal_gate: gate, ..mission.spec.gp.params };
        let mut scorer = Scorer::new(mission.target.clone(), &mission.spec.camera, metric, gp, Method::Fast)?;
        scorer.set_obstacles(&world.truth);
        // The two big faces captured: every target point on them observed
        // (what bestshot's first photos achieve, 99 % of paper-3d).
        let t = &mission.target;
        match &replay {
            None => {
                let faces: Vec<Sample<3>> = (0..t.len())
                    .filter(|&i| t.normals[i].y.abs() > 0.9)
                    .map(|i| Sample { x: t.points[i], y: 1.0, site: Some(i as u32) })
                    .collect();
                scorer.capture(&faces)?;
            }
            Some(photos) => {
                for (from, at) in photos {
                    let mut samples = scorer.view(from, at)?.samples;
                    samples.extend(scorer.dense_view(from, at, 4)?.samples.into_iter().filter(|s| s.y > 0.0));
                    scorer.capture(&samples)?;
                }
            }
        }
        let mu = scorer.coverage().prior_mean();
        for (name, n) in [("+-y", Vector3::y()), ("-x", -Vector3::x()), ("+x", Vector3::x()), ("+z", Vector3::z())] {
            let idx: Vec<usize> = (0..t.len())
                .filter(|&i| t.normals[i].dot(&n.abs()).abs() > 0.9 && (name == "+-y" || t.normals[i].dot(&n) > 0.9))
                .collect();
            let c = idx.iter().filter(|&&i| mu[i] >= 0.5).count();
            eprintln!("face {name}: {c} of {} believed captured", idx.len());
        }
        let mu = scorer.coverage().prior_mean();
        let covered = mu.iter().filter(|&&m| m >= 0.5).count() as f64 / mu.len() as f64;
        let look_at = scorer.default_look_at();
        let best = positions
            .par_iter()
            .map(|p| aim.best_on_grid(&scorer, p, &look_at, 7).map(|(at, s)| (*p, at, s)))
            .collect::<Result<Vec<(Vector<3>, Vector<3>, Score)>, _>>()?
            .into_iter()
            .max_by(|a, b| a.2.g.total_cmp(&b.2.g))
            .expect("viewpoints");
        let (p, at, s) = best;
        let dir = at - p;
        let orientation = if aim.yaw_deg > 0.0 {
            format!("yaw +-{}, pitch +-{}", aim.yaw_deg, aim.pitch_deg)
        } else {
            "look-at (the paper)".into()
        };
        println!(
            "| {gate:?} | {orientation} | {covered:.3} | {:.2} | {:.3} | {:.4} | {:.1} | ({:.1}, {:.1}, {:.1}) | ({:.2}, {:.2}, {:.2}) |",
            s.g, s.gamma_d, s.gamma_s, s.gain, p.x, p.y, p.z, dir.x, dir.y, dir.z
        );
    }
    Ok(())
}
