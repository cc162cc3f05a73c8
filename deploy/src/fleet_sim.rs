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
//! active robot's frame (pose and depth frame) and waits for each robot's
//! command for that tick, then moves the vehicles. The agents meanwhile
//! exchange map deltas and photos' coverage directly over Zenoh, as on a
//! real fleet. A robot that does not answer within the tick timeout is
//! dropped from the simulation (it crashed or hung); the others go on.
//!
//! The sensor frames never touch the network: the world publishes each
//! robot's frames on its iceoryx2 shared-memory service
//! (`bestshot/<fleet>/<id>/depth`, or `.../points` with `--sensor points`,
//! [`bestshot_agent::shm`]), the way a sensor driver feeds an agent on a
//! real robot; the lockstep's tick rides in the frame header.
//! `--record-frames` also writes the depth frames to `DIR/frames/<id>.bsdf`
//! for `examples/replay_frames.rs`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use bestshot_agent::fleet::{FleetEvent, FleetLink, Role, ZenohParams};
use bestshot_agent::shm::{
    self, CloudPoint, DepthFrameHeader, FramePublisher, PointCloudHeader, SensorConfig, SensorKind, ShmError,
};
use bestshot_core::bayes::BayesMap;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::rng::Rng;
use bestshot_proto::keys::Name;
use bestshot_proto::{Message, SimAction};
use bestshot_sim::photo;
use bestshot_sim::World;
use serde::Serialize;
use tracing::{info, warn};

use crate::run::{advance, render_map, to3, to_vector, Track};
use crate::viz::Canvas;

/// How long the world waits for one robot's command before dropping it.
const TICK_TIMEOUT: Duration = Duration::from_secs(120);
/// How long the world waits before sending a frame again.
const RESEND_AFTER: Duration = Duration::from_secs(2);

/// What a [`Fault`] does to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultAction {
    /// SIGKILL: the process dies; its Zenoh link drops at once.
    Kill,
    /// SIGSTOP: the process hangs; only its lease expiry tells the fleet.
    Stop,
    /// SIGKILL, then start the process again (the coordinator only).
    Restart,
    /// The robot's vehicle stops moving (a stuck wheel); its agent lives on
    /// and only the coordinator's stall detection notices (agents only).
    Freeze,
}

/// A fault injected into the simulation: `ACTION:ID@SECONDS`, e.g.
/// `kill:r1@20`, `stop:r0@15`, `freeze:r2@10`, `restart:coordinator@30`
/// (simulated time).
#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// What to do.
    pub action: FaultAction,
    /// `coordinator` or an agent id (`r0`, `r1`, ...).
    pub target: String,
    /// When, in simulated seconds.
    pub at_s: f64,
}

impl std::str::FromStr for Fault {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let form = "expected ACTION:ID@SECONDS, e.g. kill:r1@20 (actions: kill, stop, freeze, restart)";
        let (action, rest) = s.split_once(':').ok_or_else(|| format!("{s:?}: {form}"))?;
        let (target, at) = rest.split_once('@').ok_or_else(|| format!("{s:?}: {form}"))?;
        let action = match action {
            "kill" => FaultAction::Kill,
            "stop" => FaultAction::Stop,
            "restart" => FaultAction::Restart,
            "freeze" => FaultAction::Freeze,
            other => return Err(format!("{s:?}: unknown action {other:?}; {form}")),
        };
        let at_s: f64 = at.parse().map_err(|_| format!("{s:?}: {at:?} is not a number of seconds"))?;
        if !at_s.is_finite() || at_s < 0.0 {
            return Err(format!("{s:?}: the time must be a non-negative number of seconds"));
        }
        Name::new("fault target", target).map_err(|e| format!("{s:?}: {e}"))?;
        if action == FaultAction::Restart && target != "coordinator" {
            return Err(format!("{s:?}: only the coordinator can be restarted"));
        }
        if action == FaultAction::Freeze && target == "coordinator" {
            return Err(format!("{s:?}: only a robot can be frozen"));
        }
        Ok(Fault { action, target: target.to_string(), at_s })
    }
}

/// Sends `signal` to a child process.
#[allow(unsafe_code)]
fn signal(child: &Child, signal: libc::c_int) {
    let Ok(pid) = libc::pid_t::try_from(child.id()) else { return };
    // SAFETY: kill(2) on a pid we spawned and have not yet reaped.
    unsafe {
        libc::kill(pid, signal);
    }
}

/// Asks a child to shut down (SIGTERM, and SIGCONT in case it is
/// stopped), then kills it if it has not exited within `grace`.
fn shut_down(child: &mut Child, name: &str, grace: Duration) {
    if matches!(child.try_wait(), Ok(Some(_))) {
        return;
    }
    signal(child, libc::SIGTERM);
    signal(child, libc::SIGCONT);
    let until = Instant::now() + grace;
    while Instant::now() < until {
        if matches!(child.try_wait(), Ok(Some(_))) {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    warn!("{name} did not exit within {grace:?} of SIGTERM: killed");
    let _ = child.kill();
    let _ = child.wait();
}

impl Control<'_> {
    /// Injects the faults due at simulated time `t`.
    fn inject<const D: usize>(&mut self, t: f64, robots: &mut [SimRobot<D>]) -> anyhow::Result<()> {
        let (due, later): (Vec<Fault>, Vec<Fault>) =
            std::mem::take(&mut self.faults).into_iter().partition(|f| f.at_s <= t);
        self.faults = later;
        for f in due {
            warn!("t = {t:.1} s: fault {:?} on {}", f.action, f.target);
            if f.target == "coordinator" {
                match f.action {
                    FaultAction::Kill => {
                        let _ = self.coordinator.kill();
                        let _ = self.coordinator.wait();
                    }
                    FaultAction::Stop => signal(&self.coordinator, libc::SIGSTOP),
                    FaultAction::Restart => {
                        let _ = self.coordinator.kill();
                        let _ = self.coordinator.wait();
                        self.coordinator = self.launcher.spawn("coordinator", "coordinator", self.seed)?;
                    }
                    FaultAction::Freeze => unreachable!("only robots freeze (checked when parsed)"),
                }
                continue;
            }
            let Some(r) = robots.iter_mut().find(|r| r.id.as_str() == f.target) else { continue };
            match f.action {
                FaultAction::Kill => {
                    let _ = r.child.kill();
                    let _ = r.child.wait();
                }
                FaultAction::Stop => signal(&r.child, libc::SIGSTOP),
                FaultAction::Freeze => r.frozen = true,
                FaultAction::Restart => unreachable!("only the coordinator restarts (checked when parsed)"),
            }
        }
        Ok(())
    }
}

/// One photo of the fleet report.
#[derive(Debug, Clone, Serialize)]
pub struct FleetPhoto {
    /// The robot that took it.
    pub robot: String,
    /// Its number at that robot.
    pub photo: u32,
    /// Camera position.
    pub position: Vec<f64>,
    /// Where it looked.
    pub look_at: Vec<f64>,
    /// Simulated time, s.
    pub time_s: f64,
    /// Target points it shows (ground truth).
    pub captured_points: usize,
    /// Of those, points no earlier photo (of any robot) showed.
    pub new_points: usize,
    /// Of those it shows, points another robot had already photographed.
    pub already_by_others: usize,
    /// The PNG, relative to the output directory.
    pub image: String,
}

/// Per-robot statistics.
#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    /// Robot id.
    pub id: String,
    /// Photos taken.
    pub photos: usize,
    /// Distance travelled, m.
    pub path_length_m: f64,
    /// Ticks spent inside a true obstacle or the target.
    pub collisions: usize,
    /// Why it stopped.
    pub end_reason: String,
    /// Bytes of fleet messages (state, map deltas, coverage, photo records;
    /// encoded, without Zenoh's framing) it published that reached the world.
    pub fleet_bytes: usize,
    /// `fleet_bytes` per simulated second of the mission.
    pub fleet_bytes_per_s: f64,
    /// When the world saw its liveliness token go (crash, hang, exit), s.
    pub lost_at_s: Option<f64>,
    /// Depth frames the world published on the robot's iceoryx2 service
    /// (re-sends included).
    pub frames_published: u64,
    /// That service's name.
    pub frame_service: String,
}

/// `report.json` of `bestshot sim`.
#[derive(Debug, Clone, Serialize)]
pub struct FleetReport {
    /// Scenario name.
    pub scenario: String,
    /// The fleet's name on the network.
    pub fleet: String,
    /// Fraction of target points some photo shows (ground truth).
    pub coverage: f64,
    /// Target points.
    pub target_points: usize,
    /// Every photo, in the order taken.
    pub photos: Vec<FleetPhoto>,
    /// Photos most of whose target points another robot had already photographed.
    pub duplicate_photos: usize,
    /// Per robot.
    pub robots: Vec<RobotReport>,
    /// Total distance travelled, m.
    pub path_length_m: f64,
    /// Simulated mission time, s.
    pub mission_time_s: f64,
    /// Ticks any robot spent in collision.
    pub collisions: usize,
    /// Why the simulation ended.
    pub end_reason: String,
    /// Photo records the world received over Zenoh from the agents.
    pub photo_records_received: usize,
    /// Every assignment the coordinator published, in order.
    pub assignments: Vec<AssignmentRecord>,
    /// Wall-clock time, s.
    pub wall_time_s: f64,
}

/// One assignment, as the world heard it.
#[derive(Debug, Clone, Serialize)]
pub struct AssignmentRecord {
    /// Simulated time when it arrived, s (0 before the mission starts).
    pub time_s: f64,
    /// The coordinator's epoch.
    pub epoch: u64,
    /// The agent.
    pub agent: String,
    /// The region now held (`None`: no region).
    pub region: Option<u32>,
}

impl AssignmentRecord {
    fn from(m: &Message, time_s: f64) -> Option<Self> {
        match m {
            Message::Assignment(a) => Some(AssignmentRecord {
                time_s,
                epoch: a.epoch,
                agent: a.agent.to_string(),
                region: a.region.as_ref().map(|r| r.id),
            }),
            _ => None,
        }
    }
}

struct SimRobot<const D: usize> {
    id: Name,
    pose: Vector<D>,
    heading: f64,
    travel: Option<Vector<D>>,
    look_at: Vector<D>,
    track: Track<D>,
    path_length: f64,
    collisions: usize,
    photos: usize,
    active: bool,
    end_reason: String,
    fleet_bytes: usize,
    lost_at_s: Option<f64>,
    /// Its vehicle no longer moves (`--fault freeze:...`).
    frozen: bool,
    /// Its sensor's shared-memory publisher.
    sensor: SensorOut,
    frame_seq: u64,
    recorder: Option<std::io::BufWriter<std::fs::File>>,
    child: Child,
}

/// One robot's sensor publisher in the world: depth images or point clouds.
enum SensorOut {
    Depth(FramePublisher<shm::Depth>),
    Points(FramePublisher<shm::Points>),
}

/// One tick's frame of one robot (kept to publish again).
enum WorldFrame {
    Depth(DepthFrameHeader, Vec<f32>),
    Points(PointCloudHeader, Vec<CloudPoint>),
}

impl SensorOut {
    fn open(kind: SensorKind, fleet: &Name, id: &Name, limits: &SensorConfig) -> Result<Self, ShmError> {
        let node = format!("bestshot-world-{fleet}-{id}");
        let service = kind.service_name(fleet.as_str(), id.as_str());
        Ok(match kind {
            SensorKind::Depth => SensorOut::Depth(FramePublisher::open(&node, &service, limits)?),
            SensorKind::Points => SensorOut::Points(FramePublisher::open(&node, &service, limits)?),
        })
    }

    fn publish(&mut self, frame: &WorldFrame) -> Result<(), ShmError> {
        match (self, frame) {
            (SensorOut::Depth(p), WorldFrame::Depth(h, d)) => p.publish(h, d),
            (SensorOut::Points(p), WorldFrame::Points(h, d)) => p.publish(h, d),
            (out, _) => Err(ShmError { service: out.service().to_string(), what: "wrong kind of frame".into() }),
        }
    }

    fn sent(&self) -> u64 {
        match self {
            SensorOut::Depth(p) => p.sent(),
            SensorOut::Points(p) => p.sent(),
        }
    }

    fn service(&self) -> &str {
        match self {
            SensorOut::Depth(p) => p.service(),
            SensorOut::Points(p) => p.service(),
        }
    }
}

/// Start positions: the scenario's `robot.starts` (unless `shared`), then
/// free points 2 m apart along x (then y) from its `robot.start`.
fn starts<const D: usize>(world: &World<D>, n: usize, shared: bool) -> anyhow::Result<Vec<Vector<D>>> {
    let first = world.robot_start()?;
    let mut out = Vec::new();
    let staged = if shared { &[][..] } else { &world.scenario.robot.starts[..] };
    for (k, s) in staged.iter().take(n).enumerate() {
        let key = format!("robot.starts[{k}]");
        anyhow::ensure!(s.len() == D, "{}: {key}: {} coordinates, expected {D}", world.path.display(), s.len());
        let p = Vector::<D>::from_fn(|a, _| s[a]);
        let inside = (0..D).all(|a| p[a].is_finite() && p[a] >= world.lo[a] && p[a] <= world.hi[a]);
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
        let inside = (0..D).all(|a| p[a] >= world.lo[a] && p[a] <= world.hi[a]);
        if inside && world.truth.state(&p) != CellState::Occupied && !world.inside_target(&p) {
            out.push(p);
        }
    }
    Ok(out)
}

/// What `bestshot sim` runs.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// The scenario file the agents load.
    pub scenario_file: PathBuf,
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
}

/// Starts the fleet's processes.
struct Launcher<'a> {
    exe: &'a Path,
    out: &'a Path,
    fleet: &'a Name,
    endpoint: String,
    scenario: PathBuf,
    sensor: SensorConfig,
}

impl Launcher<'_> {
    /// Writes `DIR/agents/<id>.toml` and starts `bestshot <command>` with
    /// it, its log in `DIR/logs/<id>.log` (appended to: a restarted process
    /// continues it).
    fn spawn(&self, command: &str, id: &str, seed: u64) -> anyhow::Result<Child> {
        let config = self.out.join("agents").join(format!("{id}.toml"));
        let text = format!(
            "fleet = \"{}\"\nid = \"{id}\"\nscenario = {:?}\nseed = {seed}\n\n[zenoh]\nmode = \"client\"\nconnect = [\"{}\"]\n\n[sensor]\nkind = \"{}\"\nmax_publishers = {}\nmax_subscribers = {}\nmax_nodes = {}\nbuffer = {}\nmax_rays = {}\n",
            self.fleet,
            self.scenario.display().to_string(),
            self.endpoint,
            self.sensor.kind,
            self.sensor.max_publishers,
            self.sensor.max_subscribers,
            self.sensor.max_nodes,
            self.sensor.buffer,
            self.sensor.max_rays,
        );
        std::fs::write(&config, text).with_context(|| format!("cannot write {}", config.display()))?;
        let log_file = self.out.join("logs").join(format!("{id}.log"));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_file)
            .with_context(|| format!("cannot open {}", log_file.display()))?;
        Command::new(self.exe)
            .arg(command)
            .arg("--config")
            .arg(&config)
            .env_remove("RUST_BACKTRACE")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .with_context(|| format!("cannot start {}", self.exe.display()))
    }
}

/// The coordinator's process and the faults still to inject.
struct Control<'a> {
    launcher: Launcher<'a>,
    coordinator: Child,
    seed: u64,
    faults: Vec<Fault>,
}

/// Runs the simulation and writes the outputs under `options.out`.
pub async fn run<const D: usize>(world: &World<D>, options: &SimOptions) -> anyhow::Result<FleetReport> {
    let SimOptions {
        scenario_file,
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
    } = options;
    let (n_robots, seed, hold_s, fleet) = (*n_robots, *seed, *hold_s, fleet.clone());
    let (scenario_file, agent_exe, out) = (scenario_file.as_path(), agent_exe.as_path(), out.as_path());
    anyhow::ensure!((1..=32).contains(&n_robots), "--robots: {n_robots} is not in 1..=32");
    anyhow::ensure!(
        !(*record_frames && *sensor_kind == SensorKind::Points),
        "--record-frames: records depth frames (.bsdf); it cannot be used with --sensor points"
    );
    let started = Instant::now();
    for dir in ["photos", "agents", "logs"] {
        let d = out.join(dir);
        std::fs::create_dir_all(&d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let world_id = Name::new("id", "world")?;
    let router = ZenohParams { mode: "router".into(), ..ZenohParams::default() };
    let (mut link, mut events) = FleetLink::open(&router, fleet.clone(), world_id, Role::Coordinator).await?;
    link.subscribe(bestshot_proto::keys::all_sim_commands(&fleet)).await?;
    link.subscribe(bestshot_proto::keys::all_assignments(&fleet)).await?;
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

    let scenario =
        std::fs::canonicalize(scenario_file).with_context(|| format!("cannot resolve {}", scenario_file.display()))?;
    for dir in ["agents", "logs"] {
        // A fresh log per run (the launcher appends).
        for f in std::fs::read_dir(out.join(dir))?.flatten() {
            let _ = std::fs::remove_file(f.path());
        }
    }
    let launcher = Launcher {
        exe: agent_exe,
        out,
        fleet: &fleet,
        endpoint: endpoint.clone(),
        scenario,
        sensor: SensorConfig { kind: *sensor_kind, ..SensorConfig::for_fleet(n_robots) },
    };
    for f in faults {
        let known = f.target == "coordinator" || (0..n_robots).any(|k| f.target == format!("r{k}"));
        anyhow::ensure!(known, "--fault: {} is neither the coordinator nor one of r0..r{}", f.target, n_robots - 1);
    }
    let coordinator = launcher.spawn("coordinator", "coordinator", seed)?;
    let mut robots: Vec<SimRobot<D>> = Vec::new();
    for (k, start) in starts(world, n_robots, *shared_start)?.into_iter().enumerate() {
        let id = Name::new("id", &format!("r{k}"))?;
        let sensor = SensorOut::open(*sensor_kind, &fleet, &id, &launcher.sensor)?;
        let recorder = if *record_frames {
            let dir = out.join("frames");
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
            let file = dir.join(format!("{id}.bsdf"));
            let mut w = std::io::BufWriter::new(
                std::fs::File::create(&file).with_context(|| format!("cannot create {}", file.display()))?,
            );
            shm::write_record_magic(&mut w)?;
            Some(w)
        } else {
            None
        };
        let child = launcher.spawn("agent", id.as_str(), seed.wrapping_add(k as u64))?;
        let look_at = world.target.centroid();
        robots.push(SimRobot {
            id,
            pose: start,
            heading: 0.0,
            travel: None,
            look_at,
            track: Track { trajectory: vec![start], viewpoints: Vec::new() },
            path_length: 0.0,
            collisions: 0,
            photos: 0,
            active: true,
            end_reason: String::new(),
            fleet_bytes: 0,
            lost_at_s: None,
            frozen: false,
            sensor,
            frame_seq: 0,
            recorder,
            child,
        });
    }
    let mut control = Control { launcher, coordinator, seed, faults: faults.clone() };
    let result = simulate(world, &link, &mut events, &mut robots, &mut control, out, started).await;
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
        shut_down(&mut r.child, r.id.as_str(), Duration::from_secs(5));
    }
    shut_down(&mut control.coordinator, "the coordinator", Duration::from_secs(5));
    link.close().await?;
    result
}

async fn simulate<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    events: &mut bestshot_agent::fleet::FleetEvents,
    robots: &mut [SimRobot<D>],
    control: &mut Control<'_>,
    out: &Path,
    started: Instant,
) -> anyhow::Result<FleetReport> {
    let seed = control.seed;
    let mut assignments = Vec::new();
    // Wait until every agent is up.
    let mut alive: std::collections::BTreeSet<Name> = Default::default();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    let coordinator = Name::new("id", "coordinator")?;
    while robots.iter().any(|r| !alive.contains(&r.id)) || !alive.contains(&coordinator) {
        match tokio::time::timeout_at(deadline, events.recv()).await {
            Ok(Some(FleetEvent::Alive(who))) => {
                alive.insert(who);
            }
            Ok(Some(FleetEvent::Message(m))) => assignments.extend(AssignmentRecord::from(&m, 0.0)),
            Ok(Some(_)) => {}
            Ok(None) => anyhow::bail!("the world's link closed"),
            Err(_) => {
                for r in robots.iter_mut() {
                    if let Ok(Some(status)) = r.child.try_wait() {
                        anyhow::bail!("agent {} exited with {status}; see {}/logs/{}.log", r.id, out.display(), r.id);
                    }
                }
                anyhow::bail!("agents did not come up within 60 s");
            }
        }
    }
    info!("all {} agents and the coordinator are up", robots.len());
    let spec = &world.scenario.robot;
    let sensor = world.depth_sensor()?;
    let mut rng = Rng::new(seed ^ 0x5eed);
    let mut covered_by: Vec<Option<usize>> = vec![None; world.target.len()];
    let mut photos: Vec<FleetPhoto> = Vec::new();
    let mut photo_records = 0usize;
    let mut fused_maps = bestshot_agent::fusion::PeerMaps::default();
    let (mut t, mut tick, mut last_progress) = (0.0, 0u64, 0.0);
    let end_reason = loop {
        let coverage = covered_by.iter().filter(|c| c.is_some()).count() as f64 / covered_by.len() as f64;
        if coverage >= spec.coverage_goal {
            break format!("target covered ({:.1} %)", 100.0 * coverage);
        }
        if t >= spec.max_time {
            break format!("time limit of {} s reached", spec.max_time);
        }
        if robots.iter().all(|r| !r.active) {
            break "every robot is done".to_string();
        }
        control.inject(t, robots)?;
        if t - last_progress >= 30.0 {
            last_progress = t;
            info!(
                "t = {t:.0} s: {} photos, coverage {:.1} %, {} robots active",
                photos.len(),
                100.0 * coverage,
                robots.iter().filter(|r| r.active).count()
            );
        }
        let mut frames = Vec::new();
        for r in robots.iter_mut().filter(|r| r.active) {
            let forward = r.travel.unwrap_or(r.look_at - r.pose);
            r.frame_seq += 1;
            let flags = if r.travel.is_some() { shm::FLAG_MOVING } else { 0 };
            let frame = match r.sensor {
                SensorOut::Depth(_) => {
                    let [width, height] = sensor.rays();
                    let depths = sensor.depths(world, &r.pose, &forward, &mut rng);
                    let header = DepthFrameHeader {
                        magic: shm::MAGIC,
                        layout_version: shm::LAYOUT_VERSION,
                        width: width as u32,
                        height: height as u32,
                        dimension: D as u32,
                        flags,
                        sequence: r.frame_seq,
                        timestamp_ns: (t * 1e9) as u64,
                        tick,
                        position: to3(&r.pose),
                        forward: to3(&forward),
                        heading: r.heading,
                        fov: sensor.fov(),
                        max_range: sensor.range(),
                    };
                    if let Some(rec) = r.recorder.as_mut() {
                        shm::write_record(rec, &header, &depths).context("cannot record a frame")?;
                    }
                    WorldFrame::Depth(header, depths)
                }
                SensorOut::Points(_) => {
                    // A point per ray: its end, relative to the sensor; a
                    // ray with no return within range ends at maximum range.
                    let points: Vec<CloudPoint> = sensor
                        .frame(world, &r.pose, &forward, &mut rng)
                        .iter()
                        .map(|b| {
                            let [x, y, z] = to3(&(b.end - r.pose));
                            let flags = if b.hit { shm::POINT_HIT } else { 0 };
                            CloudPoint { x: x as f32, y: y as f32, z: z as f32, flags }
                        })
                        .collect();
                    let header = PointCloudHeader {
                        magic: shm::CLOUD_MAGIC,
                        layout_version: shm::LAYOUT_VERSION,
                        dimension: D as u32,
                        flags,
                        points: points.len() as u32,
                        reserved: 0,
                        sequence: r.frame_seq,
                        timestamp_ns: (t * 1e9) as u64,
                        tick,
                        origin: to3(&r.pose),
                        heading: r.heading,
                        max_range: sensor.range(),
                    };
                    WorldFrame::Points(header, points)
                }
            };
            r.sensor.publish(&frame)?;
            frames.push((r.id.clone(), frame));
        }
        // Collect this tick's commands.
        let mut commands = BTreeMap::new();
        let waiting = |commands: &BTreeMap<Name, bestshot_proto::SimCommand>, robots: &[SimRobot<D>]| {
            robots.iter().filter(|r| r.active && !commands.contains_key(&r.id)).count()
        };
        let deadline = tokio::time::Instant::now() + TICK_TIMEOUT;
        let mut resend_at = tokio::time::Instant::now() + RESEND_AFTER;
        while waiting(&commands, robots) > 0 {
            if tokio::time::Instant::now() >= resend_at {
                // A frame can be lost to a subscription still propagating:
                // ask again (agents answer a repeated tick without stepping).
                for (id, frame) in &frames {
                    if !commands.contains_key(id) {
                        if let Some(r) = robots.iter_mut().find(|r| r.id == *id) {
                            r.sensor.publish(frame)?;
                        }
                    }
                }
                resend_at = tokio::time::Instant::now() + RESEND_AFTER;
            }
            let event = tokio::time::timeout_at(deadline.min(resend_at), events.recv()).await;
            if let Ok(Some(FleetEvent::Message(m))) = &event {
                account(robots, m);
                assignments.extend(AssignmentRecord::from(m, t));
            }
            match event {
                Ok(Some(FleetEvent::Message(Message::SimCommand(c)))) if c.tick == tick => {
                    commands.insert(c.robot.clone(), c);
                }
                Ok(Some(FleetEvent::Message(Message::Photo(_)))) => photo_records += 1,
                Ok(Some(FleetEvent::Message(Message::Map(d)))) => {
                    fused_maps.apply(&d);
                }
                Ok(Some(FleetEvent::Lost(who))) => {
                    if let Some(r) = robots.iter_mut().find(|r| r.id == who && r.active) {
                        warn!("agent {who} was lost at t = {t:.1} s");
                        r.active = false;
                        r.end_reason = "lost (its process ended or hung)".into();
                        r.lost_at_s = Some(t);
                    }
                }
                Ok(Some(_)) => {}
                Ok(None) => anyhow::bail!("the world's link closed"),
                Err(_) if tokio::time::Instant::now() < deadline => {}
                Err(_) => {
                    for r in robots.iter_mut().filter(|r| r.active && !commands.contains_key(&r.id)) {
                        warn!("agent {} did not answer tick {tick} within {TICK_TIMEOUT:?}; dropped", r.id);
                        r.active = false;
                        r.end_reason = "no answer".into();
                    }
                }
            }
        }
        for r in robots.iter_mut().filter(|r| r.active) {
            let Some(c) = commands.remove(&r.id) else { continue };
            r.look_at = to_vector::<D>(&c.look_at);
            match c.action {
                SimAction::Move { .. } if r.frozen => r.travel = None,
                SimAction::Move { path } => {
                    let path: Vec<Vector<D>> = path.iter().map(|p| to_vector::<D>(p)).collect();
                    let start = r.pose;
                    r.path_length += advance(&mut r.pose, &mut r.heading, &path, spec.speed * spec.tick);
                    r.travel = ((r.pose - start).norm() > 1e-6).then(|| r.pose - start);
                    r.track.trajectory.push(r.pose);
                    if world.truth.state(&r.pose) == CellState::Occupied || world.inside_target(&r.pose) {
                        r.collisions += 1;
                        warn!("{} collided at {:?}, t = {t:.1} s", r.id, r.pose.as_slice());
                    }
                }
                SimAction::Turn => r.travel = None,
                SimAction::Capture { photo: n } => {
                    r.travel = None;
                    let robot_index = robots_index(&r.id);
                    let captured = world.captured_points(&r.pose, &r.look_at);
                    let new_points = captured.iter().filter(|&&j| covered_by[j].is_none()).count();
                    let already_by_others =
                        captured.iter().filter(|&&j| covered_by[j].is_some_and(|o| o != robot_index)).count();
                    for &j in &captured {
                        covered_by[j].get_or_insert(robot_index);
                    }
                    let image = format!("photos/{}_{n:03}.png", r.id);
                    let (w, h) = if D == 2 { (480, 270) } else { (480, 360) };
                    let p = photo::render(world, &r.pose, &r.look_at, &world.scenario.camera.fov_deg, w, h);
                    Canvas::from_rgb(p.width, p.height, p.rgb)?.save_png(&out.join(&image))?;
                    info!(
                        "{} photo {n} at {:?}: shows {} target points, {new_points} new",
                        r.id,
                        r.pose.iter().map(|v| (v * 10.0).round() / 10.0).collect::<Vec<_>>(),
                        captured.len()
                    );
                    photos.push(FleetPhoto {
                        robot: r.id.to_string(),
                        photo: n,
                        position: r.pose.iter().copied().collect(),
                        look_at: r.look_at.iter().copied().collect(),
                        time_s: t,
                        captured_points: captured.len(),
                        new_points,
                        already_by_others,
                        image,
                    });
                    r.track.viewpoints.push((r.pose, r.look_at));
                    r.photos += 1;
                }
                SimAction::Done { reason } => {
                    info!("{} is done: {reason}", r.id);
                    r.active = false;
                    r.end_reason = reason;
                }
            }
        }
        t += spec.tick;
        tick += 1;
    };
    // Photo records still in flight.
    while let Ok(Some(e)) = tokio::time::timeout(Duration::from_millis(300), events.recv()).await {
        if let FleetEvent::Message(m) = &e {
            account(robots, m);
        }
        match e {
            FleetEvent::Message(Message::Photo(_)) => photo_records += 1,
            FleetEvent::Message(Message::Map(d)) => {
                fused_maps.apply(&d);
            }
            _ => {}
        }
    }
    let coverage = covered_by.iter().filter(|c| c.is_some()).count() as f64 / covered_by.len() as f64;
    info!("simulation ended: {end_reason}; {} photos, coverage {:.1} %", photos.len(), 100.0 * coverage);
    // The fleet's map, as its members published it.
    let mut map = BayesMap::<D>::new(world.scenario.world.map_resolution, Default::default())?;
    let params = map.params();
    for k3 in fused_maps.cells() {
        let key: [i32; D] = std::array::from_fn(|a| k3[a]);
        map.set_log_odds(&key, fused_maps.fused(&k3, params.min, params.max))?;
    }
    let tracks: Vec<Track<D>> = robots.iter().map(|r| r.track.clone()).collect();
    let covered: Vec<bool> = covered_by.iter().map(|c| c.is_some()).collect();
    render_map(world, &map, &tracks, &covered, &out.join("map.png"))?;
    let duplicate_photos = photos.iter().filter(|p| 2 * p.already_by_others > p.captured_points).count();
    for r in robots.iter_mut() {
        if r.end_reason.is_empty() {
            r.end_reason = "still working when the simulation ended".into();
        }
    }
    Ok(FleetReport {
        scenario: world.scenario.name.clone(),
        fleet: link.fleet().to_string(),
        coverage,
        target_points: world.target.len(),
        duplicate_photos,
        robots: robots
            .iter()
            .map(|r| RobotReport {
                id: r.id.to_string(),
                photos: r.photos,
                path_length_m: r.path_length,
                collisions: r.collisions,
                end_reason: r.end_reason.clone(),
                fleet_bytes: r.fleet_bytes,
                fleet_bytes_per_s: r.fleet_bytes as f64 / t.max(1e-9),
                lost_at_s: r.lost_at_s,
                frames_published: r.sensor.sent(),
                frame_service: r.sensor.service().to_string(),
            })
            .collect(),
        path_length_m: robots.iter().map(|r| r.path_length).sum(),
        mission_time_s: t,
        collisions: robots.iter().map(|r| r.collisions).sum(),
        end_reason,
        photo_records_received: photo_records,
        assignments,
        wall_time_s: started.elapsed().as_secs_f64(),
        photos,
    })
}

/// Counts a fleet message's encoded bytes against the robot that sent it.
fn account<const D: usize>(robots: &mut [SimRobot<D>], m: &Message) {
    let Some(source) = bestshot_agent::fleet::source_of(m) else { return };
    if let (Some(r), Ok(bytes)) = (robots.iter_mut().find(|r| r.id == *source), bestshot_proto::encode(m)) {
        r.fleet_bytes += bytes.len();
    }
}

/// A robot's index from its id `r<k>`.
fn robots_index(id: &Name) -> usize {
    id.as_str().trim_start_matches('r').parse().unwrap_or(usize::MAX)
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
