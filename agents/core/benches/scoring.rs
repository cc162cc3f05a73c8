//! Hot paths of the viewpoint scorer, on the paper's 3D scene (a 10 x 1 x 10 m
//! target in a 30 x 30 x 40 m area with an obstacle in front; the numbers of
//! `deploy/scenarios/paper-3d.toml`), each measured against the paper's
//! reference path in the same run.
//!
//! Run: `cargo bench -p bestshot-core --bench scoring`.

mod common;

use common::{camera, candidates, obstacles, ray_views, target};

use bestshot_core::aim::{self, AimParams, AimVector};
use bestshot_core::camera::CameraParams;
use bestshot_core::gp::{CoverageModel, ExactCoverage, GpParams, LocalCoverage};
use bestshot_core::math::Vector;
use bestshot_core::metric::MetricParams;
use bestshot_core::occupancy::{OccupancyQuery, StaticOccupancy};
use bestshot_core::pso::{PsoParams, Swarm};
use bestshot_core::raycast::{cast_reference, surface_cells, SphereGrid, SphereScene};
use bestshot_core::scorer::{Method, Scorer, View};
use bestshot_core::target::Target;
use criterion::{black_box, criterion_group, criterion_main, BatchSize, BenchmarkId, Criterion};
use nalgebra::Vector3;
use std::time::Duration;

fn gp() -> GpParams {
    common::gp(0.5)
}

fn scorer(method: Method, rays: usize, resolution: f64, prior: bool) -> Scorer<3> {
    scorer_with(method, rays, resolution, prior, gp())
}

fn scorer_with(method: Method, rays: usize, resolution: f64, prior: bool, gp: GpParams) -> Scorer<3> {
    let mut s = Scorer::new(target(resolution), &camera(rays), MetricParams::default(), gp, method).unwrap();
    s.set_obstacles(&obstacles());
    if prior {
        let look = s.default_look_at();
        let v: View<3> = s.view(&Vector3::new(19.0, 12.0, 6.0), &look).unwrap();
        s.capture(&v.samples).unwrap();
    }
    s
}

fn per_candidate(c: &mut Criterion) {
    let cands = candidates();
    let mut g = c.benchmark_group("candidate_16x16");
    g.measurement_time(Duration::from_secs(3)).sample_size(20);
    for (name, method, prior) in [
        ("fast", Method::Fast, false),
        ("reference", Method::Reference, false),
        ("fast_after_1_photo", Method::Fast, true),
        ("reference_after_1_photo", Method::Reference, true),
    ] {
        let s = scorer(method, 16, 0.5, prior);
        let look = s.default_look_at();
        bench_scores(&mut g, name, &s, &cands, &look);
    }
    // A longer length scale (issue 14's second floor): every sample then
    // correlates with about 2.5 times as many points.
    let s = scorer_with(Method::Fast, 16, 0.5, true, GpParams { sigma_l: 0.8, ..gp() });
    let look = s.default_look_at();
    bench_scores(&mut g, "fast_after_1_photo_sigma_l_0.8", &s, &cands, &look);
    g.finish();
}

/// Benches one candidate's score, cycling through `cands`.
fn bench_scores<const D: usize>(
    g: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    s: &Scorer<D>,
    cands: &[Vector<D>],
    look: &Vector<D>,
) {
    let mut k = 0;
    g.bench_function(name, |b| {
        b.iter(|| {
            k = (k + 1) % cands.len();
            black_box(s.score(&cands[k], look).unwrap())
        })
    });
}

fn ray_casting(c: &mut Criterion) {
    let t = target(0.5);
    let scene = SphereScene::new(&t.points, &obstacles().occupied_centers(), 0.4, 0.45);
    // The scorer's cell: the target's resolution (0.5 m here).
    let grid = SphereGrid::new(scene.clone(), 0.5);
    let (cands, dirs) = ray_views(16);
    let mut g = c.benchmark_group("raycast_256_rays");
    g.measurement_time(Duration::from_secs(3)).sample_size(20);
    let mut out = Vec::new();
    let mut k = 0;
    g.bench_function("grid", |b| {
        b.iter(|| {
            k = (k + 1) % cands.len();
            grid.cast(&cands[k], &dirs[k], 25.0, &mut out);
            black_box(out.len())
        })
    });
    // What the scorer's fast path casts against: the solid obstacle as its
    // shell (`surface_cells`), the same first hits.
    let shell = surface_cells(&obstacles().occupied_centers(), 0.5, 0.45);
    let shell_grid = SphereGrid::new(SphereScene::new(&t.points, &shell, 0.4, 0.45), 0.5);
    g.bench_function("grid_shell", |b| {
        b.iter(|| {
            k = (k + 1) % cands.len();
            shell_grid.cast(&cands[k], &dirs[k], 25.0, &mut out);
            black_box(out.len())
        })
    });
    // parry's BVH (a Compound of balls: one Qbvh over all spheres), the
    // other acceleration structure the design names.
    let balls: Vec<(parry3d_f64::math::Isometry<f64>, parry3d_f64::shape::SharedShape)> = scene
        .centers
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let r = if i < scene.n_target { scene.target_radius } else { scene.obstacle_radius };
            (parry3d_f64::math::Isometry::translation(c.x, c.y, c.z), parry3d_f64::shape::SharedShape::ball(r))
        })
        .collect();
    let compound = parry3d_f64::shape::Compound::new(balls);
    g.bench_function("parry_bvh", |b| {
        b.iter(|| {
            k = (k + 1) % cands.len();
            let origin = parry3d_f64::math::Point::from(cands[k]);
            let mut hits = 0usize;
            for d in &dirs[k] {
                let ray = parry3d_f64::query::Ray::new(origin, *d);
                if let Some((part, toi)) =
                    parry3d_f64::shape::CompositeShapeRef(&compound).cast_local_ray(&ray, 25.0, true)
                {
                    hits += part as usize + (toi > 0.0) as usize;
                }
            }
            black_box(hits)
        })
    });
    g.bench_function("algorithm1", |b| {
        b.iter(|| {
            k = (k + 1) % cands.len();
            cast_reference(&scene, &cands[k], &dirs[k], 25.0, &mut out);
            black_box(out.len())
        })
    });
    g.finish();
}

fn scaling(c: &mut Criterion) {
    let cands = candidates();
    let mut g = c.benchmark_group("scaling_fast");
    g.measurement_time(Duration::from_secs(2)).sample_size(15);
    for rays in [16, 32, 64] {
        let s = scorer(Method::Fast, rays, 0.5, true);
        let look = s.default_look_at();
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("rays_per_axis", rays), &rays, |b, _| {
            b.iter(|| {
                k = (k + 1) % cands.len();
                black_box(s.score(&cands[k], &look).unwrap())
            })
        });
    }
    for res in [0.5, 0.25, 0.125] {
        let s = scorer(Method::Fast, 16, res, true);
        let look = s.default_look_at();
        let n = s.target().len();
        let mut k = 0;
        g.bench_with_input(BenchmarkId::new("target_points", n), &n, |b, _| {
            b.iter(|| {
                k = (k + 1) % cands.len();
                black_box(s.score(&cands[k], &look).unwrap())
            })
        });
    }
    g.finish();
}

fn gp_update(c: &mut Criterion) {
    // The update after a capture: add one photo's 256 samples to a belief
    // that already holds one photo.
    let s = scorer(Method::Fast, 16, 0.5, false);
    let look = s.default_look_at();
    let first = s.view(&Vector3::new(19.0, 12.0, 6.0), &look).unwrap().samples;
    let second = s.view(&Vector3::new(11.0, 12.5, 5.0), &look).unwrap().samples;
    let t = target(0.5);
    let (points, normals) = (t.points, t.normals);
    let mut local = LocalCoverage::new(&points, &normals, gp()).unwrap();
    local.capture(&first).unwrap();
    let mut exact = ExactCoverage::new(&points, &normals, gp()).unwrap();
    exact.capture(&first).unwrap();
    let mut g = c.benchmark_group("gp_update_after_capture");
    g.measurement_time(Duration::from_secs(3)).sample_size(15);
    // The copy of the belief each iteration starts from is made outside the
    // timing: it copies the precomputed target neighbourhoods (about 1 MB),
    // which took most of the time measured before and moved with the
    // machine's memory bandwidth.
    g.bench_function("local_sparse", |b| {
        b.iter_batched(
            || local.clone(),
            |mut m| {
                m.capture(&second).unwrap();
                black_box(m.prior_mean()[0])
            },
            BatchSize::LargeInput,
        )
    });
    g.bench_function("exact_dense", |b| {
        b.iter_batched(
            || exact.clone(),
            |mut m| {
                m.capture(&second).unwrap();
                black_box(m.prior_mean()[0])
            },
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn pso_solve(c: &mut Criterion) {
    // A full solve, 20 particles x 30 iterations, over the whole area, with
    // particles kept out of occupied cells and the target; rayon spreads the
    // evaluations over both cores.
    let map = obstacles();
    let inside_target = |p: &Vector3<f64>| p.x >= 10.0 && p.x <= 20.0 && p.y >= 20.0 && p.y <= 21.0 && p.z <= 10.0;
    let feasible =
        |p: &Vector3<f64>| map.state(p) != bestshot_core::occupancy::CellState::Occupied && !inside_target(p);
    let mut g = c.benchmark_group("pso_solve_20x30");
    g.measurement_time(Duration::from_secs(8)).sample_size(10);
    for (name, prior) in [("fresh", false), ("after_1_photo", true)] {
        let s = scorer(Method::Fast, 16, 0.5, prior);
        let look = s.default_look_at();
        let score = |p: &Vector3<f64>| s.score(p, &look).map(|x| x.g).unwrap_or(0.0);
        let mut seed = 0;
        g.bench_function(name, |b| {
            b.iter(|| {
                seed += 1;
                let mut swarm = Swarm::new(
                    PsoParams::default(),
                    Vector3::new(0.0, 0.0, 0.0),
                    Vector3::new(30.0, 30.0, 40.0),
                    seed,
                    &feasible,
                    &score,
                )
                .unwrap();
                swarm.solve(&feasible, &score);
                black_box(swarm.best())
            })
        });
    }
    // Orientation as decision variables (issue 14): the swarm searches
    // `[x, y, z, yaw, pitch]` within the default `[mission.aim]` ranges.
    let aim = AimParams::searched();
    let (lo, hi) = aim.search_box::<3>(&Vector3::zeros(), &Vector3::new(30.0, 30.0, 40.0));
    let s = scorer(Method::Fast, 16, 0.5, true);
    let look = s.default_look_at();
    let feasible_aim = |v: &AimVector| feasible(&aim::split::<3>(v).0);
    let score_aim = |v: &AimVector| {
        let (p, yaw, pitch) = aim::split::<3>(v);
        aim.look_point(&p, &look, yaw, pitch).and_then(|at| s.score(&p, &at).ok()).map_or(0.0, |x| x.g)
    };
    let mut seed = 0;
    g.bench_function("after_1_photo_with_orientation", |b| {
        b.iter(|| {
            seed += 1;
            let mut swarm = Swarm::new(PsoParams::default(), lo, hi, seed, &feasible_aim, &score_aim).unwrap();
            swarm.solve(&feasible_aim, &score_aim);
            black_box(swarm.best())
        })
    });
    g.finish();
}

/// One candidate on a large 2D target: the four buildings of
/// `deploy/scenarios/fleet-district.toml` (a 160 x 105 m box of target
/// points), its camera (128 rays) and GP, a wall before one side; fresh and after
/// one photo of the first building's south side. The paper-3d target above
/// is small: costs that grow with the target's box, not with what a
/// candidate sees, show here.
fn per_candidate_district(c: &mut Criterion) {
    use nalgebra::Vector2;
    let polygons = common::district_buildings();
    let camera = CameraParams {
        fov_deg: vec![90.0],
        range: 25.0,
        rays: vec![128],
        capture_radius: 0.4,
        obstacle_radius: Some(0.75),
    };
    let gp = GpParams { sigma_n: 0.2, sigma_l: 0.6, sigma_f: 1.0, ..GpParams::default() };
    let cands: Vec<Vector2<f64>> =
        (0..16).map(|k| Vector2::new(37.0 + 2.0 * k as f64, 18.0 + (k % 4) as f64 * 2.0)).collect();
    let mut g = c.benchmark_group("candidate_district_2d");
    g.measurement_time(Duration::from_secs(3)).sample_size(20);
    for (name, prior) in [("fast", false), ("fast_after_1_photo", true)] {
        let target = Target::from_polygons(&polygons, 0.5).unwrap();
        let mut s = Scorer::new(target, &camera, MetricParams::default(), gp, Method::Fast).unwrap();
        // A low wall before part of the side: rays that end on it are
        // samples on no target point (the GP's free nodes).
        let mut map = StaticOccupancy::<2>::new(Vector2::zeros(), Vector2::new(220.0, 150.0), 1.0).unwrap();
        map.fill_where(|c| c.x >= 40.0 && c.x <= 48.0 && c.y >= 26.0 && c.y <= 27.0);
        s.set_obstacles(&map);
        let look = Vector2::new(52.5, 37.5);
        if prior {
            let v: View<2> = s.view(&Vector2::new(52.5, 20.0), &look).unwrap();
            s.capture(&v.samples).unwrap();
        }
        bench_scores(&mut g, name, &s, &cands, &look);
    }
    g.finish();
}

criterion_group!(benches, per_candidate, per_candidate_district, ray_casting, scaling, gp_update, pso_solve);
criterion_main!(benches);
