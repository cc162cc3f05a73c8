//! The ray-casting bench's workload (`benches/scoring.rs`,
//! `raycast_256_rays/grid`) as a plain program, for instruction counts
//! that do not depend on the machine's load:
//!
//! ```sh
//! cargo build --release -p bestshot-core --example raycast_workload
//! valgrind --tool=callgrind target/release/examples/raycast_workload 1000
//! valgrind --tool=callgrind target/release/examples/raycast_workload 3000
//! ```
//!
//! The difference of the two counts over 2000 x 256 rays is the cost of a
//! ray. It prints the time per view and a checksum of the hits, which any
//! change of the casting must leave as it is.

#[path = "../benches/common/mod.rs"]
mod common;

use bestshot_core::occupancy::OccupancyQuery;
use bestshot_core::raycast::{HitKind, SphereGrid, SphereScene};
use std::process::ExitCode;

fn main() -> ExitCode {
    const USAGE: &str = "usage: raycast_workload [VIEWS] (a positive count of views of 256 rays; default 20000)";
    let arg = std::env::args().nth(1);
    if matches!(arg.as_deref(), Some("--help" | "-h")) {
        println!("{USAGE}");
        return ExitCode::SUCCESS;
    }
    let views = match arg.as_deref().map(str::parse::<usize>) {
        None => 20_000,
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("{USAGE}: got {:?}", arg.unwrap_or_default());
            return ExitCode::FAILURE;
        }
    };
    let t = common::target(0.5);
    let scene = SphereScene::new(&t.points, &common::obstacles().occupied_centers(), 0.4, 0.45);
    let built = std::time::Instant::now();
    let builds = 200;
    for _ in 1..builds {
        std::hint::black_box(SphereGrid::new(scene.clone(), 0.5));
    }
    let grid = SphereGrid::new(scene, 0.5);
    let build_us = built.elapsed().as_secs_f64() / builds as f64 * 1e6;
    let (cands, dirs) = common::ray_views(16);
    let mut out = Vec::new();
    let mut sum = 0.0;
    let mut kinds = [0usize; 3];
    let start = std::time::Instant::now();
    for i in 0..views {
        let k = i % cands.len();
        grid.cast(&cands[k], &dirs[k], 25.0, &mut out);
        for h in &out {
            sum += h.distance;
            kinds[match h.kind {
                HitKind::Target(_) => 0,
                HitKind::Obstacle(_) => 1,
                HitKind::Miss => 2,
            }] += 1;
        }
    }
    let dt = start.elapsed().as_secs_f64();
    let rays = views * dirs[0].len();
    println!(
        "{:.3} us per view of {} rays, {:.2} M rays/s; checksum {sum:.9e}; target {}, obstacle {}, miss {}; grid built in {build_us:.0} us",
        dt / views as f64 * 1e6,
        dirs[0].len(),
        rays as f64 / dt / 1e6,
        kinds[0],
        kinds[1],
        kinds[2]
    );
    ExitCode::SUCCESS
}
