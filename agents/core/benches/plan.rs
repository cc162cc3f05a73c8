//! RRT* on the paper's 3D scene (the numbers of
//! `deploy/scenarios/paper-3d.toml`: a 10 x 1 x 10 m target with a
//! 4 x 1 x 6 m obstacle in front, 0.5 m map cells, the mission's 0.5 m
//! margin): one plan around the obstacle and one from the front of the
//! target to its back, with the mission's parameters against the ones
//! before issue 14's tuning (uniform sampling, rewiring gamma 12, 3000
//! iterations), in the same run. Path lengths against the lattice optimum
//! are in `docs/results.md` (`examples/rrt_study.rs`).
//!
//! Hybrid A* on the campus (`deploy/scenarios/fleet-campus.toml`: two 30 x
//! 15 m buildings, 1 m map cells, the mission's margin), against the map
//! type the robots plan on (`BayesMap`, the buildings' and obstacles'
//! cells occupied, the rest observed free) and with the robot's keep-out
//! cells around the known target: across the site, and around a building.
//!
//! Hybrid A* on the district (`deploy/scenarios/fleet-district.toml`), the
//! same way: a goal behind a building that uses up the search's budget,
//! and one across the site that it reaches.
//!
//! Run: `cargo bench -p bestshot-core --bench plan`.

mod common;

use bestshot_core::bayes::{BayesMap, KeySet, LogOddsParams};
use bestshot_core::occupancy::{cell_key, cells_near, StaticOccupancy};
use bestshot_core::plan::{
    hybrid_astar, rrt_star, Collision, CollisionParams, HybridAStarParams, PlanError, RrtStarParams, GRID_LOWER_BOUND,
};
use bestshot_core::target::Target;
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::{Vector2, Vector3};
use std::time::Duration;

fn rrt(c: &mut Criterion) {
    let mut map = StaticOccupancy::new(Vector3::zeros(), Vector3::new(30.0, 30.0, 40.0), 0.5).unwrap();
    map.fill_where(|c| c.x >= 11.0 && c.x <= 15.0 && c.y >= 14.0 && c.y <= 15.0 && c.z <= 6.0);
    // The target's cells are kept out of, like the robot's own rules.
    let target = |p: &Vector3<f64>| p.x >= 9.5 && p.x <= 20.5 && p.y >= 19.5 && p.y <= 21.5 && p.z <= 10.5;
    // A checker per plan, as the agent builds one per tick: what it
    // remembers of the map's cells (`Collision::free`) does not carry over.
    let check = || {
        Collision::new(
            &map,
            CollisionParams::default(),
            &target,
            Vector3::new(0.0, 0.0, 0.5),
            Vector3::new(30.0, 30.0, 30.0),
        )
    };
    let mission = RrtStarParams::default();
    let before = RrtStarParams { informed: false, rewire_gamma: 12.0, iterations: 3000, ..mission };
    let pairs = [
        ("around_the_obstacle", Vector3::new(13.0, 8.0, 3.0), Vector3::new(13.0, 17.5, 3.0)),
        ("front_to_back_of_the_target", Vector3::new(15.0, 12.0, 5.0), Vector3::new(15.0, 27.0, 5.0)),
    ];
    let mut g = c.benchmark_group("rrt_star_paper_3d");
    g.measurement_time(Duration::from_secs(6)).sample_size(10);
    for (pair, from, to) in pairs {
        for (name, params) in [("mission", mission), ("before_issue_14", before)] {
            let mut seed = 0;
            g.bench_function(format!("{pair}/{name}"), |b| {
                b.iter(|| {
                    seed += 1;
                    // A seed that finds no path within the budget costs the whole
                    // budget, as it does a robot.
                    black_box(rrt_star(&check(), &params, from, to, seed).map(|p| p.len()).ok())
                })
            });
        }
    }
    g.finish();
}

/// A site's map at 1 m cells (`w` x `h` of them; the cells whose centre
/// `occupied` holds are occupied, the rest observed free), as the robots
/// plan on, and the agent's keep-out cells around the known target
/// (bestshot_agent's planning).
fn site(
    w: i32,
    h: i32,
    occupied: impl Fn(Vector2<f64>) -> bool,
    target: &Target<2>,
) -> (BayesMap<2>, KeySet<[i64; 2]>) {
    let res = 1.0;
    let mut map = BayesMap::<2>::new(res, LogOddsParams::default()).unwrap();
    for i in 0..w {
        for j in 0..h {
            let centre = Vector2::new(i as f64 + 0.5, j as f64 + 0.5);
            map.set_log_odds(&[i, j], if occupied(centre) { 3.5 } else { -2.0 }).unwrap();
        }
    }
    let margin = CollisionParams::default().margin;
    (map, cells_near(&target.points, res, margin + 0.5 * res * (1.0 + 2f64.sqrt())))
}

fn hybrid(c: &mut Criterion) {
    let buildings = [[25.0, 42.5, 55.0, 57.5], [105.0, 42.5, 135.0, 57.5]];
    let polygons: Vec<Vec<Vector2<f64>>> = buildings
        .iter()
        .map(|&[x0, y0, x1, y1]| {
            vec![Vector2::new(x0, y0), Vector2::new(x1, y0), Vector2::new(x1, y1), Vector2::new(x0, y1)]
        })
        .collect();
    let target = Target::from_polygons(&polygons, 0.5).unwrap();
    let occupied = |p: Vector2<f64>| {
        let inside = |x0: f64, y0: f64, x1: f64, y1: f64| p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1;
        buildings.iter().any(|&[x0, y0, x1, y1]| inside(x0, y0, x1, y1))
            || inside(34.0, 33.0, 42.0, 34.5)
            || (p - Vector2::new(63.0, 52.0)).norm() <= 2.0
            || inside(110.0, 65.0, 117.0, 66.5)
            || inside(110.0, 65.0, 111.5, 70.0)
            || (p - Vector2::new(97.0, 45.0)).norm() <= 1.5
    };
    let (map, keep_out) = site(160, 100, occupied, &target);
    let blocked = |p: &Vector2<f64>| keep_out.contains(&cell_key(p, 1.0));
    let check =
        || Collision::new(&map, CollisionParams::default(), &blocked, Vector2::zeros(), Vector2::new(160.0, 100.0));
    let line = HybridAStarParams { grid_heuristic: 0.0, ..HybridAStarParams::default() };
    let heuristics = [
        ("line", line),
        ("grid_lower_bound", HybridAStarParams { grid_heuristic: GRID_LOWER_BOUND, ..line }),
        ("grid_1", HybridAStarParams { grid_heuristic: 1.0, ..line }),
    ];
    let pairs = [
        ("across_the_site", (Vector2::new(5.0, 5.0), 0.0), Vector2::new(80.0, 75.0)),
        ("around_a_building", (Vector2::new(40.0, 38.0), 0.0), Vector2::new(40.0, 62.0)),
    ];
    let mut g = c.benchmark_group("hybrid_astar_campus");
    g.measurement_time(Duration::from_secs(6)).sample_size(10);
    for (pair, from, to) in pairs {
        for (name, params) in heuristics {
            g.bench_function(format!("{pair}/{name}"), |b| {
                b.iter(|| black_box(hybrid_astar(&check(), &params, from, to).map(|p| p.len()).ok()))
            });
        }
    }
    g.finish();
}

/// Hybrid A* on the district (`deploy/scenarios/fleet-district.toml`: four
/// buildings on 240 x 160 m, 1 m map cells): a goal behind a building that
/// the straight-line heuristic leaves to the budget (a plan district
/// robots asked for again and again: 200 000 expansions, no path), and one
/// that it reaches.
fn hybrid_district(c: &mut Criterion) {
    let target = Target::from_polygons(&common::district_buildings(), 0.5).unwrap();
    let occupied = |p: Vector2<f64>| {
        let inside = |x0: f64, y0: f64, x1: f64, y1: f64| p.x >= x0 && p.x <= x1 && p.y >= y0 && p.y <= y1;
        inside(35.0, 30.0, 70.0, 45.0)
            || inside(150.0, 25.0, 175.0, 50.0)
            || inside(30.0, 110.0, 70.0, 122.0)
            || inside(150.0, 100.0, 190.0, 112.0)
            || inside(150.0, 100.0, 165.0, 130.0)
            || inside(40.0, 20.0, 60.0, 21.5)
            || (p - Vector2::new(110.0, 70.0)).norm() <= 2.5
            || (p - Vector2::new(185.0, 60.0)).norm() <= 1.5
            || inside(48.0, 130.0, 52.0, 134.0)
            || inside(200.0, 118.0, 207.0, 119.5)
            || inside(200.0, 118.0, 201.5, 124.0)
    };
    let (map, keep_out) = site(240, 160, occupied, &target);
    let blocked = |p: &Vector2<f64>| keep_out.contains(&cell_key(p, 1.0));
    let check =
        || Collision::new(&map, CollisionParams::default(), &blocked, Vector2::zeros(), Vector2::new(240.0, 160.0));
    let line = HybridAStarParams { grid_heuristic: 0.0, ..HybridAStarParams::default() };
    let heuristics = [("line", line), ("grid_1", HybridAStarParams { grid_heuristic: 1.0, ..line })];
    let pairs = [
        ("behind_a_building", (Vector2::new(75.5, 42.5), 0.0), Vector2::new(45.0, 131.4)),
        ("across_the_site", (Vector2::new(120.0, 5.0), 0.0), Vector2::new(140.0, 90.0)),
    ];
    let mut g = c.benchmark_group("hybrid_astar_district");
    g.measurement_time(Duration::from_secs(8)).sample_size(10);
    for (pair, from, to) in pairs {
        for (name, params) in heuristics {
            // The pairs still are what they are here for: the straight
            // line's heuristic uses up the budget behind the building.
            let planned = hybrid_astar(&check(), &params, from, to);
            let exhausted = pair == "behind_a_building" && name == "line";
            assert_eq!(matches!(planned, Err(PlanError::Exhausted(_))), exhausted, "{pair}/{name}: {planned:?}");
            g.bench_function(format!("{pair}/{name}"), |b| {
                b.iter(|| black_box(hybrid_astar(&check(), &params, from, to).map(|p| p.len()).ok()))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, rrt, hybrid, hybrid_district);
criterion_main!(benches);
