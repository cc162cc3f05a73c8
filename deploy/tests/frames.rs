//! The depth frames' two forms agree: what the simulated sensor measures as
//! beams (the reference, what the single-robot mission integrates) and what
//! an agent decodes from the same frame's shared-memory layout (ranges along
//! the documented ray pattern) are the same beams, to f32 precision.

use bestshot_core::math::Vector;
use bestshot_core::rng::Rng;
use bestshot_link::shm::BeamDecoder;
use bestshot_proto::sensor::{self, DepthFrameHeader};
use bestshot_sim::{AnyWorld, World};

fn check<const D: usize>(world: &World<D>, poses: &[(Vector<D>, Vector<D>)]) {
    let sensor = world.depth_sensor().unwrap();
    let mut decoder = BeamDecoder::<D>::default();
    let [w, h] = sensor.rays();
    for (k, (origin, forward)) in poses.iter().enumerate() {
        let reference = sensor.frame(world, origin, forward, &mut Rng::new(7));
        let depths = sensor.depths(world, origin, forward, &mut Rng::new(7));
        let pad = |v: &Vector<D>| std::array::from_fn(|a| if a < D { v[a] } else { 0.0 });
        let header = DepthFrameHeader {
            magic: sensor::MAGIC,
            layout_version: sensor::LAYOUT_VERSION,
            width: w as u32,
            height: h as u32,
            dimension: D as u32,
            flags: 0,
            sequence: k as u64 + 1,
            timestamp_ns: 0,
            tick: 0,
            position: pad(origin),
            forward: pad(forward),
            heading: 0.0,
            fov: sensor.fov(),
            max_range: sensor.range(),
        };
        let decoded = decoder.decode(&header, &depths).unwrap();
        assert_eq!(decoded.beams.len(), reference.len(), "pose {k}");
        let hits = reference.iter().filter(|b| b.hit).count();
        assert!(hits > 0 && hits < reference.len(), "pose {k}: a frame with both hits and free rays");
        for (i, (a, b)) in decoded.beams.iter().zip(&reference).enumerate() {
            assert_eq!(a.hit, b.hit, "pose {k}, ray {i}");
            let tol = 1e-5 * sensor.range();
            assert!((a.end - b.end).norm() < tol, "pose {k}, ray {i}: {:?} vs {:?}", a.end, b.end);
        }
    }
}

fn world(name: &str) -> AnyWorld {
    AnyWorld::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(name)).unwrap()
}

#[test]
fn decoded_frames_are_the_sensors_beams_in_2d() {
    let AnyWorld::D2(w) = world("paper-2d.toml") else { panic!("2D") };
    let poses = [
        (Vector::<2>::new(50.0, 25.0), Vector::<2>::new(0.0, 1.0)),
        (Vector::<2>::new(80.0, 50.0), Vector::<2>::new(-1.0, 0.2)),
        (Vector::<2>::new(30.0, 70.0), Vector::<2>::new(0.6, -0.8)),
    ];
    check(&w, &poses);
}

#[test]
fn decoded_frames_are_the_sensors_beams_in_3d() {
    let AnyWorld::D3(w) = world("paper-3d.toml") else { panic!("3D") };
    let c = w.mission.target.centroid();
    let poses = [
        (c + Vector::<3>::new(0.0, -12.0, 1.0), Vector::<3>::new(0.0, 1.0, 0.0)),
        (c + Vector::<3>::new(9.0, 9.0, 3.0), Vector::<3>::new(-1.0, -1.0, -0.2)),
    ];
    check(&w, &poses);
}
