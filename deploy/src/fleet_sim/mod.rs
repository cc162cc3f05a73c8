//! `bestshot sim`: a single-host multi-robot simulation with real processes.
//!
//! This process is the simulated world: it owns the ground truth, plays
//! every robot's vehicle and depth sensor, renders and judges the photos,
//! and writes the report. It opens the fleet's Zenoh network as an embedded
//! router on loopback (peers do not relay for each other, so the launcher
//! relays; nothing to install) and starts a `bestshot coordinator` process
//! and one `bestshot agent` process per robot, each connecting to it.
//!
//! The simulation runs in lockstep: each tick the world publishes every
//! active robot's frame (pose and depth frame) and waits for each agent's
//! state naming that frame, then carries out what the agents asked of
//! their robots through the robot-side contract (`bestshot_proto::robot`:
//! motion goals, camera triggers) and publishes the robots' poses, motion
//! status and photos, exactly as real robots' drivers would. The agents meanwhile
//! exchange map deltas and photos' coverage directly over Zenoh, as on a
//! real fleet. A robot that does not answer within the tick timeout is
//! dropped from the simulation (it crashed or hung); the others go on.
//!
//! The sensor frames never touch the network: the world publishes each
//! robot's frames on its iceoryx2 shared-memory service
//! (`bestshot/<fleet>/<id>/depth`, or `.../points` with `--sensor points`,
//! [`bestshot_link::shm`]), the way a sensor driver feeds an agent on a
//! real robot; the lockstep's tick rides in the frame header.
//! `--record-frames` also writes the depth frames to `DIR/frames/<id>.bsdf`
//! for `examples/replay_frames.rs`.
//!
//! Every process it starts is given the mission (`DIR/mission.toml`), never
//! the scenario: the world's truth stays here. `launcher` starts them,
//! `world` is the lockstep loop around the shared vehicle and judge of
//! `bestshot_sim::vehicle`, `faults` injects `--fault`s, `report` is
//! `report.json`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use bestshot_core::bayes::BayesMap;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::rng::Rng;
use bestshot_link::config::{AgentConfig, CoordinatorConfig};
use bestshot_link::fleet::{FleetEvent, FleetEvents, FleetLink, Role, ZenohParams};
use bestshot_link::fusion::PeerMaps;
use bestshot_link::shm::{FramePublisher, SensorConfig, ShmError};
use bestshot_link::wire::{to3, to_vector};
use bestshot_proto::keys::Name;
use bestshot_proto::robot::{
    Goal, MotionState, MotionStatus, PhotoRequest, PhotoStatus, PhotoTaken, Pose, RobotMessage, RobotTopic,
    CONTRACT_VERSION, MISSION_FRAME,
};
use bestshot_proto::sensor::{self, record, CloudPoint, Depth, DepthFrameHeader, PointCloudHeader, Points, SensorKind};
use bestshot_proto::{AgentState, Message, Mode, TickAgent, TickBarrier};
use bestshot_sim::sensor::DepthSensor;
use bestshot_sim::vehicle::{report_photo, Judge, RouteState, SimVehicle};
use bestshot_sim::World;
use serde::Serialize;
use tracing::{info, warn};

use crate::map::{render_map, Track};
use crate::viz::Canvas;

mod faults;
mod free;
mod launcher;
mod report;
mod robot;
mod world;

use faults::{shut_down, Control};
pub use faults::{Fault, FaultAction};
pub use free::judge_fleet;
use launcher::Launcher;
pub use report::{AssignmentRecord, FleetPhoto, FleetReport, RobotReport};
pub use robot::{run_robot, SimRobotConfig, SimRobotSummary};
use world::make_frame;
use world::{draw_fleet_map, pose_of, robots_index, simulate, wait_for_fleet, Heard, SensorOut, SimRobot};

/// What `bestshot sim` runs.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Number of robots (agent processes).
    pub robots: usize,
    /// Seed; robot k's agent gets `seed + k`.
    pub seed: u64,
    /// The fleet's name.
    pub fleet: Name,
    /// The `bestshot` binary to start agents and the coordinator from.
    pub exe: PathBuf,
    /// Output directory.
    pub out: PathBuf,
    /// Seconds to keep the fleet up after the mission (for dashboards).
    pub hold_s: f64,
    /// Ignore the scenario's `robot.starts`: every robot starts next to
    /// `robot.start`.
    pub shared_start: bool,
    /// Faults to inject (tests of crash and hang handling).
    pub faults: Vec<Fault>,
    /// Also write every robot's depth frames to `DIR/frames/<id>.bsdf`.
    pub record_frames: bool,
    /// What the simulated sensors publish: depth images or point clouds.
    pub sensor: SensorKind,
    /// Free-running: each robot's vehicle, sensor and camera run as a
    /// process of their own, on a clock this many times faster than real
    /// time; `None`: lockstep.
    pub free_running: Option<f64>,
    /// Serve a live dashboard of the fleet on this address.
    pub dashboard: Option<std::net::SocketAddr>,
    /// Lockstep: how long the world waits for an agent's answer before it
    /// sends the agent's frame again (an agent answers a tick it has
    /// answered again, without stepping).
    pub resend_after: Duration,
}

/// Start positions: the scenario's `robot.starts` (unless `shared`), then
/// free points 2 m apart along x (then y) from its `robot.start`.
fn starts<const D: usize>(world: &World<D>, n: usize, shared: bool) -> anyhow::Result<Vec<Vector<D>>> {
    let first = world.robot_start()?;
    let mut out = Vec::new();
    let staged = if shared { &[][..] } else { &world.scenario.truth.robot.starts[..] };
    for (k, s) in staged.iter().take(n).enumerate() {
        let key = format!("robot.starts[{k}]");
        anyhow::ensure!(s.len() == D, "{}: {key}: {} coordinates, expected {D}", world.path.display(), s.len());
        let p = Vector::<D>::from_fn(|a, _| s[a]);
        let inside = (0..D).all(|a| p[a].is_finite() && p[a] >= world.mission.lo[a] && p[a] <= world.mission.hi[a]);
        anyhow::ensure!(inside, "{}: {key}: outside the world box", world.path.display());
        anyhow::ensure!(
            world.truth.state(&p) != CellState::Occupied && !world.inside_target(&p),
            "{}: {key}: inside an obstacle or the target",
            world.path.display()
        );
        out.push(p);
    }
    let mut k = 0usize;
    while out.len() < n {
        anyhow::ensure!(k < 10_000, "no free start positions for {n} robots near {:?}", first.as_slice());
        let mut p = first;
        p[0] += 2.0 * (k % 20) as f64;
        p[1] += 2.0 * (k / 20) as f64;
        k += 1;
        let inside = (0..D).all(|a| p[a] >= world.mission.lo[a] && p[a] <= world.mission.hi[a]);
        if inside && world.truth.state(&p) != CellState::Occupied && !world.inside_target(&p) {
            out.push(p);
        }
    }
    Ok(out)
}

/// Runs the simulation and writes the outputs under `options.out`.
pub async fn run<const D: usize>(world: &World<D>, options: &SimOptions) -> anyhow::Result<FleetReport> {
    let SimOptions {
        robots: n_robots,
        seed,
        fleet,
        exe: agent_exe,
        out,
        hold_s,
        shared_start,
        faults,
        record_frames,
        sensor: sensor_kind,
        free_running,
        dashboard,
        resend_after,
    } = options;
    let (n_robots, seed, hold_s, fleet) = (*n_robots, *seed, *hold_s, fleet.clone());
    let (agent_exe, out) = (agent_exe.as_path(), out.as_path());
    anyhow::ensure!((1..=32).contains(&n_robots), "--robots: {n_robots} is not in 1..=32");
    anyhow::ensure!(
        !(*record_frames && *sensor_kind == SensorKind::Points),
        "--record-frames: records depth frames (.bsdf); it cannot be used with --sensor points"
    );
    if let Some(scale) = free_running {
        anyhow::ensure!(
            scale.is_finite() && (0.01..=1000.0).contains(scale),
            "--time-scale: {scale} is not in [0.01, 1000]"
        );
        anyhow::ensure!(!*record_frames, "--record-frames: the world records lockstep frames only");
        anyhow::ensure!(
            faults.iter().all(|f| f.action != FaultAction::Freeze),
            "--fault freeze: a free-running robot's vehicle is its own process; kill or stop its agent instead"
        );
    } else {
        anyhow::ensure!(
            faults.iter().all(|f| f.action != FaultAction::Restart || f.target == "coordinator"),
            "--fault restart: in lockstep the world is every robot, and a robot lost stays lost; restart an agent \
             with --free-running, where its vehicle lives on"
        );
    }
    let started = Instant::now();
    for dir in ["photos", "agents", "logs"] {
        let d = out.join(dir);
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let world_id = Name::new("id", "world")?;
    let router = ZenohParams { mode: "router".into(), ..ZenohParams::default() };
    let (mut link, mut events) = FleetLink::open(&router, fleet.clone(), world_id, Role::Observer).await?;
    if free_running.is_some() {
        // The robots' own processes answer the agents; the world watches
        // their poses and photos to judge.
        link.subscribe_robot(None, &RobotTopic::FROM_ROBOT).await?;
    } else {
        link.subscribe_robot(None, &RobotTopic::FROM_AGENT).await?;
    }
    link.subscribe(bestshot_proto::keys::all_assignments(&fleet)).await?;
    if free_running.is_none() {
        // The coordinator's answers to the lockstep's barriers.
        link.subscribe(bestshot_proto::keys::coordinator_tick(&fleet)).await?;
    }
    link.announce().await?;
    let endpoint = link
        .locators()
        .await
        .into_iter()
        .find(|l| l.starts_with("tcp/127.0.0.1:"))
        .ok_or_else(|| anyhow::anyhow!("the embedded router has no loopback endpoint"))?;
    info!("fleet {fleet}: world listening on {endpoint}, starting {n_robots} agent processes");
    let endpoint_file = out.join("endpoint.txt");
    std::fs::write(&endpoint_file, format!("{endpoint}\n"))
        .with_context(|| format!("cannot write {}", endpoint_file.display()))?;

    // The dashboard joins as any viewer would: a client of the router.
    let _dashboard = match dashboard {
        Some(listen) => {
            let zenoh = ZenohParams {
                mode: "client".into(),
                listen: Vec::new(),
                connect: vec![endpoint.clone()],
                ..ZenohParams::default()
            };
            let d = crate::dashboard::start(crate::dashboard::DashboardOptions {
                fleet: fleet.clone(),
                zenoh,
                listen: *listen,
            })
            .await?;
            let file = out.join("dashboard.txt");
            std::fs::write(&file, format!("{}\n", d.url()))
                .with_context(|| format!("cannot write {}", file.display()))?;
            println!("dashboard: {}", d.url());
            Some(d)
        }
        None => None,
    };

    // Every process is given the mission, never the scenario: the world's
    // truth stays in this process (invariant 2).
    let mission = out.join("mission.toml");
    std::fs::write(&mission, world.scenario.mission_toml())
        .with_context(|| format!("cannot write {}", mission.display()))?;
    let mission = std::fs::canonicalize(&mission).with_context(|| format!("cannot resolve {}", mission.display()))?;
    for dir in ["agents", "logs", "state"] {
        // A fresh log per run (the launcher appends), and no agent's
        // state from an earlier run (an agent would resume it).
        std::fs::create_dir_all(out.join(dir)).with_context(|| format!("cannot create {}", out.join(dir).display()))?;
        for f in std::fs::read_dir(out.join(dir))?.flatten() {
            let _ = std::fs::remove_file(f.path());
        }
    }
    let launcher = Launcher {
        exe: agent_exe,
        out,
        fleet: &fleet,
        endpoint: endpoint.clone(),
        mission,
        sensor: SensorConfig { kind: *sensor_kind, ..SensorConfig::for_fleet(n_robots) },
        lockstep: free_running.is_none(),
    };
    for f in faults {
        let known = f.target == "coordinator" || (0..n_robots).any(|k| f.target == format!("r{k}"));
        anyhow::ensure!(known, "--fault: {} is neither the coordinator nor one of r0..r{}", f.target, n_robots - 1);
    }
    let coordinator = launcher.spawn_coordinator()?;
    let mut robots: Vec<SimRobot<D>> = Vec::new();
    for (k, start) in starts(world, n_robots, *shared_start)?.into_iter().enumerate() {
        let id = Name::new("id", &format!("r{k}"))?;
        let sensor = match free_running {
            None => Some(SensorOut::open(*sensor_kind, &fleet, &id, &launcher.sensor)?),
            Some(_) => None,
        };
        let frame_service = sensor::service_name(&fleet, &id, *sensor_kind);
        let recorder = if *record_frames {
            let dir = out.join("frames");
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
            let file = dir.join(format!("{id}.bsdf"));
            let mut w = std::io::BufWriter::new(
                std::fs::File::create(&file).with_context(|| format!("cannot create {}", file.display()))?,
            );
            record::write_record_magic(&mut w)?;
            Some(w)
        } else {
            None
        };
        let agent_seed = seed.wrapping_add(k as u64);
        let child = launcher.spawn_agent(&id, agent_seed)?;
        let mut robot = SimRobot::new(id, start, world.mission.target.centroid(), sensor, frame_service);
        robot.agent_seed = agent_seed;
        robot.recorder = recorder;
        robot.child = Some(child);
        robots.push(robot);
    }
    let mut control = Control { launcher, coordinator, seed, faults: faults.clone(), resend_after: *resend_after };
    let result = match free_running {
        None => simulate(world, &link, &mut events, &mut robots, &mut control, out, started).await,
        Some(scale) => free::simulate(world, &link, &mut events, &mut robots, &mut control, out, started, *scale).await,
    };
    if hold_s > 0.0 && result.is_ok() {
        info!("holding the fleet {fleet} up for {hold_s} s: bestshot status --fleet {fleet} --connect {endpoint}");
        tokio::time::sleep(Duration::from_secs_f64(hold_s)).await;
    }
    for r in &mut robots {
        if let Some(rec) = r.recorder.as_mut() {
            std::io::Write::flush(rec).context("cannot write the recorded frames")?;
        }
    }
    // Agents first (their links close cleanly), then the coordinator.
    for r in &mut robots {
        if let Some(c) = r.child.as_mut() {
            shut_down(c, r.id.as_str(), Duration::from_secs(5)).await;
        }
        if let Some(c) = r.vehicle_child.as_mut() {
            shut_down(c, &format!("{}'s simulated robot", r.id), Duration::from_secs(5)).await;
        }
    }
    shut_down(&mut control.coordinator, "the coordinator", Duration::from_secs(5)).await;
    link.close().await?;
    result
}

/// The default fleet name of a simulation: unique per process, so two
/// simulations on one host never mix.
pub fn default_fleet_name() -> String {
    format!("sim-{}", std::process::id())
}

/// Where the `bestshot` binary is, to start agents from.
pub fn current_exe() -> anyhow::Result<PathBuf> {
    std::env::current_exe().context("cannot find the bestshot executable")
}
