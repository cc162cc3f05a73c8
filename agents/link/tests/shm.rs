//! Depth frames over iceoryx2 between real processes: this test binary
//! runs itself again as the publisher or the subscriber (the `child_*`
//! tests, which do nothing unless started that way).

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use bestshot_link::shm::{self, FramePublisher, FrameQueue, FrameReceiver, SensorConfig};
use bestshot_proto::keys::Name;
use bestshot_proto::sensor::{self, DepthFrameHeader, SensorKind};

const ROLE: &str = "BESTSHOT_SHM_TEST_ROLE";
const SERVICE: &str = "BESTSHOT_SHM_TEST_SERVICE";
/// Frames of the test pattern: 64 x 48 depths.
const W: u32 = 64;
const H: u32 = 48;

fn service(name: &str) -> String {
    sensor::service_name(&fleet(&format!("test-{name}-{}", std::process::id())), &fleet("r0"), SensorKind::Depth)
}

/// A test limit: one publisher only, so a second one can open the service
/// only once the first one's resources are gone.
fn limits() -> SensorConfig {
    SensorConfig {
        max_publishers: 1,
        max_subscribers: 2,
        max_nodes: 4,
        buffer: 16,
        max_rays: (W * H) as usize,
        ..Default::default()
    }
}

/// A name for tests (fleet or robot).
fn fleet(name: &str) -> Name {
    Name::new("name", name).unwrap()
}

fn header(sequence: u64, tag: u64) -> DepthFrameHeader {
    DepthFrameHeader {
        magic: sensor::MAGIC,
        layout_version: sensor::LAYOUT_VERSION,
        width: W,
        height: H,
        dimension: 3,
        flags: 0,
        sequence,
        timestamp_ns: sequence * 1_000_000,
        tick: tag,
        position: [1.0, 2.0, 3.0],
        forward: [0.0, 1.0, 0.0],
        heading: 0.0,
        fov: [1.2, 0.9],
        max_range: 20.0,
    }
}

/// The depths of frame `sequence` from publisher `tag`: every value differs.
fn depths(sequence: u64, tag: u64) -> Vec<f32> {
    (0..W * H).map(|i| (tag * 1000 + sequence) as f32 + i as f32 * 1e-3).collect()
}

fn me(role: &str, service: &str, test: &str) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args(["--exact", test, "--ignored", "--nocapture", "--test-threads", "1"])
        .env(ROLE, role)
        .env(SERVICE, service)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

/// Publisher process: frames 1, 2, ... tagged with `$BESTSHOT_SHM_TEST_ROLE`'s
/// number, one per 2 ms, until killed (or 20 000 frames).
#[test]
#[ignore = "run by the cross-process tests"]
fn child_publisher() {
    let Ok(role) = std::env::var(ROLE) else { return };
    let tag: u64 = role.trim_start_matches("publisher").parse().unwrap();
    let service = std::env::var(SERVICE).unwrap();
    let mut p =
        FramePublisher::<sensor::Depth>::open(&format!("test-publisher-{}", std::process::id()), &service, &limits())
            .unwrap();
    println!("up");
    for seq in 1..=20_000u64 {
        p.publish(&header(seq, tag), &depths(seq, tag)).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Subscriber process: prints "frame <tag> <seq> ok" per frame received
/// (ok: the depths are the expected ones), until killed.
#[test]
#[ignore = "run by the cross-process tests"]
fn child_subscriber() {
    let Ok(_) = std::env::var(ROLE) else { return };
    let service = std::env::var(SERVICE).unwrap();
    let rt = tokio::runtime::Builder::new_current_thread().build().unwrap();
    let (_rx_handle, mut rx) = FrameReceiver::spawn_with::<sensor::Depth, _>(
        &format!("test-subscriber-{}", std::process::id()),
        &service,
        &limits(),
        |h, d| Ok((*h, d.to_vec())),
    )
    .unwrap();
    println!("up");
    rt.block_on(async {
        while let Some(batch) = rx.recv().await {
            for (h, d) in batch {
                let ok = d == depths(h.sequence, h.tick);
                println!("frame {} {} {}", h.tick, h.sequence, if ok { "ok" } else { "corrupt" });
            }
        }
    });
}

fn kill(child: &mut Child) {
    child.kill().unwrap();
    child.wait().unwrap();
}

/// SIGKILLs a `child_publisher` (it cannot clean up), then removes the
/// dead node's resources, as every process does before it opens a service
/// (another test's process may have done it already; retried briefly: a
/// concurrent cleaner may hold the dead node).
fn kill_publisher(child: &mut Child) {
    let node = format!("test-publisher-{}", child.id());
    kill(child);
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        shm::clean_up_dead_nodes();
        if shm::node_names().iter().all(|(n, _)| *n != node) {
            break;
        }
        assert!(Instant::now() < until, "the dead publisher's node stays: {:?}", shm::node_names());
        std::thread::sleep(Duration::from_millis(20));
    }
}

type Raw = (DepthFrameHeader, Vec<f32>);

fn raw_receiver(name: &str, service: &str) -> (FrameReceiver, FrameQueue<Raw>) {
    FrameReceiver::spawn_with::<sensor::Depth, _>(name, service, &limits(), |h, d| {
        h.validate::<3>(d.len())?;
        Ok((*h, d.to_vec()))
    })
    .unwrap()
}

/// Receives until `n` frames came (or 20 s passed).
fn take(rx: &mut FrameQueue<Raw>, n: usize) -> Vec<Raw> {
    let until = Instant::now() + Duration::from_secs(20);
    let mut got = Vec::new();
    while got.len() < n && Instant::now() < until {
        match rx.try_recv() {
            batch if !batch.is_empty() => got.extend(batch),
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    got
}

#[test]
fn frames_cross_processes_intact_and_in_order_and_survive_a_killed_publisher() {
    let service = service("cross");
    let (receiver, mut rx) = raw_receiver(&format!("test-main-{}", std::process::id()), &service);
    let mut first = me("publisher1", &service, "child_publisher");
    let got = take(&mut rx, 50);
    assert_eq!(got.len(), 50, "frames from the first publisher");
    let mut last = 0;
    for (h, d) in &got {
        assert_eq!(h.tick, 1);
        assert!(h.sequence > last, "out of order: {} after {last}", h.sequence);
        last = h.sequence;
        assert_eq!(*d, depths(h.sequence, 1), "frame {} corrupted", h.sequence);
    }
    // SIGKILL mid-stream: it cannot clean up. A new publisher (the service
    // allows one) must remove the dead one's resources to open it, and the
    // same subscriber, never restarted, receives its frames.
    let first_node = format!("test-publisher-{}", first.id());
    assert!(shm::node_names().contains(&(first_node.clone(), true)), "{:?}", shm::node_names());
    kill_publisher(&mut first);
    let mut second = me("publisher2", &service, "child_publisher");
    let until = Instant::now() + Duration::from_secs(20);
    let mut from_second = Vec::new();
    while from_second.len() < 20 && Instant::now() < until {
        let batch = rx.try_recv();
        if batch.is_empty() {
            std::thread::sleep(Duration::from_millis(1));
        }
        for (h, d) in batch.into_iter().filter(|(h, _)| h.tick == 2) {
            assert_eq!(d, depths(h.sequence, 2));
            from_second.push(h.sequence);
        }
    }
    kill(&mut second);
    assert_eq!(from_second.len(), 20, "the subscriber did not resume after the publisher was killed");
    assert!(from_second.windows(2).all(|w| w[0] < w[1]), "{from_second:?}");
    assert_eq!(receiver.stats().snapshot().rejected, 0, "no frame rejected");
}

#[test]
fn a_killed_subscriber_does_not_wedge_the_publisher_and_a_new_one_receives() {
    let service = service("subkill");
    let mut p =
        FramePublisher::<sensor::Depth>::open(&format!("test-main-{}", std::process::id()), &service, &limits())
            .unwrap();
    let read_frames = |child: &mut Child, n: usize, p: &mut FramePublisher, seq: &mut u64| -> usize {
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let until = Instant::now() + Duration::from_secs(20);
        let mut ok = 0;
        while ok < n && Instant::now() < until {
            *seq += 1;
            p.publish(&header(*seq, 7), &depths(*seq, 7)).unwrap();
            std::thread::sleep(Duration::from_millis(2));
            while let Ok(line) = lines.try_recv() {
                assert!(!line.ends_with("corrupt"), "{line}");
                if line.ends_with(" ok") {
                    ok += 1;
                }
            }
        }
        ok
    };
    let mut seq = 0;
    let mut first = me("subscriber", &service, "child_subscriber");
    assert!(read_frames(&mut first, 20, &mut p, &mut seq) >= 20);
    kill(&mut first);
    // The publisher goes on publishing into a dead subscriber's buffer
    // without blocking or failing...
    for _ in 0..100 {
        seq += 1;
        p.publish(&header(seq, 7), &depths(seq, 7)).unwrap();
    }
    // ...and a new subscriber process receives.
    let mut second = me("subscriber", &service, "child_subscriber");
    let n = read_frames(&mut second, 20, &mut p, &mut seq);
    kill(&mut second);
    assert!(n >= 20, "the new subscriber got {n} frames");
}

#[test]
fn a_frame_of_another_layout_version_or_impossible_size_is_rejected() {
    let service = service("version");
    let (receiver, mut rx) = raw_receiver(&format!("test-sub-{}", std::process::id()), &service);
    let mut p = FramePublisher::<sensor::Depth>::open(&format!("test-pub-{}", std::process::id()), &service, &limits())
        .unwrap();
    let mut old = header(1, 0);
    old.layout_version = sensor::LAYOUT_VERSION + 1;
    p.publish(&old, &depths(1, 0)).unwrap();
    let mut wide = header(2, 0);
    wide.width = W + 1; // the slice no longer matches width x height
    p.publish(&wide, &depths(2, 0)).unwrap();
    let mut bad_magic = header(3, 0);
    bad_magic.magic = 0;
    p.publish(&bad_magic, &depths(3, 0)).unwrap();
    p.publish(&header(4, 0), &depths(4, 0)).unwrap();
    let got = take(&mut rx, 1);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].0.sequence, 4, "only the good frame arrives");
    let c = receiver.stats().snapshot();
    assert_eq!((c.received, c.rejected), (1, 3));
    assert_eq!(c.missed, 0, "rejected frames are not gaps");
    // The errors say what is wrong.
    let e = old.validate::<3>((W * H) as usize).unwrap_err().to_string();
    assert!(e.contains("layout version"), "{e}");
    let e = wide.validate::<3>((W * H) as usize).unwrap_err().to_string();
    assert!(e.contains("depths"), "{e}");
}

#[test]
fn a_gap_in_sequence_numbers_is_counted() {
    let service = service("gap");
    let (receiver, mut rx) = raw_receiver(&format!("test-sub-{}", std::process::id()), &service);
    let mut p = FramePublisher::<sensor::Depth>::open(&format!("test-pub-{}", std::process::id()), &service, &limits())
        .unwrap();
    for seq in [1, 2, 5, 6] {
        p.publish(&header(seq, 0), &depths(seq, 0)).unwrap();
    }
    assert_eq!(take(&mut rx, 4).len(), 4);
    assert_eq!(receiver.stats().snapshot().missed, 2, "frames 3 and 4 missed");
}

#[test]
fn recorded_frames_read_back_identically() {
    let mut file = Vec::new();
    sensor::record::write_record_magic(&mut file).unwrap();
    for seq in 1..=3 {
        sensor::record::write_record(&mut file, &header(seq, 1), &depths(seq, 1)).unwrap();
    }
    let back = sensor::record::read_records(&file).unwrap();
    assert_eq!(back.len(), 3);
    for (k, (h, d)) in back.iter().enumerate() {
        assert_eq!(*h, header(k as u64 + 1, 1));
        assert_eq!(*d, depths(k as u64 + 1, 1));
    }
    let e = sensor::record::read_records(&file[..file.len() - 1]).unwrap_err();
    assert!(e.contains("offset"), "{e}");
    assert!(sensor::record::read_records(b"nonsense").is_err());
}

#[test]
fn point_clouds_of_any_size_arrive_as_beams_and_bad_ones_are_rejected() {
    use sensor::{CloudPoint, PointCloudHeader, Points};
    let service =
        sensor::service_name(&fleet(&format!("test-points-{}", std::process::id())), &fleet("r0"), SensorKind::Points);
    let (receiver, mut rx) =
        FrameReceiver::spawn_points::<3>(&format!("test-sub-{}", std::process::id()), &service, &limits()).unwrap();
    let mut p =
        FramePublisher::<Points>::open(&format!("test-pub-{}", std::process::id()), &service, &limits()).unwrap();
    let cloud = |seq: u64, n: usize| -> (PointCloudHeader, Vec<CloudPoint>) {
        let points: Vec<CloudPoint> = (0..n)
            .map(|i| CloudPoint { x: i as f32 * 0.01, y: 2.0, z: -1.0, flags: (i % 2) as u32 * sensor::POINT_HIT })
            .collect();
        let header = PointCloudHeader {
            magic: sensor::CLOUD_MAGIC,
            layout_version: sensor::LAYOUT_VERSION,
            dimension: 3,
            flags: sensor::FLAG_MOVING,
            points: n as u32,
            reserved: 0,
            sequence: seq,
            timestamp_ns: 2_500_000_000,
            tick: seq,
            origin: [10.0, 20.0, 3.0],
            heading: 0.5,
            max_range: 25.0,
        };
        (header, points)
    };
    // Three sizes in a row: the publisher's samples grow as needed.
    for (seq, n) in [(1u64, 10usize), (2, 1000), (3, 37)] {
        let (h, pts) = cloud(seq, n);
        p.publish(&h, &pts).unwrap();
    }
    let (mut far_h, mut far) = cloud(4, 5);
    far[2].x = 30.0; // beyond max_range
    far_h.sequence = 4;
    p.publish(&far_h, &far).unwrap();
    let (mut wrong, pts) = cloud(5, 5);
    wrong.magic = sensor::MAGIC; // a depth header's magic
    p.publish(&wrong, &pts).unwrap();
    let until = Instant::now() + Duration::from_secs(10);
    let mut got = Vec::new();
    while got.len() < 3 && Instant::now() < until {
        match rx.try_recv() {
            batch if !batch.is_empty() => got.extend(batch),
            _ => std::thread::sleep(Duration::from_millis(1)),
        }
    }
    assert_eq!(got.iter().map(|f| f.beams.len()).collect::<Vec<_>>(), [10, 1000, 37]);
    let f = &got[1];
    assert_eq!((f.sequence, f.tick, f.moving), (2, 2, true));
    assert!((f.time_s - 2.5).abs() < 1e-12 && (f.heading - 0.5).abs() < 1e-12);
    let b = &f.beams[7];
    assert!(b.hit);
    assert!((b.end - nalgebra::Vector3::new(10.07, 22.0, 2.0)).norm() < 1e-5, "{:?}", b.end);
    assert!(!f.beams[8].hit);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(receiver.stats().snapshot().rejected, 2, "the far point and the wrong magic are rejected");
}

#[test]
fn a_frame_of_another_layout_version_between_good_ones_is_counted_once() {
    let service = service("version-once");
    let (receiver, mut rx) = raw_receiver(&format!("test-sub-{}", std::process::id()), &service);
    let mut p = FramePublisher::<sensor::Depth>::open(&format!("test-pub-{}", std::process::id()), &service, &limits())
        .unwrap();
    p.publish(&header(1, 0), &depths(1, 0)).unwrap();
    let mut newer = header(2, 0);
    newer.layout_version = sensor::LAYOUT_VERSION + 1;
    p.publish(&newer, &depths(2, 0)).unwrap();
    p.publish(&header(3, 0), &depths(3, 0)).unwrap();
    let got = take(&mut rx, 2);
    assert_eq!(got.iter().map(|(h, _)| h.sequence).collect::<Vec<_>>(), [1, 3]);
    let c = receiver.stats().snapshot();
    assert_eq!((c.received, c.rejected, c.missed), (2, 1, 0), "rejected once, and not also missed");
}

#[test]
fn a_restarted_driver_whose_sequence_starts_again_is_received() {
    let service = service("restart-seq");
    let (receiver, mut rx) = raw_receiver(&format!("test-sub-{}", std::process::id()), &service);
    let mut p = FramePublisher::<sensor::Depth>::open(&format!("test-pub-{}", std::process::id()), &service, &limits())
        .unwrap();
    for run in 0..2 {
        for seq in 1..=5 {
            p.publish(&header(seq, 0), &depths(seq, 0)).unwrap();
        }
        let got = take(&mut rx, 5);
        assert_eq!(got.iter().map(|(h, _)| h.sequence).collect::<Vec<_>>(), [1, 2, 3, 4, 5], "run {run}");
    }
    let c = receiver.stats().snapshot();
    assert_eq!((c.received, c.missed, c.superseded), (10, 0, 0));
}

#[test]
fn a_consumer_slower_than_the_sensor_gets_the_newest_frames_and_counts_the_older_superseded() {
    let service = service("slow-consumer");
    let (receiver, mut rx) = raw_receiver(&format!("test-sub-{}", std::process::id()), &service);
    let mut p = FramePublisher::<sensor::Depth>::open(&format!("test-pub-{}", std::process::id()), &service, &limits())
        .unwrap();
    // 100 frames while the consumer is busy elsewhere (it takes none).
    let n = 100u64;
    for seq in 1..=n {
        p.publish(&header(seq, 0), &depths(seq, 0)).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let until = Instant::now() + Duration::from_secs(10);
    while receiver.stats().snapshot().received + receiver.stats().snapshot().missed < n {
        assert!(Instant::now() < until, "{:?}", receiver.stats().snapshot());
        std::thread::sleep(Duration::from_millis(5));
    }
    let got = rx.try_recv();
    let buffer = limits().buffer as u64;
    let c = receiver.stats().snapshot();
    assert_eq!(got.last().map(|(h, _)| h.sequence), Some(n), "the newest frame is there");
    assert_eq!(got.len() as u64, buffer, "the newest `buffer` frames wait");
    assert_eq!(c.missed, 0, "the receiving thread never waits, so shared memory never overflows: {c:?}");
    assert_eq!(c.superseded, n - buffer, "{c:?}");
    assert!(got.windows(2).all(|w| w[0].0.sequence + 1 == w[1].0.sequence));
}

#[test]
fn the_documented_iceoryx2_version_is_the_one_built() {
    let lock = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../Cargo.lock")).unwrap();
    let built = lock.split("name = \"iceoryx2\"\nversion = \"").nth(1).unwrap().split('"').next().unwrap();
    assert_eq!(built, shm::ICEORYX2_VERSION, "README and ICEORYX2_VERSION must name the iceoryx2 drivers need");
}

#[test]
fn a_driver_that_opens_the_service_with_other_limits_is_told_which() {
    let service = service("limits");
    let _p = FramePublisher::<sensor::Depth>::open(&format!("test-pub-{}", std::process::id()), &service, &limits())
        .unwrap();
    // iceoryx2's defaults, as a driver that read nothing would ask.
    let defaults = SensorConfig { max_publishers: 2, max_subscribers: 8, max_nodes: 20, buffer: 2, ..limits() };
    let e = FrameReceiver::spawn::<3>(&format!("test-sub-{}", std::process::id()), &service, &defaults).unwrap_err();
    let e = e.to_string();
    for needle in [service.as_str(), "max_publishers = 2", "buffer = 2", "history 1", shm::ICEORYX2_VERSION] {
        assert!(e.contains(needle), "{needle:?} not in: {e}");
    }
}

/// A `FrameStream` (awaited on the runtime, no thread of its own) wakes on
/// frames published after it waits, takes every one in order, validates
/// each, and counts a gap in the sequence as missed.
#[test]
fn a_frame_stream_on_the_runtime_takes_every_frame_in_order() {
    let service = service("stream");
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut rx = shm::FrameStream::open_with::<sensor::Depth>(
            &format!("test-stream-sub-{}", std::process::id()),
            &service,
            &limits(),
            |h, d| Ok((h.sequence, d.len())),
        )
        .unwrap();
        // Published while the stream waits: it wakes.
        let name = service.clone();
        let publish = std::thread::spawn(move || {
            let mut p = FramePublisher::<sensor::Depth>::open(
                &format!("test-stream-pub-{}", std::process::id()),
                &name,
                &limits(),
            )
            .unwrap();
            std::thread::sleep(Duration::from_millis(50));
            for seq in [1, 2, 3, 5] {
                p.publish(&header(seq, 0), &depths(seq, 0)).unwrap();
            }
            // Open until the frames were taken.
            std::thread::sleep(Duration::from_millis(500));
        });
        let mut got = Vec::new();
        while got.len() < 4 {
            let batch = tokio::time::timeout(Duration::from_secs(5), rx.recv()).await.expect("woken").unwrap();
            got.extend(batch.into_iter().map(|(seq, _)| seq));
        }
        publish.join().unwrap();
        assert_eq!(got, [1, 2, 3, 5]);
        let c = rx.stats().snapshot();
        assert_eq!((c.received, c.rejected, c.missed), (4, 0, 1), "{c:?}");
    });
}

/// A `FrameStream` whose task is busy while the sensor runs on: the
/// newest `buffer` frames wait in shared memory, in order, and the older
/// ones, overwritten there, are counted as superseded (not missed, and
/// not logged as lost): what a `FrameQueue` gives a slow consumer.
#[test]
fn a_frame_stream_slower_than_the_sensor_gets_the_newest_frames_and_counts_the_older_superseded() {
    let service = service("slow-stream");
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut rx = shm::FrameStream::open_with::<sensor::Depth>(
            &format!("test-slow-stream-sub-{}", std::process::id()),
            &service,
            &limits(),
            |h, d| Ok((h.sequence, d[0])),
        )
        .unwrap();
        let mut p = FramePublisher::<sensor::Depth>::open(
            &format!("test-slow-stream-pub-{}", std::process::id()),
            &service,
            &limits(),
        )
        .unwrap();
        // The first frame, taken as it comes.
        p.publish(&header(1, 0), &depths(1, 0)).unwrap();
        let first = tokio::time::timeout(Duration::from_secs(5), rx.recv()).await.expect("woken").unwrap();
        assert_eq!(first.iter().map(|(s, _)| *s).collect::<Vec<_>>(), [1]);
        // Then 99 while the task does something else.
        let n = 100u64;
        for seq in 2..=n {
            p.publish(&header(seq, 0), &depths(seq, 0)).unwrap();
        }
        let got = tokio::time::timeout(Duration::from_secs(5), rx.recv()).await.expect("woken").unwrap();
        let buffer = limits().buffer as u64;
        let seqs: Vec<u64> = got.iter().map(|(s, _)| *s).collect();
        assert_eq!(seqs, ((n - buffer + 1)..=n).collect::<Vec<_>>(), "the newest `buffer` frames, in order");
        assert!(got.iter().all(|(s, d)| *d == depths(*s, 0)[0]), "each frame's own depths");
        let c = rx.stats().snapshot();
        assert_eq!((c.received, c.missed, c.superseded), (1 + buffer, 0, n - 1 - buffer), "{c:?}");
        // Then a real gap, with the task keeping up: missed.
        for seq in [n + 1, n + 4] {
            p.publish(&header(seq, 0), &depths(seq, 0)).unwrap();
        }
        let mut more = Vec::new();
        while more.len() < 2 {
            let batch = tokio::time::timeout(Duration::from_secs(5), rx.recv()).await.expect("woken").unwrap();
            more.extend(batch.into_iter().map(|(s, _)| s));
        }
        assert_eq!(more, [n + 1, n + 4]);
        let c = rx.stats().snapshot();
        assert_eq!((c.missed, c.superseded), (2, n - 1 - buffer), "{c:?}");
    });
}

/// The agent's receiver (a `FrameStream` on its loop's one-thread runtime)
/// through a sensor driver's crash: a publisher process SIGKILLed
/// mid-stream, its resources cleaned up, and a new publisher, whose
/// sequence starts again, opening the service. The same stream, never
/// reopened, takes the new driver's frames, intact and in order.
#[test]
fn a_frame_stream_survives_a_killed_publisher_and_takes_the_next_ones_frames() {
    let service = service("stream-cross");
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let mut rx = shm::FrameStream::open_with::<sensor::Depth>(
            &format!("test-stream-main-{}", std::process::id()),
            &service,
            &limits(),
            |h, d| {
                h.validate::<3>(d.len())?;
                Ok((*h, d.to_vec()))
            },
        )
        .unwrap();
        // Frames from publisher `tag` until `n` came (each checked).
        async fn frames_from(rx: &mut shm::FrameStream<Raw>, tag: u64, n: usize) -> Vec<u64> {
            let mut seqs = Vec::new();
            while seqs.len() < n {
                let batch = tokio::time::timeout(Duration::from_secs(20), rx.recv())
                    .await
                    .unwrap_or_else(|_| panic!("no frame from publisher {tag} within 20 s after {seqs:?}"))
                    .unwrap();
                for (h, d) in batch.into_iter().filter(|(h, _)| h.tick == tag) {
                    assert_eq!(d, depths(h.sequence, tag), "frame {} of publisher {tag} corrupted", h.sequence);
                    seqs.push(h.sequence);
                }
            }
            seqs
        }
        let mut first = me("publisher1", &service, "child_publisher");
        let got = frames_from(&mut rx, 1, 30).await;
        assert!(got.windows(2).all(|w| w[0] < w[1]), "{got:?}");
        kill_publisher(&mut first);
        let mut second = me("publisher2", &service, "child_publisher");
        let from_second = frames_from(&mut rx, 2, 20).await;
        kill(&mut second);
        assert!(from_second.windows(2).all(|w| w[0] < w[1]), "{from_second:?}");
        assert_eq!(rx.stats().snapshot().rejected, 0, "no frame rejected");
    });
}
