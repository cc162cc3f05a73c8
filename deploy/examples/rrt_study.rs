//! RRT* against the shortest path on paper-3d: for each start/goal pair,
//! the lattice optimum (Lazy Theta*, 0.25 m, shortcut) once, then RRT* over
//! 10 seeds in each configuration; prints the mean and worst
//! length / optimum and the mean planning time.
//!
//! Run: `cargo run --release -p bestshot --example rrt_study`.

use std::time::Duration;

use bestshot::plan::{run3, run3_with, Request};
use bestshot_core::plan::RrtStarParams;
use bestshot_sim::AnyWorld;

fn main() -> anyhow::Result<()> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/paper-3d.toml");
    let AnyWorld::D3(world) = AnyWorld::load(&path)? else { anyhow::bail!("paper-3d is 3D") };
    // Around the obstacle, around or over the target, and diagonals.
    let pairs = [
        ("13,8,3", "13,17.5,3"),
        ("15,12,5", "15,27,5"),
        ("8,24,3", "22,16,3"),
        ("25,10,12", "12,17,1"),
        ("15,16.5,2", "15,24,9"),
    ];
    let mission = world.mission.rrt_star()?;
    // The parameters before informed sampling and gamma 40.
    let before = RrtStarParams { informed: false, rewire_gamma: 12.0, iterations: 3000, ..mission };
    // `None` budget: the iterations; `Some(ZERO)`: the lattice search's time.
    let configs: Vec<(String, RrtStarParams, Option<Duration>)> = vec![
        ("uniform, gamma 12, 3000 iterations".into(), before, None),
        ("informed, gamma 12, 3000 iterations".into(), RrtStarParams { informed: true, ..before }, None),
        ("uniform, gamma 40, 1500 iterations".into(), RrtStarParams { informed: false, ..mission }, None),
        ("informed, gamma 40, 1000 iterations".into(), RrtStarParams { iterations: 1000, ..mission }, None),
        (
            format!("the mission's: informed, gamma {}, {} iterations", mission.rewire_gamma, mission.iterations),
            mission,
            None,
        ),
        ("informed, gamma 40, 3000 iterations".into(), RrtStarParams { iterations: 3000, ..mission }, None),
        ("the mission's, for the lattice search's time".into(), mission, Some(Duration::ZERO)),
    ];
    let mut optimum = Vec::new();
    for (from, to) in pairs {
        let req = Request {
            from: from.into(),
            to: to.into(),
            heading_deg: None,
            time_budget: None,
            seed: 1,
            optimum_step: Some(0.25),
            csv: None,
            png: None,
        };
        let o = run3(&world, &req)?;
        let best = o.optimum.expect("asked for");
        println!("{from} -> {to}: optimum {:.3} m ({:.2} s)", best.length_m, best.time_s);
        optimum.push((best.length_m, best.time_s));
    }
    println!("| configuration | mean length / optimum | worst (per pair) | mean planning time |");
    println!("|---|---|---|---|");
    for (name, params, budget) in &configs {
        let (mut sum, mut worst, mut time, mut n) = (0.0, 0.0f64, 0.0, 0.0);
        let mut per_pair = Vec::new();
        for ((from, to), &(best, best_time)) in pairs.iter().zip(&optimum) {
            let mut pair_worst = 0.0f64;
            for seed in 1..=10 {
                let req = Request {
                    from: (*from).into(),
                    to: (*to).into(),
                    heading_deg: None,
                    time_budget: budget
                        .map(|b| if b.is_zero() { Duration::from_secs_f64(best_time.max(0.01)) } else { b }),
                    seed,
                    optimum_step: None,
                    csv: None,
                    png: None,
                };
                let o = run3_with(&world, &req, params)?;
                let r = o.path.length_m / best;
                pair_worst = pair_worst.max(r);
                sum += r;
                worst = worst.max(r);
                time += o.path.time_s;
                n += 1.0;
            }
            per_pair.push(format!("{pair_worst:.3}"));
        }
        println!("| {name} | {:.4} | {:.4} ({}) | {:.1} ms |", sum / n, worst, per_pair.join(" "), 1e3 * time / n);
    }
    Ok(())
}
