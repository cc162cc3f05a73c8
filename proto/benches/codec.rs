//! The binary codec on the fleet's high-rate messages: a map delta of
//! 10 000 cells (a few depth frames' worth of change) and one photo's 1 024
//! coverage samples. The reference in the same run is serde_json on the
//! same message (what the dashboards use), for bytes and time.

use bestshot_proto::keys::Name;
use bestshot_proto::{decode, encode, Cell, CoverageSample, CoverageSamples, MapDelta, Message};
use criterion::{black_box, criterion_group, criterion_main, Criterion};

fn messages() -> Vec<(&'static str, Message)> {
    let source = Name::new("agent id", "uav-1").unwrap();
    let cells = (0..10_000)
        .map(|i| Cell { key: [i % 100 - 50, i / 100 - 50, i % 7], log_odds: (i % 13) as f32 * 0.25 - 1.5 })
        .collect();
    let samples = (0..1024)
        .map(|i| CoverageSample {
            point: [10.0 + i as f64 * 0.01, 20.0 - i as f64 * 0.02, 5.0],
            value: if i % 3 == 0 { 0.0 } else { 1.0 },
            site: (i % 3 != 0).then_some(i as u32),
        })
        .collect();
    vec![
        (
            "map_delta_10k",
            Message::Map(MapDelta { source: source.clone(), seq: 42, dimension: 3, resolution: 0.5, cells }),
        ),
        ("coverage_1k", Message::Coverage(CoverageSamples { source, photo: 3, dimension: 3, samples })),
    ]
}

fn codec(c: &mut Criterion) {
    let mut group = c.benchmark_group("codec");
    for (name, m) in messages() {
        let bytes = encode(&m).unwrap();
        let json = serde_json::to_vec(&m).unwrap();
        eprintln!("{name}: {} bytes binary, {} bytes JSON", bytes.len(), json.len());
        group.bench_function(format!("{name}/encode"), |b| b.iter(|| encode(black_box(&m)).unwrap()));
        group.bench_function(format!("{name}/decode"), |b| b.iter(|| decode(black_box(&bytes)).unwrap()));
        group.bench_function(format!("{name}/json_encode"), |b| b.iter(|| serde_json::to_vec(black_box(&m)).unwrap()));
        group.bench_function(format!("{name}/json_decode"), |b| {
            b.iter(|| serde_json::from_slice::<Message>(black_box(&json)).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, codec);
criterion_main!(benches);
