//! A fixed scoring workload on a 2D scenario, for comparing the scorer's
//! cost between trees where a whole fleet mission's timing is too noisy:
//! photos from the best of a few random views each (every photo's denser
//! samples in the belief, as an agent records them), then many candidates
//! scored against that belief, as a swarm's particles are. True obstacles
//! known. Prints the time per candidate and a checksum of the scores (two
//! trees that score alike print the same one).
//!
//! ```sh
//! cargo run --release -p bestshot-sim --example score_workload -- \
//!     deploy/scenarios/fleet-district.toml 12 4000 1
//! valgrind --tool=callgrind target/release/examples/score_workload ...   # instruction counts
//! ```
//!
//! Arguments: scenario, photos, candidates, seed.

use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::rng::Rng;
use bestshot_core::scorer::Method;
use bestshot_sim::AnyWorld;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: score_workload SCENARIO PHOTOS CANDIDATES SEED";
    let [scenario, photos, candidates, seed] = args.as_slice() else {
        return Err(usage.into());
    };
    let (photos, candidates, seed): (usize, usize, u64) = (photos.parse()?, candidates.parse()?, seed.parse()?);
    let AnyWorld::D2(world) = AnyWorld::load(std::path::Path::new(scenario))? else {
        return Err(format!("{scenario}: a 2D scenario is needed").into());
    };
    let params = &world.mission.spec.mission;
    let mut scorer = world.scorer(Method::Fast)?;
    scorer.set_obstacles(&world.truth);
    let (lo, hi) = (world.mission.lo, world.mission.hi);
    let mut rng = Rng::new(seed);
    let draw = |rng: &mut Rng| loop {
        let p = Vector::<2>::from_fn(|a, _| lo[a] + rng.next_f64() * (hi[a] - lo[a]));
        if world.truth.state(&p) != CellState::Occupied && !world.inside_target(&p) {
            return p;
        }
    };
    for _ in 0..photos {
        let look = scorer.default_look_at();
        let views: Vec<Vector<2>> = (0..40).map(|_| draw(&mut rng)).collect();
        let best = views
            .iter()
            .map(|p| (p, scorer.score(p, &look).map_or(0.0, |s| s.g)))
            .max_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(p, _)| *p)
            .ok_or("no view")?;
        let view = scorer.dense_view(&best, &look, params.capture_ray_factor)?;
        scorer.capture(&view.samples)?;
    }
    let look = scorer.default_look_at();
    let points: Vec<Vector<2>> = (0..candidates).map(|_| draw(&mut rng)).collect();
    let start = std::time::Instant::now();
    let mut checksum = 0.0;
    for p in &points {
        checksum += scorer.score(p, &look).map_or(0.0, |s| s.g);
    }
    let per = start.elapsed().as_secs_f64() * 1e6 / candidates.max(1) as f64;
    println!(
        "{scenario}: {photos} photos ({} samples), {candidates} candidates: {per:.2} us per candidate, checksum {checksum:.12e}",
        scorer.coverage().samples().len()
    );
    Ok(())
}
