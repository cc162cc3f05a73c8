//! The shipped scenario files load, score as the paper describes, and bad
//! scenario files get errors that name the file, the key and the problem.

use std::path::{Path, PathBuf};

use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::scorer::{Method, Score};
use bestshot_sim::{AnyWorld, SpecError, World};
use nalgebra::Vector2;

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/scenarios").join(name)
}

/// The best-scoring free cell of a grid with the given step.
fn best_view<const D: usize>(world: &World<D>, step: f64, fixed: Option<(usize, f64)>) -> (Vector<D>, Score) {
    let mut scorer = world.scorer(Method::Fast).unwrap();
    scorer.set_obstacles(&world.truth);
    let look = scorer.default_look_at();
    let (u, v) = match fixed {
        Some((2, _)) | None => (0, 1),
        Some((1, _)) => (0, 2),
        Some(_) => (1, 2),
    };
    let mut best: Option<(Vector<D>, Score)> = None;
    let nu = ((world.mission.hi[u] - world.mission.lo[u]) / step) as usize;
    let nv = ((world.mission.hi[v] - world.mission.lo[v]) / step) as usize;
    for i in 0..nu {
        for j in 0..nv {
            let mut p = (world.mission.lo + world.mission.hi) / 2.0;
            if let Some((axis, at)) = fixed {
                p[axis] = at;
            }
            p[u] = world.mission.lo[u] + (i as f64 + 0.5) * step;
            p[v] = world.mission.lo[v] + (j as f64 + 0.5) * step;
            if world.truth.state(&p) == CellState::Occupied || world.inside_target(&p) {
                continue;
            }
            let s = scorer.score(&p, &look).unwrap();
            if best.is_none_or(|(_, b)| s.g > b.g) {
                best = Some((p, s));
            }
        }
    }
    best.unwrap()
}

#[test]
fn every_shipped_scenario_loads_and_has_a_good_view() {
    for name in [
        "paper-2d.toml",
        "paper-3d.toml",
        "paper-3d-all-faces.toml",
        "t-obstacle.toml",
        "slash-obstacle.toml",
        "house-mesh.toml",
        "fleet-campus.toml",
        "fleet-district.toml",
    ] {
        let world = AnyWorld::load(&scenario(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (g, gamma_d, gamma_s) = match &world {
            AnyWorld::D2(w) => {
                assert!(w.truth.occupied_centers().len() > 10, "{name}: obstacles were not rasterized");
                let (_, s) = best_view(w, w.scenario.truth.heatmap.step * 2.0, None);
                (s.g, s.gamma_d, s.gamma_s)
            }
            AnyWorld::D3(w) => {
                assert!(w.truth.occupied_centers().len() > 10, "{name}: obstacles were not rasterized");
                let (_, s) = best_view(w, 2.0, Some((2, 5.0)));
                (s.g, s.gamma_d, s.gamma_s)
            }
        };
        assert!(
            g > 10.0 && gamma_d > 0.9 && gamma_s > 0.8,
            "{name}: best view G {g}, gamma_d {gamma_d}, gamma_s {gamma_s}"
        );
    }
}

#[test]
fn the_slash_obstacle_is_best_seen_edge_on() {
    let AnyWorld::D2(world) = AnyWorld::load(&scenario("slash-obstacle.toml")).unwrap() else { panic!("2D expected") };
    let (p, score) = best_view(&world, 0.1, None);
    // The slash's two ends (see the scenario file).
    let a = Vector2::new(7.0, 6.6);
    let b = Vector2::new(8.25, 8.77);
    let (da, db) = (a - p, b - p);
    let subtended = (da.dot(&db) / (da.norm() * db.norm())).clamp(-1.0, 1.0).acos().to_degrees();
    assert!(subtended < 3.0, "from the best view {p:?} ({score:?}) the slash spans {subtended} degrees");
    // From the frontal view 0.8 m to the left, the slash is seen broadside and hides part of the facade.
    let mut scorer = world.scorer(Method::Fast).unwrap();
    scorer.set_obstacles(&world.truth);
    let look = scorer.default_look_at();
    let left = scorer.score(&Vector2::new(p.x - 0.8, p.y), &look).unwrap();
    assert!(left.g < 0.9 * score.g, "{left:?} vs {score:?}");
}

fn expect_invalid(text: &str, key: &str) {
    let path = Path::new("bad.toml");
    match AnyWorld::parse(path, text) {
        Err(SpecError::Invalid { file, key: k, reason }) => {
            assert_eq!(file, path);
            assert_eq!(k, key, "reason: {reason}");
        }
        Err(other) => panic!("expected an invalid-key error for {key}, got: {other}"),
        Ok(_) => panic!("expected an error for {key}"),
    }
}

const GOOD_2D: &str = r#"
name = "tiny"
dimension = 2
[world]
min = [0.0, 0.0]
max = [20.0, 20.0]
map_resolution = 0.5
[target]
resolution = 0.5
polygons = [[[8.0, 8.0], [12.0, 8.0], [12.0, 10.0], [8.0, 10.0]]]
[camera]
fov_deg = [90.0]
range = 15.0
rays = [32]
capture_radius = 0.3
"#;

#[test]
fn bad_scenarios_name_the_file_and_key() {
    assert!(AnyWorld::parse(Path::new("good.toml"), GOOD_2D).is_ok());
    expect_invalid(&GOOD_2D.replace("fov_deg = [90.0]", "fov_deg = [0.0]"), "camera.fov_deg[0]");
    expect_invalid(&GOOD_2D.replace("fov_deg = [90.0]", "fov_deg = [90.0, 60.0]"), "camera.fov_deg");
    expect_invalid(&GOOD_2D.replace("[12.0, 8.0]", "[nan, 8.0]"), "target.polygons[0][1]");
    expect_invalid(&GOOD_2D.replace("polygons = [[[8.0, 8.0], [12.0, 8.0], [12.0, 10.0], [8.0, 10.0]]]", ""), "target");
    expect_invalid(&GOOD_2D.replace("min = [0.0, 0.0]", "min = [0.0, 0.0, 0.0]"), "world.min");
    expect_invalid(&GOOD_2D.replace("dimension = 2", "dimension = 4"), "dimension");
    expect_invalid(&GOOD_2D.replace("resolution = 0.5\npolygons", "resolution = -1.0\npolygons"), "target.resolution");
    expect_invalid(&format!("{GOOD_2D}[metric]\nbeta = 1.5\n"), "metric.beta");
    expect_invalid(&format!("{GOOD_2D}[gp]\nsigma_l = 0.0\n"), "gp.sigma_l");
    expect_invalid(
        &format!("{GOOD_2D}[[obstacles]]\nshape = \"circle\"\ncenter = [3.0, 3.0]\nradius = -1.0\n"),
        "obstacles[0].radius",
    );
    // Unknown keys and type errors are parse errors that name the file, line and key.
    let e =
        AnyWorld::parse(Path::new("bad.toml"), &GOOD_2D.replace("range = 15.0", "range = 15.0\nzoom = 2")).unwrap_err();
    let msg = e.to_string();
    assert!(msg.starts_with("bad.toml: ") && msg.contains("zoom"), "{msg}");
    let e = AnyWorld::parse(Path::new("bad.toml"), &GOOD_2D.replace("rays = [32]", "rays = \"many\"")).unwrap_err();
    assert!(e.to_string().contains("rays"), "{e}");
}

#[test]
fn a_malformed_mesh_file_is_an_error_naming_it() {
    let dir = std::env::temp_dir().join(format!("bestshot-mesh-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("broken.obj"), "v 0 0 0\nv 1 0 0\nf 1 2 7\n").unwrap();
    std::fs::write(dir.join("house.obj"), "v 0 0 0\nv 4 0 0\nv 4 0 3\nv 0 0 3\nf 1 2 3 4\n").unwrap();
    let text = |file: &str| {
        format!(
            "name = \"m\"\ndimension = 3\n[world]\nmin = [-10.0, -10.0, 0.0]\nmax = [10.0, 10.0, 10.0]\nmap_resolution = 0.5\n\
             [target]\nresolution = 0.5\nmeshes = [{{ file = \"{file}\" }}]\n\
             [camera]\nfov_deg = [90.0, 90.0]\nrange = 15.0\nrays = [8, 8]\ncapture_radius = 0.4\n"
        )
    };
    let scenario_path = dir.join("s.toml");
    let e = AnyWorld::parse(&scenario_path, &text("broken.obj")).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("target.meshes[0].file") && msg.contains("broken.obj") && msg.contains("line 3"), "{msg}");
    let e = AnyWorld::parse(&scenario_path, &text("missing.stl")).unwrap_err();
    assert!(matches!(e, SpecError::Io { .. }) && e.to_string().contains("missing.stl"), "{e}");
    // A good mesh becomes a target: a 4 x 3 m wall facing -y (winding 1-2-3-4).
    let AnyWorld::D3(w) = AnyWorld::parse(&scenario_path, &text("house.obj")).unwrap() else { panic!() };
    assert!(w.mission.target.len() > 40);
    assert!(w.mission.target.normals.iter().all(|n| n.y < -0.99));
    std::fs::remove_dir_all(&dir).ok();
}
