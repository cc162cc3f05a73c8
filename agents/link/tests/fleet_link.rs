//! Two agents on real Zenoh sessions over loopback: each sees the other's
//! liveliness token, peers' map deltas and coverage arrive and fuse, and
//! malformed, wrong-version, oversized, wrong-kind and wrong-source messages
//! on every key the agent subscribes to are dropped and counted without
//! reaching the agent.

use std::time::Duration;

use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role, ZenohParams};
use bestshot_link::fusion::{CoverageSet, PeerMaps};
use bestshot_proto::keys::{self, AgentTopic, Name};
use bestshot_proto::{encode, Cell, CoverageSample, CoverageSamples, MapDelta, Message, PhotoRecord};

fn name(s: &str) -> Name {
    Name::new("test", s).unwrap()
}

/// Waits for the first event `pick` accepts; a generous bound keeps a broken
/// link from hanging the suite (it is not a latency assertion).
async fn next<T>(rx: &mut FleetEvents, mut pick: impl FnMut(FleetEvent) -> Option<T>) -> T {
    tokio::time::timeout(Duration::from_secs(30), async {
        loop {
            let e = rx.recv().await.expect("link closed");
            if let Some(t) = pick(e) {
                return t;
            }
        }
    })
    .await
    .expect("no such event within 30 s")
}

fn delta(source: &str, seq: u64, log_odds: f32) -> Message {
    Message::Map(MapDelta {
        source: name(source),
        seq,
        dimension: 2,
        resolution: 1.0,
        cells: vec![Cell { key: [3, 4, 0], log_odds }],
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn peers_exchange_and_fuse_and_bad_messages_are_dropped() {
    let fleet = name(&format!("t{}", std::process::id()));
    let (mut a, mut a_rx) =
        FleetLink::open(&ZenohParams::default(), fleet.clone(), name("a"), Role::Agent).await.unwrap();
    a.announce().await.unwrap();
    let a_at = a.locators().await;
    eprintln!("a listens on {a_at:?}");
    assert!(a_at.iter().any(|l| l.starts_with("tcp/127.0.0.1:") && !l.ends_with(":0")), "{a_at:?}");
    let params = ZenohParams { connect: a_at.clone(), ..ZenohParams::default() };
    let (mut b, mut b_rx) = FleetLink::open(&params, fleet.clone(), name("b"), Role::Agent).await.unwrap();
    b.announce().await.unwrap();

    // Each sees the other join.
    next(&mut b_rx, |e| (e == FleetEvent::Alive(name("a"))).then_some(())).await;
    next(&mut a_rx, |e| (e == FleetEvent::Alive(name("b"))).then_some(())).await;

    // A's map and a photo's coverage reach B and fuse; a late, older delta
    // and a duplicate change nothing.
    let coverage = Message::Coverage(CoverageSamples {
        source: name("a"),
        photo: 0,
        dimension: 2,
        samples: vec![CoverageSample { point: [1.0, 2.0, 0.0], value: 1.0, site: None }],
    });
    for m in [delta("a", 2, 1.5), coverage.clone(), delta("a", 1, -1.0), delta("a", 2, 1.5)] {
        a.publish(&m).await.unwrap();
    }
    let mut maps = PeerMaps::default();
    let mut photos = CoverageSet::default();
    let mut seen = 0;
    while seen < 4 {
        match next(&mut b_rx, |e| match e {
            // Catch-up replies (B asks when A appears, and at the gap
            // before delta 2) are not what this counts.
            FleetEvent::Message(Message::Snapshot(_)) => None,
            FleetEvent::Message(m) => Some(m),
            _ => None,
        })
        .await
        {
            Message::Map(d) => {
                maps.apply(&d);
            }
            Message::Coverage(c) => {
                photos.insert(c);
            }
            other => panic!("unexpected {other:?}"),
        }
        seen += 1;
    }
    assert_eq!(maps.fused(&[3, 4, 0], -2.0, 3.5), 1.5);
    assert!(photos.contains(&name("a"), 0) && photos.len() == 1);
    assert_eq!(b.counters().snapshot(), (4, 0));

    // A publishes nothing under another agent's name.
    assert!(a.publish(&delta("b", 9, 0.0)).await.is_err());

    // Bad bytes on A's keys: garbage, another protocol version, a map key
    // carrying coverage, a delta naming another source. Then a valid marker.
    let map_key = keys::agent(&fleet, &name("a"), AgentTopic::Map);
    let mut wrong_version = encode(&delta("a", 3, 0.0)).unwrap();
    wrong_version[2] = 99;
    for bytes in
        [b"not a message".to_vec(), wrong_version, encode(&coverage).unwrap(), encode(&delta("zz", 3, 0.0)).unwrap()]
    {
        a.publish_raw(&map_key, bytes).await.unwrap();
    }
    // Every other key B listens on gets garbage and another version too,
    // and one gets an oversized payload.
    let mut other_keys: Vec<String> = [AgentTopic::State, AgentTopic::Coverage, AgentTopic::Photo]
        .iter()
        .map(|t| keys::agent(&fleet, &name("a"), *t))
        .collect();
    other_keys.push(keys::assignment(&fleet, &name("b")));
    let mut other_version = encode(&coverage).unwrap();
    other_version[2..4].copy_from_slice(&(bestshot_proto::PROTOCOL_VERSION + 1).to_le_bytes());
    for key in &other_keys {
        a.publish_raw(key, b"\x00\x01garbage".to_vec()).await.unwrap();
        a.publish_raw(key, other_version.clone()).await.unwrap();
    }
    a.publish_raw(&other_keys[1], vec![0u8; bestshot_proto::MAX_MESSAGE_BYTES + 1]).await.unwrap();
    a.publish(&delta("a", 5, 0.25)).await.unwrap();
    let marker = next(&mut b_rx, |e| match e {
        FleetEvent::Message(Message::Map(d)) => Some(d),
        FleetEvent::Message(Message::Snapshot(_)) => None,
        FleetEvent::Message(other) => panic!("a bad message got through: {other:?}"),
        _ => None,
    })
    .await;
    assert_eq!(marker.seq, 5, "a bad message got through");
    assert_eq!(b.counters().snapshot(), (5, 4 + 2 * 4 + 1));

    // A leaves: B sees its token go.
    a.close().await.unwrap();
    next(&mut b_rx, |e| (e == FleetEvent::Lost(name("a"))).then_some(())).await;
    b.close().await.unwrap();
}

#[test]
fn bad_zenoh_parameters_name_the_key() {
    let cases = [
        (ZenohParams { mode: "broker".into(), ..ZenohParams::default() }, "zenoh.mode"),
        (ZenohParams { listen: vec!["udp/1.2.3.4:1".into()], ..ZenohParams::default() }, "zenoh.listen"),
        (ZenohParams { mode: "client".into(), ..ZenohParams::default() }, "zenoh.connect"),
        (ZenohParams { lease_ms: 5, ..ZenohParams::default() }, "zenoh.lease_ms"),
        (ZenohParams { event_buffer: 0, ..ZenohParams::default() }, "zenoh.event_buffer"),
    ];
    for (p, key) in cases {
        let e = p.to_config().unwrap_err().to_string();
        assert!(e.starts_with(key), "{e}");
    }
    assert!(ZenohParams::default().to_config().is_ok());
}

/// A consumer that stops draining: the link keeps at most `event_buffer`
/// events, drops and counts the rest without stalling Zenoh, and delivers
/// again once drained.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_consumer_that_falls_behind_loses_counted_events_not_the_link() {
    let fleet = name(&format!("o{}", std::process::id()));
    let (mut a, mut a_rx) =
        FleetLink::open(&ZenohParams::default(), fleet.clone(), name("a"), Role::Agent).await.unwrap();
    a.announce().await.unwrap();
    let params = ZenohParams { connect: a.locators().await, event_buffer: 8, ..ZenohParams::default() };
    let (mut b, mut b_rx) = FleetLink::open(&params, fleet.clone(), name("b"), Role::Agent).await.unwrap();
    b.announce().await.unwrap();
    next(&mut b_rx, |e| (e == FleetEvent::Alive(name("a"))).then_some(())).await;
    next(&mut a_rx, |e| (e == FleetEvent::Alive(name("b"))).then_some(())).await;
    // B caught up with A when it saw it (nothing yet).
    next(&mut b_rx, |e| matches!(e, FleetEvent::Message(Message::Snapshot(_))).then_some(())).await;
    // 40 map deltas (on one host's loopback none is lost on the way)
    // while B does not read.
    for seq in 1..=40 {
        a.publish(&delta("a", seq, 0.5)).await.unwrap();
    }
    let until = tokio::time::Instant::now() + Duration::from_secs(30);
    while b.counters().snapshot().0 < 40 {
        assert!(tokio::time::Instant::now() < until, "B accepted {:?}", b.counters().snapshot());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(b.counters().overflowed(), 40 - 8);
    let mut got = Vec::new();
    while let Ok(e) = b_rx.try_recv() {
        if let FleetEvent::Message(Message::Map(d)) = e {
            got.push(d.seq);
        }
    }
    assert_eq!(got, (1..=8).collect::<Vec<_>>(), "the first 8, in order");
    // Drained: the next one arrives.
    a.publish(&delta("a", 41, 0.5)).await.unwrap();
    let seq = next(&mut b_rx, |e| match e {
        FleetEvent::Message(Message::Map(d)) => Some(d.seq),
        _ => None,
    })
    .await;
    assert_eq!(seq, 41);
    assert_eq!(b.counters().overflowed(), 32);
    // The delta after the lost ones shows the gap: B asks A for its
    // snapshot, which holds every cell to delta 41.
    let snap = next(&mut b_rx, |e| match e {
        FleetEvent::Message(Message::Snapshot(s)) if s.map.seq == 41 => Some(s),
        _ => None,
    })
    .await;
    assert_eq!(snap.map.cells, vec![Cell { key: [3, 4, 0], log_odds: 0.5 }]);
    assert!(b.counters().stats().gaps >= 1);
    let digest = b.digest();
    assert_eq!(digest.iter().find(|d| d.source == name("a")).map(|d| d.map_seq), Some(41), "{digest:?}");
    assert!(b.counters().stats().dropped >= 32, "the lost events are counted as dropped");
}

fn photo(source: &str, n: u32) -> [Message; 2] {
    [
        Message::Coverage(CoverageSamples {
            source: name(source),
            photo: n,
            dimension: 2,
            samples: vec![CoverageSample { point: [n as f64, 2.0, 0.0], value: 1.0, site: None }],
        }),
        Message::Photo(PhotoRecord {
            source: name(source),
            photo: n,
            time_s: 1.0,
            position: vec![0.0, 0.0],
            look_at: vec![1.0, 0.0],
            gamma_d: 1.0,
            gamma_s: 1.0,
            predicted_gain: 1.0,
            region: None,
            image: String::new(),
        }),
    ]
}

/// A peer that joins after A published holds, from A's snapshot, all of
/// A's map and photos; stale copies of a state and an assignment (a
/// replay, a re-delivery after a reconnection) are dropped and counted,
/// and a copy of the newest (sent again) is ignored, not counted dropped.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_late_joiner_catches_up_and_stale_copies_are_dropped() {
    let fleet = name(&format!("late{}", std::process::id()));
    let (mut a, _a_rx) = FleetLink::open(&ZenohParams::default(), fleet.clone(), name("a"), Role::Agent).await.unwrap();
    a.announce().await.unwrap();
    for m in [delta("a", 1, 1.0), delta("a", 2, 2.0)].into_iter().chain(photo("a", 0)).chain(photo("a", 1)) {
        a.publish(&m).await.unwrap();
    }
    let params = ZenohParams { connect: a.locators().await, ..ZenohParams::default() };
    let (mut b, mut b_rx) = FleetLink::open(&params, fleet.clone(), name("b"), Role::Agent).await.unwrap();
    b.announce().await.unwrap();
    let snap = next(&mut b_rx, |e| match e {
        FleetEvent::Message(Message::Snapshot(s)) => Some(s),
        _ => None,
    })
    .await;
    assert_eq!(snap.source, name("a"));
    assert_eq!((snap.map.seq, snap.map.cells.len(), snap.coverage.len(), snap.photos.len()), (2, 1, 2, 2));
    assert_eq!(snap.map.cells[0].log_odds, 2.0, "the newest value of the cell");
    let digest = b.digest();
    let of_a = digest.iter().find(|d| d.source == name("a")).expect("a in the digest");
    assert_eq!((of_a.map_seq, of_a.photos), (2, 2));
    assert_eq!(b.records(&name("a")), 2);
    // Stale copies: a's state 7 then 5, an assignment of epoch 4 then 3.
    let state = |seq| {
        Message::State(bestshot_proto::AgentState {
            agent: name("a"),
            seq,
            time_s: 1.0,
            position: vec![0.0, 0.0],
            heading: 0.0,
            mode: bestshot_proto::Mode::Moving,
            region: None,
            region_left: Vec::new(),
            photos: 2,
            path_length_m: 0.0,
            finished: Vec::new(),
            assignment_epoch: 0,
            frame: 0,
            note: String::new(),
            map_seq: 2,
            heard: Vec::new(),
            link: Default::default(),
        })
    };
    let assignment = |epoch| Message::Assignment(bestshot_proto::Assignment { agent: name("b"), epoch, region: None });
    for m in [state(7), state(7), state(5), assignment(4), assignment(4), assignment(3), state(8)] {
        a.publish(&m).await.unwrap();
    }
    let mut heard = Vec::new();
    while heard.last() != Some(&("state", 8)) {
        heard.push(
            next(&mut b_rx, |e| match e {
                FleetEvent::Message(Message::State(s)) => Some(("state", s.seq)),
                FleetEvent::Message(Message::Assignment(a)) => Some(("assignment", a.epoch)),
                _ => None,
            })
            .await,
        );
    }
    assert_eq!(heard, [("state", 7), ("assignment", 4), ("state", 8)]);
    // The older ones are dropped and counted as such; the copies of the
    // newest (a state sent again) lose nothing and are counted apart.
    let counters = b.counters();
    assert_eq!(counters.stale.load(std::sync::atomic::Ordering::Relaxed), 2);
    assert_eq!(counters.copies.load(std::sync::atomic::Ordering::Relaxed), 2);
    assert_eq!(counters.stats().dropped, 2);
    a.close().await.unwrap();
    b.close().await.unwrap();
}

/// An agent sends its photo records again while the coordinator has not
/// acknowledged them, and stops once it has.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn photo_records_are_sent_again_until_acknowledged() {
    let fleet = name(&format!("ack{}", std::process::id()));
    let (mut a, _a_rx) = FleetLink::open(&ZenohParams::default(), fleet.clone(), name("a"), Role::Agent).await.unwrap();
    a.announce().await.unwrap();
    let params = ZenohParams { connect: a.locators().await, ..ZenohParams::default() };
    let (mut c, mut c_rx) = FleetLink::open(&params, fleet.clone(), name("coordinator"), Role::Observer).await.unwrap();
    c.announce().await.unwrap();
    next(&mut c_rx, |e| (e == FleetEvent::Alive(name("a"))).then_some(())).await;
    tokio::time::sleep(Duration::from_millis(300)).await; // a sees the coordinator's token
    for m in photo("a", 0) {
        a.publish(&m).await.unwrap();
    }
    let record = |e: FleetEvent| match e {
        FleetEvent::Message(Message::Photo(p)) => Some(p.photo),
        _ => None,
    };
    assert_eq!(next(&mut c_rx, record).await, 0);
    // Not acknowledged: it comes again.
    assert_eq!(next(&mut c_rx, record).await, 0);
    assert!(a.counters().resent.load(std::sync::atomic::Ordering::Relaxed) >= 1);
    c.publish(&Message::Ack(bestshot_proto::PhotoAck { agent: name("a"), received: 1 })).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let resent = a.counters().resent.load(std::sync::atomic::Ordering::Relaxed);
    tokio::time::sleep(2 * bestshot_link::catchup::RESEND_AFTER).await;
    assert_eq!(a.counters().resent.load(std::sync::atomic::Ordering::Relaxed), resent, "sent again after the ack");
    a.close().await.unwrap();
    c.close().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_hears_its_own_robot_only_and_drops_bad_robot_messages() {
    use bestshot_proto::robot::{self, Pose, RobotMessage, RobotTopic};
    let fleet = name(&format!("robot{}", std::process::id()));
    let (mut agent, mut rx) =
        FleetLink::open(&ZenohParams::default(), fleet.clone(), name("r0"), Role::Agent).await.unwrap();
    agent.announce().await.unwrap();
    let params = ZenohParams { connect: agent.locators().await, ..ZenohParams::default() };
    let (vehicle, _vehicle_rx) = FleetLink::open(&params, fleet.clone(), name("r0"), Role::Robot).await.unwrap();
    let watcher = name("watcher");
    let (mut other, _other_rx) = FleetLink::open(&params, fleet.clone(), watcher, Role::Observer).await.unwrap();
    other.announce().await.unwrap();
    next(&mut rx, |e| (e == FleetEvent::Alive(name("watcher"))).then_some(())).await;
    let pose = |robot: &str, x: f64| Pose {
        contract: robot::CONTRACT_VERSION,
        robot: name(robot),
        stamp_ns: 1,
        frame: robot::MISSION_FRAME.into(),
        position: [x, 0.0, 0.0],
        heading: 0.0,
        moving: false,
    };
    // Another robot's pose on its own key: not this agent's business.
    vehicle.publish_robot(&RobotMessage::Pose(pose("r1", 1.0))).await.unwrap();
    // On r0's key: a pose naming r1, another contract version, and not JSON.
    let key = keys::robot(&fleet, &name("r0"), RobotTopic::Pose);
    let named_r1 = robot::encode(&RobotMessage::Pose(pose("r1", 2.0))).unwrap();
    let other_version = String::from_utf8(robot::encode(&RobotMessage::Pose(pose("r0", 3.0))).unwrap())
        .unwrap()
        .replace("\"contract\":1", "\"contract\":9")
        .into_bytes();
    for bytes in [named_r1, other_version, b"{not json".to_vec()] {
        vehicle.publish_raw(&key, bytes).await.unwrap();
    }
    // Then its own robot's valid pose, the marker.
    vehicle.publish_robot(&RobotMessage::Pose(pose("r0", 4.0))).await.unwrap();
    let got = next(&mut rx, |e| match e {
        FleetEvent::Robot(RobotMessage::Pose(p)) => Some(p),
        _ => None,
    })
    .await;
    assert_eq!(got.position[0], 4.0, "a bad or foreign pose got through: {got:?}");
    assert_eq!(agent.counters().snapshot().1, 3, "the three bad poses are counted");
    for l in [agent, vehicle, other] {
        l.close().await.unwrap();
    }
}
