//! The fleet end to end: `bestshot sim` starts the world and three
//! `bestshot agent` processes that share maps and coverage over Zenoh on
//! loopback; together they cover the paper's 2D building.

use std::path::PathBuf;
use std::process::Command;

fn bestshot() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bestshot"));
    c.env_remove("RUST_BACKTRACE");
    c
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("bestshot-fleet-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn three_agent_processes_cover_the_building_together() {
    let out = out_dir("three");
    let fleet = format!("test-three-{}", std::process::id());
    let o = bestshot().args(["sim", "--robots", "3", "--fleet", &fleet, "--out"]).arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("all 3 agents and the coordinator are up"), "{stderr}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}: {}", r["end_reason"]);
    assert_eq!(r["collisions"].as_u64(), Some(0));
    assert_eq!(r["fleet"], fleet.as_str());
    let photos = r["photos"].as_array().unwrap();
    assert_eq!(r["robots"].as_array().unwrap().len(), 3);
    // Every photo's record reached the world over Zenoh.
    assert_eq!(r["photo_records_received"].as_u64(), Some(photos.len() as u64), "{r}");
    for p in photos {
        let image = out.join(p["image"].as_str().unwrap());
        assert!(std::fs::read(&image).unwrap().starts_with(b"\x89PNG"), "{}", image.display());
    }
    // The agents shared their photos: the fleet takes few more photos than
    // one robot (4 on this scene), and most of them show new target.
    assert!(photos.len() <= 7, "{} photos", photos.len());
    assert!(r["duplicate_photos"].as_u64().unwrap() * 2 <= photos.len() as u64, "{r}");
    // The coordinator gave each region to one agent only.
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    let mut given: Vec<&str> =
        log.lines().filter_map(|l| l.split(": region ").nth(1)).filter_map(|rest| rest.split(" to ").next()).collect();
    assert!(!given.is_empty(), "no assignment in {log}");
    let n = given.len();
    given.sort_unstable();
    given.dedup();
    assert_eq!(given.len(), n, "a region was assigned twice: {log}");
    // Each agent merged some peer's photo into its own coverage belief.
    let merged = (0..3)
        .filter(|k| std::fs::read_to_string(out.join("logs").join(format!("r{k}.log"))).unwrap().contains("merged r"))
        .count();
    assert!(merged >= 1, "no agent merged a peer's photo");
    assert!(std::fs::read(out.join("map.png")).unwrap().starts_with(b"\x89PNG"));
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_bad_agent_config_names_the_file_and_key() {
    let dir = out_dir("config");
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        ("fleet = \"a/b\"\nid = \"r0\"\nscenario = \"x.toml\"\n", "fleet"),
        ("fleet = \"f\"\nid = \"r0\"\nscenario = \"x.toml\"\n[zenoh]\nmode = \"broker\"\n", "zenoh.mode"),
        ("fleet = \"f\"\nid = \"r0\"\nscenario = \"x.toml\"\nsurprise = 1\n", "surprise"),
    ];
    for (k, (text, key)) in cases.iter().enumerate() {
        let file = dir.join(format!("bad{k}.toml"));
        std::fs::write(&file, text).unwrap();
        let o = bestshot().args(["agent", "--config"]).arg(&file).output().unwrap();
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(&*file.to_string_lossy()) && e.contains(key), "case {k}: {e}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bestshot_status_reads_a_running_simulation() {
    let out = out_dir("status");
    let fleet = format!("test-status-{}", std::process::id());
    let mut sim = bestshot()
        .args(["sim", "--robots", "2", "--hold", "20", "--fleet", &fleet, "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let query = |json: bool| {
        let endpoint = std::fs::read_to_string(out.join("endpoint.txt")).ok()?;
        let mut c = bestshot();
        c.args(["status", "--fleet", &fleet, "--connect", endpoint.trim()]);
        if json {
            c.arg("--json");
        }
        let o = c.output().unwrap();
        o.status.success().then(|| String::from_utf8_lossy(&o.stdout).into_owned())
    };
    // Poll until the mission is over (the fleet is held up 20 s after it).
    let mut reply: Option<serde_json::Value> = None;
    for _ in 0..240 {
        if let Some(text) = query(true) {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            if v["coverage"].as_f64().unwrap() >= 0.95 {
                reply = Some(v);
                break;
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    let v = reply.expect("no status reply showed the mission done");
    // The documented schema.
    assert_eq!(v["protocol_version"], 1);
    assert_eq!(v["fleet"], fleet.as_str());
    assert_eq!(v["target_points"], 180);
    assert!(v["covered_points"].as_u64().unwrap() >= 171);
    assert!(v["photos"].as_u64().unwrap() >= 1);
    let agents = v["agents"].as_array().unwrap();
    assert_eq!(agents.len(), 2, "{v}");
    for a in agents {
        assert!(a["id"].is_string() && a["alive"].as_bool().unwrap());
        assert!(a["mode"].is_string() && a["position"].as_array().unwrap().len() == 2);
        assert!(a["photos"].is_u64() && a["path_length_m"].is_f64());
    }
    let table = query(false).expect("table");
    assert!(table.contains("fleet ") && table.contains("r0") && table.contains("r1"), "{table}");
    assert!(sim.wait().unwrap().success());
    std::fs::remove_dir_all(&out).ok();
}
