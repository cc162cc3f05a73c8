//! The wire codec: every message round-trips, the bytes of each message are
//! pinned (a change to the wire format must be deliberate and bump
//! `PROTOCOL_VERSION`), and bad bytes are rejected with a typed error,
//! never a panic.

use bestshot_proto::keys::Name;
use bestshot_proto::{
    decode, decode_kind, encode, AgentState, Assignment, Cell, CoverageSample, CoverageSamples, DecodeError, LinkStats,
    MapDelta, Message, Mode, PeerDigest, PhotoAck, PhotoRecord, Region, Snapshot, MAX_MESSAGE_BYTES, PROTOCOL_VERSION,
};
use bestshot_proto::{AssignmentEpoch, TickAgent, TickBarrier, TickDecided};
use proptest::prelude::*;

fn name(s: &str) -> Name {
    Name::new("agent id", s).unwrap()
}

fn samples() -> Vec<Message> {
    vec![
        Message::State(AgentState {
            agent: name("a1"),
            seq: 7,
            time_s: 1.5,
            position: vec![1.0, 2.0],
            heading: 0.5,
            mode: Mode::Moving,
            region: Some(3),
            region_left: vec![4, 9, 10],
            photos: 2,
            path_length_m: 10.0,
            finished: vec![1],
            assignment_epoch: 5,
            frame: 9,
            note: String::new(),
            map_seq: 11,
            heard: vec![PeerDigest { source: name("a2"), map_seq: 4, photos: 1 }],
            link: LinkStats { reconnects: 1, gaps: 2, snapshots: 3, dropped: 0 },
        }),
        Message::Map(MapDelta {
            source: name("a1"),
            seq: 300,
            dimension: 2,
            resolution: 0.5,
            cells: vec![Cell { key: [-1, 2, 0], log_odds: 0.5 }],
        }),
        Message::Coverage(CoverageSamples {
            source: name("a1"),
            photo: 1,
            dimension: 3,
            samples: vec![CoverageSample { point: [1.0, -1.0, 2.0], value: 1.0, site: None }],
        }),
        Message::Photo(PhotoRecord {
            source: name("a1"),
            photo: 1,
            time_s: 2.0,
            position: vec![0.0, 1.0],
            look_at: vec![1.0, 1.0],
            gamma_d: 1.0,
            gamma_s: 0.5,
            predicted_gain: 4.0,
            region: None,
            image: "p.png".into(),
        }),
        Message::Assignment(Assignment {
            agent: name("a1"),
            epoch: 2,
            region: Some(Region { id: 1, target_indices: vec![0, 5], centroid: vec![1.0, 2.0] }),
        }),
        Message::Snapshot(Snapshot {
            source: name("a1"),
            map: MapDelta {
                source: name("a1"),
                seq: 3,
                dimension: 2,
                resolution: 0.5,
                cells: vec![Cell { key: [-1, 2, 0], log_odds: 0.5 }],
            },
            coverage: Vec::new(),
            photos: Vec::new(),
        }),
        Message::Ack(PhotoAck { agent: name("a1"), received: 3 }),
        Message::Tick(TickBarrier {
            tick: 4,
            time_s: 2.0,
            agents: vec![TickAgent { agent: name("a1"), state_seq: 9, map_seq: 3, photos: 1 }],
        }),
        Message::Decided(TickDecided { tick: 4, epochs: vec![AssignmentEpoch { agent: name("a1"), epoch: 2 }] }),
    ]
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn wire_bytes_are_pinned() {
    // Header "BS" 05 00, then postcard: variant index, fields in order.
    let expected = [
        // State: variant 0, "a1", seq 7, time 1.5, [1, 2], heading 0.5, Moving (1), Some(3), left [4, 9, 10],
        // 2 photos, 10 m,
        // finished [1], epoch 5, frame 9, note "", map seq 11, heard [("a2", 4, 1)], link (1, 2, 3, 0).
        "42530500\
         00\
         026131\
         07\
         000000000000f83f\
         02000000000000f03f0000000000000040\
         000000000000e03f\
         01\
         0103\
         0304090a\
         02\
         0000000000002440\
         0101\
         05\
         09\
         00\
         0b\
         01026132\
         0401\
         01020300",
        // Map: variant 1, "a1", seq 300 (varint ac 02), dim 2, res 0.5, one cell [-1, 2, 0] zig-zag 01 04 00, 0.5f32.
        "42530500\
         01\
         026131\
         ac02\
         02\
         000000000000e03f\
         01010400\
         0000003f",
        // Coverage: variant 2, "a1", photo 1, dim 3, one sample [1, -1, 2], 1.0f32, no site.
        "42530500\
         02\
         026131\
         01\
         03\
         01000000000000f03f000000000000f0bf0000000000000040\
         0000803f\
         00",
        // Photo: variant 3.
        "42530500\
         03\
         026131\
         01\
         0000000000000040\
         020000000000000000000000000000f03f\
         02000000000000f03f000000000000f03f\
         000000000000f03f\
         000000000000e03f\
         0000000000001040\
         00\
         05702e706e67",
        // Assignment: variant 4, "a1", epoch 2, Some(region 1, [0, 5], centroid [1, 2]).
        "42530500\
         04\
         026131\
         02\
         01\
         01\
         020005\
         02000000000000f03f0000000000000040",
        // Snapshot: variant 5, "a1", the map (as a delta: seq 3, one cell), no coverage, no photos.
        "42530500\
         05\
         026131\
         026131\
         03\
         02\
         000000000000e03f\
         01010400\
         0000003f\
         00\
         00",
        // Ack: variant 6, "a1", 3 records.
        "42530500\
         06\
         026131\
         03",
    ];
    for (m, want) in samples().iter().zip(expected) {
        let bytes = encode(m).unwrap();
        assert_eq!(hex(&bytes), want, "{} message", m.kind());
        assert_eq!(&decode(&bytes).unwrap(), m);
    }
}

#[test]
fn bad_headers_and_bodies_are_typed_errors() {
    let good = encode(&samples()[1]).unwrap();
    assert_eq!(decode(&good[..3]), Err(DecodeError::TooShort(3)));
    let mut magic = good.clone();
    magic[0] = b'X';
    assert!(matches!(decode(&magic), Err(DecodeError::BadMagic(_))));
    let mut version = good.clone();
    version[2] = (PROTOCOL_VERSION + 1) as u8;
    assert_eq!(decode(&version), Err(DecodeError::Version { got: PROTOCOL_VERSION + 1 }));
    let mut trailing = good.clone();
    trailing.push(0);
    assert_eq!(decode(&trailing), Err(DecodeError::Trailing(1)));
    assert!(matches!(decode(&good[..good.len() - 1]), Err(DecodeError::Malformed(_))));
    let mut kind = good.clone();
    kind[4] = 9;
    assert!(matches!(decode(&kind), Err(DecodeError::Malformed(_))));
    let huge = vec![0u8; MAX_MESSAGE_BYTES + 1];
    assert_eq!(decode(&huge), Err(DecodeError::TooLarge(MAX_MESSAGE_BYTES + 1)));
    assert_eq!(decode_kind(&good, "coverage"), Err(DecodeError::WrongKind { got: "map", expected: "coverage" }));
    assert!(decode_kind(&good, "map").is_ok());
    // A name that would break a key: "a/" in place of "a1".
    let mut bad_name = good.clone();
    bad_name[7] = b'/';
    let e = decode(&bad_name);
    assert!(matches!(e, Err(DecodeError::Malformed(_))), "{e:?}");
}

#[test]
fn invalid_fields_are_rejected_on_both_sides() {
    let mut cases: Vec<(Message, &str)> = Vec::new();
    let Message::State(state) = samples()[0].clone() else { unreachable!() };
    cases.push((Message::State(AgentState { time_s: f64::NAN, ..state.clone() }), "time_s"));
    cases.push((Message::State(AgentState { position: vec![1.0], ..state.clone() }), "position"));
    cases.push((Message::State(AgentState { region_left: vec![9, 4], ..state.clone() }), "region_left"));
    cases.push((Message::State(AgentState { region: None, ..state.clone() }), "region_left"));
    let Message::Map(map) = samples()[1].clone() else { unreachable!() };
    cases.push((Message::Map(MapDelta { dimension: 4, ..map.clone() }), "dimension"));
    cases.push((Message::Map(MapDelta { resolution: 0.0, ..map.clone() }), "resolution"));
    cases.push((
        Message::Map(MapDelta { cells: vec![Cell { key: [0, 0, 0], log_odds: f32::INFINITY }], ..map.clone() }),
        "cells.log_odds",
    ));
    cases.push((Message::Map(MapDelta { cells: vec![Cell { key: [0, 0, 1], log_odds: 0.0 }], ..map }), "cells.key"));
    let Message::Coverage(cov) = samples()[2].clone() else { unreachable!() };
    cases.push((
        Message::Coverage(CoverageSamples {
            samples: vec![CoverageSample { point: [0.0; 3], value: 2.0, site: None }],
            ..cov
        }),
        "samples.value",
    ));
    let Message::Photo(photo) = samples()[3].clone() else { unreachable!() };
    cases.push((Message::Photo(PhotoRecord { gamma_s: 1.5, ..photo.clone() }), "gamma_s"));
    cases.push((Message::Photo(PhotoRecord { look_at: vec![0.0, 0.0, 0.0], ..photo.clone() }), "look_at"));
    cases.push((Message::Photo(PhotoRecord { image: "x".repeat(600), ..photo }), "image"));
    let unsorted = Assignment {
        agent: name("a1"),
        epoch: 1,
        region: Some(Region { id: 0, target_indices: vec![5, 5], centroid: vec![0.0, 0.0] }),
    };
    cases.push((Message::Assignment(unsorted), "region.target_indices"));
    let Message::Snapshot(snap) = samples()[5].clone() else { unreachable!() };
    let Message::Photo(photo) = samples()[3].clone() else { unreachable!() };
    cases.push((
        Message::Snapshot(Snapshot { photos: vec![PhotoRecord { source: name("a2"), ..photo }], ..snap.clone() }),
        "photos.source",
    ));
    cases.push((Message::Snapshot(Snapshot { source: name("a2"), ..snap }), "map.source"));
    let Message::Tick(tick) = samples()[7].clone() else { unreachable!() };
    cases.push((Message::Tick(TickBarrier { time_s: -1.0, ..tick.clone() }), "time_s"));
    let twice = vec![tick.agents[0].clone(), tick.agents[0].clone()];
    cases.push((Message::Tick(TickBarrier { agents: twice, ..tick }), "agents"));
    let e = AssignmentEpoch { agent: name("a1"), epoch: 1 };
    cases.push((Message::Decided(TickDecided { tick: 1, epochs: vec![e.clone(), e] }), "epochs"));
    for (m, field) in cases {
        match encode(&m) {
            Err(DecodeError::Invalid { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: encode gave {other:?}"),
        }
    }
    // Indices are checked against the receiver's target size.
    let Message::Assignment(a) = samples()[4].clone() else { unreachable!() };
    assert!(a.check_indices(6).is_ok());
    assert!(a.check_indices(5).unwrap_err().to_string().contains("out of range"));
}

fn arb_name() -> impl Strategy<Value = Name> {
    "[A-Za-z0-9_-]{1,64}".prop_map(|s| Name::new("agent id", &s).unwrap())
}

fn arb_position() -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-1e6..1e6f64, 2..=3)
}

fn arb_message() -> impl Strategy<Value = Message> {
    let state = (arb_name(), any::<u64>(), 0.0..1e6f64, arb_position(), -4.0..4.0f64, 0..5u8, any::<Option<u32>>())
        .prop_map(|(agent, seq, time_s, position, heading, mode, region)| {
            let mode = [Mode::Starting, Mode::Moving, Mode::Capturing, Mode::Idle, Mode::Done][mode as usize];
            Message::State(AgentState {
                agent: agent.clone(),
                seq,
                time_s,
                position,
                heading,
                mode,
                region,
                region_left: region.map(|r| vec![r / 2, r / 2 + 1]).unwrap_or_default(),
                photos: seq as u32,
                path_length_m: time_s,
                finished: region.into_iter().collect(),
                assignment_epoch: seq / 2,
                frame: seq / 3,
                note: if mode == Mode::Done { "done".into() } else { String::new() },
                map_seq: seq / 4,
                heard: vec![PeerDigest { source: agent.clone(), map_seq: seq / 5, photos: seq as u32 / 7 }],
                link: LinkStats { reconnects: seq as u32, gaps: seq / 9, snapshots: seq / 11, dropped: seq / 13 },
            })
        });
    let map = (
        arb_name(),
        any::<u64>(),
        2..=3u8,
        0.01..10.0f64,
        prop::collection::vec((any::<[i32; 3]>(), -5.0..5.0f32), 0..50),
    )
        .prop_map(|(source, seq, dimension, resolution, cells)| {
            let cells = cells
                .into_iter()
                .map(|(mut key, log_odds)| {
                    if dimension == 2 {
                        key[2] = 0;
                    }
                    Cell { key, log_odds }
                })
                .collect();
            Message::Map(MapDelta { source, seq, dimension, resolution, cells })
        })
        .boxed();
    let coverage = (arb_name(), any::<u32>(), prop::collection::vec((any::<[i16; 3]>(), 0.0..=1.0f32), 0..50))
        .prop_map(|(source, photo, s)| {
            let samples = s
                .into_iter()
                .map(|(p, value)| CoverageSample {
                    point: [p[0] as f64 * 0.1, p[1] as f64 * 0.1, p[2] as f64],
                    value,
                    site: (value > 0.5).then_some(p[0].unsigned_abs() as u32),
                })
                .collect();
            Message::Coverage(CoverageSamples { source, photo, dimension: 3, samples })
        })
        .boxed();
    let photo = (arb_name(), any::<u32>(), arb_position(), 0.0..=1.0f64, 0.0..=1.0f64, "[a-z/._]{0,40}")
        .prop_map(|(source, photo, position, gamma_d, gamma_s, image)| {
            let look_at = position.iter().map(|v| v + 1.0).collect();
            Message::Photo(PhotoRecord {
                source,
                photo,
                time_s: 1.0,
                position,
                look_at,
                gamma_d,
                gamma_s,
                predicted_gain: gamma_d * 10.0,
                region: Some(photo),
                image,
            })
        })
        .boxed();
    let assignment = (
        arb_name(),
        any::<u64>(),
        prop::option::of((any::<u32>(), prop::collection::btree_set(any::<u32>(), 0..40), arb_position())),
    )
        .prop_map(|(agent, epoch, region)| {
            let region =
                region.map(|(id, set, centroid)| Region { id, target_indices: set.into_iter().collect(), centroid });
            Message::Assignment(Assignment { agent, epoch, region })
        });
    let snapshot =
        (map.clone(), prop::collection::vec(coverage.clone(), 0..3), prop::collection::vec(photo.clone(), 0..3))
            .prop_map(|(m, c, p)| {
                let Message::Map(map) = m else { unreachable!() };
                let source = map.source.clone();
                let coverage = c
                    .into_iter()
                    .map(|c| match c {
                        Message::Coverage(c) => CoverageSamples { source: source.clone(), ..c },
                        _ => unreachable!(),
                    })
                    .collect();
                let photos = p
                    .into_iter()
                    .map(|p| match p {
                        Message::Photo(p) => PhotoRecord { source: source.clone(), ..p },
                        _ => unreachable!(),
                    })
                    .collect();
                Message::Snapshot(Snapshot { source, map, coverage, photos })
            });
    let ack = (arb_name(), any::<u32>()).prop_map(|(agent, received)| Message::Ack(PhotoAck { agent, received }));
    let tick = (any::<u64>(), 0.0..1e6f64, proptest::collection::btree_map(arb_name(), any::<(u64, u64, u32)>(), 0..4))
        .prop_map(|(tick, time_s, agents)| {
            let agents = agents
                .into_iter()
                .map(|(agent, (state_seq, map_seq, photos))| TickAgent { agent, state_seq, map_seq, photos })
                .collect();
            Message::Tick(TickBarrier { tick, time_s, agents })
        });
    let decided =
        (any::<u64>(), proptest::collection::btree_map(arb_name(), any::<u64>(), 0..4)).prop_map(|(tick, epochs)| {
            let epochs = epochs.into_iter().map(|(agent, epoch)| AssignmentEpoch { agent, epoch }).collect();
            Message::Decided(TickDecided { tick, epochs })
        });
    prop_oneof![state, map, coverage, photo, assignment, snapshot, ack, tick, decided]
}

proptest! {
    #[test]
    fn every_message_round_trips(m in arb_message()) {
        let bytes = encode(&m).unwrap();
        prop_assert_eq!(decode(&bytes).unwrap(), m);
    }

    #[test]
    fn arbitrary_bytes_never_panic(mut bytes in prop::collection::vec(any::<u8>(), 0..200), header in any::<bool>()) {
        if header && bytes.len() >= 4 {
            bytes[..4].copy_from_slice(&[b'B', b'S', 1, 0]);
        }
        let _ = decode(&bytes);
    }

    #[test]
    fn a_flipped_byte_is_rejected_or_decodes_to_a_valid_message(m in arb_message(), at in any::<prop::sample::Index>(), bit in 0..8u8) {
        let mut bytes = encode(&m).unwrap();
        let i = at.index(bytes.len());
        bytes[i] ^= 1 << bit;
        if let Ok(other) = decode(&bytes) {
            prop_assert!(other.validate().is_ok());
        }
    }
}
