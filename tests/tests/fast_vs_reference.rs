//! On the paper's own scenes, the fast path ranks heatmap cells like the
//! reference path (Algorithm 1 + exact GP): rank correlation >= 0.99 and
//! gains within 2 %.

use std::path::Path;

use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::scorer::Method;
use bestshot_core::stats::spearman;
use bestshot_sim::{AnyWorld, World};

fn compare<const D: usize>(world: &World<D>, cells: &[Vector<D>]) {
    let mut fast = world.scorer(Method::Fast).unwrap();
    let mut exact = world.scorer(Method::Reference).unwrap();
    fast.set_obstacles(&world.truth);
    exact.set_obstacles(&world.truth);
    let look = fast.default_look_at();
    let (mut gf, mut ge) = (Vec::new(), Vec::new());
    let mut worst: f64 = 0.0;
    for p in cells {
        if world.truth.state(p) == CellState::Occupied || world.inside_target(p) {
            continue;
        }
        let f = fast.score(p, &look).unwrap();
        let e = exact.score(p, &look).unwrap();
        gf.push(f.g);
        ge.push(e.g);
        if e.gain >= 5.0 {
            worst = worst.max((f.gain - e.gain).abs() / e.gain);
        }
    }
    let rho = spearman(&gf, &ge);
    let name = &world.scenario.name;
    assert!(rho >= 0.99, "{name}: rank correlation {rho}");
    assert!(worst <= 0.02, "{name}: worst relative gain error {worst}");
}

#[test]
fn fast_and_reference_heatmaps_agree_on_the_paper_scenes() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios");
    let AnyWorld::D2(w2) = AnyWorld::load(&dir.join("paper-2d.toml")).unwrap() else { panic!() };
    let cells: Vec<Vector<2>> = (0..40)
        .flat_map(|i| (0..40).map(move |j| Vector::<2>::new(1.25 + i as f64 * 2.5, 1.25 + j as f64 * 2.5)))
        .collect();
    compare(&w2, &cells);
    let AnyWorld::D3(w3) = AnyWorld::load(&dir.join("paper-3d.toml")).unwrap() else { panic!() };
    let cells: Vec<Vector<3>> = (0..15)
        .flat_map(|i| (0..15).map(move |j| Vector::<3>::new(1.0 + i as f64 * 2.0, 1.0 + j as f64 * 2.0, 5.0)))
        .collect();
    compare(&w3, &cells);
}
