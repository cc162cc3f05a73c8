//! Map-delta propagation between two agents over Zenoh on loopback: A
//! publishes a delta, B's event channel delivers it decoded and validated.
//! Measured as a ping-pong (A -> B -> A, halved) so both clocks are one.
//! Deltas of 100 cells (a frame's change in 2D) and 5 000 cells (3D).
//! Besides criterion's estimate, a run of 2 000 round trips prints the
//! p50 and p99 of the one-way latency.

use std::time::{Duration, Instant};

use bestshot_link::fleet::FleetEvents;
use bestshot_link::fleet::{FleetEvent, FleetLink, Role, ZenohParams};
use bestshot_proto::keys::Name;
use bestshot_proto::{Cell, MapDelta, Message};
use criterion::{criterion_group, criterion_main, Criterion};

fn name(s: &str) -> Name {
    Name::new("bench", s).unwrap()
}

fn delta(source: &str, seq: u64, cells: usize) -> Message {
    Message::Map(MapDelta {
        source: name(source),
        seq,
        dimension: 3,
        resolution: 0.5,
        cells: (0..cells as i32).map(|i| Cell { key: [i % 50, i / 50, 3], log_odds: 0.85 }).collect(),
    })
}

async fn next_map(rx: &mut FleetEvents) -> u64 {
    loop {
        if let Some(FleetEvent::Message(Message::Map(d))) = rx.recv().await {
            return d.seq;
        }
    }
}

struct Pair {
    a: FleetLink,
    a_rx: FleetEvents,
    b: FleetLink,
    b_rx: FleetEvents,
    seq: u64,
}

impl Pair {
    async fn new(tag: &str) -> Pair {
        let fleet = name(&format!("{tag}{}", std::process::id()));
        let (mut a, a_rx) =
            FleetLink::open(&ZenohParams::default(), fleet.clone(), name("a"), Role::Agent).await.unwrap();
        a.announce().await.unwrap();
        let params = ZenohParams { connect: a.locators().await, ..ZenohParams::default() };
        let (mut b, mut b_rx) = FleetLink::open(&params, fleet, name("b"), Role::Agent).await.unwrap();
        b.announce().await.unwrap();
        loop {
            if let Some(FleetEvent::Alive(who)) = b_rx.recv().await {
                if who == name("a") {
                    break;
                }
            }
        }
        let mut p = Pair { a, a_rx, b, b_rx, seq: 0 };
        // Warm the routes both ways.
        for _ in 0..20 {
            p.round_trip(10).await;
        }
        p
    }

    async fn round_trip(&mut self, cells: usize) -> Duration {
        self.seq += 1;
        let (ping, pong) = (delta("a", self.seq, cells), delta("b", self.seq, cells));
        let t = Instant::now();
        send_until_heard(&self.a, &ping, &mut self.b_rx, self.seq).await;
        send_until_heard(&self.b, &pong, &mut self.a_rx, self.seq).await;
        t.elapsed()
    }
}

/// Publishes `m` until `rx` delivers delta `seq`. Deltas go with
/// congestion control `drop` (a fleet repairs a loss from the next delta's
/// gap; here no next one comes): a loss, rare on loopback, is reported and
/// sent again, so the bench never waits forever.
async fn send_until_heard(from: &FleetLink, m: &Message, rx: &mut FleetEvents, seq: u64) {
    loop {
        from.publish(m).await.unwrap();
        match tokio::time::timeout(Duration::from_secs(2), next_map(rx)).await {
            Ok(got) => {
                assert_eq!(got, seq);
                return;
            }
            Err(_) => eprintln!("delta {seq} lost on the way (no route yet, or congestion control drop): sent again"),
        }
    }
}

fn propagation(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let mut pair = rt.block_on(Pair::new("delta"));
    for cells in [100usize, 5000] {
        let mut one_way: Vec<Duration> = (0..2000).map(|_| rt.block_on(pair.round_trip(cells)) / 2).collect();
        one_way.sort();
        eprintln!(
            "map delta of {cells} cells, one way over 2000 round trips: p50 {:?}, p99 {:?}",
            one_way[one_way.len() / 2],
            one_way[one_way.len() * 99 / 100]
        );
        c.bench_function(&format!("map_delta_{cells}_cells_round_trip"), |bench| {
            bench.iter_custom(|iters| (0..iters).map(|_| rt.block_on(pair.round_trip(cells))).sum())
        });
    }
}

/// Catch-up: B asks A for its snapshot (A published a 5 000-cell map in
/// 5 deltas and 20 photos of 256 samples each) and its event channel
/// delivers it decoded and validated. The reference, in the same run, is
/// one 5 000-cell delta one way (`propagation`, which runs first). Nothing
/// is published after it: a delta queued behind a snapshot reply may be
/// dropped (congestion control `drop`; in a fleet the gap it leaves is
/// caught up), and this bench would wait for it.
fn snapshot_fetch(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let mut pair = rt.block_on(Pair::new("snapshot"));
    rt.block_on(async {
        for k in 0..5 {
            pair.seq += 1;
            let Message::Map(mut d) = delta("a", pair.seq, 1000) else { unreachable!() };
            d.cells.iter_mut().for_each(|c| c.key[2] = k);
            pair.a.publish(&Message::Map(d)).await.unwrap();
        }
        for photo in 0..20 {
            let samples = (0..256)
                .map(|i| bestshot_proto::CoverageSample {
                    point: [i as f64, photo as f64, 1.0],
                    value: 1.0,
                    site: Some(i),
                })
                .collect();
            let c = bestshot_proto::CoverageSamples { source: name("a"), photo, dimension: 3, samples };
            pair.a.publish(&Message::Coverage(c)).await.unwrap();
        }
    });
    let bytes = pair.a.snapshot_bytes();
    let fetch = |pair: &mut Pair| {
        rt.block_on(async {
            // What is already queued (A's own deltas reaching B) first.
            while pair.b_rx.try_recv().is_ok() {}
            let t = Instant::now();
            pair.b.fetch_snapshot(&name("a"));
            loop {
                match tokio::time::timeout(Duration::from_secs(2), pair.b_rx.recv()).await {
                    Ok(Some(FleetEvent::Message(Message::Snapshot(s)))) => {
                        assert_eq!(s.map.cells.len(), 5000);
                        return t.elapsed();
                    }
                    Ok(_) => {}
                    // A query that coincided with one in flight: ask again.
                    Err(_) => {
                        eprintln!("no snapshot within 2 s: asking again");
                        pair.b.fetch_snapshot(&name("a"));
                    }
                }
            }
        })
    };
    let mut times: Vec<Duration> = (0..200).map(|_| fetch(&mut pair)).collect();
    times.sort();
    eprintln!(
        "snapshot of {bytes} B (5000 cells, 20 photos): fetch p50 {:?}, p99 {:?} over 200",
        times[times.len() / 2],
        times[times.len() * 99 / 100]
    );
    c.bench_function("snapshot_5000_cells_20_photos_fetch", |bench| {
        bench.iter_custom(|iters| (0..iters).map(|_| fetch(&mut pair)).sum())
    });
}

criterion_group!(benches, propagation, snapshot_fetch);
criterion_main!(benches);
