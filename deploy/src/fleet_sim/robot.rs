//! `bestshot sim-robot --config FILE`: one simulated robot (its vehicle,
//! depth sensor and camera) as a process of its own, on a clock of its
//! own, as a real robot runs beside its agent: the free-running mode of
//! `bestshot sim --free-running`.
//!
//! It implements the robot-side contract and nothing else: every tick of
//! its clock (`[robot] tick` of the scenario, in simulated seconds; a
//! simulated second lasts `1 / time_scale` real seconds) it follows its
//! newest goal, publishes its pose and motion status over Zenoh and its
//! depth frame over iceoryx2 (tick 0, as a robot's driver does); when its
//! agent triggers the camera, it renders the photo from ground truth into
//! the photo directory and answers with the photo's id, time, pose and
//! file. It never waits for the agent. When it stops (SIGTERM), it writes
//! what it did to `DIR/<id>.json` beside its photos' directory.

use bestshot_link::shm::SensorConfig;
use serde::Deserialize;

use super::*;

/// `bestshot sim-robot --config FILE`: a simulated robot's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimRobotConfig {
    /// The fleet's name.
    pub fleet: Name,
    /// The robot's id (its agent's).
    pub id: Name,
    /// The scenario: this process is the simulator, it holds the truth.
    pub scenario: PathBuf,
    /// Where it starts, one coordinate per dimension (default: the
    /// scenario's `robot.starts[k]` for robot `r<k>`, as `bestshot sim`
    /// places it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start: Option<Vec<f64>>,
    /// Simulated seconds per real second (1: real time).
    #[serde(default = "one")]
    pub time_scale: f64,
    /// The simulated clock reads 0 at this time, ns since the Unix epoch
    /// (every robot of one simulation shares it); 0: when the process starts.
    #[serde(default)]
    pub epoch_ns: u64,
    /// Where the camera stores its photos (`<id>_NNN.png`).
    pub photos: PathBuf,
    /// Sensor noise seed.
    #[serde(default = "seed_one")]
    pub seed: u64,
    /// How to join the fleet's network.
    #[serde(default)]
    pub zenoh: ZenohParams,
    /// The depth sensor's shared-memory service.
    #[serde(default)]
    pub sensor: SensorConfig,
}

fn one() -> f64 {
    1.0
}

fn seed_one() -> u64 {
    1
}

impl SimRobotConfig {
    /// Reads and validates the configuration; errors name the file and key.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let mut c: SimRobotConfig = toml::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.to_string().trim_end().replace('\n', " | ")))?;
        let bad = |key: &str, why: String| anyhow::anyhow!("{}: {key}: {why}", path.display());
        if !(c.time_scale.is_finite() && (0.01..=1000.0).contains(&c.time_scale)) {
            return Err(bad("time_scale", format!("{} is not in [0.01, 1000]", c.time_scale)));
        }
        if c.start.as_ref().is_some_and(|s| !s.iter().all(|v| v.is_finite())) {
            return Err(bad("start", format!("{:?} is not a position", c.start)));
        }
        c.zenoh.to_config().map_err(|e| bad("zenoh", e.to_string()))?;
        c.sensor.validate().map_err(|e| bad("sensor", e))?;
        let dir = path.parent().unwrap_or(Path::new("."));
        for p in [&mut c.scenario, &mut c.photos] {
            if p.is_relative() {
                *p = dir.join(&*p);
            }
        }
        Ok(c)
    }
}

/// What a simulated robot did, written when it stops.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct SimRobotSummary {
    /// Frames published.
    pub frames_published: u64,
    /// Distance travelled, m.
    pub path_length_m: f64,
    /// Ticks spent inside a true obstacle or the target.
    pub collisions: usize,
    /// Photos taken.
    pub photos: usize,
    /// Its trajectory, one position per tick.
    pub trajectory: Vec<Vec<f64>>,
    /// Ticks it ran late (its clock had moved on more than one tick).
    pub late_ticks: u64,
}

/// Nanoseconds since the Unix epoch.
fn now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// Runs the simulated robot until `shutdown` resolves.
pub async fn run_robot(config: SimRobotConfig, shutdown: impl std::future::Future<Output = ()>) -> anyhow::Result<()> {
    match bestshot_sim::AnyWorld::load(&config.scenario)? {
        bestshot_sim::AnyWorld::D2(w) => robot_loop(&w, &config, shutdown).await,
        bestshot_sim::AnyWorld::D3(w) => robot_loop(&w, &config, shutdown).await,
    }
}

async fn robot_loop<const D: usize>(
    world: &World<D>,
    config: &SimRobotConfig,
    shutdown: impl std::future::Future<Output = ()>,
) -> anyhow::Result<()> {
    let start = match &config.start {
        Some(s) => {
            anyhow::ensure!(s.len() == D, "start: {} coordinates, the scenario is {D}-dimensional", s.len());
            Vector::<D>::from_fn(|a, _| s[a])
        }
        None => {
            let k = robots_index(&config.id);
            anyhow::ensure!(k < 64, "start: {} is not r<k>, so it has no staged start: give one", config.id);
            starts(world, k + 1, false)?[k]
        }
    };
    let spec = &world.scenario.truth.robot;
    let sensor = world.depth_sensor()?;
    let mut rng = Rng::new(config.seed ^ 0x5eed);
    let (link, mut events) =
        FleetLink::open(&config.zenoh, config.fleet.clone(), config.id.clone(), Role::Robot).await?;
    link.subscribe_robot(Some(&config.id), &RobotTopic::FROM_AGENT).await?;
    let mut out = SensorOut::open(config.sensor.kind, &config.fleet, &config.id, &config.sensor)?;
    std::fs::create_dir_all(&config.photos).with_context(|| format!("cannot create {}", config.photos.display()))?;
    let epoch = if config.epoch_ns > 0 { config.epoch_ns } else { now_ns() };
    let clock = |scale: f64| (now_ns().saturating_sub(epoch)) as f64 * 1e-9 * scale;
    let mut vehicle = SimVehicle::new(start);
    let mut look_at = world.mission.target.centroid();
    let (mut goal, mut last_request) = (0u64, 0u64);
    let mut reported: Option<(u64, MotionState, u64)> = None;
    let mut summary = SimRobotSummary::default();
    let mut last_t = clock(config.time_scale).max(0.0);
    let mut seq = 0u64;
    info!(
        "simulated robot {} of fleet {} at {:?}, {}x real time, tick {} s",
        config.id,
        config.fleet,
        start.as_slice(),
        config.time_scale,
        spec.tick
    );
    let period = Duration::from_secs_f64(spec.tick / config.time_scale);
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            e = events.recv() => match e {
                Some(FleetEvent::Robot(RobotMessage::Goal(g))) if g.goal > goal => {
                    goal = g.goal;
                    vehicle.set_goal(g.path.iter().map(|p| to_vector::<D>(&p[..D])).collect(), g.face.map(|f| to_vector::<D>(&f[..D])));
                    if let Some(f) = vehicle.face {
                        look_at = f;
                    }
                }
                // A request taken already, delivered again, is not a second photo.
                Some(FleetEvent::Robot(RobotMessage::Trigger(q))) if q.request > last_request => {
                    last_request = q.request;
                    let t = clock(config.time_scale);
                    let taken = shoot(world, config, &mut vehicle, &mut look_at, &q, t, summary.photos)?;
                    summary.photos += 1;
                    link.publish_robot(&RobotMessage::Photo(taken)).await?;
                }
                Some(_) => {}
                None => break,
            },
            _ = ticker.tick() => {
                let t = clock(config.time_scale);
                let dt = (t - last_t).clamp(0.0, 2.0 * spec.tick);
                if t - last_t > 1.5 * spec.tick {
                    summary.late_ticks += 1;
                }
                last_t = t;
                let (route, collided) = vehicle.follow(world, spec.speed * dt);
                if collided {
                    warn!("{} collided at {:?}, t = {t:.1} s", config.id, vehicle.pose.as_slice());
                }
                let stamp_ns = (t * 1e9) as u64;
                link.publish_robot(&pose_of(&config.id, &vehicle, stamp_ns)).await?;
                let state = match route {
                    RouteState::Holding if reported.is_some_and(|r| r.0 == goal && r.1 == MotionState::Arrived) => MotionState::Arrived,
                    RouteState::Holding => MotionState::Holding,
                    RouteState::Moving => MotionState::Moving,
                    RouteState::Arrived => MotionState::Arrived,
                };
                // On a change, and once a second while moving.
                let due = reported.is_none_or(|(g, s, at)| g != goal || s != state || (state == MotionState::Moving && stamp_ns >= at + 1_000_000_000));
                if due {
                    reported = Some((goal, state, stamp_ns));
                    link.publish_robot(&RobotMessage::Status(MotionStatus {
                        contract: CONTRACT_VERSION,
                        robot: config.id.clone(),
                        goal,
                        stamp_ns,
                        state,
                        remaining_m: vehicle.remaining(),
                        reason: String::new(),
                    }))
                    .await?;
                }
                seq += 1;
                let frame = tokio::task::block_in_place(|| make_frame(world, &sensor, &mut rng, &vehicle, &look_at, config.sensor.kind, seq, t, 0));
                out.publish(&frame)?;
            }
        }
    }
    summary.frames_published = out.sent();
    summary.path_length_m = vehicle.path_length;
    summary.collisions = vehicle.collisions;
    summary.trajectory = vehicle.trajectory.iter().map(|p| p.iter().copied().collect()).collect();
    let file = config.photos.parent().unwrap_or(Path::new(".")).join(format!("{}.json", config.id));
    std::fs::write(&file, serde_json::to_string(&summary)?)
        .with_context(|| format!("cannot write {}", file.display()))?;
    info!(
        "simulated robot {}: {} frames, {} photos, {:.0} m, {} ticks late; wrote {}",
        config.id,
        summary.frames_published,
        summary.photos,
        summary.path_length_m,
        summary.late_ticks,
        file.display()
    );
    link.close().await?;
    Ok(())
}

/// The camera: renders the photo from where the vehicle stands, looking
/// where it is asked to, into the photo directory.
fn shoot<const D: usize>(
    world: &World<D>,
    config: &SimRobotConfig,
    vehicle: &mut SimVehicle<D>,
    look_at: &mut Vector<D>,
    q: &PhotoRequest,
    t: f64,
    n: usize,
) -> anyhow::Result<PhotoTaken> {
    *look_at = to_vector::<D>(&q.look_at[..D]);
    vehicle.stop();
    vehicle.viewpoints.push((vehicle.pose, *look_at));
    let name = format!("{}_{n:03}.png", config.id);
    let file = config.photos.join(&name);
    let pose = vehicle.pose;
    tokio::task::block_in_place(|| -> anyhow::Result<()> {
        let p = report_photo(world, &pose, look_at);
        Canvas::from_rgb(p.width, p.height, p.rgb)?.save_png(&file)
    })?;
    info!("{} photo {n} (request {}) at {:?}: {}", config.id, q.request, pose.as_slice(), file.display());
    Ok(PhotoTaken {
        contract: CONTRACT_VERSION,
        robot: config.id.clone(),
        request: q.request,
        stamp_ns: (t * 1e9) as u64,
        status: PhotoStatus::Taken,
        id: name.trim_end_matches(".png").to_string(),
        frame: MISSION_FRAME.into(),
        position: to3(&pose),
        look_at: to3(look_at),
        image: file.to_string_lossy().into_owned(),
        reason: String::new(),
    })
}
