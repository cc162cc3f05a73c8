//! `bestshot run` end to end: one robot photographs the paper's 2D building
//! in simulation, in a real process, and reports what it did.

use std::path::{Path, PathBuf};
use std::process::Command;

fn run(out: &Path, seed: &str) -> serde_json::Value {
    let o = Command::new(env!("CARGO_BIN_EXE_bestshot"))
        .env("RUST_LOG", "info")
        .env_remove("RUST_BACKTRACE")
        .args(["run", "--seed", seed, "--out"])
        .arg(out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("photo 0 at"), "no progress shown: {stderr}");
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bestshot-mission-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn the_default_mission_covers_the_building_with_few_good_photos() {
    let out = out_dir("a");
    let r = run(&out, "1");
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}: {}", r["end_reason"]);
    assert_eq!(r["collisions"].as_u64(), Some(0));
    let photos = r["photos"].as_array().unwrap();
    assert!(!photos.is_empty() && photos.len() <= 6, "{} photos", photos.len());
    for p in photos {
        assert!(p["gamma_d"].as_f64().unwrap() > 0.8 && p["gamma_s"].as_f64().unwrap() > 0.8, "{p}");
        assert!(p["captured_points"].as_u64().unwrap() > 0);
        let image = out.join(p["image"].as_str().unwrap());
        assert!(std::fs::read(&image).unwrap().starts_with(b"\x89PNG"), "{}", image.display());
    }
    assert!(r["path_length_m"].as_f64().unwrap() > 10.0);
    assert!(r["mission_time_s"].as_f64().unwrap() > 0.0);
    assert!(std::fs::read(out.join("map.png")).unwrap().starts_with(b"\x89PNG"));

    // Same seed, same mission.
    let again_out = out_dir("b");
    let again = run(&again_out, "1");
    for key in ["coverage", "photos", "path_length_m", "mission_time_s", "end_reason"] {
        assert_eq!(r[key], again[key], "{key} differs between two runs with one seed");
    }
    std::fs::remove_dir_all(&out).ok();
    std::fs::remove_dir_all(&again_out).ok();
}

#[test]
fn the_baselines_run_and_take_more_photos_of_worse_quality() {
    let mut photos = Vec::new();
    let mut quality = Vec::new();
    // The orbit runs under the older option name, which stays an alias.
    for (option, planner) in [("--strategy", "bestshot"), ("--planner", "orbit"), ("--strategy", "frontier")] {
        let out = out_dir(planner);
        let o = Command::new(env!("CARGO_BIN_EXE_bestshot"))
            .env_remove("RUST_BACKTRACE")
            .args(["run", option, planner, "--out"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{planner}: {}", String::from_utf8_lossy(&o.stderr));
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
        assert_eq!(r["strategy"], planner);
        assert_eq!(r["collisions"].as_u64(), Some(0), "{planner}");
        // What is left to photograph: as many points as coverage misses.
        let missed = r["missed_points"].as_array().unwrap();
        let points = r["target_points"].as_f64().unwrap();
        let expected = ((1.0 - r["coverage"].as_f64().unwrap()) * points).round() as usize;
        assert_eq!(missed.len(), expected, "{planner}");
        assert!(missed.iter().all(|p| p.as_array().unwrap().len() == 2), "{planner}");
        let ph = r["photos"].as_array().unwrap();
        assert!(!ph.is_empty(), "{planner} took no photo");
        let mean: f64 = ph.iter().map(|p| p["gamma_d"].as_f64().unwrap() * p["gamma_s"].as_f64().unwrap()).sum::<f64>()
            / ph.len() as f64;
        photos.push(ph.len());
        quality.push(mean);
        std::fs::remove_dir_all(&out).ok();
    }
    // bestshot: fewest photos, best framed.
    assert!(photos[0] < photos[1] && photos[0] < photos[2], "photos {photos:?}");
    assert!(quality[0] > quality[1] + 0.2 && quality[0] > quality[2] + 0.2, "gamma_d * gamma_s {quality:?}");
}
