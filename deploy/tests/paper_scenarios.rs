//! The paper's four scenarios (and every face of its 3D box, and a house
//! brought as a triangle mesh), end to end through `bestshot run` in a real
//! process: each is covered (95 % of target points, judged against ground
//! truth), without a collision, within a stated number of photos; the
//! frontier baseline needs clearly more photos than bestshot in 3D; the T
//! scene is photographed from both sides of the T.

use std::path::PathBuf;
use std::process::Command;

fn mission(scenario: &str, planner: &str) -> serde_json::Value {
    let file = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("scenarios").join(format!("{scenario}.toml"));
    let out = std::env::temp_dir().join(format!("bestshot-paper-{scenario}-{planner}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = Command::new(env!("CARGO_BIN_EXE_bestshot"))
        .env_remove("RUST_BACKTRACE")
        .args(["run", "--seed", "1", "--strategy", planner, "--scenario"])
        .arg(&file)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{scenario} {planner}: {}", String::from_utf8_lossy(&o.stderr));
    let report = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    std::fs::remove_dir_all(&out).ok();
    report
}

/// Runs bestshot on `scenario` and checks coverage, collisions and the
/// photo bound; returns the report.
fn check_covered(scenario: &str, max_photos: usize) -> serde_json::Value {
    let r = mission(scenario, "bestshot");
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "{scenario}: coverage {coverage} ({})", r["end_reason"]);
    assert_eq!(r["collisions"].as_u64(), Some(0), "{scenario}: collisions");
    let photos = r["photos"].as_array().unwrap().len();
    assert!((1..=max_photos).contains(&photos), "{scenario}: {photos} photos, bound {max_photos}");
    r
}

#[test]
fn paper_2d_is_covered_with_at_most_five_photos() {
    check_covered("paper-2d", 5);
}

#[test]
fn paper_3d_is_covered_with_at_most_three_photos_and_frontier_needs_far_more() {
    let bestshot = check_covered("paper-3d", 3);
    let frontier = mission("paper-3d", "frontier");
    let (b, f) = (bestshot["photos"].as_array().unwrap().len(), frontier["photos"].as_array().unwrap().len());
    // Each stops by its own rule: the explorer either needs twice the
    // photos, or stops with less of the target than bestshot's few.
    let (bc, fc) = (bestshot["coverage"].as_f64().unwrap(), frontier["coverage"].as_f64().unwrap());
    assert!(f >= 2 * b || (f > b && fc < bc), "frontier took {f} photos for {fc}, bestshot {b} for {bc}");
    assert_eq!(frontier["collisions"].as_u64(), Some(0));
}

#[test]
fn every_face_of_the_paper_3d_box_is_covered_with_at_most_six_photos() {
    // The 1 m end walls and the roof too (issue 14): 5 photos at 0.993.
    check_covered("paper-3d-all-faces", 6);
}

#[test]
fn the_house_mesh_is_covered_with_at_most_five_photos() {
    // A target from an OBJ file, sampled as densely as a box face (4 photos
    // at 0.990 in 48 s of mission time). Sampled 4.5 times as densely, a
    // candidate's local GP solve took tens of milliseconds after 3 photos,
    // and under `bestshot sim` a tick outlasted the world's frame timeout.
    check_covered("house-mesh", 5);
}

#[test]
fn the_t_scene_is_photographed_from_both_sides_of_the_t() {
    let r = check_covered("t-obstacle", 4);
    // The T's stem spans x in [5.85, 6.15] and splits the front in two.
    let xs: Vec<f64> = r["photos"].as_array().unwrap().iter().map(|p| p["position"][0].as_f64().unwrap()).collect();
    assert!(xs.iter().any(|&x| x < 5.85) && xs.iter().any(|&x| x > 6.15), "photo x positions {xs:?}");
}

#[test]
fn the_slash_scene_is_covered_with_at_most_three_photos() {
    check_covered("slash-obstacle", 3);
}

#[test]
fn pso_lands_near_an_optimum_of_the_paper_2d_landscape() {
    let out = std::env::temp_dir().join(format!("bestshot-pso-study-{}", std::process::id()));
    let o = Command::new(env!("CARGO_BIN_EXE_bestshot"))
        .env_remove("RUST_BACKTRACE")
        .args(["pso-study", "--seeds", "4", "--step", "1.0", "--reference-step", "0.25", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("study.json")).unwrap()).unwrap();
    std::fs::remove_dir_all(&out).ok();
    assert_eq!(r["seeds"].as_array().unwrap().len(), 4);
    // The building's four corners are equivalent optima.
    assert_eq!(r["equivalent_optima"].as_array().unwrap().len(), 4, "{}", r["equivalent_optima"]);
    // So are the fixed reference's, found on the finer grid around each.
    let reference = r["reference_optima"].as_array().unwrap();
    assert_eq!(reference.len(), 4, "{}", r["reference_optima"]);
    let best = reference.iter().map(|o| o[1].as_f64().unwrap()).fold(0.0, f64::max);
    assert!(best >= r["equivalent_optima"][0][1].as_f64().unwrap() * 0.99, "{}", r["reference_optima"]);
    for s in r["seeds"].as_array().unwrap() {
        assert!(s["g_ratio"].as_f64().unwrap() > 0.95, "{s}");
        assert!(s["distance_to_nearest_optimum_m"].as_f64().unwrap() < 3.0, "{s}");
        assert!(s["g_ratio_reference"].as_f64().unwrap() > 0.95, "{s}");
        assert!(s["distance_to_reference_m"].as_f64().unwrap() < 3.0, "{s}");
    }
}
