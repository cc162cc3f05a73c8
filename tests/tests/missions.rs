//! Missions apart from the world's truth: a scenario names its mission (or
//! holds it inline), the mission a simulated robot is given loads from
//! anywhere, and a scenario cannot smuggle mission keys past its mission
//! file.

use std::path::{Path, PathBuf};

use bestshot_core::occupancy::OccupancyQuery;
use bestshot_mission::AnyMission;
use bestshot_sim::{AnyWorld, Scenario};

fn shipped(dir: &str, name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("deploy").join(dir).join(name)
}

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bestshot-missions-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn a_scenario_inline_builds_the_same_world_as_one_naming_its_mission() {
    for name in ["paper-2d.toml", "paper-3d.toml"] {
        let named = AnyWorld::load(&shipped("scenarios", name)).unwrap();
        let mission = std::fs::read_to_string(shipped("missions", name)).unwrap();
        let world = std::fs::read_to_string(shipped("scenarios", name)).unwrap();
        let world: String =
            world.lines().filter(|l| !l.starts_with("mission_file")).map(|l| format!("{l}\n")).collect();
        let inline = AnyWorld::parse(Path::new("inline.toml"), &format!("{mission}\n{world}")).unwrap();
        match (named, inline) {
            (AnyWorld::D2(a), AnyWorld::D2(b)) => {
                assert_eq!(a.mission.target.points, b.mission.target.points);
                assert_eq!(a.truth.occupied_centers(), b.truth.occupied_centers());
                assert_eq!(a.scenario.name, b.scenario.name);
            }
            (AnyWorld::D3(a), AnyWorld::D3(b)) => {
                assert_eq!(a.mission.target.points, b.mission.target.points);
                assert_eq!(a.truth.occupied_centers(), b.truth.occupied_centers());
            }
            _ => panic!("{name}: the two forms differ in dimension"),
        }
    }
}

#[test]
fn the_mission_a_robot_is_given_loads_elsewhere_with_its_mesh() {
    // house-mesh's target is an OBJ file beside its mission file: the
    // written mission names it absolutely, so it loads from any directory.
    let scenario = Scenario::load(&shipped("scenarios", "house-mesh.toml")).unwrap();
    let dir = temp("given");
    let file = dir.join("mission.toml");
    std::fs::write(&file, scenario.mission_toml()).unwrap();
    let AnyMission::D3(given) = AnyMission::load(&file).unwrap() else { panic!("house-mesh is 3D") };
    let AnyMission::D3(shipped) = AnyMission::load(&shipped("missions", "house-mesh.toml")).unwrap() else {
        panic!("house-mesh is 3D")
    };
    assert_eq!(given.target.points, shipped.target.points);
    assert!(!scenario.mission_toml().contains("obstacles"), "the given mission holds the world's truth");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_scenario_naming_its_mission_cannot_also_hold_mission_keys() {
    let dir = temp("both");
    std::fs::copy(shipped("missions", "paper-2d.toml"), dir.join("m.toml")).unwrap();
    let scenario = dir.join("s.toml");
    std::fs::write(
        &scenario,
        "mission_file = \"m.toml\"\n\n[camera]\nfov_deg = [60.0]\nrange = 10.0\nrays = [16]\ncapture_radius = 0.4\n",
    )
    .unwrap();
    let e = AnyWorld::load(&scenario).unwrap_err().to_string();
    assert!(e.contains("s.toml") && e.contains("camera") && e.contains("belongs to the mission file"), "{e}");
    // A key of neither is named too.
    std::fs::write(&scenario, "mission_file = \"m.toml\"\nweather = \"rain\"\n").unwrap();
    let e = AnyWorld::load(&scenario).unwrap_err().to_string();
    assert!(e.contains("s.toml") && e.contains("weather"), "{e}");
    // And a mission that names obstacles is not a mission.
    std::fs::write(
        dir.join("m.toml"),
        std::fs::read_to_string(shipped("missions", "paper-2d.toml")).unwrap()
            + "\n[[obstacles]]\nshape = \"box\"\nmin = [0.0, 0.0]\nmax = [1.0, 1.0]\n",
    )
    .unwrap();
    let e = AnyMission::load(&dir.join("m.toml")).unwrap_err().to_string();
    assert!(e.contains("m.toml") && e.contains("obstacles"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
