//! Merge laws of the fleet's fusion (DESIGN.md, invariant 4): applying any
//! permutation of a message sequence, with duplicates, yields the same map
//! and the same coverage.

use bestshot_link::fusion::{CoverageSet, PeerMaps};
use bestshot_proto::keys::Name;
use bestshot_proto::{Cell, CoverageSample, CoverageSamples, MapDelta};
use proptest::prelude::*;

#[derive(Debug, Clone)]
enum Msg {
    Map(MapDelta),
    Coverage(CoverageSamples),
}

fn source(k: u8) -> Name {
    Name::new("agent id", &format!("r{k}")).unwrap()
}

fn arb_msg() -> impl Strategy<Value = Msg> {
    let map = (0..3u8, 0..20u64, prop::collection::vec(((-3..3i32, -3..3i32), -4.0..4.0f32), 0..12)).prop_map(
        |(s, seq, cells)| {
            let cells = cells.into_iter().map(|((x, y), log_odds)| Cell { key: [x, y, 0], log_odds }).collect();
            Msg::Map(MapDelta { source: source(s), seq, dimension: 2, resolution: 0.5, cells })
        },
    );
    let coverage = (0..3u8, 0..5u32, prop::collection::vec((-10..10i16, 0..=1u8), 0..6)).prop_map(|(s, photo, pts)| {
        let samples = pts
            .into_iter()
            .map(|(x, y)| CoverageSample { point: [x as f64, 1.0, 0.0], value: y as f32, site: None })
            .collect();
        Msg::Coverage(CoverageSamples { source: source(s), photo, dimension: 2, samples })
    });
    prop_oneof![map, coverage]
}

/// The observable state: fused cells, per-source sequences, photos.
type State = (Vec<([i32; 3], f32)>, Vec<(Name, u64)>, Vec<CoverageSamples>);

fn fold(msgs: &[Msg]) -> State {
    let mut maps = PeerMaps::default();
    let mut coverage = CoverageSet::default();
    for m in msgs {
        match m {
            Msg::Map(d) => {
                maps.apply(d);
            }
            Msg::Coverage(c) => {
                coverage.insert(c.clone());
            }
        }
    }
    let fused = maps.cells().into_iter().map(|k| (k, maps.fused(&k, -2.0, 3.5))).collect();
    let seqs = maps.last_sequences().iter().map(|(n, s)| (n.clone(), *s)).collect();
    (fused, seqs, coverage.iter().cloned().collect())
}

proptest! {
    #[test]
    fn any_order_with_duplicates_gives_the_same_state(
        msgs in prop::collection::vec(arb_msg(), 0..30),
        order in any::<prop::sample::Index>(),
        dups in prop::collection::vec(any::<prop::sample::Index>(), 0..10),
    ) {
        let reference = fold(&msgs);
        let mut shuffled = msgs.clone();
        for d in &dups {
            if !msgs.is_empty() {
                shuffled.push(msgs[d.index(msgs.len())].clone());
            }
        }
        // A deterministic permutation drawn from `order`.
        let n = shuffled.len();
        if n > 1 {
            let mut state = order.index(usize::MAX) as u64 | 1;
            for i in (1..n).rev() {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                shuffled.swap(i, (state % (i as u64 + 1)) as usize);
            }
        }
        prop_assert_eq!(fold(&shuffled), reference);
    }
}

#[test]
fn a_late_delta_does_not_overwrite_a_newer_one() {
    let mut maps = PeerMaps::default();
    let delta = |seq, log_odds| MapDelta {
        source: source(0),
        seq,
        dimension: 2,
        resolution: 0.5,
        cells: vec![Cell { key: [1, 1, 0], log_odds }],
    };
    assert_eq!(maps.apply(&delta(5, 2.0)), vec![[1, 1, 0]]);
    assert!(maps.apply(&delta(3, -1.0)).is_empty(), "a late delta changed the map");
    assert!(maps.apply(&delta(5, 2.0)).is_empty(), "a duplicate changed the map");
    assert_eq!(maps.fused(&[1, 1, 0], -2.0, 3.5), 2.0);
    // A second source's evidence adds up, clamped.
    maps.apply(&MapDelta { source: source(1), ..delta(1, 2.5) });
    assert_eq!(maps.fused(&[1, 1, 0], -2.0, 3.5), 3.5);
    assert_eq!(maps.fused(&[9, 9, 0], -2.0, 3.5), 0.0);
}
