//! Occupancy-map insertion: rays per second for a depth frame, and memory
//! per known voxel.
//!
//! Run: `cargo bench -p bestshot-core --bench map`.

use bestshot_core::bayes::{BayesMap, Beam, LogOddsParams};
use criterion::{black_box, criterion_group, criterion_main, Criterion, Throughput};
use nalgebra::Vector3;
use std::time::Duration;

/// A 160 x 120 depth frame (90 x 67.5 degrees) from `origin` looking along
/// +y at a wall 8 m away, with the upper quarter of the rays at max range.
fn frame(origin: Vector3<f64>) -> Vec<Beam<3>> {
    let (w, h) = (160, 120);
    let mut beams = Vec::with_capacity(w * h);
    for j in 0..h {
        for i in 0..w {
            let a = (-45.0 + 90.0 * i as f64 / (w - 1) as f64).to_radians();
            let b = (-33.75 + 67.5 * j as f64 / (h - 1) as f64).to_radians();
            let d = Vector3::new(a.tan(), 1.0, b.tan()).normalize();
            let (range, hit) = if j > 3 * h / 4 { (10.0, false) } else { (8.0 / d.y, true) };
            beams.push(Beam { end: origin + d * range.min(10.0), hit: hit && range <= 10.0 });
        }
    }
    beams
}

fn insertion(c: &mut Criterion) {
    let frames: Vec<(Vector3<f64>, Vec<Beam<3>>)> =
        (0..8).map(|k| Vector3::new(k as f64 * 0.3, 0.0, 1.5)).map(|o| (o, frame(o))).collect();
    let mut g = c.benchmark_group("map_insert_frame_160x120");
    g.measurement_time(Duration::from_secs(5)).sample_size(10);
    g.throughput(Throughput::Elements(frames[0].1.len() as u64));
    for res in [0.2, 0.1] {
        let mut map = BayesMap::<3>::new(res, LogOddsParams::default()).unwrap();
        let mut k = 0;
        g.bench_function(format!("resolution_{res}"), |b| {
            b.iter(|| {
                k = (k + 1) % frames.len();
                black_box(map.insert_frame(&frames[k].0, &frames[k].1).unwrap())
            })
        });
        eprintln!(
            "resolution {res}: {} known voxels, {:.1} bytes per known voxel",
            map.known_cells(),
            map.memory_bytes() as f64 / map.known_cells() as f64
        );
    }
    g.finish();
}

criterion_group!(benches, insertion);
criterion_main!(benches);
