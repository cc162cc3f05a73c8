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

/// One source's history: deltas of increasing sequence, and photos.
fn arb_history(k: u8) -> impl Strategy<Value = Vec<Msg>> {
    let step = prop_oneof![
        3 => prop::collection::vec(((-3..3i32, -3..3i32), -4.0..4.0f32), 1..8).prop_map(|c| (true, c)),
        1 => Just((false, Vec::new())),
    ];
    prop::collection::vec(step, 0..12).prop_map(move |steps| {
        let (mut seq, mut photo) = (0u64, 0u32);
        steps
            .into_iter()
            .map(|(is_map, cells)| {
                if is_map {
                    seq += 1;
                    let cells = cells.into_iter().map(|((x, y), log_odds)| Cell { key: [x, y, 0], log_odds }).collect();
                    Msg::Map(MapDelta { source: source(k), seq, dimension: 2, resolution: 0.5, cells })
                } else {
                    photo += 1;
                    let samples = vec![CoverageSample { point: [photo as f64, k as f64, 0.0], value: 1.0, site: None }];
                    Msg::Coverage(CoverageSamples { source: source(k), photo: photo - 1, dimension: 2, samples })
                }
            })
            .collect()
    })
}

/// The snapshot of `history[..n]`, as the source's link serves it, and the
/// messages a receiver merges for it.
fn snapshot_of(k: u8, history: &[Msg]) -> Vec<Msg> {
    let mut p = bestshot_link::fusion::Published::new(source(k));
    for m in history {
        match m {
            Msg::Map(d) => p.record(&bestshot_proto::Message::Map(d.clone())),
            Msg::Coverage(c) => p.record(&bestshot_proto::Message::Coverage(c.clone())),
        }
    }
    let s = p.snapshot();
    let mut out = vec![Msg::Map(s.map)];
    out.extend(s.coverage.into_iter().map(Msg::Coverage));
    out
}

fn shuffle(msgs: &mut [Msg], seed: u64) {
    let mut state = seed | 1;
    for i in (1..msgs.len()).rev() {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        msgs.swap(i, (state % (i as u64 + 1)) as usize);
    }
}

proptest! {
    /// Catch-up obeys the merge laws: a receiver that heard any part of
    /// two sources' histories, in any order, with stale replays and old
    /// snapshots among them, holds exactly what the full histories give
    /// once it has merged each source's current snapshot; and a snapshot
    /// of what it already heard changes nothing.
    #[test]
    fn snapshots_and_replays_merge_like_the_messages_they_repeat(
        h0 in arb_history(0),
        h1 in arb_history(1),
        heard in prop::collection::vec(any::<bool>(), 24),
        cuts in prop::collection::vec(any::<prop::sample::Index>(), 0..4),
        replays in prop::collection::vec(any::<prop::sample::Index>(), 0..8),
        seed in any::<u64>(),
    ) {
        let full: Vec<Msg> = h0.iter().chain(&h1).cloned().collect();
        let reference = fold(&full);
        let mut got: Vec<Msg> = full.iter().zip(heard.iter().cycle()).filter(|(_, h)| **h).map(|(m, _)| m.clone()).collect();
        for (k, h) in [(0u8, &h0), (1, &h1)] {
            // Old snapshots (stale by now), then the current one.
            for c in &cuts {
                got.extend(snapshot_of(k, &h[..c.index(h.len() + 1)]));
            }
            got.extend(snapshot_of(k, h));
        }
        for r in &replays {
            if !full.is_empty() {
                got.push(full[r.index(full.len())].clone());
            }
        }
        shuffle(&mut got, seed);
        prop_assert_eq!(fold(&got), reference.clone());
        // Everything heard already: the snapshots add nothing.
        let mut again = full.clone();
        again.extend(snapshot_of(0, &h0));
        again.extend(snapshot_of(1, &h1));
        prop_assert_eq!(fold(&again), reference);
    }
}

#[test]
fn completeness_sees_gaps_and_a_snapshot_closes_them() {
    use bestshot_link::fusion::Completeness;
    use bestshot_proto::Message;
    let d = |seq| Message::Map(MapDelta { source: source(0), seq, dimension: 2, resolution: 0.5, cells: Vec::new() });
    let mut c = Completeness::default();
    assert!(!c.absorb(&d(1)));
    assert!(c.absorb(&d(3)), "2 is missing");
    assert_eq!(c.map_seq(), 1);
    let mut p = bestshot_link::fusion::Published::new(source(0));
    p.record(&d(3));
    assert!(!c.absorb(&Message::Snapshot(p.snapshot())));
    assert_eq!(c.map_seq(), 3);
    assert!(!c.absorb(&d(4)));
    assert_eq!(c.map_seq(), 4);
    let cov =
        |photo| Message::Coverage(CoverageSamples { source: source(0), photo, dimension: 2, samples: Vec::new() });
    assert!(!c.absorb(&cov(0)));
    assert!(c.absorb(&cov(2)), "photo 1 is missing");
    assert_eq!(c.photos(), 1);
}
