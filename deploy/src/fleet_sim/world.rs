//! The world's lockstep loop: frames out over iceoryx2, commands in over
//! Zenoh, each robot's command carried out on the shared vehicle and judge
//! (`bestshot_sim::vehicle`).

use super::*;

/// How long the world waits for one robot's command before dropping it.
pub(super) const TICK_TIMEOUT: Duration = Duration::from_secs(120);
/// How long the world waits before sending a frame again.
pub(super) const RESEND_AFTER: Duration = Duration::from_secs(2);

pub(super) struct SimRobot<const D: usize> {
    pub(super) id: Name,
    pub(super) vehicle: SimVehicle<D>,
    pub(super) look_at: Vector<D>,
    pub(super) photos: usize,
    pub(super) active: bool,
    pub(super) end_reason: String,
    pub(super) fleet_bytes: usize,
    pub(super) lost_at_s: Option<f64>,
    /// Its vehicle no longer moves (`--fault freeze:...`).
    pub(super) frozen: bool,
    /// Its sensor's shared-memory publisher.
    pub(super) sensor: SensorOut,
    pub(super) frame_seq: u64,
    pub(super) recorder: Option<std::io::BufWriter<std::fs::File>>,
    pub(super) child: Child,
}

impl<const D: usize> SimRobot<D> {
    /// Its row of the report, after `t` simulated seconds.
    pub(super) fn report(&self, t: f64) -> RobotReport {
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
pub(super) enum SensorOut {
    Depth(FramePublisher<Depth>),
    Points(FramePublisher<Points>),
}

/// One tick's frame of one robot (kept to publish again).
pub(super) enum WorldFrame {
    Depth(DepthFrameHeader, Vec<f32>),
    Points(PointCloudHeader, Vec<CloudPoint>),
}

impl SensorOut {
    pub(super) fn open(kind: SensorKind, fleet: &Name, id: &Name, limits: &SensorConfig) -> Result<Self, ShmError> {
        let node = sensor::world_node_name(fleet, id);
        let service = sensor::service_name(fleet, id, kind);
        Ok(match kind {
            SensorKind::Depth => SensorOut::Depth(FramePublisher::open(&node, &service, limits)?),
            SensorKind::Points => SensorOut::Points(FramePublisher::open(&node, &service, limits)?),
        })
    }

    pub(super) fn publish(&mut self, frame: &WorldFrame) -> Result<(), ShmError> {
        match (self, frame) {
            (SensorOut::Depth(p), WorldFrame::Depth(h, d)) => p.publish(h, d),
            (SensorOut::Points(p), WorldFrame::Points(h, d)) => p.publish(h, d),
            (out, _) => Err(ShmError { service: out.service().to_string(), what: "wrong kind of frame".into() }),
        }
    }

    pub(super) fn sent(&self) -> u64 {
        match self {
            SensorOut::Depth(p) => p.sent(),
            SensorOut::Points(p) => p.sent(),
        }
    }

    pub(super) fn service(&self) -> &str {
        match self {
            SensorOut::Depth(p) => p.service(),
            SensorOut::Points(p) => p.service(),
        }
    }
}

/// What the world hears during the mission (beside the commands).
pub(super) struct Heard {
    pub(super) assignments: Vec<AssignmentRecord>,
    pub(super) photo_records: usize,
    pub(super) fused_maps: PeerMaps,
}

impl Heard {
    /// Accounts and records one fleet message heard at time `t`.
    pub(super) fn absorb<const D: usize>(&mut self, robots: &mut [SimRobot<D>], m: &Message, t: f64) {
        account(robots, m);
        self.assignments.extend(AssignmentRecord::from_message(m, t));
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
pub(super) async fn wait_for_fleet<const D: usize>(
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
            Ok(Some(FleetEvent::Message(m))) => heard.assignments.extend(AssignmentRecord::from_message(&m, 0.0)),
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
pub(super) fn publish_frames<const D: usize>(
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
pub(super) fn sensor_frame<const D: usize>(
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
pub(super) async fn collect_commands<const D: usize>(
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
pub(super) fn apply_command<const D: usize>(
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

pub(super) async fn simulate<const D: usize>(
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
        if let Some(why) = spec.end_reason(coverage, t) {
            break why;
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
pub(super) fn draw_fleet_map<const D: usize>(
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
pub(super) fn account<const D: usize>(robots: &mut [SimRobot<D>], m: &Message) {
    let Some(source) = bestshot_link::fleet::source_of(m) else { return };
    if let (Some(r), Ok(bytes)) = (robots.iter_mut().find(|r| r.id == *source), bestshot_proto::encode(m)) {
        r.fleet_bytes += bytes.len();
    }
}

/// A robot's index from its id `r<k>`.
pub(super) fn robots_index(id: &Name) -> usize {
    id.as_str().trim_start_matches('r').parse().unwrap_or(usize::MAX)
}
