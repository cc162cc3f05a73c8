//! The `bestshot` command end to end: the heatmap outputs a person and a
//! script can read, `--help`, and clear errors for bad input.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bestshot() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bestshot"));
    c.env("RUST_LOG", "info").env_remove("RUST_BACKTRACE");
    c
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bestshot-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn scenario(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(name)
}

/// A shipped scenario as one file with its mission inline (the mission's
/// keys, then the scenario's own), to edit either part in one place.
fn inline_scenario(name: &str) -> String {
    let mission = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("missions").join(name)).unwrap();
    let world = std::fs::read_to_string(scenario(name)).unwrap();
    let world: String = world.lines().filter(|l| !l.starts_with("mission_file")).map(|l| format!("{l}\n")).collect();
    format!("{mission}\n{world}")
}

fn read_csv(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    let rows = lines.map(|l| l.split(',').map(String::from).collect()).collect();
    (header, rows)
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap();
    assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", path.display());
    assert!(bytes.len() > 2000, "{} is suspiciously small", path.display());
}

#[test]
fn heatmap_on_the_built_in_scenario_writes_csv_and_png() {
    let out = out_dir("default");
    let o = bestshot().args(["heatmap", "--step", "4", "--out"]).arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("heatmap") && stderr.contains("%"), "no progress shown: {stderr}");
    assert!(stderr.contains("best viewpoint"), "{stderr}");
    let (header, rows) = read_csv(&out.join("heatmap.csv"));
    assert_eq!(header, ["x", "y", "valid", "G", "gamma_d", "gamma_s", "gain", "target_hits", "dir_x", "dir_y"]);
    assert_eq!(rows.len(), 25 * 25);
    let valid: Vec<&Vec<String>> = rows.iter().filter(|r| r[2] == "1").collect();
    assert!(valid.len() > 500 && valid.len() < rows.len(), "the building's cells are masked");
    let g_max = valid.iter().map(|r| r[3].parse::<f64>().unwrap()).fold(0.0, f64::max);
    assert!(g_max > 10.0);
    for r in &valid {
        let g: f64 = r[3].parse().unwrap();
        let prod: f64 = r[4].parse::<f64>().unwrap() * r[5].parse::<f64>().unwrap() * r[6].parse::<f64>().unwrap();
        assert!((g - prod).abs() < 1e-3 * (1.0 + g), "G != gamma_d * gamma_s * gain in {r:?}");
        let (dx, dy): (f64, f64) = (r[8].parse().unwrap(), r[9].parse().unwrap());
        assert!((dx.hypot(dy) - 1.0).abs() < 1e-3, "the direction is not a unit vector in {r:?}");
    }
    assert_png(&out.join("heatmap.png"));
    // The paper's camera (looking at the look-at point only): turning the
    // camera never scores a cell lower, and somewhere it scores higher.
    let fixed = out.join("fixed");
    let o = bestshot().args(["heatmap", "--step", "4", "--aim-steps", "1", "--out"]).arg(&fixed).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, fixed_rows) = read_csv(&fixed.join("heatmap.csv"));
    let mut better = 0;
    for (a, f) in rows.iter().zip(&fixed_rows).filter(|(a, _)| a[2] == "1") {
        let (ga, gf): (f64, f64) = (a[3].parse().unwrap(), f[3].parse().unwrap());
        assert!(ga >= gf - 1e-6, "turning lowered G from {gf} to {ga} at ({}, {})", a[0], a[1]);
        better += usize::from(ga > gf * 1.01 + 1e-6);
    }
    assert!(better > 10, "only {better} cells gain from turning the camera");
    let o = bestshot().args(["heatmap", "--aim-steps", "0", "--out"]).arg(&fixed).output().unwrap();
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("--aim-steps"));
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn heatmap_3d_takes_a_slice_plane() {
    let out = out_dir("3d");
    let o = bestshot()
        .args(["heatmap", "--step", "3", "--slice-axis", "y", "--slice-at", "8", "--scenario"])
        .arg(scenario("paper-3d.toml"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (header, rows) = read_csv(&out.join("heatmap.csv"));
    assert_eq!(&header[..3], ["x", "y", "z"]);
    assert_eq!(&header[9..], ["dir_x", "dir_y", "dir_z"]);
    assert!(rows.iter().all(|r| r[1] == "8.000"), "every row lies on the plane y = 8");
    assert!(rows.iter().any(|r| r[3] == "1" && r[4].parse::<f64>().unwrap() > 1.0));
    assert_png(&out.join("heatmap.png"));
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn every_command_has_help() {
    for args in [
        vec!["--help"],
        vec!["heatmap", "--help"],
        vec!["photo", "--help"],
        vec!["plan", "--help"],
        vec!["run", "--help"],
        vec!["pso-study", "--help"],
        vec!["sim", "--help"],
        vec!["agent", "--help"],
        vec!["coordinator", "--help"],
        vec!["status", "--help"],
        vec!["watch", "--help"],
        vec!["dashboard", "--help"],
    ] {
        let o = bestshot().args(&args).output().unwrap();
        assert!(o.status.success());
        assert!(String::from_utf8_lossy(&o.stdout).contains("Usage"));
    }
}

#[test]
fn bad_input_is_a_clear_error() {
    let out = out_dir("bad");
    let o = bestshot().args(["heatmap", "--scenario", "/nonexistent/s.toml", "--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("/nonexistent/s.toml") && e.contains("cannot read"), "{e}");

    let bad = std::env::temp_dir().join(format!("bestshot-bad-{}.toml", std::process::id()));
    let text = inline_scenario("paper-2d.toml").replace("fov_deg = [90.0]", "fov_deg = [0.0]");
    std::fs::write(&bad, text).unwrap();
    let o = bestshot().args(["heatmap", "--scenario"]).arg(&bad).arg("--out").arg(&out).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains(&*bad.to_string_lossy()) && e.contains("camera.fov_deg[0]"), "{e}");
    std::fs::remove_file(&bad).ok();

    let o = bestshot().args(["heatmap", "--step=-1", "--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--step"));
    let o = bestshot()
        .args(["heatmap", "--slice-at", "99", "--scenario"])
        .arg(scenario("paper-3d.toml"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--slice-at"));
    let o = bestshot().args(["sim", "--resend-after", "0", "--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--resend-after: 0 is not in [0.01, 60] s"), "{e}");
    let o =
        bestshot().args(["pso-study", "--step", "0.5", "--reference-step", "1", "--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--reference-step: 1 is not in [0.01, --step = 0.5] m"), "{e}");
    let o = bestshot().args(["pso-study", "--iterations", "0", "--out"]).arg(&out).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--iterations: 0 is not in 1..=100000"), "{e}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn photo_renders_what_the_camera_sees() {
    let out = out_dir("photo");
    std::fs::create_dir_all(&out).unwrap();
    let png = out.join("front.png");
    let o = bestshot()
        .args(["photo", "--from", "15,5,5", "--width", "160", "--height", "120", "--scenario"])
        .arg(scenario("paper-3d.toml"))
        .arg("--out")
        .arg(&png)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_png(&png);
    let o = bestshot().args(["photo", "--from", "1,2,3", "--out"]).arg(&png).output().unwrap();
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("--from: expected 2"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn bad_mission_planner_and_face_keys_name_the_file_and_key() {
    let out = out_dir("bad-sections");
    let cases = [
        // paper-2d's mission has a `[mission]` table of its own.
        (
            "paper-3d.toml",
            "[heatmap]",
            "[mission]\nmin_score_fraction = 2.0\n\n[heatmap]",
            "mission.min_score_fraction",
        ),
        (
            "paper-3d.toml",
            "[heatmap]",
            "[mission]\nfinish_min_score_fraction = 0.05\n\n[heatmap]",
            "mission.finish_min_score_fraction",
        ),
        ("paper-3d.toml", "[heatmap]", "[mission]\nfinish_belief = 1.5\n\n[heatmap]", "mission.finish_belief"),
        ("paper-3d.toml", "[heatmap]", "[mission]\npso_renew_per_tick = 20\n\n[heatmap]", "mission.pso_renew_per_tick"),
        ("paper-3d.toml", "[heatmap]", "[mission]\npso = { w = 1.5 }\n\n[heatmap]", "mission.pso.w"),
        ("paper-3d.toml", "[heatmap]", "[mission]\ntravel_discount = -0.1\n\n[heatmap]", "mission.travel_discount"),
        ("paper-2d.toml", "travel_discount = 0.01", "travel_discount = 11", "mission.travel_discount"),
        (
            "paper-2d.toml",
            "travel_discount = 0.01",
            "travel_discount = 0.01\nfleet_outside_weight = 1.5",
            "mission.fleet_outside_weight",
        ),
        (
            "paper-2d.toml",
            "travel_discount = 0.01",
            "travel_discount = 0.01\nfleet_outside_reach = -25.0",
            "mission.fleet_outside_reach",
        ),
        ("paper-3d.toml", "[heatmap]", "[mission]\nno_such_key = 1\n\n[heatmap]", "no_such_key"),
        ("paper-2d.toml", "[heatmap]", "[planner]\nturning_radius = -1.0\n\n[heatmap]", "planner.turning_radius"),
        ("paper-3d.toml", "[heatmap]", "[planner]\ngoal_bias = 3.0\n\n[heatmap]", "planner.goal_bias"),
        ("paper-3d.toml", "faces = [\"-y\", \"+y\"]", "faces = [\"-y\", \"up\"]", "target.boxes[0].faces[1]"),
    ];
    for (k, (base, from, to, key)) in cases.iter().enumerate() {
        let text = inline_scenario(base);
        assert!(text.contains(from), "{base} has no {from}");
        let bad = std::env::temp_dir().join(format!("bestshot-bad-section-{k}-{}.toml", std::process::id()));
        std::fs::write(&bad, text.replacen(from, to, 1)).unwrap();
        let o = bestshot().args(["run", "--scenario"]).arg(&bad).arg("--out").arg(&out).output().unwrap();
        std::fs::remove_file(&bad).ok();
        assert!(!o.status.success(), "case {k} was accepted");
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(&*bad.to_string_lossy()) && e.contains(key), "case {k}: expected {key} in {e}");
    }
    std::fs::remove_dir_all(&out).ok();
}

/// Parses `bestshot plan --json`.
fn plan_json(args: &[&str], scenario_file: &Path) -> serde_json::Value {
    let o = bestshot().arg("plan").args(args).arg("--json").arg("--scenario").arg(scenario_file).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

#[test]
fn plan_3d_goes_around_the_obstacle_close_to_the_shortest_path() {
    let out = out_dir("plan3");
    std::fs::create_dir_all(&out).unwrap();
    let (csv, png) = (out.join("path.csv"), out.join("path.png"));
    // From in front of the paper-3d obstacle (x 11-15, y 14-15, z 0-6) to
    // between it and the target: around its side or over it.
    let v = plan_json(
        &[
            "--from",
            "13,8,3",
            "--to",
            "13,17.5,3",
            "--optimum-step",
            "0.5",
            "--csv",
            &csv.to_string_lossy(),
            "--png",
            &png.to_string_lossy(),
        ],
        &scenario("paper-3d.toml"),
    );
    let (path, optimum) = (&v["path"], &v["optimum"]);
    let length = path["length_m"].as_f64().unwrap();
    let best = optimum["length_m"].as_f64().unwrap();
    // The straight line is 9.5 m and blocked; the detour is longer.
    assert!(best > 9.6 && best < 13.0, "{v}");
    assert!(length >= best * 0.99, "a planner cannot beat the lattice optimum by more than its discretisation: {v}");
    assert!(length <= best * 1.15, "{v}");
    // Clearance: the mission's margin is 0.5 m (to cell surfaces), less half a sample step.
    assert!(path["clearance_m"].as_f64().unwrap() >= 0.4, "{v}");
    let first = &path["waypoints"][0];
    assert_eq!(first, &serde_json::json!([13.0, 8.0, 3.0]));
    let (header, rows) = read_csv(&csv);
    assert_eq!(header, ["path", "x", "y", "z"]);
    assert!(rows.iter().any(|r| r[0] == "planner") && rows.iter().any(|r| r[0] == "optimum"));
    assert_png(&png);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn plan_2d_drives_hybrid_astar_and_bad_ends_are_named() {
    // Across the paper-2d building (x 35-65, y 42.5-57.5): around it.
    let v = plan_json(&["--from", "20,50", "--to", "80,50", "--optimum-step", "1"], &scenario("paper-2d.toml"));
    assert!(v["path"]["planner"].as_str().unwrap().contains("hybrid A*"), "{v}");
    let (length, best) = (v["path"]["length_m"].as_f64().unwrap(), v["optimum"]["length_m"].as_f64().unwrap());
    assert!(best > 62.0, "{v}");
    // A car with a 3 m turning radius drives a little more than the
    // holonomic optimum, never less.
    assert!(length >= best * 0.99 && length <= best * 1.3, "{v}");
    for w in v["path"]["waypoints"].as_array().unwrap() {
        let (x, y) = (w[0].as_f64().unwrap(), w[1].as_f64().unwrap());
        assert!(!((35.0..=65.0).contains(&x) && (42.5..=57.5).contains(&y)), "through the building: {v}");
    }

    let o = bestshot().args(["plan", "--from", "3,3", "--to", "1,2,3"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--to: expected 2"), "{}", String::from_utf8_lossy(&o.stderr));
    // Inside the paper-2d building.
    let o = bestshot().args(["plan", "--from", "3,3", "--to", "50,50"]).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--to") && e.contains("inside the target"), "{e}");
    // Within the collision margin of the target's wall (y = 42.5).
    let o = bestshot().args(["plan", "--from", "50,42", "--to", "3,3"]).output().unwrap();
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("--from") && e.contains("is not free"), "{e}");
    let o = bestshot().args(["plan", "--from", "3,3", "--to", "27,27", "--time-budget=-1"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--time-budget"));
}
