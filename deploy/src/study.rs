//! `bestshot pso-study`: how close the particle swarm lands to the global
//! optimum of `G` (the paper's Sec. V measurement, 0.8538 +- 0.6816 m over
//! its runs).
//!
//! The optimum is found by brute force: every viewpoint of a grid of step
//! `step` is scored (nothing captured yet, true obstacles known, the camera
//! looking at the target's centroid), exactly as `bestshot heatmap` does.
//! Each seed then runs one fresh PSO solve (the scenario's `[mission.pso]`
//! parameters, the solve's inertia `solve_w` included; the paper's 20
//! particles and 30 iterations by default, or `--iterations`) over the same
//! function and the same feasible set.
//!
//! A landscape can have several optima of practically equal height: the
//! four-sided paper 2D building has one at each corner, within 0.001 % of
//! one another. A swarm that lands on another corner than the argmax has
//! not failed, so two distances are reported per seed: to the global
//! argmax (the paper's definition, read literally), and to the nearest
//! *equivalent optimum*. Equivalent optima are found as grid local maxima
//! (8-neighbourhood) whose `G` is at least `equivalent` times the grid's
//! best, merged into one per basin (maxima within 5 m of a better one lie
//! on its plateau), and each polished by three rounds of a 9 x 9 local grid
//! of a quarter of the previous spacing, so that the optimum is not an
//! artefact of the grid step. `G` is rugged at the scale of the ray
//! spacing, so a swarm can end higher than any grid point: every swarm
//! result is polished the same way and, where it beats its basin's best,
//! becomes that basin's optimum. "The optimum" is thus the best point
//! known to the study, and `G` ratios are against it.
//!
//! That optimum moves with the sample: with more seeds some swarm finds a
//! higher bump of the rugged `G`, and every seed's distance is then measured
//! to it (docs/results.md, session 16: the same swarm 0.32 m from it over
//! seeds 1-20, 0.60 m over seeds 1-60). So the study also reports against a
//! *fixed reference*, which depends on the scenario and the grid settings
//! only: for each basin (the merged grid maxima, before any swarm runs), the
//! best point of a grid of step `reference_step` over the square of
//! half-width `BASIN_M / 2` around the basin's grid maximum. The reference
//! optima are those within `equivalent` of the best of them; distances and
//! `G` ratios against them are reported beside the others.
//!
//! Standard deviations are population ones (divide by n).

use bestshot_core::aim::AimParams;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::pso::{PsoParams, Swarm};
use bestshot_core::scorer::Method;
use bestshot_core::stats::mean_std;
use bestshot_sim::World;
use rayon::prelude::*;
use serde::Serialize;

use crate::heatmap::{self, HeatmapOptions};

/// Grid maxima within this distance of a better one are one basin, m.
const BASIN_M: f64 = 5.0;

/// One seed's result.
#[derive(Debug, Clone, Serialize)]
pub struct SeedResult {
    /// PSO seed.
    pub seed: u64,
    /// Where the swarm's global best ended.
    pub position: Vec<f64>,
    /// Its `G`.
    pub g: f64,
    /// `G(pso) / G(grid argmax)`.
    pub g_ratio: f64,
    /// Distance to the grid's argmax, m.
    pub distance_to_argmax_m: f64,
    /// Distance to the nearest equivalent optimum, m.
    pub distance_to_nearest_optimum_m: f64,
    /// Distance to the nearest fixed reference optimum, m.
    pub distance_to_reference_m: f64,
    /// `G(pso) / G(best fixed reference optimum)`.
    pub g_ratio_reference: f64,
}

/// `study.json`.
#[derive(Debug, Clone, Serialize)]
pub struct StudyReport {
    /// Scenario name.
    pub scenario: String,
    /// Grid step of the brute-force search, m.
    pub grid_step_m: f64,
    /// PSO parameters used.
    pub particles: usize,
    /// PSO iterations.
    pub iterations: usize,
    /// The inertia of the solve (`[mission.pso] solve_w`).
    pub solve_w: f64,
    /// The grid's argmax.
    pub optimum: Vec<f64>,
    /// `G` there.
    pub optimum_g: f64,
    /// Threshold (fraction of `optimum_g`) for an equivalent optimum.
    pub equivalent: f64,
    /// The equivalent optima: position and `G`.
    pub equivalent_optima: Vec<(Vec<f64>, f64)>,
    /// Per seed.
    pub seeds: Vec<SeedResult>,
    /// Mean and standard deviation of `distance_to_argmax_m`.
    pub distance_to_argmax_m: (f64, f64),
    /// Mean and standard deviation of `distance_to_nearest_optimum_m`.
    pub distance_to_nearest_optimum_m: (f64, f64),
    /// Mean and standard deviation of `g_ratio`.
    pub g_ratio: (f64, f64),
    /// Step of the fixed reference's grids, m.
    pub reference_step_m: f64,
    /// The fixed reference optima (within `equivalent` of the best): position and `G`.
    pub reference_optima: Vec<(Vec<f64>, f64)>,
    /// Viewpoints scored for the fixed reference.
    pub reference_evaluations: usize,
    /// Mean and standard deviation of `distance_to_reference_m`.
    pub distance_to_reference_m: (f64, f64),
    /// Mean and standard deviation of `g_ratio_reference`.
    pub g_ratio_reference: (f64, f64),
    /// Mean PSO evaluations per solve.
    pub evaluations: f64,
}

/// The grids of the study.
#[derive(Debug, Clone, Copy)]
pub struct StudyGrids {
    /// Step of the brute-force grid over the mission box, m.
    pub step: f64,
    /// Step of the fixed reference's grid around each basin, m.
    pub reference_step: f64,
    /// A grid local maximum with `G` at least this fraction of the best is
    /// an equivalent optimum.
    pub equivalent: f64,
}

/// Runs the study on a 2D world.
pub fn run(
    world: &World<2>,
    pso: PsoParams,
    seeds: std::ops::Range<u64>,
    grids: StudyGrids,
    progress: &dyn Fn(usize, usize),
) -> anyhow::Result<StudyReport> {
    let StudyGrids { step, reference_step, equivalent } = grids;
    anyhow::ensure!(step.is_finite() && step > 0.0, "--step: {step} is not positive");
    anyhow::ensure!(
        reference_step.is_finite() && reference_step >= 0.01 && reference_step <= step,
        "--reference-step: {reference_step} is not in [0.01, --step = {step}] m"
    );
    anyhow::ensure!((0.0..=1.0).contains(&equivalent), "--equivalent: {equivalent} is not in [0, 1]");
    anyhow::ensure!(!seeds.is_empty(), "--seeds: need at least one seed");
    let mut scorer = world.scorer(Method::Fast)?;
    scorer.set_obstacles(&world.truth);
    // The study searches positions for the paper's camera (fixed on the look-at point).
    let options = HeatmapOptions { step, slice_axis: 2, slice_at: 0.0, aim_steps: 1 };
    let grid = heatmap::compute(world, &scorer, &AimParams::fixed(), options, progress)?;
    let (best_idx, best) = grid.best().ok_or_else(|| anyhow::anyhow!("no feasible viewpoint on the grid"))?;
    let optimum = grid.positions[best_idx];
    let [nu, nv] = grid.n;
    let g_at = |iu: isize, iv: isize| -> Option<f64> {
        if iu < 0 || iv < 0 || iu as usize >= nu || iv as usize >= nv {
            return None;
        }
        grid.scores[iv as usize * nu + iu as usize].map(|s| s.g)
    };
    let mut optima: Vec<(Vector<2>, f64)> = Vec::new();
    for iv in 0..nv as isize {
        for iu in 0..nu as isize {
            let Some(g) = g_at(iu, iv) else { continue };
            if g < equivalent * best.g {
                continue;
            }
            let is_max = (-1..=1)
                .flat_map(|du| (-1..=1).map(move |dv| (du, dv)))
                .filter(|&d| d != (0, 0))
                .all(|(du, dv)| g_at(iu + du, iv + dv).is_none_or(|n| n <= g));
            if is_max {
                optima.push((grid.positions[iv as usize * nu + iu as usize], g));
            }
        }
    }
    let look = grid.look_at;
    let feasible = |p: &Vector<2>| world.truth.state(p) != CellState::Occupied && !world.inside_target(p);
    let score = |p: &Vector<2>| scorer.score(p, &look).map(|s| s.g).unwrap_or(0.0);
    // One optimum per basin: grid maxima closer than BASIN_M to a better one
    // belong to its plateau. Each is then polished on finer local grids, so
    // that "the optimum" is not an artefact of the grid step.
    optima.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut basins: Vec<(Vector<2>, f64)> = Vec::new();
    for (p, g) in optima {
        if basins.iter().all(|(q, _)| (q - p).norm() > BASIN_M) {
            basins.push((p, g));
        }
    }
    // The fixed reference: each basin's best point on a fine grid around its
    // grid maximum, before any swarm has run.
    let half = (0.5 * BASIN_M / reference_step).round() as i64;
    let mut reference: Vec<(Vector<2>, f64)> = Vec::new();
    let mut reference_evaluations = 0;
    for &(centre, g) in &basins {
        let points: Vec<Vector<2>> = (-half..=half)
            .flat_map(|i| (-half..=half).map(move |j| (i, j)))
            .map(|(i, j)| centre + Vector::<2>::new(i as f64, j as f64) * reference_step)
            .filter(|q| feasible(q))
            .collect();
        reference_evaluations += points.len();
        let best = points
            .par_iter()
            .map(|q| (*q, score(q)))
            .reduce(|| (centre, g), |a, b| if b.1 > a.1 || (b.1 == a.1 && point_lt(&b.0, &a.0)) { b } else { a });
        reference.push(best);
    }
    reference.sort_by(|a, b| b.1.total_cmp(&a.1));
    let reference_g = reference.first().map_or(best.g, |r| r.1);
    reference.retain(|r| r.1 >= equivalent * reference_g);
    let polish = |start: (Vector<2>, f64)| {
        let mut best = start;
        let mut h = step;
        for _ in 0..3 {
            let centre = best.0;
            for i in -4..=4 {
                for j in -4..=4 {
                    let q = centre + Vector::<2>::new(i as f64, j as f64) * (h / 4.0);
                    if feasible(&q) {
                        let g = score(&q);
                        if g > best.1 {
                            best = (q, g);
                        }
                    }
                }
            }
            h /= 4.0;
        }
        best
    };
    let mut swarm_results = Vec::new();
    let mut evaluations = 0usize;
    for seed in seeds {
        let mut swarm = Swarm::new(pso, world.mission.lo, world.mission.hi, seed, &feasible, &score)?;
        swarm.solve(&feasible, &score);
        evaluations += swarm.evaluations();
        swarm_results.push((seed, swarm.best()));
    }
    // The best known point of every basin: polished grid maxima and, as the
    // landscape is rugged at the scale of the ray spacing, polished swarm
    // results too (a swarm may find a higher point than the grid).
    for &(_, found) in &swarm_results {
        let polished = polish(found);
        match basins.iter_mut().find(|(q, _)| (q - polished.0).norm() <= BASIN_M) {
            Some(basin) => {
                if polished.1 > basin.1 {
                    *basin = polished;
                }
            }
            None => basins.push(polished),
        }
    }
    for basin in &mut basins {
        *basin = polish(*basin);
    }
    basins.sort_by(|a, b| b.1.total_cmp(&a.1));
    let (optimum, optimum_g) = basins.first().copied().unwrap_or((optimum, best.g));
    let optima: Vec<(Vector<2>, f64)> = basins.into_iter().filter(|b| b.1 >= equivalent * optimum_g).collect();
    let mut results = Vec::new();
    for (seed, (p, g)) in swarm_results {
        let nearest = optima.iter().map(|(o, _)| (o - p).norm()).fold(f64::INFINITY, f64::min);
        let nearest_reference = reference.iter().map(|(o, _)| (o - p).norm()).fold(f64::INFINITY, f64::min);
        results.push(SeedResult {
            seed,
            position: p.iter().copied().collect(),
            g,
            g_ratio: g / optimum_g,
            distance_to_argmax_m: (p - optimum).norm(),
            distance_to_nearest_optimum_m: nearest,
            distance_to_reference_m: nearest_reference,
            g_ratio_reference: g / reference_g,
        });
    }
    let stat = |f: &dyn Fn(&SeedResult) -> f64| mean_std(&results.iter().map(f).collect::<Vec<_>>());
    Ok(StudyReport {
        scenario: world.scenario.name.clone(),
        grid_step_m: step,
        particles: pso.particles,
        iterations: pso.iterations,
        solve_w: pso.solve_w,
        optimum: optimum.iter().copied().collect(),
        optimum_g,
        equivalent,
        equivalent_optima: optima.iter().map(|(p, g)| (p.iter().copied().collect(), *g)).collect(),
        distance_to_argmax_m: stat(&|r| r.distance_to_argmax_m),
        distance_to_nearest_optimum_m: stat(&|r| r.distance_to_nearest_optimum_m),
        g_ratio: stat(&|r| r.g_ratio),
        reference_step_m: reference_step,
        reference_optima: reference.iter().map(|(p, g)| (p.iter().copied().collect(), *g)).collect(),
        reference_evaluations,
        distance_to_reference_m: stat(&|r| r.distance_to_reference_m),
        g_ratio_reference: stat(&|r| r.g_ratio_reference),
        evaluations: evaluations as f64 / results.len() as f64,
        seeds: results,
    })
}

/// Lexicographic order of two points, so that ties between equal `G`s
/// resolve the same way whatever order the threads finish in.
fn point_lt(a: &Vector<2>, b: &Vector<2>) -> bool {
    (a[0], a[1]) < (b[0], b[1])
}
