//! The occupancy map marks a cell occupied only where a beam ended and free
//! where beams passed, whatever the frame; replays stay within the clamps.

use std::collections::BTreeSet;

use bestshot_core::bayes::{BayesMap, Beam, CellKey, LogOddsParams};
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use nalgebra::Vector2;
use proptest::prelude::*;

/// Whether the segment `a -> b` passes through the (closed) unit cell `k`
/// of edge `res` (slab test), brute force.
fn segment_hits_cell(a: &Vector2<f64>, b: &Vector2<f64>, k: &CellKey<2>, res: f64) -> bool {
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for ax in 0..2 {
        let lo = k[ax] as f64 * res;
        let hi = lo + res;
        let d = b[ax] - a[ax];
        if d.abs() < 1e-15 {
            if a[ax] < lo || a[ax] > hi {
                return false;
            }
        } else {
            let (mut ta, mut tb) = ((lo - a[ax]) / d, (hi - a[ax]) / d);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = t0.max(ta);
            t1 = t1.min(tb);
        }
    }
    t0 <= t1
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn one_frame_marks_exactly_hits_occupied_and_passes_free(
        origin in (-5.0f64..5.0, -5.0f64..5.0),
        ends in prop::collection::vec((-15.0f64..15.0, -15.0f64..15.0, any::<bool>()), 1..30),
        res in 0.3f64..2.0,
    ) {
        let mut map = BayesMap::<2>::new(res, LogOddsParams::default()).unwrap();
        let o = Vector2::new(origin.0, origin.1);
        let beams: Vec<Beam<2>> = ends.iter().map(|&(x, y, hit)| Beam { end: Vector2::new(x, y), hit }).collect();
        map.insert_frame(&o, &beams).unwrap();
        let hit_cells: BTreeSet<CellKey<2>> = beams.iter().filter(|b| b.hit).map(|b| map.key(&b.end)).collect();
        let occupied: BTreeSet<CellKey<2>> = map.occupied_centers().iter().map(|c| map.key(c)).collect();
        prop_assert_eq!(&occupied, &hit_cells);
        // Every observed cell is a hit cell or lies on some beam.
        for (k, _) in map.changes_since(0) {
            let on_a_beam = beams.iter().any(|b| segment_hits_cell(&o, &b.end, &k, res));
            prop_assert!(hit_cells.contains(&k) || on_a_beam, "cell {:?} observed but on no beam", k);
            if !hit_cells.contains(&k) {
                prop_assert_eq!(map.cell_state(&k), CellState::Free);
            }
        }
        // Cells well inside a beam's path (its midpoint) are observed.
        for b in &beams {
            let mid = map.key(&((o + b.end) / 2.0));
            prop_assert_ne!(map.cell_state(&mid), CellState::Unknown);
        }
    }

    #[test]
    fn replaying_frames_stays_within_the_clamps(
        ends in prop::collection::vec((-10.0f64..10.0, -10.0f64..10.0, any::<bool>()), 1..20),
        replays in 1usize..40,
    ) {
        let mut map = BayesMap::<2>::new(0.5, LogOddsParams::default()).unwrap();
        let o = Vector2::new(0.1, 0.2);
        let beams: Vec<Beam<2>> = ends.iter().map(|&(x, y, hit)| Beam { end: Vector2::new(x, y), hit }).collect();
        let p = map.params();
        for _ in 0..replays {
            map.insert_frame(&o, &beams).unwrap();
        }
        for (_, l) in map.changes_since(0) {
            prop_assert!(l >= p.min && l <= p.max);
        }
        // The same frame's occupied cells stay occupied however often it is replayed.
        let hit_cells: BTreeSet<CellKey<2>> = beams.iter().filter(|b| b.hit).map(|b| map.key(&b.end)).collect();
        let occupied: BTreeSet<CellKey<2>> = map.occupied_centers().iter().map(|c| map.key(c)).collect();
        prop_assert_eq!(occupied, hit_cells);
    }
}
