//! `bestshot sim --free-running`: every robot's vehicle, sensor and camera
//! run as a process of their own (`bestshot sim-robot`, [`super::robot`])
//! on a clock of their own, as on a real fleet; nothing waits for anyone.
//! This process is then only the fleet's router and its judge: it watches
//! the robots' poses and the photos their cameras report (the robot-side
//! contract), judges each photo against the truth, and ends the mission.

use super::*;

/// Why a robot whose agent's token went away is not judged any more.
const LOST: &str = "lost (its process ended or hung)";

/// How long the judge waits for lost robots to come back when nobody
/// else works on (a router restart, a partition of the base station: the
/// fleet's links return by themselves), wall-clock.
const LOST_GRACE: Duration = Duration::from_secs(30);

/// How long the judge reads on after the mission ended, for the photo
/// records still in flight, wall-clock.
const DRAIN: Duration = Duration::from_millis(500);

/// How often the judge looks at the clock when nothing arrives.
const POLL: Duration = Duration::from_millis(50);

/// A photo's image relative to the output directory, if it is in it.
fn relative(out: &Path, image: &str) -> String {
    let out = std::fs::canonicalize(out).unwrap_or_else(|_| out.to_path_buf());
    Path::new(image).strip_prefix(&out).map_or_else(|_| image.to_string(), |p| p.display().to_string())
}

/// Runs a free-running mission: starts each robot's simulated robot once
/// its agent and the coordinator are up, judges until the mission ends.
#[allow(clippy::too_many_arguments)]
pub(super) async fn simulate<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    control: &mut Control<'_>,
    out: &Path,
    started: Instant,
    time_scale: f64,
) -> anyhow::Result<FleetReport> {
    let held = wait_for_fleet(events, robots, out).await?;
    // The simulated robots' processes read the whole scenario: they are
    // the simulator.
    let scenario = out.join("world.toml");
    std::fs::write(&scenario, world.scenario.scenario_toml())
        .with_context(|| format!("cannot write {}", scenario.display()))?;
    let scenario = std::fs::canonicalize(&scenario)?;
    let photos_dir = std::fs::canonicalize(out.join("photos"))?;
    let epoch = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_nanos() as u64;
    let epoch_at = Instant::now();
    for (k, r) in robots.iter_mut().enumerate() {
        let config = SimRobotConfig {
            fleet: control.launcher.fleet.clone(),
            id: r.id.clone(),
            scenario: scenario.clone(),
            start: Some(r.vehicle.pose.iter().copied().collect()),
            time_scale,
            epoch_ns: epoch,
            photos: photos_dir.clone(),
            seed: control.seed.wrapping_add(k as u64),
            zenoh: control.launcher.zenoh(),
            sensor: control.launcher.sensor,
        };
        let name = format!("{}-robot", r.id);
        r.vehicle_child = Some(control.launcher.spawn("sim-robot", &name, &toml::to_string(&config)?)?);
    }
    info!("{} simulated robots started, free-running at {time_scale}x real time", robots.len());
    let clock = Clock::Scaled(epoch_at, time_scale);
    let judged = judge_mission(world, events, robots, Some(control), out, &clock, held).await?;
    // The robots stop (they write what they did), then photo records still in flight.
    for r in robots.iter_mut() {
        if let Some(c) = r.vehicle_child.as_mut() {
            shut_down(c, &format!("{}'s simulated robot", r.id), Duration::from_secs(5)).await;
        }
        let file = photos_dir.parent().unwrap_or(out).join(format!("{}.json", r.id));
        match std::fs::read_to_string(&file).map(|s| serde_json::from_str::<SimRobotSummary>(&s)) {
            Ok(Ok(summary)) => {
                r.frames_published = summary.frames_published;
                r.vehicle.path_length = summary.path_length_m;
                r.vehicle.collisions = summary.collisions;
                r.vehicle.trajectory = summary.trajectory.iter().map(|p| to_vector::<D>(&p[..D])).collect();
                if summary.late_ticks > 0 {
                    warn!("{}'s simulated robot ran late on {} ticks", r.id, summary.late_ticks);
                }
            }
            _ => warn!("no summary from {}'s simulated robot ({})", r.id, file.display()),
        }
    }
    finish(world, link, events, robots, judged, out, started).await
}

/// `bestshot judge`: judges the mission of a fleet that runs elsewhere
/// (on other hosts: its agents, coordinator and robots are not ours to
/// start), from what its robots report, and writes its report and map.
pub async fn judge_fleet<const D: usize>(
    world: &World<D>,
    zenoh: &ZenohParams,
    fleet: Name,
    id: Name,
    robot_ids: &[Name],
    out: &Path,
) -> anyhow::Result<FleetReport> {
    let started = Instant::now();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let (link, mut events) = FleetLink::open(zenoh, fleet.clone(), id, Role::Observer).await?;
    link.subscribe_robot(None, &RobotTopic::FROM_ROBOT).await?;
    link.subscribe(bestshot_proto::keys::all_assignments(&fleet)).await?;
    let starts = starts(world, robot_ids.len(), false)?;
    let mut robots: Vec<SimRobot<D>> = robot_ids
        .iter()
        .zip(starts)
        .map(|(id, start)| SimRobot::new(id.clone(), start, world.mission.target.centroid(), None, String::new()))
        .collect();
    let held = wait_for_fleet(&mut events, &mut robots, out).await?;
    let judged = judge_mission(world, &mut events, &mut robots, None, out, &Clock::Robots, held).await?;
    let report = finish(world, &link, &mut events, &mut robots, judged, out, started).await?;
    link.close().await?;
    Ok(report)
}

/// How a judged mission tells time.
pub(super) enum Clock {
    /// Simulated time since `Instant`, this many times real time.
    Scaled(Instant, f64),
    /// The newest stamp the robots sent (their own clocks).
    Robots,
}

/// What the judge saw of a mission.
pub(super) struct Judged {
    pub(super) t: f64,
    pub(super) end_reason: String,
    pub(super) judge: Judge,
    pub(super) photos: Vec<FleetPhoto>,
    pub(super) heard: Heard,
}

/// Judges a free-running mission from what its robots report (poses,
/// the photos their cameras took) until the scenario's end rule, or every
/// agent is done or lost; `held` first (what was heard while the fleet
/// came up), then the link's events.
pub(super) async fn judge_mission<const D: usize>(
    world: &World<D>,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    mut control: Option<&mut Control<'_>>,
    out: &Path,
    clock: &Clock,
    held: Vec<FleetEvent>,
) -> anyhow::Result<Judged> {
    let mut heard = Heard::new();
    let mut held = held.into_iter();
    let spec = &world.scenario.truth.robot;
    let mut judge = Judge::new(world.mission.target.len());
    let mut photos: Vec<FleetPhoto> = Vec::new();
    let mut last_progress = 0.0;
    let mut newest_stamp = 0.0f64;
    // When each robot whose token went away was lost, wall-clock.
    let mut lost_at: BTreeMap<Name, Instant> = BTreeMap::new();
    let now = |newest: f64| match clock {
        Clock::Scaled(at, scale) => at.elapsed().as_secs_f64() * scale,
        Clock::Robots => newest,
    };
    let end_reason = loop {
        let t = now(newest_stamp);
        if let Some(why) = spec.end_reason(judge.coverage(), t) {
            break why;
        }
        let may_return =
            |r: &SimRobot<D>| r.end_reason == LOST && lost_at.get(&r.id).is_some_and(|at| at.elapsed() < LOST_GRACE);
        if robots.iter().all(|r| !r.active) && !robots.iter().any(may_return) {
            break "every robot is done".to_string();
        }
        if let Some(c) = control.as_deref_mut() {
            c.inject(t, robots).await?;
        }
        if t - last_progress >= 30.0 {
            last_progress = t;
            info!(
                "t = {t:.0} s: {} photos, coverage {:.1} %, {} robots active",
                photos.len(),
                100.0 * judge.coverage(),
                robots.iter().filter(|r| r.active).count()
            );
        }
        for r in robots.iter_mut() {
            if let Some(Ok(Some(status))) = r.vehicle_child.as_mut().map(Child::try_wait) {
                anyhow::bail!(
                    "{}'s simulated robot exited with {status}; see {}/logs/{}-robot.log",
                    r.id,
                    out.display(),
                    r.id
                );
            }
        }
        let event = match held.next() {
            Some(e) => e,
            None => match tokio::time::timeout(POLL, events.recv()).await {
                Ok(Some(e)) => e,
                Ok(None) => anyhow::bail!("the judge's link closed"),
                Err(_) => continue,
            },
        };
        match event {
            FleetEvent::Message(m) => {
                for p in heard.absorb(robots, &m, t) {
                    judge_record(world, &mut judge, robots, &mut photos, out, &p);
                }
                if let Message::State(s) = &m {
                    if let Some(r) = robots.iter_mut().find(|r| r.id == s.agent && r.active && s.mode == Mode::Done) {
                        info!("{} is done: {}", r.id, s.note);
                        r.active = false;
                        r.end_reason = if s.note.is_empty() { "done".into() } else { s.note.clone() };
                    }
                }
            }
            FleetEvent::Robot(RobotMessage::Pose(p)) => {
                newest_stamp = newest_stamp.max(p.stamp_ns as f64 * 1e-9);
                if let Some(r) = robots.iter_mut().find(|r| r.id == p.robot) {
                    r.vehicle.pose = to_vector::<D>(&p.position[..D]);
                    r.vehicle.heading = p.heading;
                    if r.child.is_none() {
                        // Not ours: the track is what the robot reports.
                        if let Some(last) = r.vehicle.trajectory.last().copied() {
                            r.vehicle.path_length += (r.vehicle.pose - last).norm();
                        }
                        let pose = r.vehicle.pose;
                        r.vehicle.trajectory.push(pose);
                        if world.truth.state(&pose) == CellState::Occupied || world.inside_target(&pose) {
                            r.vehicle.collisions += 1;
                        }
                    }
                }
            }
            FleetEvent::Lost(who) => {
                heard.timeline.push(serde_json::json!({ "unix_s": super::world::unix_s(), "t": t, "lost": who }));
                if let Some(r) = robots.iter_mut().find(|r| r.id == who && r.active) {
                    warn!("agent {who} was lost at t = {t:.1} s");
                    lost_at.insert(who.clone(), Instant::now());
                    r.active = false;
                    r.end_reason = LOST.into();
                    r.lost_at_s = Some(t);
                }
            }
            FleetEvent::Alive(who) => {
                heard.timeline.push(serde_json::json!({ "unix_s": super::world::unix_s(), "t": t, "alive": who }));
                // A robot whose link came back (its session reconnected)
                // works on: it is judged on.
                if let Some(r) = robots.iter_mut().find(|r| r.id == who && !r.active && r.end_reason == LOST) {
                    warn!("agent {who} is back at t = {t:.1} s");
                    r.active = true;
                    r.end_reason.clear();
                }
            }
            _ => {}
        }
    };
    Ok(Judged { t: now(newest_stamp), end_reason, judge, photos, heard })
}

/// Judges a photo from its record (heard once: live, sent again, or in a
/// snapshot): what the camera showed of the target, against the truth.
fn judge_record<const D: usize>(
    world: &World<D>,
    judge: &mut Judge,
    robots: &mut [SimRobot<D>],
    photos: &mut Vec<FleetPhoto>,
    out: &Path,
    p: &bestshot_proto::PhotoRecord,
) {
    let Some(r) = robots.iter_mut().find(|r| r.id == p.source) else { return };
    if p.position.len() != D || p.look_at.len() != D {
        warn!("{}'s photo {} is not of this scenario's dimension", p.source, p.photo);
        return;
    }
    let at = r.vehicle.pose;
    r.vehicle.pose = to_vector::<D>(&p.position);
    let look_at = to_vector::<D>(&p.look_at);
    let shot = judge.photograph(world, robots_index(&r.id), &mut r.vehicle, &look_at);
    r.vehicle.pose = at;
    info!(
        "{} photo {} at {:?}: shows {} target points, {} new",
        r.id,
        p.photo,
        p.position,
        shot.captured.len(),
        shot.new_points
    );
    photos.push(FleetPhoto {
        robot: r.id.to_string(),
        photo: p.photo,
        position: p.position.clone(),
        look_at: p.look_at.clone(),
        time_s: p.time_s,
        captured_points: shot.captured.len(),
        new_points: shot.new_points,
        already_by_others: shot.already_by_others,
        image: relative(out, &p.image),
    });
    r.photos += 1;
}

/// The report of a judged mission, after the photo records still in flight.
pub(super) async fn finish<const D: usize>(
    world: &World<D>,
    link: &FleetLink,
    events: &mut FleetEvents,
    robots: &mut [SimRobot<D>],
    mut judged: Judged,
    out: &Path,
    started: Instant,
) -> anyhow::Result<FleetReport> {
    let t = judged.t;
    // Everything that arrives within the drain is read, poses and tokens
    // too: a photo taken as the mission ended may come after a pose of
    // another robot (stopping at the first event that is not a message lost
    // such photos: on record at the base station, never judged).
    let drain = tokio::time::Instant::now() + DRAIN;
    while let Ok(Some(event)) = tokio::time::timeout_at(drain, events.recv()).await {
        if let FleetEvent::Message(m) = event {
            for p in judged.heard.absorb(robots, &m, t) {
                judge_record(world, &mut judged.judge, robots, &mut judged.photos, out, &p);
            }
        }
    }
    let (judge, photos, heard, end_reason) = (judged.judge, judged.photos, judged.heard, judged.end_reason);
    let timeline: String = heard.timeline.iter().map(|v| format!("{v}\n")).collect();
    let file = out.join("timeline.jsonl");
    std::fs::write(&file, timeline).with_context(|| format!("cannot write {}", file.display()))?;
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
        photo_records_received: heard.photo_records.len(),
        assignments: heard.assignments,
        missed_points: crate::run::missed_points(&world.mission.target.points, &judge.covered()),
        wall_time_s: started.elapsed().as_secs_f64(),
        photos,
    })
}
