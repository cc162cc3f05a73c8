//! The wall time of one fresh PSO solve on a 2D scenario, as `bestshot
//! pso-study` runs it (true obstacles known, nothing captured, the camera on
//! the look-at point): the solve budget that study's search quality is
//! judged at. Built against older trees too, to compare budgets on one
//! machine (docs/results.md, "PSO against the global optimum").
//!
//! ```sh
//! RAYON_NUM_THREADS=1 cargo run --release -p bestshot-sim --example solve_time -- \
//!     deploy/scenarios/paper-2d.toml 30 20 5
//! ```
//!
//! Arguments: scenario, iterations, seeds (1..=N), repetitions. Prints the
//! median over repetitions of the mean time per solve, and the mean `G`.

use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::pso::Swarm;
use bestshot_core::scorer::Method;
use bestshot_sim::AnyWorld;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: solve_time SCENARIO ITERATIONS SEEDS REPETITIONS";
    let [scenario, iterations, seeds, reps] = args.as_slice() else {
        return Err(usage.into());
    };
    let (iterations, seeds, reps): (usize, u64, usize) = (iterations.parse()?, seeds.parse()?, reps.parse()?);
    if seeds == 0 || reps == 0 {
        return Err(usage.into());
    }
    let AnyWorld::D2(world) = AnyWorld::load(std::path::Path::new(scenario))? else {
        return Err(format!("{scenario}: a 2D scenario is needed").into());
    };
    let mut pso = world.mission.spec.mission.pso;
    pso.iterations = iterations;
    let mut scorer = world.scorer(Method::Fast)?;
    scorer.set_obstacles(&world.truth);
    let look = scorer.default_look_at();
    let feasible = |p: &Vector<2>| world.truth.state(p) != CellState::Occupied && !world.inside_target(p);
    let score = |p: &Vector<2>| scorer.score(p, &look).map(|s| s.g).unwrap_or(0.0);
    let mut per_solve = Vec::new();
    let mut g_sum = 0.0;
    for _ in 0..reps {
        let start = std::time::Instant::now();
        g_sum = 0.0;
        for seed in 1..=seeds {
            let mut swarm = Swarm::new(pso, world.mission.lo, world.mission.hi, seed, &feasible, &score)?;
            swarm.solve(&feasible, &score);
            g_sum += swarm.best().1;
        }
        per_solve.push(start.elapsed().as_secs_f64() * 1e3 / seeds as f64);
    }
    per_solve.sort_by(f64::total_cmp);
    println!(
        "{scenario}: {iterations} iterations, {} particles: {:.3} ms per solve (median of {reps}; all {:?}), mean G {:.4}",
        pso.particles,
        per_solve[reps / 2],
        per_solve.iter().map(|t| (t * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
        g_sum / seeds as f64
    );
    Ok(())
}
