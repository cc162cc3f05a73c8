//! Map-delta latency between two agents through the fleet's router: as
//! `bestshot deploy` configures it (clients of a router, mutual TLS with
//! the fleet's CA, access control on) against plain TCP through the same
//! router, and against two peers linked directly (the single-host
//! reference, measured in the same run). A publishes a delta, B's event
//! channel delivers it decoded and validated; measured as a ping-pong
//! (A -> B -> A, halved) so both clocks are one. Besides criterion's
//! estimate, 2 000 round trips give the one-way p50 and p99.
//!
//! `cargo bench -p bestshot --bench router -- --warm-up-time 1 --measurement-time 3`

use std::time::{Duration, Instant};

use bestshot::deployment::fleet_file::FleetFile;
use bestshot::deployment::{client_zenoh, router_config, tls_files};
use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role, ZenohParams};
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
        dimension: 2,
        resolution: 1.0,
        cells: (0..cells as i32).map(|i| Cell { key: [i % 50, i / 50, 0], log_odds: 0.85 }).collect(),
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
    _router: Option<zenoh::Session>,
}

/// How the two agents are linked.
#[derive(Clone, Copy, Debug)]
enum Link {
    /// Peers, directly (one host's simulation).
    Direct,
    /// Clients of a router, plain TCP, no access control.
    RouterTcp,
    /// Clients of a router over mutual TLS with access control (a deployed fleet).
    RouterTls,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

impl Pair {
    async fn new(link: Link, fleet_file: &FleetFile, dir: &std::path::Path) -> Pair {
        let fleet = fleet_file.fleet.clone();
        let (pa, pb, router) = match link {
            Link::Direct => {
                let port = free_port();
                let a = ZenohParams { listen: vec![format!("tcp/127.0.0.1:{port}")], ..ZenohParams::default() };
                let b = ZenohParams { connect: vec![format!("tcp/127.0.0.1:{port}")], ..ZenohParams::default() };
                (a, b, None)
            }
            Link::RouterTcp => {
                let port = free_port();
                let mut c = zenoh::Config::default();
                c.insert_json5("mode", "\"router\"").unwrap();
                c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
                c.insert_json5("scouting/multicast/enabled", "false").unwrap();
                let router = zenoh::open(c).await.unwrap();
                let client = ZenohParams {
                    mode: "client".into(),
                    listen: Vec::new(),
                    connect: vec![format!("tcp/127.0.0.1:{port}")],
                    ..ZenohParams::default()
                };
                (client.clone(), client, Some(router))
            }
            Link::RouterTls => {
                let port = fleet_file.base.port;
                let listen = [format!("tls/127.0.0.1:{port}")];
                let json = router_config(fleet_file, &tls_files(dir, "router"), &listen, &[]);
                let file = dir.join("router.json5");
                std::fs::write(&file, serde_json::to_string(&json).unwrap()).unwrap();
                let router = zenoh::open(zenoh::Config::from_file(&file).unwrap()).await.unwrap();
                let at = format!("tls/localhost:{port}");
                (
                    client_zenoh(fleet_file, &at, tls_files(dir, "r0")),
                    client_zenoh(fleet_file, &at, tls_files(dir, "r1")),
                    Some(router),
                )
            }
        };
        let (mut a, a_rx) = FleetLink::open(&pa, fleet.clone(), name("r0"), Role::Agent).await.unwrap();
        a.announce().await.unwrap();
        let (mut b, mut b_rx) = FleetLink::open(&pb, fleet, name("r1"), Role::Agent).await.unwrap();
        b.announce().await.unwrap();
        loop {
            if let Some(FleetEvent::Alive(who)) = b_rx.recv().await {
                if who == name("r0") {
                    break;
                }
            }
        }
        let mut p = Pair { a, a_rx, b, b_rx, seq: 0, _router: router };
        for _ in 0..20 {
            p.round_trip(10).await;
        }
        p
    }

    async fn round_trip(&mut self, cells: usize) -> Duration {
        self.seq += 1;
        let (ping, pong) = (delta("r0", self.seq, cells), delta("r1", self.seq, cells));
        let t = Instant::now();
        self.a.publish(&ping).await.unwrap();
        assert_eq!(next_map(&mut self.b_rx).await, self.seq);
        self.b.publish(&pong).await.unwrap();
        assert_eq!(next_map(&mut self.a_rx).await, self.seq);
        t.elapsed()
    }
}

fn propagation(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let dir = std::env::temp_dir().join(format!("bestshot-bench-router-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mission = concat!(env!("CARGO_MANIFEST_DIR"), "/missions/paper-2d.toml");
    let text = format!(
        "fleet = \"bench{}\"\nmission = {mission:?}\n[base]\nhost = \"base\"\naddress = \"127.0.0.1\"\nport = {}\n\
         [[robots]]\nid = \"r0\"\nhost = \"robot-0\"\naddress = \"10.1.0.10\"\n\
         [[robots]]\nid = \"r1\"\nhost = \"robot-1\"\naddress = \"10.1.0.11\"\n",
        std::process::id(),
        free_port()
    );
    std::fs::write(dir.join("fleet.toml"), text).unwrap();
    let fleet = FleetFile::load(&dir.join("fleet.toml")).unwrap();
    bestshot::deployment::certs::make(&fleet, &dir, None).unwrap();
    for link in [Link::Direct, Link::RouterTcp, Link::RouterTls] {
        let mut pair = rt.block_on(Pair::new(link, &fleet, &dir));
        for cells in [100usize, 5000] {
            let mut one_way: Vec<Duration> = (0..2000).map(|_| rt.block_on(pair.round_trip(cells)) / 2).collect();
            one_way.sort();
            eprintln!(
                "{link:?}: map delta of {cells} cells, one way over 2000 round trips: p50 {:?}, p99 {:?}",
                one_way[one_way.len() / 2],
                one_way[one_way.len() * 99 / 100]
            );
            c.bench_function(&format!("{link:?}_map_delta_{cells}_cells_round_trip"), |bench| {
                bench.iter_custom(|iters| (0..iters).map(|_| rt.block_on(pair.round_trip(cells))).sum())
            });
        }
        rt.block_on(async {
            pair.a.close().await.unwrap();
            pair.b.close().await.unwrap();
            if let Some(r) = pair._router.take() {
                r.close().await.unwrap();
            }
        });
    }
    std::fs::remove_dir_all(&dir).ok();
}

criterion_group!(benches, propagation);
criterion_main!(benches);
