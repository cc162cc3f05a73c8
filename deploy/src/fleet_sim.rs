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
//! [`bestshot_link::shm`]), the way a sensor driver feeds an agent on a
//! real robot; the lockstep's tick rides in the frame header.
//! `--record-frames` also writes the depth frames to `DIR/frames/<id>.bsdf`
//! for `examples/replay_frames.rs`.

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
use bestshot_proto::sensor::{self, record, CloudPoint, Depth, DepthFrameHeader, PointCloudHeader, Points, SensorKind};
use bestshot_proto::{Message, SimAction, SimCommand};
use bestshot_sim::sensor::DepthSensor;
use bestshot_sim::vehicle::{report_photo, Judge, SimVehicle};
use bestshot_sim::World;
use serde::Serialize;
use tracing::{info, warn};

use crate::run::{render_map, Track};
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
async fn shut_down(child: &mut Child, name: &str, grace: Duration) {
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
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    warn!("{name} did not exit within {grace:?} of SIGTERM: killed");
    let _ = child.kill();
    let _ = child.wait();
}

impl Control<'_> {
    /// Injects the faults due at simulated time `t`.
    async fn inject<const D: usize>(&mut self, t: f64, robots: &mut [SimRobot<D>]) -> anyhow::Result<()> {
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
                        self.coordinator = self.launcher.spawn_coordinator()?;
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
    vehicle: SimVehicle<D>,
    look_at: Vector<D>,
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

impl<const D: usize> SimRobot<D> {
    /// Its row of the report, after `t` simulated seconds.
    fn report(&self, t: f64) -> RobotReport {
        RobotReport {
            id: self.id.to_string(),
            photos: self.photos,
            path_length_m: self.vehicle.path_length,
            collisions: self.vehicle.collisions,
            end_reason: self.end_reason.clone(),
            fleet_bytes: self.fleet_bytes,
            fleet_bytes_per_s: self.fleet_bytes as f64 / t.max(1e-9),
            lost_at_s: self.lost_at_s,
            frames_published: self.sensor.sent(),
            frame_service: self.sensor.service().to_string(),
        }
    }
}

/// One robot's sensor publisher in the world: depth images or point clouds.
enum SensorOut {
    Depth(FramePublisher<Depth>),
    Points(FramePublisher<Points>),
}

/// One tick's frame of one robot (kept to publish again).
enum WorldFrame {
    Depth(DepthFrameHeader, Vec<f32>),
    Points(PointCloudHeader, Vec<CloudPoint>),
}

impl SensorOut {
    fn open(kind: SensorKind, fleet: &Name, id: &Name, limits: &SensorConfig) -> Result<Self, ShmError> {
        let node = sensor::world_node_name(fleet, id);
        let service = sensor::service_name(fleet, id, kind);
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
}

/// Starts the fleet's processes.
struct Launcher<'a> {
    exe: &'a Path,
    out: &'a Path,
    fleet: &'a Name,
    endpoint: String,
    /// The mission file every process is given (`DIR/mission.toml`).
    mission: PathBuf,
    sensor: SensorConfig,
}

impl Launcher<'_> {
    /// How every process joins: a client of the world's embedded router.
    fn zenoh(&self) -> ZenohParams {
        ZenohParams { mode: "client".into(), connect: vec![self.endpoint.clone()], ..ZenohParams::default() }
    }

    /// Writes `DIR/agents/<id>.toml` and starts `bestshot agent` with it.
    fn spawn_agent(&self, id: &Name, seed: u64) -> anyhow::Result<Child> {
        let config = AgentConfig {
            fleet: self.fleet.clone(),
            id: id.clone(),
            mission: self.mission.clone(),
            seed,
            zenoh: self.zenoh(),
            sensor: self.sensor,
        };
        self.spawn("agent", id.as_str(), &toml::to_string(&config)?)
    }

    /// Writes `DIR/agents/coordinator.toml` and starts `bestshot coordinator`.
    fn spawn_coordinator(&self) -> anyhow::Result<Child> {
        let config =
            CoordinatorConfig { fleet: self.fleet.clone(), mission: self.mission.clone(), zenoh: self.zenoh() };
        self.spawn("coordinator", "coordinator", &toml::to_string(&config)?)
    }

    /// Writes `config` to `DIR/agents/<id>.toml` and starts `bestshot
    /// <command>` with it, its log in `DIR/logs/<id>.log` (appended to: a
    /// restarted process continues it).
    fn spawn(&self, command: &str, id: &str, config: &str) -> anyhow::Result<Child> {
        let file = self.out.join("agents").join(format!("{id}.toml"));
        std::fs::write(&file, config).with_context(|| format!("cannot write {}", file.display()))?;
        let log_file = self.out.join("logs").join(format!("{id}.log"));
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&log_file)
            .with_context(|| format!("cannot open {}", log_file.display()))?;
        Command::new(self.exe)
            .arg(command)
            .arg("--config")
            .arg(&file)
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
    let (agent_exe, out) = (agent_exe.as_path(), out.as_path());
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
    let (mut link, mut events) = FleetLink::open(&router, fleet.clone(), world_id, Role::Observer).await?;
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

    // Every process is given the mission, never the scenario: the world's
    // truth stays in this process (invariant 2).
    let mission = out.join("mission.toml");
    std::fs::write(&mission, world.scenario.mission_toml())
        .with_context(|| format!("cannot write {}", mission.display()))?;
    let mission = std::fs::canonicalize(&mission).with_context(|| format!("cannot resolve {}", mission.display()))?;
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
        mission,
        sensor: SensorConfig { kind: *sensor_kind, ..SensorConfig::for_fleet(n_robots) },
    };
    for f in faults {
        let known = f.target == "coordinator" || (0..n_robots).any(|k| f.target == format!("r{k}"));
        anyhow::ensure!(known, "--fault: {} is neither the coordinator nor one of r0..r{}", f.target, n_robots - 1);
    }
    let coordinator = launcher.spawn_coordinator()?;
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
            record::write_record_magic(&mut w)?;
            Some(w)
        } else {
            None
        };
        let child = launcher.spawn_agent(&id, seed.wrapping_add(k as u64))?;
        let look_at = world.mission.target.centroid();
        robots.push(SimRobot {
            id,
            vehicle: SimVehicle::new(start),
            look_at,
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
        shut_down(&mut r.child, r.id.as_str(), Duration::from_secs(5)).await;
    }
    shut_down(&mut control.coordinator, "the coordinator", Duration::from_secs(5)).await;
    link.close().await?;
    result
}

/// What the world hears during the mission (beside the commands).
struct Heard {
    assignments: Vec<AssignmentRecord>,
    photo_records: usize,
    fused_maps: PeerMaps,
}

impl Heard {
    /// Accounts and records one fleet message heard at time `t`.
    fn absorb<const D: usize>(&mut self, robots: &mut [SimRobot<D>], m: &Message, t: f64) {
        account(robots, m);
        self.assignments.extend(AssignmentRecord::from(m, t));
        match m {
            Message::Photo(_) => self.photo_records += 1,
            Message::Map(d) => {
                self.fused_maps.apply(d);
            }
            _ => {}
        }
    }
}

/// Waits until every agent and the coordinator are up.
async fn wait_for_fleet<const D: usize>(
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    heard: &mut Heard,
    out: &Path,
) -> anyhow::Result<()> {
    let mut alive: std::collections::BTreeSet<Name> = Default::default();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
    let coordinator = Name::new("id", "coordinator")?;
    while robots.iter().any(|r| !alive.contains(&r.id)) || !alive.contains(&coordinator) {
        match tokio::time::timeout_at(deadline, events.recv()).await {
            Ok(Some(FleetEvent::Alive(who))) => {
                alive.insert(who);
            }
            Ok(Some(FleetEvent::Message(m))) => heard.assignments.extend(AssignmentRecord::from(&m, 0.0)),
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
    Ok(())
}

/// Casts every active robot's sensor frame for `tick` (ray casting: a
/// blocking section, off the async executor's hands) and publishes it.
fn publish_frames<const D: usize>(
    world: &World<D>,
    sensor: &DepthSensor<D>,
    rng: &mut Rng,
    robots: &mut [SimRobot<D>],
    t: f64,
    tick: u64,
) -> anyhow::Result<Vec<(Name, WorldFrame)>> {
    tokio::task::block_in_place(|| {
        let mut frames = Vec::new();
        for r in robots.iter_mut().filter(|r| r.active) {
            let frame = sensor_frame(world, sensor, rng, r, t, tick)?;
            r.sensor.publish(&frame)?;
            frames.push((r.id.clone(), frame));
        }
        Ok(frames)
    })
}

/// One robot's frame for this tick: a depth image or a point cloud.
fn sensor_frame<const D: usize>(
    world: &World<D>,
    sensor: &DepthSensor<D>,
    rng: &mut Rng,
    r: &mut SimRobot<D>,
    t: f64,
    tick: u64,
) -> anyhow::Result<WorldFrame> {
    let v = &r.vehicle;
    let forward = v.sensor_forward(&r.look_at);
    r.frame_seq += 1;
    let flags = if v.travel.is_some() { sensor::FLAG_MOVING } else { 0 };
    Ok(match r.sensor {
        SensorOut::Depth(_) => {
            let [width, height] = sensor.rays();
            let depths = sensor.depths(world, &v.pose, &forward, rng);
            let header = DepthFrameHeader {
                magic: sensor::MAGIC,
                layout_version: sensor::LAYOUT_VERSION,
                width: width as u32,
                height: height as u32,
                dimension: D as u32,
                flags,
                sequence: r.frame_seq,
                timestamp_ns: (t * 1e9) as u64,
                tick,
                position: to3(&v.pose),
                forward: to3(&forward),
                heading: v.heading,
                fov: sensor.fov(),
                max_range: sensor.range(),
            };
            if let Some(rec) = r.recorder.as_mut() {
                record::write_record(rec, &header, &depths).context("cannot record a frame")?;
            }
            WorldFrame::Depth(header, depths)
        }
        SensorOut::Points(_) => {
            // A point per ray: its end, relative to the sensor; a ray with
            // no return within range ends at maximum range.
            let points: Vec<CloudPoint> = sensor
                .frame(world, &v.pose, &forward, rng)
                .iter()
                .map(|b| {
                    let [x, y, z] = to3(&(b.end - v.pose));
                    let flags = if b.hit { sensor::POINT_HIT } else { 0 };
                    CloudPoint { x: x as f32, y: y as f32, z: z as f32, flags }
                })
                .collect();
            let header = PointCloudHeader {
                magic: sensor::CLOUD_MAGIC,
                layout_version: sensor::LAYOUT_VERSION,
                dimension: D as u32,
                flags,
                points: points.len() as u32,
                reserved: 0,
                sequence: r.frame_seq,
                timestamp_ns: (t * 1e9) as u64,
                tick,
                origin: to3(&v.pose),
                heading: v.heading,
                max_range: sensor.range(),
            };
            WorldFrame::Points(header, points)
        }
    })
}

/// Collects every active robot's command for `tick`, re-sending frames
/// that got no answer; a robot lost or silent past [`TICK_TIMEOUT`] is
/// dropped from the simulation.
async fn collect_commands<const D: usize>(
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    frames: &[(Name, WorldFrame)],
    heard: &mut Heard,
    t: f64,
    tick: u64,
) -> anyhow::Result<BTreeMap<Name, SimCommand>> {
    let mut commands = BTreeMap::new();
    let waiting = |commands: &BTreeMap<Name, SimCommand>, robots: &[SimRobot<D>]| {
        robots.iter().filter(|r| r.active && !commands.contains_key(&r.id)).count()
    };
    let deadline = tokio::time::Instant::now() + TICK_TIMEOUT;
    let mut resend_at = tokio::time::Instant::now() + RESEND_AFTER;
    while waiting(&commands, robots) > 0 {
        if tokio::time::Instant::now() >= resend_at {
            // A frame can be lost to a subscription still propagating: ask
            // again (agents answer a repeated tick without stepping).
            for (id, frame) in frames {
                if !commands.contains_key(id) {
                    if let Some(r) = robots.iter_mut().find(|r| r.id == *id) {
                        r.sensor.publish(frame)?;
                    }
                }
            }
            resend_at = tokio::time::Instant::now() + RESEND_AFTER;
        }
        match tokio::time::timeout_at(deadline.min(resend_at), events.recv()).await {
            Ok(Some(FleetEvent::Message(m))) => {
                heard.absorb(robots, &m, t);
                if let Message::SimCommand(c) = m {
                    if c.tick == tick {
                        commands.insert(c.robot.clone(), c);
                    }
                }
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
    Ok(commands)
}

/// Carries out one robot's command: moves its vehicle, or judges and
/// renders its photo (a blocking section, off the async executor's hands).
fn apply_command<const D: usize>(
    world: &World<D>,
    judge: &mut Judge,
    r: &mut SimRobot<D>,
    c: SimCommand,
    t: f64,
    out: &Path,
) -> anyhow::Result<Option<FleetPhoto>> {
    let spec = &world.scenario.truth.robot;
    r.look_at = to_vector::<D>(&c.look_at);
    match c.action {
        SimAction::Move { .. } if r.frozen => r.vehicle.stop(),
        SimAction::Move { path } => {
            let path: Vec<Vector<D>> = path.iter().map(|p| to_vector::<D>(p)).collect();
            if r.vehicle.drive(world, &path, spec.speed * spec.tick) {
                warn!("{} collided at {:?}, t = {t:.1} s", r.id, r.vehicle.pose.as_slice());
            }
        }
        SimAction::Turn => r.vehicle.stop(),
        SimAction::Capture { photo: n } => {
            let shot = judge.photograph(world, robots_index(&r.id), &mut r.vehicle, &r.look_at);
            let pose = r.vehicle.pose;
            let image = format!("photos/{}_{n:03}.png", r.id);
            tokio::task::block_in_place(|| -> anyhow::Result<()> {
                let p = report_photo(world, &pose, &r.look_at);
                Canvas::from_rgb(p.width, p.height, p.rgb)?.save_png(&out.join(&image))
            })?;
            info!(
                "{} photo {n} at {:?}: shows {} target points, {} new",
                r.id,
                pose.iter().map(|v| (v * 10.0).round() / 10.0).collect::<Vec<_>>(),
                shot.captured.len(),
                shot.new_points
            );
            r.photos += 1;
            return Ok(Some(FleetPhoto {
                robot: r.id.to_string(),
                photo: n,
                position: pose.iter().copied().collect(),
                look_at: r.look_at.iter().copied().collect(),
                time_s: t,
                captured_points: shot.captured.len(),
                new_points: shot.new_points,
                already_by_others: shot.already_by_others,
                image,
            }));
        }
        SimAction::Done { reason } => {
            info!("{} is done: {reason}", r.id);
            r.active = false;
            r.end_reason = reason;
        }
    }
    Ok(None)
}

async fn simulate<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    control: &mut Control<'_>,
    out: &Path,
    started: Instant,
) -> anyhow::Result<FleetReport> {
    let mut heard = Heard { assignments: Vec::new(), photo_records: 0, fused_maps: PeerMaps::default() };
    wait_for_fleet(events, robots, &mut heard, out).await?;
    let spec = &world.scenario.truth.robot;
    let sensor = world.depth_sensor()?;
    let mut rng = Rng::new(control.seed ^ 0x5eed);
    let mut judge = Judge::new(world.mission.target.len());
    let mut photos: Vec<FleetPhoto> = Vec::new();
    let (mut t, mut tick, mut last_progress) = (0.0, 0u64, 0.0);
    let end_reason = loop {
        let coverage = judge.coverage();
        if coverage >= spec.coverage_goal {
            break format!("target covered ({:.1} %)", 100.0 * coverage);
        }
        if t >= spec.max_time {
            break format!("time limit of {} s reached", spec.max_time);
        }
        if robots.iter().all(|r| !r.active) {
            break "every robot is done".to_string();
        }
        control.inject(t, robots).await?;
        if t - last_progress >= 30.0 {
            last_progress = t;
            info!(
                "t = {t:.0} s: {} photos, coverage {:.1} %, {} robots active",
                photos.len(),
                100.0 * coverage,
                robots.iter().filter(|r| r.active).count()
            );
        }
        let frames = publish_frames(world, &sensor, &mut rng, robots, t, tick)?;
        let mut commands = collect_commands(events, robots, &frames, &mut heard, t, tick).await?;
        for r in robots.iter_mut().filter(|r| r.active) {
            let Some(c) = commands.remove(&r.id) else { continue };
            photos.extend(apply_command(world, &mut judge, r, c, t, out)?);
        }
        t += spec.tick;
        tick += 1;
    };
    // Photo records still in flight.
    while let Ok(Some(e)) = tokio::time::timeout(Duration::from_millis(300), events.recv()).await {
        if let FleetEvent::Message(m) = &e {
            account(robots, m);
            match m {
                Message::Photo(_) => heard.photo_records += 1,
                Message::Map(d) => {
                    heard.fused_maps.apply(d);
                }
                _ => {}
            }
        }
    }
    let coverage = judge.coverage();
    info!("simulation ended: {end_reason}; {} photos, coverage {:.1} %", photos.len(), 100.0 * coverage);
    draw_fleet_map(world, &heard.fused_maps, robots, &judge.covered(), out)?;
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
        target_points: world.mission.target.len(),
        duplicate_photos,
        robots: robots.iter().map(|r| r.report(t)).collect(),
        path_length_m: robots.iter().map(|r| r.vehicle.path_length).sum(),
        mission_time_s: t,
        collisions: robots.iter().map(|r| r.vehicle.collisions).sum(),
        end_reason,
        photo_records_received: heard.photo_records,
        assignments: heard.assignments,
        wall_time_s: started.elapsed().as_secs_f64(),
        photos,
    })
}

/// `map.png`: the fleet's map as its members published it, every robot's
/// track and photos.
fn draw_fleet_map<const D: usize>(
    world: &World<D>,
    fused_maps: &PeerMaps,
    robots: &[SimRobot<D>],
    covered: &[bool],
    out: &Path,
) -> anyhow::Result<()> {
    let mut map = BayesMap::<D>::new(world.mission.spec.world.map_resolution, Default::default())?;
    let params = map.params();
    for k3 in fused_maps.cells() {
        let key: [i32; D] = std::array::from_fn(|a| k3[a]);
        map.set_log_odds(&key, fused_maps.fused(&k3, params.min, params.max))?;
    }
    let tracks: Vec<Track<D>> = robots
        .iter()
        .map(|r| Track { trajectory: r.vehicle.trajectory.clone(), viewpoints: r.vehicle.viewpoints.clone() })
        .collect();
    tokio::task::block_in_place(|| render_map(world, &map, &tracks, covered, &out.join("map.png")))
}

/// Counts a fleet message's encoded bytes against the robot that sent it.
fn account<const D: usize>(robots: &mut [SimRobot<D>], m: &Message) {
    let Some(source) = bestshot_link::fleet::source_of(m) else { return };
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
