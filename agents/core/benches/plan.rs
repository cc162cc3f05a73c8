//! RRT* on the paper's 3D scene (the numbers of
//! `deploy/scenarios/paper-3d.toml`: a 10 x 1 x 10 m target with a
//! 4 x 1 x 6 m obstacle in front, 0.5 m map cells, the mission's 0.5 m
//! margin): one plan around the obstacle and one from the front of the
//! target to its back, with the mission's parameters against the ones
//! before issue 14's tuning (uniform sampling, rewiring gamma 12, 3000
//! iterations), in the same run. Path lengths against the lattice optimum
//! are in `docs/results.md` (`examples/rrt_study.rs`).
//!
//! Run: `cargo bench -p bestshot-core --bench plan`.

use bestshot_core::occupancy::StaticOccupancy;
use bestshot_core::plan::{rrt_star, Collision, CollisionParams, RrtStarParams};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::time::Duration;

fn rrt(c: &mut Criterion) {
    let mut map = StaticOccupancy::new(Vector3::zeros(), Vector3::new(30.0, 30.0, 40.0), 0.5).unwrap();
    map.fill_where(|c| c.x >= 11.0 && c.x <= 15.0 && c.y >= 14.0 && c.y <= 15.0 && c.z <= 6.0);
    // The target's cells are kept out of, like the robot's own rules.
    let target = |p: &Vector3<f64>| p.x >= 9.5 && p.x <= 20.5 && p.y >= 19.5 && p.y <= 21.5 && p.z <= 10.5;
    let check = Collision::new(
        &map,
        CollisionParams::default(),
        &target,
        Vector3::new(0.0, 0.0, 0.5),
        Vector3::new(30.0, 30.0, 30.0),
    );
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
                    black_box(rrt_star(&check, &params, from, to, seed).map(|p| p.len()).ok())
                })
            });
        }
    }
    g.finish();
}

criterion_group!(benches, rrt);
criterion_main!(benches);
