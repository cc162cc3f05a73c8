//! The scoring bench's candidates (`benches/scoring.rs`,
//! `candidate_16x16/fast*` and `pso_solve_20x30/after_1_photo`) as a plain
//! program, for instruction counts that do not depend on the machine's
//! load and for back-to-back timing:
//!
//! ```sh
//! cargo build --release -p bestshot-core --example candidate_workload
//! valgrind --tool=callgrind target/release/examples/candidate_workload after 1000
//! RAYON_NUM_THREADS=1 target/release/examples/candidate_workload solve 10
//! ```
//!
//! `fresh` and `after` score the bench's 16 candidates (nothing captured,
//! and after one photo) `N` times in turn; `solve` runs `N` PSO solves of
//! 20 particles x 30 iterations after one photo, seeds 1 to `N`. Each
//! prints the time per candidate (or solve) and a checksum of the scores,
//! which a change of the scorer's speed must leave as it is, to the
//! agreement its tests allow (the solves' checksum is of their best
//! scores).

#[path = "../benches/common/mod.rs"]
mod common;

use bestshot_core::gp::GpParams;
use bestshot_core::metric::MetricParams;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::pso::{PsoParams, Swarm};
use bestshot_core::scorer::{Method, Scorer, View};
use nalgebra::Vector3;
use std::process::ExitCode;

const USAGE: &str = "usage: candidate_workload fresh|after|solve [N] [SIGMA_L] [CUTOFF] (N: a positive count of \
                     rounds of the 16 candidates, or of solves; default 1000, or 10 solves; SIGMA_L: the GP's \
                     length scale in m, default 0.5, as the benches; CUTOFF: the kernel's cutoff, in (0, 1), \
                     default 1e-3, as the benches)";

fn scorer(prior: bool, sigma_l: f64, cutoff: f64) -> Scorer<3> {
    let gp = GpParams { cutoff, ..common::gp(sigma_l) };
    let mut s =
        Scorer::new(common::target(0.5), &common::camera(16), MetricParams::default(), gp, Method::Fast).unwrap();
    s.set_obstacles(&common::obstacles());
    if prior {
        let look = s.default_look_at();
        let v: View<3> = s.view(&Vector3::new(19.0, 12.0, 6.0), &look).unwrap();
        s.capture(&v.samples).unwrap();
    }
    s
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!("{USAGE}");
        return ExitCode::SUCCESS;
    }
    let mode = args.first().map(String::as_str).unwrap_or("");
    if !matches!(mode, "fresh" | "after" | "solve") || args.len() > 4 {
        eprintln!("{USAGE}: got {args:?}");
        return ExitCode::FAILURE;
    }
    let n = match args.get(1).map(|a| a.parse::<usize>()) {
        None => {
            if mode == "solve" {
                10
            } else {
                1000
            }
        }
        Some(Ok(n)) if n > 0 => n,
        Some(_) => {
            eprintln!("{USAGE}: got {:?}", args[1]);
            return ExitCode::FAILURE;
        }
    };
    let sigma_l = match args.get(2).map(|a| a.parse::<f64>()) {
        None => 0.5,
        Some(Ok(l)) if l.is_finite() && l > 0.0 => l,
        Some(_) => {
            eprintln!("{USAGE}: SIGMA_L must be a positive length, got {:?}", args[2]);
            return ExitCode::FAILURE;
        }
    };
    let cutoff = match args.get(3).map(|a| a.parse::<f64>()) {
        None => GpParams::default().cutoff,
        Some(Ok(c)) if c > 0.0 && c < 1.0 => c,
        Some(_) => {
            eprintln!("{USAGE}: CUTOFF must be in (0, 1), got {:?}", args[3]);
            return ExitCode::FAILURE;
        }
    };
    let s = scorer(mode != "fresh", sigma_l, cutoff);
    let look = s.default_look_at();
    let start = std::time::Instant::now();
    let mut sum = 0.0;
    if mode == "solve" {
        let map = common::obstacles();
        let inside_target = |p: &Vector3<f64>| p.x >= 10.0 && p.x <= 20.0 && p.y >= 20.0 && p.y <= 21.0 && p.z <= 10.0;
        let feasible = |p: &Vector3<f64>| map.state(p) != CellState::Occupied && !inside_target(p);
        let score = |p: &Vector3<f64>| s.score(p, &look).map(|x| x.g).unwrap_or(0.0);
        for seed in 1..=n as u64 {
            let (lo, hi) = (Vector3::zeros(), Vector3::new(30.0, 30.0, 40.0));
            let mut swarm = Swarm::new(PsoParams::default(), lo, hi, seed, &feasible, &score).unwrap();
            swarm.solve(&feasible, &score);
            sum += swarm.best().1;
        }
        let dt = start.elapsed().as_secs_f64();
        println!("{:.3} ms per solve; checksum {sum:.9e}", dt / n as f64 * 1e3);
        return ExitCode::SUCCESS;
    }
    let cands = common::candidates();
    for _ in 0..n {
        for c in &cands {
            sum += s.score(c, &look).unwrap().g;
        }
    }
    let dt = start.elapsed().as_secs_f64();
    println!("{:.3} us per candidate; checksum {sum:.12e}", dt / (n * cands.len()) as f64 * 1e6);
    ExitCode::SUCCESS
}
