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

/// Runs `bestshot sim` with `args`; returns its report and stderr.
fn sim(name: &str, robots: usize, args: &[&str]) -> (serde_json::Value, String, PathBuf) {
    let out = out_dir(name);
    let fleet = format!("test-{name}-{}", std::process::id());
    let o = bestshot()
        .args(["sim", "--robots", &robots.to_string(), "--fleet", &fleet])
        .args(args)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{stderr}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(r["fleet"], fleet.as_str());
    (r, stderr, out)
}

/// Replays the assignment history: no region (nor a part of one) is ever
/// held by two agents at once (a lost agent holds nothing from when the
/// world saw it go). Returns
/// the assignments of regions in order, as (agent, region).
fn assert_no_region_held_twice(r: &serde_json::Value) -> Vec<(String, u64)> {
    let history = r["assignments"].as_array().expect("assignments in the report");
    assert!(!history.is_empty(), "no assignment: {r}");
    let lost: Vec<(String, f64)> = r["robots"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|x| Some((x["id"].as_str()?.to_string(), x["lost_at_s"].as_f64()?)))
        .collect();
    let mut holds: std::collections::BTreeMap<String, Option<u64>> = Default::default();
    let mut epochs = Vec::new();
    let mut given = Vec::new();
    for a in history {
        let (agent, region) = (a["agent"].as_str().unwrap().to_string(), a["region"].as_u64());
        for (who, at) in &lost {
            if *at <= a["time_s"].as_f64().unwrap() {
                holds.insert(who.clone(), None);
            }
        }
        epochs.push(a["epoch"].as_u64().unwrap());
        holds.insert(agent.clone(), region);
        if let Some(g) = region {
            given.push((agent.clone(), g));
            // A region, or a region and a part split from it.
            let holders: Vec<&String> = holds
                .iter()
                .filter(|(_, h)| h.is_some_and(|h| bestshot_coordinator::overlaps(h as u32, g as u32)))
                .map(|(n, _)| n)
                .collect();
            assert_eq!(holders.len(), 1, "region {g} held by {holders:?} at once: {history:?}");
        }
    }
    let mut sorted = epochs.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(sorted, epochs, "epochs not strictly increasing: {history:?}");
    given
}

/// Each agent counted its frames on its own robot's `kind` service, every
/// one the world published there, none missed or rejected.
fn assert_frames_over_iceoryx2_only(r: &serde_json::Value, out: &std::path::Path, fleet: &str, kind: &str) {
    for (k, robot) in r["robots"].as_array().unwrap().iter().enumerate() {
        let service = format!("bestshot/{fleet}/r{k}/{kind}");
        assert_eq!(robot["frame_service"], service.as_str());
        let published = robot["frames_published"].as_u64().unwrap();
        let log = std::fs::read_to_string(out.join("logs").join(format!("r{k}.log"))).unwrap();
        let line = log
            .lines()
            .find(|l| l.contains("frames received over iceoryx2 service"))
            .unwrap_or_else(|| panic!("r{k} did not report its frames: {log}"));
        let tail = &line[line.find(&format!("agent r{k}: ")).unwrap() + format!("agent r{k}: ").len()..];
        let received: u64 = tail.split(' ').next().unwrap().parse().unwrap();
        assert!(line.contains(&service) && line.contains("(0 missed, 0 rejected, 0 superseded"), "{line}");
        assert!(received > 10 && received == published, "r{k}: {received} received, {published} published: {line}");
    }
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
    // The coordinator never gave a region to two agents at once.
    assert_no_region_held_twice(&r);
    // Depth frames took iceoryx2 shared memory only (the Zenoh protocol has
    // no frame message).
    assert_frames_over_iceoryx2_only(&r, &out, &fleet, "depth");
    // Each agent merged some peer's photo into its own coverage belief.
    let merged = (0..3)
        .filter(|k| std::fs::read_to_string(out.join("logs").join(format!("r{k}.log"))).unwrap().contains("merged r"))
        .count();
    assert!(merged >= 1, "no agent merged a peer's photo");
    assert!(std::fs::read(out.join("map.png")).unwrap().starts_with(b"\x89PNG"));
    std::fs::remove_dir_all(&out).ok();
}

/// The fleet stops when its robots decide, and what they decide is sound:
/// two robots on paper-2d, over the seeds that once stopped short (0.956
/// while both believed 98.9 %, 0.961, 0.967: a ray's brush with points just
/// beyond the range or the frame counted as captures, and remnants under
/// the paper's threshold were left), end by their own rule with at least
/// 98 % of the building in the judge's eyes.
#[test]
fn two_robots_stop_by_their_own_belief_with_the_building_covered() {
    for seed in ["1", "9", "13", "14"] {
        let (r, _, out) = sim(&format!("own-stop-{seed}"), 2, &["--seed", seed]);
        assert_eq!(r["end_reason"], "every robot is done", "seed {seed}: {r}");
        let coverage = r["coverage"].as_f64().unwrap();
        assert!(coverage >= 0.98, "seed {seed}: coverage {coverage}");
        for k in 0..2 {
            let log = std::fs::read_to_string(out.join("logs").join(format!("r{k}.log"))).unwrap();
            assert!(log.contains(&format!("r{k} done: ")), "seed {seed}, r{k} did not decide: {log}");
        }
        std::fs::remove_dir_all(&out).ok();
    }
}

/// Until `stop`, stops the process started with `config` on its command
/// line for 50 ms in every 80 (SIGSTOP, SIGCONT); returns how many times.
fn pause_repeatedly(
    config: PathBuf,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<u32> {
    std::thread::spawn(move || {
        let want = config.to_string_lossy().into_owned();
        let find = || {
            std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
                let pid: u32 = e.file_name().to_str()?.parse().ok()?;
                let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
                String::from_utf8_lossy(&cmdline).contains(&want).then_some(pid)
            })
        };
        let signal = |name: &str, pid: u32| {
            Command::new("kill")
                .args([name, &pid.to_string()])
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        let mut pauses = 0;
        let mut pid = None;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            let Some(p) = pid.or_else(find) else {
                std::thread::sleep(std::time::Duration::from_millis(10));
                continue;
            };
            pid = Some(p);
            if !signal("-STOP", p) {
                break; // the process has ended
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
            signal("-CONT", p);
            pauses += 1;
            std::thread::sleep(std::time::Duration::from_millis(30));
        }
        pauses
    })
}

/// Lockstep is an experiment: one seed gives one mission. The same seeded
/// fleet, run twice, writes the same report, wall time and the frames the
/// world sent again aside: every photo (where, when, what it showed), every
/// assignment and its time, every robot's path and bytes. The second run
/// has the world send every frame again after 20 ms without an answer
/// (the default is 2 s, which a slow tick 0 of 8 agents on 2 cores
/// outlasts): an agent answers a tick it has answered again, and
/// integrates a frame sent twice once; r1's process is also paused again
/// and again, so that it wakes to a frame and its repeats in one batch
/// (a loaded CI host did this once, and r1 integrated 83 frames for 82
/// decisions). Without the canonical order of the
/// barriers the order of arrival moved a seed by 10 to 20 s of mission;
/// without the repeat rule for tick 0, the 8-robot district moved by 4 s.
#[test]
fn one_seed_gives_one_lockstep_mission() {
    // The count just before `what` in an agent's closing line.
    fn count_before(line: &str, what: &str) -> u64 {
        let n = line.split(what).next().and_then(|s| s.rsplit(' ').next());
        n.and_then(|n| n.parse().ok()).unwrap_or_else(|| panic!("no count before {what:?}: {line}"))
    }
    let run = |resend: &str| {
        let (mut r, stderr, out) = sim("repeat", 3, &["--seed", "4", "--resend-after", resend]);
        // Nothing decided on without its whole barrier.
        assert!(!stderr.contains("is not canonical"), "{stderr}");
        let (mut repeated, mut steps) = (0, Vec::new());
        for k in 0..3 {
            let log = std::fs::read_to_string(out.join("logs").join(format!("r{k}.log"))).unwrap();
            assert!(!log.contains("is not canonical"), "r{k}: {log}");
            let line = log.lines().find(|l| l.contains(" repeated ticks")).unwrap();
            repeated += count_before(line, " repeated ticks");
            steps.push((count_before(line, " integrated"), count_before(line, " decisions")));
        }
        let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
        assert!(!log.contains("is not canonical"), "coordinator: {log}");
        r.as_object_mut().unwrap().remove("wall_time_s");
        let mut sent = 0;
        for robot in r["robots"].as_array_mut().unwrap() {
            sent += robot.as_object_mut().unwrap().remove("frames_published").unwrap().as_u64().unwrap();
        }
        std::fs::remove_dir_all(&out).ok();
        (r, sent, repeated, steps)
    };
    let first_run = run("2");
    // The second run also pauses r1's process again and again, so that the
    // world sends its frame again while it sleeps: it wakes to the frame
    // and its repeats in one batch (what a loaded host did to CI once).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let pauser = pause_repeatedly(out_dir("repeat").join("agents").join("r1.toml"), stop.clone());
    let second_run = run("0.02");
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let pauses = pauser.join().unwrap();
    assert!(pauses > 0, "r1's process was never paused");
    let ((first, sent_once, _, steps), (second, sent_again, repeated, steps_again)) = (first_run, second_run);
    assert!(sent_again > sent_once && repeated > 0, "the world sent no frame again: {sent_once} / {sent_again} frames");
    assert_eq!(steps, steps_again, "frames integrated and decisions per agent");
    let fields = first.as_object().unwrap();
    let differ: Vec<String> = fields
        .iter()
        .filter(|(k, v)| second.get(k.as_str()) != Some(v))
        .map(|(k, v)| format!("{k}: {v} / {}", second[k.as_str()]))
        .collect();
    assert!(differ.is_empty(), "the two runs differ in: {differ:#?}");
    assert!(first["photos"].as_array().is_some_and(|p| !p.is_empty()), "{first}");
}

#[test]
fn a_free_running_fleet_of_robot_processes_covers_the_building() {
    // Each robot's vehicle, sensor and camera are a process of their own
    // on a clock of their own (4x real time); nothing waits for anyone.
    let (r, stderr, out) = sim("free", 2, &["--free-running", "--time-scale", "4"]);
    assert!(stderr.contains("2 simulated robots started, free-running at 4x real time"), "{stderr}");
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}: {}", r["end_reason"]);
    assert_eq!(r["collisions"].as_u64(), Some(0), "{r}");
    let photos = r["photos"].as_array().unwrap();
    // Lockstep missions bound their photos exactly (the results tables);
    // free-running ones depend on the machine's timing: with the fleet
    // tests in parallel on two cores an agent's decisions lag its robot,
    // and peers' photos reach it later. This run takes 4 or 5 photos on
    // an idle machine and took 8 once in CI (session 40); twice the
    // lockstep's is a runaway.
    let taken: Vec<String> =
        photos.iter().map(|p| format!("{} at {} s: {} new", p["robot"], p["time_s"], p["new_points"])).collect();
    assert!(!photos.is_empty() && photos.len() <= 10, "{} photos: {taken:#?}", photos.len());
    // Every photo the cameras took reached the judge and its record the world.
    assert_eq!(r["photo_records_received"].as_u64(), Some(photos.len() as u64), "{r}");
    for p in photos {
        let image = out.join(p["image"].as_str().unwrap());
        assert!(std::fs::read(&image).unwrap().starts_with(b"\x89PNG"), "{}", image.display());
    }
    assert_no_region_held_twice(&r);
    for (k, robot) in r["robots"].as_array().unwrap().iter().enumerate() {
        // The robot's own process published its frames, tick 0, and the
        // agent took them as they came.
        let published = robot["frames_published"].as_u64().unwrap();
        assert!(published > 10, "r{k}: {published} frames");
        assert!(robot["path_length_m"].as_f64().unwrap() > 1.0, "r{k} moved: {robot}");
        let log = std::fs::read_to_string(out.join("logs").join(format!("r{k}.log"))).unwrap();
        let line = log.lines().find(|l| l.contains("frames received over iceoryx2 service")).unwrap();
        assert!(line.contains("(0 missed, 0 rejected"), "{line}");
        assert!(line.contains("0 repeated ticks"), "a free-running robot never repeats a tick: {line}");
        assert!(std::fs::read_to_string(out.join("logs").join(format!("r{k}-robot.log"))).unwrap().contains("frames"));
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_restarted_agent_resumes_from_its_state_file_and_numbers_its_photos_on() {
    // r0's agent process is killed mid-mission and started again; its
    // vehicle lives on. It must take its map and photos back from its
    // state file: no photo number twice (the judge's and the base
    // station's records, like a peer's grow-only set, are keyed by them),
    // none lost. It is restarted once the judge has its first photo, not
    // at a fixed time: when that photo comes depends on how fast it
    // computes. It works alone, so that the photos after its restart are
    // its to take: with a second robot free-running beside it, that one
    // sometimes took all that was left (CI, 2026-12-21: r0 took none of
    // its own after the restart, r1 four).
    let (r, _, out) = sim("resume", 1, &["--free-running", "--time-scale", "4", "--fault", "restart:r0@photos=1"]);
    let log = std::fs::read_to_string(out.join("logs").join("r0.log")).unwrap();
    let resumed = log.lines().find(|l| l.contains("resumed its mission from its state file")).unwrap_or_else(|| {
        panic!("r0 did not resume: {log}");
    });
    // "... N photos (N into its belief), its next photo is number N"
    let next: u32 = resumed.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(next >= 1, "r0 had taken no photo before its restart: {resumed}");
    assert!(resumed.contains(&format!("{next} photos ({next} into its belief)")), "{resumed}");
    let photos = r["photos"].as_array().unwrap();
    let after = photos.iter().filter(|p| p["robot"] == "r0" && p["photo"].as_u64() >= Some(u64::from(next))).count();
    // The restart is what is tested: photos after it, numbered on.
    assert!(after >= 1, "r0 took no photo after its restart (resumed at photo {next}): {r}");
    let mut numbers: Vec<u64> = photos.iter().map(|p| p["photo"].as_u64().unwrap()).collect();
    numbers.sort_unstable();
    // Every photo reached the judge once, numbered 0, 1, 2, ...
    assert_eq!(numbers, (0..numbers.len() as u64).collect::<Vec<_>>(), "r0's photos: {r}");
    assert_eq!(r["photo_records_received"].as_u64(), Some(photos.len() as u64), "{r}");
    // ... and every photo its camera took is among them: a number used
    // twice would hide one (the judge, like every peer, keeps one record
    // per (robot, photo)).
    let shots = std::fs::read_dir(out.join("photos")).unwrap().flatten().count();
    assert_eq!(photos.len(), shots, "{shots} photos taken by r0's camera, {} judged", photos.len());
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}: {}", r["end_reason"]);
    assert_eq!(r["collisions"].as_u64(), Some(0), "{r}");
    assert_no_region_held_twice(&r);
    std::fs::remove_dir_all(&out).ok();
}

/// The region `agent` held when it went away, and who holds it afterwards.
fn region_taken_over(given: &[(String, u64)], agent: &str) -> (u64, Vec<String>) {
    let region = given.iter().rev().find(|(a, _)| a == agent).expect("the agent had a region").1;
    let at = given.iter().rposition(|(a, _)| a == agent).unwrap();
    (region, given[at + 1..].iter().filter(|(_, g)| *g == region).map(|(a, _)| a.clone()).collect())
}

/// A directory `name` holding `scenario.toml`, the scenario `scene` of
/// `deploy/scenarios/` whose mission (`mission.toml`, its copy) adds
/// `regions` under `[regions]`.
fn with_regions(name: &str, scene: &str, regions: &str) -> PathBuf {
    let dir = out_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    let deploy = env!("CARGO_MANIFEST_DIR");
    let mission = std::fs::read_to_string(format!("{deploy}/missions/{scene}.toml")).unwrap();
    assert!(!mission.contains("[regions]"), "the {scene} mission sets no [regions] yet");
    std::fs::write(dir.join("mission.toml"), format!("{mission}\n[regions]\n{regions}")).unwrap();
    let scenario = std::fs::read_to_string(format!("{deploy}/scenarios/{scene}.toml")).unwrap();
    let scenario = scenario.replace(&format!("../missions/{scene}.toml"), dir.join("mission.toml").to_str().unwrap());
    assert!(scenario.contains("mission.toml"), "the scenario names its mission file");
    std::fs::write(dir.join("scenario.toml"), scenario).unwrap();
    dir
}

/// With `[regions] split = true`, a robot left without a region helps: on
/// paper-2d with three robots, seed 1 (halves of 5 points left or more, a
/// helper up to 40 m farther than the holder), a robot that finished is
/// given half of a side another still works on (that holder keeps the half
/// it is in, and its search goes on). No point is ever held twice, and the
/// fleet still covers the building by its own stop.
#[test]
fn a_robot_with_nothing_left_helps_by_splitting_a_held_region() {
    let dir = with_regions("split-files", "paper-2d", "split = true\nsplit_margin_m = 40.0\nsplit_min_points = 5\n");
    let (r, _, out) = sim("split", 3, &["--scenario", dir.join("scenario.toml").to_str().unwrap(), "--seed", "1"]);
    let given = assert_no_region_held_twice(&r);
    let halves: Vec<&(String, u64)> = given.iter().filter(|(_, g)| *g > 255).collect();
    assert!(halves.len() >= 2, "no region was split: {given:?}");
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    assert!(log.contains(" helps ") && log.contains("split into"), "{log}");
    assert_eq!(r["end_reason"], "every robot is done", "{r}");
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}");
    std::fs::remove_dir_all(&out).ok();
    std::fs::remove_dir_all(&dir).ok();
}

/// With `[regions] balance = true`, the coordinator halves regions before
/// the first assignment when that shortens the fleet's estimated mission:
/// on the campus with two robots (seed 1) two of its long sides, whose
/// halves the robots are given as regions. No point is ever held twice,
/// and the fleet still covers the target by its own stop.
#[test]
fn a_balanced_partition_gives_two_robots_halves_of_long_sides() {
    let dir = with_regions("balance-files", "fleet-campus", "balance = true\n");
    let (r, _, out) = sim("balance", 2, &["--scenario", dir.join("scenario.toml").to_str().unwrap(), "--seed", "1"]);
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    let line = log.lines().find(|l| l.contains("balanced for 2 agents")).unwrap_or_else(|| panic!("{log}"));
    assert!(!line.contains("halved []"), "nothing halved: {line}");
    let given = assert_no_region_held_twice(&r);
    assert!(given.iter().any(|(_, g)| *g > 255), "no half was given: {given:?}");
    assert_eq!(r["end_reason"], "every robot is done", "{r}");
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.95, "coverage {coverage}");
    std::fs::remove_dir_all(&out).ok();
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_hung_agent_is_noticed_by_its_lease_and_its_region_reopened() {
    // SIGSTOP: the process keeps its TCP link, so only the lease (3 s)
    // tells the fleet; the coordinator reopens the agent's region.
    let (r, stderr, out) = sim("stop", 3, &["--fault", "stop:r1@10"]);
    assert!(stderr.contains("agent r1 was lost"), "{stderr}");
    let robots = r["robots"].as_array().unwrap();
    assert_eq!(robots[1]["lost_at_s"].as_f64(), Some(10.0), "{r}");
    assert!(r["coverage"].as_f64().unwrap() >= 0.95, "{r}");
    // Its region is open again and never given back to it; the others
    // finish the job (on this small scene their photos may cover the
    // region before anyone is sent there: the killed-agent test, on the
    // campus, shows the region going to another).
    let given = assert_no_region_held_twice(&r);
    let (region, next) = region_taken_over(&given, "r1");
    assert!(!next.contains(&"r1".to_string()), "region {region} back to the hung r1: {given:?}");
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    assert!(log.contains(&format!("r1 lost: released region {region}, which is open again")), "{log}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_stalled_agent_is_released_and_its_region_reopened() {
    // The robot's vehicle stops at 5 s but its agent lives on: only the
    // coordinator's stall detection (20 s without progress) notices.
    let (r, _, out) = sim("freeze", 3, &["--fault", "freeze:r1@5"]);
    assert!(r["coverage"].as_f64().unwrap() >= 0.95, "{r}");
    assert_eq!(r["robots"][1]["lost_at_s"], serde_json::Value::Null, "r1 stays alive");
    let given = assert_no_region_held_twice(&r);
    let (region, _) = region_taken_over(&given, "r1");
    // r1 was told to stand by when it stalled, before anyone got its
    // region, and (never moving again) got no region after that.
    let history = r["assignments"].as_array().unwrap();
    let release = history.iter().position(|a| a["agent"] == "r1" && a["region"].is_null()).expect("r1 released");
    // Not before 20 s without progress (its last progress, 1 m of travel,
    // can be a few ticks before the freeze at 5 s: the log below says how
    // long it was stuck), and not long after.
    let released_at = history[release]["time_s"].as_f64().unwrap();
    assert!((20.0..=40.0).contains(&released_at), "{history:?}");
    assert!(history[release..].iter().all(|a| a["agent"] != "r1" || a["region"].is_null()), "{history:?}");
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    let epoch = history[release]["epoch"].as_u64().unwrap();
    assert!(
        log.contains(&format!(
            "epoch {epoch}: r1 stalled (no progress for 20 s): released region {region}, which is open again"
        )),
        "{log}"
    );
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_killed_agents_region_goes_to_another() {
    // Two robots, two buildings: r1's side of one building is seen from
    // nowhere else, so with r1 killed before its first photo, r0 must go
    // there itself.
    let campus = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/fleet-campus.toml");
    let (r, stderr, out) = sim("kill", 2, &["--scenario", campus, "--fault", "kill:r1@5"]);
    assert!(stderr.contains("agent r1 was lost"), "{stderr}");
    assert!(r["coverage"].as_f64().unwrap() >= 0.95, "{r}");
    assert!(r["photos"].as_array().unwrap().iter().all(|p| p["robot"] == "r0"), "{r}");
    let given = assert_no_region_held_twice(&r);
    let (region, next) = region_taken_over(&given, "r1");
    assert_eq!(next, ["r0"], "region {region} of r1 not reassigned: {given:?}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_restarted_coordinator_rebuilds_the_fleet_state_from_the_agents() {
    // Two agents, two buildings: they need more regions after their first.
    // The coordinator is killed and started again at 8 s; the new one must
    // learn who holds what from the agents' states and continue the epochs
    // so that the agents apply its assignments.
    let campus = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/fleet-campus.toml");
    let (r, _, out) = sim("restart", 2, &["--scenario", campus, "--fault", "restart:coordinator@8"]);
    assert!(r["coverage"].as_f64().unwrap() >= 0.95, "{r}");
    assert_eq!(r["collisions"].as_u64(), Some(0));
    assert_no_region_held_twice(&r);
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    // Both runs of the coordinator share the log; the second one's start:
    let second = log.rfind("regions: [").expect("a coordinator started");
    let (first, second) = log.split_at(second);
    assert!(first.contains("regions: ["), "the coordinator was not restarted: {log}");
    // It adopted what each agent holds before it was done listening, and
    // assigned nothing before that.
    let listened = second.find("done listening").unwrap_or_else(|| panic!("{second}"));
    for id in ["r0", "r1"] {
        let held = second.find(&format!("{id} holds region")).unwrap_or_else(|| panic!("{id} not recovered: {second}"));
        assert!(held < listened, "{second}");
    }
    if let Some(first_given) = second.find(": region ") {
        assert!(first_given > listened, "{second}");
    }
    // The new coordinator assigned more regions during the mission, above
    // the old epochs, and the agents applied them.
    let history = r["assignments"].as_array().unwrap();
    let before: Vec<u64> =
        history.iter().filter(|a| a["time_s"].as_f64().unwrap() < 8.0).map(|a| a["epoch"].as_u64().unwrap()).collect();
    let after: Vec<&serde_json::Value> = history.iter().filter(|a| a["time_s"].as_f64().unwrap() > 8.0).collect();
    assert!(!before.is_empty() && !after.is_empty(), "{history:?}");
    assert!(after.iter().all(|a| a["epoch"].as_u64().unwrap() > *before.iter().max().unwrap()), "{history:?}");
    for a in after.iter().filter(|a| a["region"].is_u64()) {
        let agent_log =
            std::fs::read_to_string(out.join("logs").join(format!("{}.log", a["agent"].as_str().unwrap()))).unwrap();
        assert!(agent_log.contains(&format!("works on region {}", a["region"])), "{a} not applied: {agent_log}");
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn agents_fed_point_clouds_cover_the_building() {
    let (r, _, out) = sim("points", 2, &["--sensor", "points"]);
    // The beams are the depth frames' (to f32 precision), so the mission is
    // the same; two robots end between 94 and 97 % (their own estimate of
    // what is left decides when they stop), so the bar is the mission's
    // success, not its 95 % goal.
    let coverage = r["coverage"].as_f64().unwrap();
    assert!(coverage >= 0.9, "coverage {coverage}: {}", r["end_reason"]);
    assert_eq!(r["collisions"].as_u64(), Some(0));
    let fleet = r["fleet"].as_str().unwrap().to_string();
    assert_frames_over_iceoryx2_only(&r, &out, &fleet, "points");
    for k in 0..2 {
        let config = std::fs::read_to_string(out.join("agents").join(format!("r{k}.toml"))).unwrap();
        assert!(config.contains("kind = \"points\""), "{config}");
    }
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_bad_sensor_kind_is_rejected() {
    let out = out_dir("bad-sensor");
    let o = bestshot().args(["sim", "--sensor", "lidar", "--out"]).arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("--sensor") && stderr.contains("neither \"depth\" nor \"points\""), "{stderr}");
    let o = bestshot().args(["sim", "--sensor", "points", "--record-frames", "--out"]).arg(&out).output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("--record-frames") && stderr.contains("--sensor points"), "{stderr}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_bad_fault_is_rejected_with_its_form() {
    for (bad, why) in [
        ("kill:r9@5", "r0..r1"),
        ("restart:r0@5", "with --free-running"),
        ("zap:r0@5", "unknown action"),
        ("kill:r0@photos=0", "at least 1"),
        ("kill:r0@photos=two", "whole number of photos"),
        ("kill:r0@soon", "photos=N"),
    ] {
        let o =
            bestshot().args(["sim", "--robots", "2", "--fault", bad, "--out"]).arg(out_dir("bad")).output().unwrap();
        assert!(!o.status.success());
        let e = String::from_utf8_lossy(&o.stderr);
        assert!(e.contains(why), "{bad}: {e}");
    }
}

#[test]
fn a_bad_agent_config_names_the_file_and_key() {
    let dir = out_dir("config");
    std::fs::create_dir_all(&dir).unwrap();
    let cases = [
        ("fleet = \"a/b\"\nid = \"r0\"\nmission = \"x.toml\"\n", "fleet"),
        ("fleet = \"f\"\nid = \"r0\"\nmission = \"x.toml\"\n[zenoh]\nmode = \"broker\"\n", "zenoh.mode"),
        ("fleet = \"f\"\nid = \"r0\"\nmission = \"x.toml\"\nsurprise = 1\n", "surprise"),
        ("fleet = \"f\"\nid = \"world\"\nmission = \"x.toml\"\n", "id: \"world\" is reserved"),
        ("fleet = \"f\"\nid = \"r0\"\nmission = \"x.toml\"\n[sensor]\nkind = \"lidar\"\n", "kind"),
        // A process is given a mission, never a scenario with the world's truth.
        ("fleet = \"f\"\nid = \"r0\"\nscenario = \"x.toml\"\n", "never a scenario"),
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
    assert_eq!(v["protocol_version"], bestshot_proto::PROTOCOL_VERSION);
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
    // The other three queryables, through `bestshot status --topic`.
    let topic = |t: &str| -> serde_json::Value {
        let endpoint = std::fs::read_to_string(out.join("endpoint.txt")).unwrap();
        let o = bestshot()
            .args(["status", "--fleet", &fleet, "--connect", endpoint.trim(), "--topic", t])
            .output()
            .unwrap();
        assert!(o.status.success(), "{t}: {}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let coverage = topic("coverage");
    let per_point = coverage["coverage"].as_array().unwrap();
    assert_eq!(per_point.len(), 180);
    let covered = per_point.iter().filter(|c| c.as_f64() == Some(1.0)).count();
    assert!(per_point.iter().all(|c| c.as_f64() == Some(0.0) || c.as_f64() == Some(1.0)));
    assert!(covered as u64 >= v["covered_points"].as_u64().unwrap(), "{covered} vs {v}");
    let map = topic("map");
    assert_eq!((map["dimension"].as_u64(), map["resolution"].as_f64()), (Some(2), Some(1.0)));
    let known = map["known_cells"].as_u64().unwrap();
    let occupied = map["occupied_cells"].as_u64().unwrap();
    assert!(known > 500 && occupied > 10 && occupied < known, "{map}");
    let sources: Vec<&str> = map["sources"].as_array().unwrap().iter().map(|s| s[0].as_str().unwrap()).collect();
    assert_eq!(sources, ["r0", "r1"], "{map}");
    let photos = topic("photos");
    let list = photos["photos"].as_array().unwrap();
    assert!(list.len() as u64 >= v["photos"].as_u64().unwrap(), "{photos}");
    for p in list {
        assert!(["r0", "r1"].contains(&p["source"].as_str().unwrap()), "{p}");
        assert!(p["gamma_d"].as_f64().unwrap() > 0.0 && p["image"].as_str().unwrap().ends_with(".png"), "{p}");
    }
    let table = query(false).expect("table");
    assert!(table.contains("fleet ") && table.contains("r0") && table.contains("r1"), "{table}");
    assert!(sim.wait().unwrap().success());
    std::fs::remove_dir_all(&out).ok();
}

/// A free local TCP port (bound, then released).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

#[test]
fn an_agent_from_the_documented_standalone_config_steps_on_every_frame_of_a_robot_and_a_restarted_driver() {
    // Record one robot's frames...
    let (r, _, out) = sim("record", 1, &["--record-frames"]);
    let recorded = out.join("frames").join("r0.bsdf");
    assert!(std::fs::metadata(&recorded).unwrap().len() > 1000);
    assert!(r["robots"][0]["frames_published"].as_u64().unwrap() > 20);
    // ...start an agent on its own from the README's standalone config
    // (its own fleet and port, so tests run in parallel)...
    let fleet = format!("test-replay-{}", std::process::id());
    let port = free_port();
    let documented = concat!(env!("CARGO_MANIFEST_DIR"), "/config/agent.toml");
    let text = std::fs::read_to_string(documented).unwrap();
    assert!(text.contains("fleet = \"demo\"") && text.contains("tcp/127.0.0.1:7447"));
    let text = text
        .replace("fleet = \"demo\"", &format!("fleet = \"{fleet}\""))
        .replace("tcp/127.0.0.1:7447", &format!("tcp/127.0.0.1:{port}"))
        .replace(
            "\"../missions/paper-2d.toml\"",
            &format!("{:?}", concat!(env!("CARGO_MANIFEST_DIR"), "/missions/paper-2d.toml")),
        );
    let config = out.join("agent.toml");
    std::fs::write(&config, text).unwrap();
    let log = out.join("replay-agent.log");
    /// Kills the agent if the test fails before it is stopped.
    struct Guard(std::process::Child);
    impl Drop for Guard {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let mut agent = Guard(
        bestshot()
            .args(["agent", "--config"])
            .arg(&config)
            .stdout(std::process::Stdio::null())
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    // ...watch it as a vehicle driver would: its goals, and its state...
    let rt = tokio::runtime::Runtime::new().unwrap();
    let fleet_name = bestshot_proto::keys::Name::new("fleet", &fleet).unwrap();
    let (link, mut events) = rt.block_on(async {
        let params = bestshot_link::fleet::ZenohParams {
            mode: "client".into(),
            connect: vec![format!("tcp/127.0.0.1:{port}")],
            ..Default::default()
        };
        let until = std::time::Instant::now() + std::time::Duration::from_secs(20);
        loop {
            let id = bestshot_proto::keys::Name::new("id", "watcher").unwrap();
            match bestshot_link::fleet::FleetLink::open(
                &params,
                fleet_name.clone(),
                id,
                bestshot_link::fleet::Role::Observer,
            )
            .await
            {
                Ok(x) => break x,
                Err(e) if std::time::Instant::now() < until => {
                    let _ = e;
                    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
                }
                Err(e) => panic!("cannot reach the agent: {e}"),
            }
        }
    });
    rt.block_on(link.subscribe_robot(None, &[bestshot_proto::robot::RobotTopic::Goal])).unwrap();
    // ...and replay 20 frames into it with the example driver (built by
    // `cargo test` next to this test's binary), twice: the second run is a
    // restarted driver whose sequence starts again at 1. Both send tick 0.
    let exe = std::env::current_exe().unwrap();
    let example = exe.parent().unwrap().parent().unwrap().join("examples").join("replay_frames");
    assert!(
        example.exists(),
        "{} was not built: `cargo test --workspace` (or `-p bestshot`) builds the examples, `--test fleet` alone does not",
        example.display()
    );
    let mut frames_seen: Vec<u64> = Vec::new();
    let mut goals = 0;
    for run in 0..2 {
        let o = Command::new(&example)
            .args(["--rate", "5", "--frames", "20", "--config"])
            .arg(&config)
            .arg("--file")
            .arg(&recorded)
            .output()
            .unwrap();
        assert!(o.status.success(), "run {run}: {}", String::from_utf8_lossy(&o.stderr));
        assert!(String::from_utf8_lossy(&o.stdout).contains("sent 20 frames"));
        // The agent's answers to this run.
        rt.block_on(async {
            while let Ok(Some(e)) = tokio::time::timeout(std::time::Duration::from_millis(1500), events.recv()).await {
                match e {
                    bestshot_link::fleet::FleetEvent::Message(bestshot_proto::Message::State(s)) => {
                        frames_seen.push(s.frame)
                    }
                    bestshot_link::fleet::FleetEvent::Robot(bestshot_proto::robot::RobotMessage::Goal(_)) => goals += 1,
                    _ => {}
                }
            }
        });
    }
    // It decided on frames up to the last of each run: the restarted
    // driver's frames were not ignored.
    let restart = frames_seen.windows(2).position(|w| w[1] < w[0]).expect("the sequence started again") + 1;
    assert_eq!(frames_seen[..restart].iter().max(), Some(&20), "{frames_seen:?}");
    assert_eq!(frames_seen[restart..].iter().max(), Some(&20), "{frames_seen:?}");
    assert!(frames_seen.len() >= 30, "a decision on (nearly) every frame, not the first only: {frames_seen:?}");
    assert!(goals >= 1, "it sent its vehicle a goal");
    rt.block_on(link.close()).unwrap();
    // SIGTERM: the agent reports what it received and leaves.
    let pid = libc::pid_t::try_from(agent.0.id()).unwrap();
    #[allow(unsafe_code)]
    // SAFETY: kill(2) on the child we spawned and have not reaped.
    unsafe {
        libc::kill(pid, libc::SIGTERM);
    }
    assert!(agent.0.wait().unwrap().success());
    let text = std::fs::read_to_string(&log).unwrap();
    let service = format!("bestshot/{fleet}/r0/depth");
    assert!(
        text.contains(&format!(
            "agent r0: 40 frames received over iceoryx2 service {service} (0 missed, 0 rejected, 0 superseded"
        )) && text.contains("40 integrated"),
        "{text}"
    );
    std::fs::remove_dir_all(&out).ok();
}

/// An adversary on the network records 3 s of a running campus mission
/// and replays it for 6 s: stale copies on their own keys, every
/// assignment also on every other robot's key, every state also under the
/// other robots' keys. The agents, the coordinator and the simulation's
/// judge judge messages by key, epoch and sequence, not by arrival: the
/// report's history holds only what the coordinator issued, no region is
/// held twice, and the mission completes.
#[test]
fn a_replayed_recording_of_the_mission_leaves_the_reports_history_true() {
    use bestshot_link::fleet::{FleetEvent, FleetLink, Role, ZenohParams};
    use bestshot_proto::keys::{self, AgentTopic, Name};
    use bestshot_proto::Message;
    use std::time::{Duration, Instant};

    let out = out_dir("replay");
    let fleet = format!("test-replay-{}", std::process::id());
    let campus = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/fleet-campus.toml");
    let mut child = bestshot()
        .args(["sim", "--robots", "3", "--fleet", &fleet, "--scenario", campus, "--out"])
        .arg(&out)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let endpoint_file = out.join("endpoint.txt");
    let until = Instant::now() + Duration::from_secs(60);
    let endpoint = loop {
        if let Ok(s) = std::fs::read_to_string(&endpoint_file) {
            if !s.trim().is_empty() {
                break s.trim().to_string();
            }
        }
        assert!(Instant::now() < until, "no {}", endpoint_file.display());
        std::thread::sleep(Duration::from_millis(100));
    };
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let fleet_name = Name::new("fleet", &fleet).unwrap();
    let robots: Vec<Name> = (0..3).map(|k| Name::new("id", &format!("r{k}")).unwrap()).collect();
    let replayed = rt.block_on(async {
        let params = ZenohParams { connect: vec![endpoint], listen: Vec::new(), ..ZenohParams::default() };
        let (link, mut events) =
            FleetLink::open(&params, fleet_name.clone(), Name::new("id", "recorder").unwrap(), Role::Observer)
                .await
                .unwrap();
        link.subscribe(keys::all_assignments(&fleet_name)).await.unwrap();
        // Record 3 s of the mission once it is under way (an assignment heard).
        let mut recorded: Vec<(String, Vec<u8>)> = Vec::new();
        let mut started: Option<tokio::time::Instant> = None;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(120);
        while started.is_none_or(|s| s.elapsed() < Duration::from_secs(3)) {
            assert!(tokio::time::Instant::now() < deadline, "no mission to record");
            let Ok(Some(FleetEvent::Message(m))) =
                tokio::time::timeout(Duration::from_millis(200), events.recv()).await
            else {
                continue;
            };
            let key = match &m {
                Message::Assignment(a) => {
                    started.get_or_insert_with(tokio::time::Instant::now);
                    keys::assignment(&fleet_name, &a.agent)
                }
                Message::State(s) => keys::agent(&fleet_name, &s.agent, AgentTopic::State),
                Message::Map(d) => keys::agent(&fleet_name, &d.source, AgentTopic::Map),
                Message::Coverage(c) => keys::agent(&fleet_name, &c.source, AgentTopic::Coverage),
                Message::Photo(p) => keys::agent(&fleet_name, &p.source, AgentTopic::Photo),
                _ => continue,
            };
            recorded.push((key, bestshot_proto::encode(&m).unwrap()));
        }
        // Replay it for 6 s, moved copies included.
        let mut sent = 0usize;
        let replay_until = tokio::time::Instant::now() + Duration::from_secs(6);
        while tokio::time::Instant::now() < replay_until {
            for (key, bytes) in &recorded {
                let mut targets = vec![key.clone()];
                for r in &robots {
                    if key.contains("/coordinator/assignment/") {
                        targets.push(keys::assignment(&fleet_name, r));
                    } else if key.ends_with("/state") {
                        targets.push(keys::agent(&fleet_name, r, AgentTopic::State));
                    }
                }
                for t in targets {
                    if link.publish_raw(&t, bytes.clone()).await.is_ok() {
                        sent += 1;
                    }
                }
            }
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        link.close().await.unwrap();
        (recorded.len(), sent)
    });
    let status = child.wait().unwrap();
    assert!(status.success(), "the simulation failed: see {}", out.display());
    eprintln!("recorded {} messages, replayed {} copies", replayed.0, replayed.1);
    assert!(replayed.0 > 10 && replayed.1 > 100, "{replayed:?}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert!(r["coverage"].as_f64().unwrap() >= 0.95, "{r}");
    assert_no_region_held_twice(&r);
    // Only what the coordinator issued: one record per epoch it logged.
    let log = std::fs::read_to_string(out.join("logs").join("coordinator.log")).unwrap();
    let issued: std::collections::BTreeSet<u64> =
        log.lines().filter_map(|l| l.split("epoch ").nth(1)?.split(':').next()?.parse().ok()).collect();
    let recorded: Vec<u64> =
        r["assignments"].as_array().unwrap().iter().map(|a| a["epoch"].as_u64().unwrap()).collect();
    assert!(recorded.iter().all(|e| issued.contains(e)), "epochs on record {recorded:?}, issued {issued:?}");
    assert!(recorded.len() <= issued.len(), "{} assignments on record for {} issued", recorded.len(), issued.len());
    std::fs::remove_dir_all(&out).ok();
}
