//! `bestshot`: autonomous photography planning (see README.md).

use std::path::PathBuf;

use anyhow::Context;
use bestshot::heatmap;
use bestshot::load_world;
use bestshot_agent::strategy::Strategy;
use bestshot_core::scorer::Method;
use bestshot_sim::AnyWorld;
use clap::{Parser, Subcommand, ValueEnum};
use tracing::info;

#[derive(Debug, Parser)]
#[command(
    name = "bestshot",
    version,
    about = "Sampling-based planning for autonomous photography (Gao et al., ICRA 2025), for one robot or a fleet"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Score every viewpoint on a grid against the scenario's obstacles and
    /// write DIR/heatmap.png and DIR/heatmap.csv (like the paper's Figs. 7-8).
    Heatmap(HeatmapArgs),
    /// Render the photo a camera at a given pose would take (ground truth),
    /// as a PNG.
    Photo(PhotoArgs),
    /// Plan one path with the mission's planner (hybrid A* in 2D, RRT* in
    /// 3D) against the scenario's true obstacles; print its length,
    /// planning time and clearance, optionally against the shortest path a
    /// fine lattice search finds; write it as CSV and PNG.
    Plan(PlanArgs),
    /// Fly (or drive) one robot through a whole mission in simulation and
    /// write DIR/report.json, DIR/photos/*.png and DIR/map.png.
    Run(RunArgs),
    /// Simulate a fleet on one host: this process plays the world, and one
    /// `bestshot agent` process per robot joins over Zenoh (embedded, on
    /// loopback); writes DIR/report.json, DIR/photos/*.png, DIR/map.png.
    Sim(SimArgs),
    /// Run one simulated robot (vehicle, depth sensor, camera) on a clock of
    /// its own, speaking the robot-side contract: what `bestshot sim
    /// --free-running` starts per robot.
    SimRobot(SimRobotArgs),
    /// Run a Zenoh router from a standard Zenoh JSON5 configuration (the
    /// one `bestshot deploy` writes; `zenohd -c FILE` runs the same file).
    Router(RouterArgs),
    /// Make a fleet's CA and one certificate per node (router,
    /// coordinator, robots, viewers) from a fleet file.
    Certs(CertsArgs),
    /// Write every host's configuration of a fleet file: Zenoh (TLS,
    /// mTLS, lease, retries), agent/coordinator/router files, access
    /// control, systemd units.
    Deploy(DeployArgs),
    /// Judge a fleet's mission from what its robots report (poses, photos),
    /// against a scenario's truth, when the fleet runs elsewhere (other
    /// hosts); writes DIR/report.json and DIR/map.png.
    Judge(JudgeArgs),
    /// Run one robot's agent: join the fleet over Zenoh and serve its robot.
    Agent(AgentArgs),
    /// Run the coordinator: split the target into regions and assign them.
    Coordinator(CoordinatorArgs),
    /// Print a fleet's state (agents, modes, regions, coverage, photos) from
    /// a Zenoh query to its coordinator.
    Status(StatusArgs),
    /// Refresh `bestshot status` until interrupted.
    Watch(StatusArgs),
    /// Serve a live web page of a fleet (map, robots, coverage, photos),
    /// read-only, from Zenoh subscriptions and queries.
    Dashboard(DashboardArgs),
    /// Test a fleet against a flood: with a robot's identity (its agent
    /// configuration), publish every message its agent publishes TIMES
    /// times in all, until interrupted.
    Flood(FloodArgs),
    /// Measure how close PSO lands to the brute-force global optimum of G
    /// over many seeds (2D scenarios) and write DIR/study.json.
    PsoStudy(StudyArgs),
}

#[derive(Debug, clap::Args)]
struct SimArgs {
    /// Scenario file (TOML); the built-in paper-2d scenario if omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Number of robots (agent processes).
    #[arg(long, default_value_t = 2)]
    robots: usize,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Random seed (robot k's agent gets seed + k).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Fleet name on the network (default: sim-<process id>).
    #[arg(long)]
    fleet: Option<String>,
    /// Keep the fleet (world, coordinator, agents) up this many seconds after
    /// the mission, for `bestshot status` and other dashboards.
    #[arg(long, default_value_t = 0.0)]
    hold: f64,
    /// Start every robot next to the scenario's `robot.start` (2 m apart),
    /// ignoring its staged `robot.starts`.
    #[arg(long)]
    shared_start: bool,
    /// End the mission when the judge sees this much true coverage (a
    /// fraction in (0, 1]), for experiments. By default the mission ends
    /// when every robot has declared itself done by its own belief.
    #[arg(long, value_name = "FRACTION", value_parser = parse_fraction)]
    stop_at_coverage: Option<f64>,
    /// Inject a fault, ACTION:ID@SECONDS (simulated time) or
    /// ACTION:ID@photos=N (once the judge has N photos from that robot, or
    /// from the fleet for the coordinator), repeatable: kill:r1@20
    /// (SIGKILL), stop:r0@15 (SIGSTOP: only the lease notices),
    /// freeze:r2@10 (the vehicle stops), restart:coordinator@30 (SIGKILL
    /// and start it again), restart:r0@photos=1 with --free-running (a new
    /// agent process, resuming from its state file).
    #[arg(long = "fault", value_name = "ACTION:ID@WHEN")]
    faults: Vec<bestshot::fleet_sim::Fault>,
    /// Also write every robot's depth frames to DIR/frames/<id>.bsdf (for
    /// `cargo run --example replay_frames`).
    #[arg(long)]
    record_frames: bool,
    /// What the simulated sensors publish over iceoryx2: depth images
    /// (bestshot/<fleet>/<id>/depth) or point clouds (.../points).
    #[arg(long, default_value = "depth", value_name = "depth|points")]
    sensor: bestshot_proto::sensor::SensorKind,
    /// Free-running instead of lockstep: each robot's vehicle, sensor and
    /// camera run as a process of their own (`bestshot sim-robot`) on a
    /// clock of their own, as real robots do, and nothing waits for anyone.
    #[arg(long)]
    free_running: bool,
    /// Free-running: simulated seconds per real second (1: real time).
    #[arg(long, default_value_t = 1.0, requires = "free_running")]
    time_scale: f64,
    /// Serve a live dashboard of the simulated fleet; prints its URL (and
    /// writes it to DIR/dashboard.txt). Add --hold to look at the end.
    #[arg(long)]
    dashboard: bool,
    /// Where the dashboard listens (port 0: any free port).
    #[arg(long, default_value = "127.0.0.1:8080", requires = "dashboard", value_name = "ADDR:PORT")]
    dashboard_listen: std::net::SocketAddr,
    /// Lockstep: seconds the world waits for an agent's answer to a frame
    /// before it sends the frame again (an agent answers a tick twice
    /// without deciding twice, so this changes no mission).
    #[arg(long, default_value_t = 2.0, value_name = "SECONDS", conflicts_with = "free_running")]
    resend_after: f64,
}

/// How a viewer joins a fleet (`status`, `watch`, `dashboard`).
#[derive(Debug, clap::Args)]
struct ViewerArgs {
    /// The fleet's name.
    #[arg(long)]
    fleet: String,
    /// A router or peer of the fleet to connect through (e.g. the endpoint
    /// `bestshot sim` writes to DIR/endpoint.txt).
    #[arg(long, required_unless_present = "zenoh")]
    connect: Vec<String>,
    /// A Zenoh section to join with (a secured fleet: the viewer's
    /// zenoh.toml from `bestshot deploy`, with its certificate).
    #[arg(long)]
    zenoh: Option<PathBuf>,
}

impl ViewerArgs {
    /// The fleet's name and the Zenoh parameters to join it with.
    fn join(&self) -> anyhow::Result<(bestshot_proto::keys::Name, bestshot_link::fleet::ZenohParams)> {
        let fleet = bestshot_proto::keys::Name::new("--fleet", &self.fleet)?;
        Ok((fleet, bestshot::status::client_params(&self.connect, self.zenoh.as_deref())?))
    }
}

#[derive(Debug, clap::Args)]
struct DashboardArgs {
    #[command(flatten)]
    viewer: ViewerArgs,
    /// Where to serve the page: loopback unless told otherwise (port 0:
    /// any free port).
    #[arg(long, default_value = "127.0.0.1:8080", value_name = "ADDR:PORT")]
    listen: std::net::SocketAddr,
}

#[derive(Debug, clap::Args)]
struct StatusArgs {
    #[command(flatten)]
    viewer: ViewerArgs,
    /// Print the JSON reply instead of a table.
    #[arg(long)]
    json: bool,
    /// What to ask for: fleet (a table, or JSON), or coverage, map, photos
    /// or target (JSON; see the README for the schemas).
    #[arg(long, default_value = "fleet", value_parser = ["fleet", "coverage", "map", "photos", "target"])]
    topic: String,
    /// `watch`: seconds between refreshes.
    #[arg(long, default_value_t = 1.0)]
    interval: f64,
}

#[derive(Debug, clap::Args)]
struct AgentArgs {
    /// Configuration (TOML): fleet, id, mission, seed, [zenoh], [sensor].
    #[arg(long)]
    config: PathBuf,
}

#[derive(Debug, clap::Args)]
struct FloodArgs {
    /// The flooded robot's agent configuration (TOML): fleet, id, [zenoh].
    #[arg(long)]
    config: PathBuf,
    /// How many times each message goes out in all (2 to 1000).
    #[arg(long, default_value_t = 10)]
    times: u32,
}

#[derive(Debug, clap::Args)]
struct JudgeArgs {
    /// The scenario the robots are simulated in.
    #[arg(long)]
    scenario: PathBuf,
    /// The fleet's name.
    #[arg(long)]
    fleet: String,
    /// The robots to judge, comma-separated (r0,r1,...).
    #[arg(long, value_delimiter = ',', required = true)]
    robots: Vec<String>,
    /// How to join the fleet: a Zenoh section (a viewer's zenoh.toml).
    #[arg(long)]
    zenoh: PathBuf,
    /// This judge's id on the network.
    #[arg(long, default_value = "judge")]
    id: String,
    /// End the mission when the judge sees this much true coverage (a
    /// fraction in (0, 1]), for experiments. By default the mission ends
    /// when every robot has declared itself done by its own belief.
    #[arg(long, value_name = "FRACTION", value_parser = parse_fraction)]
    stop_at_coverage: Option<f64>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, clap::Args)]
struct RouterArgs {
    /// A Zenoh configuration (JSON5), e.g. DIR/<base host>/router.json5 from `bestshot deploy`.
    #[arg(long)]
    config: PathBuf,
}

#[derive(Debug, clap::Args)]
struct CertsArgs {
    /// The fleet file (deploy/fleets/example.toml).
    #[arg(long)]
    fleet: PathBuf,
    /// Where the CA and certificates go (an existing CA there is kept).
    #[arg(long)]
    out: PathBuf,
    /// Re-issue this node's certificate only, with the existing CA.
    #[arg(long)]
    only: Option<String>,
}

#[derive(Debug, clap::Args)]
struct DeployArgs {
    /// The fleet file (deploy/fleets/example.toml).
    #[arg(long)]
    fleet: PathBuf,
    /// The certificates `bestshot certs` made (default: OUT/certs).
    #[arg(long)]
    certs: Option<PathBuf>,
    /// Where every host's files go (OUT/<host>/).
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, clap::Args)]
struct SimRobotArgs {
    /// Configuration (TOML): fleet, id, scenario, start, time_scale,
    /// epoch_ns, photos, seed, [zenoh], [sensor].
    #[arg(long)]
    config: PathBuf,
}

#[derive(Debug, clap::Args)]
struct CoordinatorArgs {
    /// Configuration (TOML): fleet, mission, [zenoh].
    #[arg(long)]
    config: PathBuf,
}

#[derive(Debug, clap::Args)]
struct StudyArgs {
    /// Scenario file (TOML, 2D); the built-in paper-2d scenario if omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Number of PSO seeds (1, 2, ... N).
    #[arg(long, default_value_t = 20)]
    seeds: u64,
    /// Grid step of the brute-force search, metres.
    #[arg(long, default_value_t = 0.25)]
    step: f64,
    /// A grid local maximum with G at least this fraction of the best counts
    /// as an equivalent optimum.
    #[arg(long, default_value_t = 0.99)]
    equivalent: f64,
    /// Grid step of the fixed reference: each basin's best point on a grid
    /// of this step over a 5 m square around its grid maximum, metres
    /// (at least 0.01, at most --step).
    #[arg(long, default_value_t = 0.05)]
    reference_step: f64,
    /// PSO iterations of each solve, instead of the mission's
    /// `[mission.pso] iterations` (to compare searches at one solve cost).
    #[arg(long)]
    iterations: Option<usize>,
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// Scenario file (TOML); the built-in paper-2d scenario if omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// The photographing strategy (`--planner` is an older name of it).
    #[arg(long, alias = "planner", value_enum, default_value_t = StrategyArg::Bestshot)]
    strategy: StrategyArg,
    /// Random seed (PSO, planners, sensor noise).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// End the mission when the judge sees this much true coverage (a
    /// fraction in (0, 1]), for experiments. By default the mission ends
    /// when every robot has declared itself done by its own belief.
    #[arg(long, value_name = "FRACTION", value_parser = parse_fraction)]
    stop_at_coverage: Option<f64>,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum StrategyArg {
    /// The paper's method: PSO over G, photos only at the best viewpoints.
    Bestshot,
    /// Baseline: sampling-based frontier next-best-view exploration, a photo at every step.
    Frontier,
    /// Baseline: a predetermined orbit around the target, a photo every 30 degrees.
    Orbit,
}

#[derive(Debug, clap::Args)]
struct PlanArgs {
    /// Scenario file (TOML); the built-in paper-2d scenario if omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Start, comma-separated: `x,y` (2D) or `x,y,z` (3D).
    #[arg(long, value_name = "X,Y[,Z]")]
    from: String,
    /// Goal, comma-separated.
    #[arg(long, value_name = "X,Y[,Z]")]
    to: String,
    /// 2D: the vehicle's heading at the start, degrees (default: facing the goal).
    #[arg(long, value_name = "DEG")]
    heading: Option<f64>,
    /// 3D: grow the RRT* tree for this many seconds (default: the
    /// mission's iteration budget, as a robot plans).
    #[arg(long, value_name = "S", value_parser = parse_seconds)]
    time_budget: Option<std::time::Duration>,
    /// The planner's seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also find the shortest path on a lattice of this spacing (metres;
    /// Lazy Theta*, shortcut) and print the planner's length against it.
    #[arg(long, value_name = "M")]
    optimum_step: Option<f64>,
    /// Write the waypoints as CSV (`path,x,y[,z]`).
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Draw the path(s) over the true obstacles as PNG.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Print the result as JSON instead of text.
    #[arg(long)]
    json: bool,
}

fn parse_seconds(s: &str) -> Result<std::time::Duration, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
        return Err(format!("{v} is not in (0, 3600] seconds"));
    }
    Ok(std::time::Duration::from_secs_f64(v))
}

#[derive(Debug, clap::Args)]
struct PhotoArgs {
    /// Scenario file (TOML); the built-in paper-2d scenario if omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Camera position, comma-separated: `x,y` (2D) or `x,y,z` (3D).
    #[arg(long, value_name = "X,Y[,Z]")]
    from: String,
    /// Point the camera looks at (default: the target's centroid).
    #[arg(long, value_name = "X,Y[,Z]")]
    look_at: Option<String>,
    /// Output PNG file.
    #[arg(long)]
    out: PathBuf,
    /// Image width in pixels.
    #[arg(long, default_value_t = 640)]
    width: usize,
    /// Image height in pixels.
    #[arg(long, default_value_t = 480)]
    height: usize,
}

#[derive(Debug, clap::Args)]
struct HeatmapArgs {
    /// Scenario file (TOML); the built-in paper-2d scenario if omitted.
    #[arg(long)]
    scenario: Option<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Grid step in metres (default: the scenario's `heatmap.step`).
    #[arg(long)]
    step: Option<f64>,
    /// 3D: the axis held fixed by the slice plane (default: the scenario's).
    #[arg(long, value_enum)]
    slice_axis: Option<Axis>,
    /// 3D: the coordinate of the slice plane (default: the scenario's, or the world's middle).
    #[arg(long)]
    slice_at: Option<f64>,
    /// Scoring implementation: the fast path, or the paper's reference
    /// (Algorithm 1 over every coordinate and the exact dense GP).
    #[arg(long, value_enum, default_value_t = MethodArg::Fast)]
    method: MethodArg,
    /// Camera orientations tried per angle in each cell, within the
    /// mission's `[mission.aim]` offsets (1: the camera looks at the
    /// look-at point, as in the paper).
    #[arg(long, default_value_t = 7)]
    aim_steps: usize,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Axis {
    X,
    Y,
    Z,
}

#[derive(Debug, Clone, Copy, ValueEnum, PartialEq, Eq)]
enum MethodArg {
    Fast,
    Reference,
}

fn main() -> anyhow::Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        // Colours for a terminal only: agents' logs are files.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Heatmap(args) => run_heatmap(args),
        Command::Photo(args) => run_photo(args),
        Command::Plan(args) => run_plan(args),
        Command::Run(args) => run_mission(args),
        Command::PsoStudy(args) => run_study(args),
        Command::Sim(args) => runtime()?.block_on(run_sim(args)),
        Command::Agent(args) => runtime()?.block_on(run_agent(args)),
        Command::Flood(args) => runtime()?.block_on(async {
            let config = bestshot_link::config::AgentConfig::load(&args.config)?;
            bestshot::flood::run(&config, args.times, shutdown_signal()).await.map(|_| ())
        }),
        Command::SimRobot(args) => runtime()?.block_on(run_sim_robot(args)),
        Command::Router(args) => runtime()?.block_on(run_router(args)),
        Command::Judge(args) => runtime()?.block_on(run_judge(args)),
        Command::Certs(args) => {
            let fleet = bestshot::deployment::fleet_file::FleetFile::load(&args.fleet)?;
            let written = bestshot::deployment::certs::make(&fleet, &args.out, args.only.as_deref())?;
            for f in &written {
                println!("{}", f.display());
            }
            info!("{} files written under {}", written.len(), args.out.display());
            Ok(())
        }
        Command::Deploy(args) => {
            let fleet = bestshot::deployment::fleet_file::FleetFile::load(&args.fleet)?;
            let certs = args.certs.clone().unwrap_or_else(|| args.out.join("certs"));
            for h in bestshot::deployment::deploy(&fleet, &certs, &args.out)? {
                println!("{}: {} ({})", h.host, h.dir.display(), h.files.join(", "));
            }
            Ok(())
        }
        Command::Status(args) => runtime()?.block_on(run_status(args, false)),
        Command::Watch(args) => runtime()?.block_on(run_status(args, true)),
        Command::Dashboard(args) => runtime()?.block_on(run_dashboard(args)),
        Command::Coordinator(args) => runtime()?.block_on(async {
            let config = bestshot_link::config::CoordinatorConfig::load(&args.config)?;
            bestshot_coordinator::service::run(config, shutdown_signal()).await
        }),
    }
}

fn run_heatmap(args: HeatmapArgs) -> anyhow::Result<()> {
    let world = load_world(args.scenario.as_deref())?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
    let method = match args.method {
        MethodArg::Fast => Method::Fast,
        MethodArg::Reference => Method::Reference,
    };
    let request = heatmap::Request {
        step: args.step,
        slice_axis: args.slice_axis.map(|a| match a {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
        }),
        slice_at: args.slice_at,
        method,
        aim_steps: args.aim_steps,
        out: args.out.clone(),
    };
    match &world {
        AnyWorld::D2(w) => heatmap::run(w, &request),
        AnyWorld::D3(w) => heatmap::run(w, &request),
    }
}

/// The async runtime of the fleet commands (multi-thread: zenoh needs it).
fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread().enable_all().build()?)
}

/// Resolves on SIGINT or SIGTERM.
async fn shutdown_signal() {
    let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(s) => s,
        Err(_) => return std::future::pending().await,
    };
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term.recv() => {}
    }
}

async fn run_status(args: StatusArgs, watch: bool) -> anyhow::Result<()> {
    let (fleet, params) = args.viewer.join()?;
    anyhow::ensure!(args.interval.is_finite() && args.interval >= 0.1, "--interval: {} is below 0.1 s", args.interval);
    let topic = bestshot_proto::keys::StatusTopic::parse(&args.topic)
        .ok_or_else(|| anyhow::anyhow!("--topic: {:?} is not fleet, coverage, map, photos or target", args.topic))?;
    loop {
        if args.json || topic != bestshot_proto::keys::StatusTopic::Fleet {
            let bytes = bestshot::status::query_json(&fleet, &params, topic).await?;
            println!("{}", String::from_utf8_lossy(&bytes));
        } else {
            let status = bestshot::status::query(&fleet, &params).await?;
            if watch {
                print!("\x1b[2J\x1b[H");
            }
            print!("{}", bestshot::status::table(&status));
        }
        if !watch {
            return Ok(());
        }
        tokio::select! {
            _ = shutdown_signal() => return Ok(()),
            _ = tokio::time::sleep(std::time::Duration::from_secs_f64(args.interval)) => {}
        }
    }
}

async fn run_dashboard(args: DashboardArgs) -> anyhow::Result<()> {
    let (fleet, zenoh) = args.viewer.join()?;
    let d =
        bestshot::dashboard::start(bestshot::dashboard::DashboardOptions { fleet, zenoh, listen: args.listen }).await?;
    println!("dashboard: {}", d.url());
    shutdown_signal().await;
    Ok(())
}

/// A `--stop-at-coverage` value: a fraction in (0, 1].
fn parse_fraction(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("{s:?} is not a number"))?;
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!("{v} is not a fraction in (0, 1]"))
    }
}

/// Loads the world; `--stop-at-coverage`, if given, replaces the
/// scenario's `robot.coverage_goal`.
fn load_world_stopping(
    scenario: Option<&std::path::Path>,
    stop: Option<f64>,
) -> Result<bestshot_sim::AnyWorld, bestshot_sim::SpecError> {
    let mut world = load_world(scenario)?;
    if stop.is_some() {
        world.set_coverage_goal(stop);
    }
    Ok(world)
}

async fn run_judge(args: JudgeArgs) -> anyhow::Result<()> {
    let world = load_world_stopping(Some(&args.scenario), args.stop_at_coverage)?;
    let fleet = bestshot_proto::keys::Name::new("--fleet", &args.fleet)?;
    let id = bestshot_proto::keys::Name::new("--id", &args.id)?;
    let robots =
        args.robots.iter().map(|r| bestshot_proto::keys::Name::new("--robots", r)).collect::<Result<Vec<_>, _>>()?;
    let params = bestshot::status::client_params(&[], Some(&args.zenoh))?;
    let report = match &world {
        AnyWorld::D2(w) => bestshot::fleet_sim::judge_fleet(w, &params, fleet, id, &robots, &args.out).await?,
        AnyWorld::D3(w) => bestshot::fleet_sim::judge_fleet(w, &params, fleet, id, &robots, &args.out).await?,
    };
    let path = args.out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    info!(
        "judged {} robots: {} photos, coverage {:.1} %, {:.0} s; wrote {}",
        report.robots.len(),
        report.photos.len(),
        100.0 * report.coverage,
        report.mission_time_s,
        path.display()
    );
    Ok(())
}

async fn run_router(args: RouterArgs) -> anyhow::Result<()> {
    let config = zenoh::Config::from_file(&args.config)
        .map_err(|e| anyhow::anyhow!("{}: not a Zenoh configuration: {e}", args.config.display()))?;
    // Name a TLS file that is missing before Zenoh does, less clearly.
    for key in ["root_ca_certificate", "listen_certificate", "listen_private_key"] {
        if let Ok(v) = config.get_json(&format!("transport/link/tls/{key}")) {
            if let Ok(Some(path)) = serde_json::from_str::<Option<String>>(&v) {
                std::fs::read(&path).map_err(|e| {
                    anyhow::anyhow!("{}: transport.link.tls.{key}: {path}: cannot read: {e}", args.config.display())
                })?;
            }
        }
    }
    let session = zenoh::open(config).await.map_err(|e| anyhow::anyhow!("{}: zenoh: {e}", args.config.display()))?;
    info!("router {} listening on {:?}", session.zid(), session.info().locators().await);
    shutdown_signal().await;
    session.close().await.map_err(|e| anyhow::anyhow!("zenoh: {e}"))?;
    Ok(())
}

async fn run_sim_robot(args: SimRobotArgs) -> anyhow::Result<()> {
    let config = bestshot::fleet_sim::SimRobotConfig::load(&args.config)?;
    bestshot::fleet_sim::run_robot(config, shutdown_signal()).await
}

async fn run_agent(args: AgentArgs) -> anyhow::Result<()> {
    let config = bestshot_link::config::AgentConfig::load(&args.config)?;
    bestshot_agent::service::run(config, shutdown_signal()).await
}

async fn run_sim(args: SimArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
    anyhow::ensure!(
        args.hold.is_finite() && (0.0..=3600.0).contains(&args.hold),
        "--hold: {} is not in [0, 3600] s",
        args.hold
    );
    let world = load_world_stopping(args.scenario.as_deref(), args.stop_at_coverage)?;
    let fleet_name = args.fleet.clone().unwrap_or_else(bestshot::fleet_sim::default_fleet_name);
    let fleet = bestshot_proto::keys::Name::new("--fleet", &fleet_name)?;
    let options = bestshot::fleet_sim::SimOptions {
        robots: args.robots,
        seed: args.seed,
        fleet,
        exe: bestshot::fleet_sim::current_exe()?,
        out: args.out.clone(),
        hold_s: args.hold,
        shared_start: args.shared_start,
        faults: args.faults.clone(),
        record_frames: args.record_frames,
        sensor: args.sensor,
        free_running: args.free_running.then_some(args.time_scale),
        dashboard: args.dashboard.then_some(args.dashboard_listen),
        resend_after: std::time::Duration::try_from_secs_f64(args.resend_after)
            .ok()
            .filter(|d| (0.01..=60.0).contains(&d.as_secs_f64()))
            .with_context(|| format!("--resend-after: {} is not in [0.01, 60] s", args.resend_after))?,
    };
    let report = match &world {
        AnyWorld::D2(w) => bestshot::fleet_sim::run(w, &options).await?,
        AnyWorld::D3(w) => bestshot::fleet_sim::run(w, &options).await?,
    };
    let path = args.out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    info!(
        "{} robots: {} photos ({} duplicates), coverage {:.1} %, {:.0} s simulated in {:.1} s; wrote {}",
        report.robots.len(),
        report.photos.len(),
        report.duplicate_photos,
        100.0 * report.coverage,
        report.mission_time_s,
        report.wall_time_s,
        path.display()
    );
    Ok(())
}

fn run_study(args: StudyArgs) -> anyhow::Result<()> {
    let world = match load_world(args.scenario.as_deref())? {
        AnyWorld::D2(w) => w,
        AnyWorld::D3(w) => anyhow::bail!("{}: pso-study takes a 2D scenario", w.path.display()),
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
    let mut pso = world.mission.spec.mission.pso;
    if let Some(iterations) = args.iterations {
        anyhow::ensure!((1..=100_000).contains(&iterations), "--iterations: {iterations} is not in 1..=100000");
        pso.iterations = iterations;
    }
    let progress = |done: usize, total: usize| info!("brute-force grid: {done}/{total} viewpoints");
    let grids = bestshot::study::StudyGrids {
        step: args.step,
        reference_step: args.reference_step,
        equivalent: args.equivalent,
    };
    let report = bestshot::study::run(&world, pso, 1..args.seeds + 1, grids, &progress)?;
    info!(
        "optimum G {:.3} at ({:.2}, {:.2}); {} equivalent optima",
        report.optimum_g,
        report.optimum[0],
        report.optimum[1],
        report.equivalent_optima.len()
    );
    info!(
        "{} seeds: distance to the argmax {:.4} +- {:.4} m, to the nearest equivalent optimum {:.4} +- {:.4} m, G/G* {:.4} +- {:.4}",
        report.seeds.len(),
        report.distance_to_argmax_m.0,
        report.distance_to_argmax_m.1,
        report.distance_to_nearest_optimum_m.0,
        report.distance_to_nearest_optimum_m.1,
        report.g_ratio.0,
        report.g_ratio.1
    );
    info!(
        "against the fixed reference ({} optima, {} viewpoints at {} m): distance {:.4} +- {:.4} m, G/G* {:.4} +- {:.4}",
        report.reference_optima.len(),
        report.reference_evaluations,
        report.reference_step_m,
        report.distance_to_reference_m.0,
        report.distance_to_reference_m.1,
        report.g_ratio_reference.0,
        report.g_ratio_reference.1
    );
    let path = args.out.join("study.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    info!("wrote {}", path.display());
    Ok(())
}

fn run_mission(args: RunArgs) -> anyhow::Result<()> {
    let world = load_world_stopping(args.scenario.as_deref(), args.stop_at_coverage)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
    let strategy = match args.strategy {
        StrategyArg::Bestshot => Strategy::Bestshot,
        StrategyArg::Frontier => Strategy::Frontier,
        StrategyArg::Orbit => Strategy::Orbit,
    };
    let report = match &world {
        AnyWorld::D2(w) => bestshot::run::run(w, strategy, args.seed, &args.out)?,
        AnyWorld::D3(w) => bestshot::run::run(w, strategy, args.seed, &args.out)?,
    };
    info!(
        "{} photos, coverage {:.1} %, path {:.1} m, {:.0} s simulated in {:.2} s; wrote {}",
        report.photos.len(),
        100.0 * report.coverage,
        report.path_length_m,
        report.mission_time_s,
        report.wall_time_s,
        args.out.join("report.json").display()
    );
    Ok(())
}

fn run_plan(args: PlanArgs) -> anyhow::Result<()> {
    let world = load_world(args.scenario.as_deref())?;
    let req = bestshot::plan::Request {
        from: args.from,
        to: args.to,
        heading_deg: args.heading,
        time_budget: args.time_budget,
        seed: args.seed,
        optimum_step: args.optimum_step,
        csv: args.csv.clone(),
        png: args.png.clone(),
    };
    let outcome = match &world {
        AnyWorld::D2(w) => bestshot::plan::run2(w, &req)?,
        AnyWorld::D3(w) => bestshot::plan::run3(w, &req)?,
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&outcome)?);
    } else {
        print!("{}", bestshot::plan::summary(&outcome));
    }
    for (what, file) in [("CSV", &args.csv), ("PNG", &args.png)] {
        if let Some(f) = file {
            info!("wrote {what} {}", f.display());
        }
    }
    Ok(())
}

fn run_photo(args: PhotoArgs) -> anyhow::Result<()> {
    anyhow::ensure!(
        (1..=8192).contains(&args.width) && (1..=8192).contains(&args.height),
        "--width/--height: {} x {} is not in 1..=8192",
        args.width,
        args.height
    );
    let world = load_world(args.scenario.as_deref())?;
    let photo = match &world {
        AnyWorld::D2(w) => bestshot::photo::render(w, &args.from, args.look_at.as_deref(), args.width, args.height)?,
        AnyWorld::D3(w) => bestshot::photo::render(w, &args.from, args.look_at.as_deref(), args.width, args.height)?,
    };
    bestshot::viz::Canvas::from_rgb(photo.width, photo.height, photo.rgb)?.save_png(&args.out)?;
    info!("wrote {} ({} target pixels)", args.out.display(), photo.target_pixels);
    Ok(())
}
