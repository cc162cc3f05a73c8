//! `bestshot plan`: one path with the mission's planner (hybrid A* in 2D,
//! RRT* in 3D) against the scenario's true obstacles, with the collision
//! rules a robot flies by (the mission's margin, the target's keep-out
//! cells, the operating box), and its length, planning time and clearance;
//! optionally against the shortest path a fine lattice search finds
//! ([`bestshot_core::shortest`]).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{cell_key, cells_near, OccupancyQuery, StaticOccupancy};
use bestshot_core::plan::{hybrid_astar, rrt_star_until, Collision, RrtStarParams};
use bestshot_core::shortest::{clearance, lattice_shortest_path, path_length};
use bestshot_sim::World;
use serde::Serialize;

use crate::photo::parse_point;
use crate::viz::{colors, Canvas};

/// What to plan and what to write.
#[derive(Debug, Clone)]
pub struct Request {
    /// Start, `x,y[,z]`.
    pub from: String,
    /// Goal, `x,y[,z]`.
    pub to: String,
    /// 2D: the vehicle's heading at the start, degrees (default: facing the goal).
    pub heading_deg: Option<f64>,
    /// 3D: grow the RRT* tree for this long (default: the mission's iteration budget).
    pub time_budget: Option<Duration>,
    /// The planner's seed.
    pub seed: u64,
    /// Also search the lattice of this spacing for the shortest path.
    pub optimum_step: Option<f64>,
    /// Waypoints as CSV.
    pub csv: Option<PathBuf>,
    /// A picture of the path(s).
    pub png: Option<PathBuf>,
}

/// One planned path, measured.
#[derive(Debug, Clone, Serialize)]
pub struct Measured {
    /// Which planner.
    pub planner: String,
    /// Length, metres.
    pub length_m: f64,
    /// Wall time, seconds.
    pub time_s: f64,
    /// Smallest distance to a true obstacle cell or target point, metres.
    pub clearance_m: f64,
    /// Waypoints, start first.
    pub waypoints: Vec<Vec<f64>>,
}

/// What `bestshot plan` found.
#[derive(Debug, Clone, Serialize)]
pub struct Outcome {
    /// The mission's planner.
    pub path: Measured,
    /// The lattice search's path, if asked for.
    pub optimum: Option<Measured>,
    /// `path.length_m / optimum.length_m`.
    pub ratio: Option<f64>,
}

/// The collision rules of a robot on this world: the target's keep-out
/// cells and the operating box (checked against the truth).
#[derive(Debug)]
pub struct Rules<const D: usize> {
    keep_out: bestshot_core::bayes::KeySet<[i64; D]>,
    res: f64,
    /// The operating box's lower corner.
    pub lo: Vector<D>,
    /// The operating box's upper corner.
    pub hi: Vector<D>,
}

impl<const D: usize> Rules<D> {
    /// The rules of `bestshot_agent`'s robots on `world`.
    pub fn new(world: &World<D>) -> Self {
        let spec = &world.mission.spec;
        let res = spec.world.map_resolution;
        let margin = spec.mission.collision.margin;
        let keep_out = cells_near(&world.mission.target.points, res, margin + 0.5 * res * (1.0 + (D as f64).sqrt()));
        // The operating box of `bestshot_agent::build_agent_with`.
        let (mut lo, mut hi) = (world.mission.lo, world.mission.hi);
        if D == 3 {
            lo[2] = world.mission.lo[2] + 0.5;
            hi[2] = world.mission.hi[2].min(world.mission.lo[2] + 30.0);
        }
        Rules { keep_out, res, lo, hi }
    }

    /// Whether `p` is in the target's keep-out.
    pub fn blocked(&self, p: &Vector<D>) -> bool {
        self.keep_out.contains(&cell_key(p, self.res))
    }
}

fn measured<const D: usize>(world: &World<D>, planner: String, path: &[Vector<D>], time: Duration) -> Measured {
    let res = world.truth.resolution_value();
    let obstacles = world.truth.occupied_centers();
    let clear = clearance(path, &obstacles, 0.5 * res, 0.25 * res).min(clearance(
        path,
        &world.mission.target.points,
        0.0,
        0.25 * res,
    ));
    Measured {
        planner,
        length_m: path_length(path),
        time_s: time.as_secs_f64(),
        clearance_m: clear,
        waypoints: path.iter().map(|p| p.iter().copied().collect()).collect(),
    }
}

fn check_ends<const D: usize>(
    world: &World<D>,
    check: &Collision<'_, D, StaticOccupancy<D>>,
    from: &Vector<D>,
    to: &Vector<D>,
) -> anyhow::Result<()> {
    for (name, p) in [("from", from), ("to", to)] {
        anyhow::ensure!(!world.mission.inside_target(p), "--{name}: {:?} is inside the target", p.as_slice());
        anyhow::ensure!(
            check.free(p),
            "--{name}: {:?} is not free (outside the operating box, within the collision margin of an obstacle, or in the target's keep-out)",
            p.as_slice()
        );
    }
    Ok(())
}

/// Plans on a 2D world with hybrid A*.
pub fn run2(world: &World<2>, req: &Request) -> anyhow::Result<Outcome> {
    let (from, to) = (parse_point::<2>("from", &req.from)?, parse_point::<2>("to", &req.to)?);
    let params = world.mission.hybrid_astar()?;
    let rules = Rules::new(world);
    let blocked = |p: &Vector<2>| rules.blocked(p);
    let check = Collision::new(&world.truth, world.mission.spec.mission.collision, &blocked, rules.lo, rules.hi);
    check_ends(world, &check, &from, &to)?;
    if req.time_budget.is_some() {
        tracing::warn!("--time-budget applies to RRT* (3D); hybrid A* searches to its expansion limit");
    }
    let heading = match req.heading_deg {
        Some(h) => h.to_radians(),
        None => (to.y - from.y).atan2(to.x - from.x),
    };
    let t = Instant::now();
    let poses = hybrid_astar(&check, &params, (from, heading), to).context("hybrid A* found no path")?;
    let mut path: Vec<Vector<2>> = poses.iter().map(|p| p.0).collect();
    if path.last().is_some_and(|l| (l - to).norm() > 1e-9) {
        path.push(to);
    }
    let found = measured(world, format!("hybrid A* (turning radius {} m)", params.turning_radius), &path, t.elapsed());
    finish(world, req, &check, from, to, found)
}

/// Plans on a 3D world with the mission's RRT*.
pub fn run3(world: &World<3>, req: &Request) -> anyhow::Result<Outcome> {
    run3_with(world, req, &world.mission.rrt_star()?)
}

/// Plans on a 3D world with RRT* and `params`.
pub fn run3_with(world: &World<3>, req: &Request, params: &RrtStarParams) -> anyhow::Result<Outcome> {
    let (from, to) = (parse_point::<3>("from", &req.from)?, parse_point::<3>("to", &req.to)?);
    let rules = Rules::new(world);
    let blocked = |p: &Vector<3>| rules.blocked(p);
    let check = Collision::new(&world.truth, world.mission.spec.mission.collision, &blocked, rules.lo, rules.hi);
    check_ends(world, &check, &from, &to)?;
    let t = Instant::now();
    let deadline = req.time_budget.map(|b| t + b);
    let path = rrt_star_until(&check, params, from, to, req.seed, deadline).context("RRT* found no path")?;
    let name = match req.time_budget {
        Some(b) => format!("RRT* (seed {}, {:.3} s budget)", req.seed, b.as_secs_f64()),
        None => format!("RRT* (seed {}, {} iterations)", req.seed, params.iterations),
    };
    let found = measured(world, name, &path, t.elapsed());
    finish(world, req, &check, from, to, found)
}

fn finish<const D: usize>(
    world: &World<D>,
    req: &Request,
    check: &Collision<'_, D, StaticOccupancy<D>>,
    from: Vector<D>,
    to: Vector<D>,
    path: Measured,
) -> anyhow::Result<Outcome> {
    let optimum = match req.optimum_step {
        None => None,
        Some(step) => {
            anyhow::ensure!(step.is_finite() && step > 0.0, "--optimum-step: {step} is not a positive length");
            let t = Instant::now();
            let best = lattice_shortest_path(check, from, to, step, 20_000_000)
                .with_context(|| format!("the lattice search ({step} m) found no path"))?;
            Some(measured(world, format!("lattice Theta* ({step} m), shortcut"), &best, t.elapsed()))
        }
    };
    let ratio = optimum.as_ref().map(|o| path.length_m / o.length_m.max(1e-12));
    let outcome = Outcome { path, optimum, ratio };
    if let Some(csv) = &req.csv {
        let mut text = String::from(if D == 3 { "path,x,y,z\n" } else { "path,x,y\n" });
        let rows = std::iter::once(("planner", &outcome.path)).chain(outcome.optimum.iter().map(|o| ("optimum", o)));
        for (name, m) in rows {
            for w in &m.waypoints {
                let coords: Vec<String> = w.iter().map(|c| format!("{c:.4}")).collect();
                text.push_str(&format!("{name},{}\n", coords.join(",")));
            }
        }
        std::fs::write(csv, text).with_context(|| format!("cannot write {}", csv.display()))?;
    }
    if let Some(png) = &req.png {
        draw(world, &outcome, png)?;
    }
    Ok(outcome)
}

/// Top view (and in 3D a side view from the -y side): true obstacles
/// (grey; in 3D a column is grey if any of its cells is occupied), the
/// target (red), the planner's path (blue) and the optimum (green).
fn draw<const D: usize>(world: &World<D>, outcome: &Outcome, png: &std::path::Path) -> anyhow::Result<()> {
    let (lo, hi) = (world.mission.lo, world.mission.hi);
    let views: Vec<(usize, usize)> = if D == 3 { vec![(0, 1), (0, 2)] } else { vec![(0, 1)] };
    let span = |a: usize| hi[a] - lo[a];
    let widest = views.iter().map(|&(a, b)| span(a).max(span(b))).fold(0.0, f64::max);
    let scale = 600.0 / widest;
    let (margin, top) = (20.0, 40.0);
    let panel_w: Vec<f64> = views.iter().map(|&(a, _)| span(a) * scale).collect();
    let height = views.iter().map(|&(_, b)| span(b) * scale).fold(0.0, f64::max);
    let width = panel_w.iter().sum::<f64>() + margin * (views.len() + 1) as f64;
    let mut c = Canvas::new(width as usize, (height + top + margin) as usize, colors::WHITE);
    let res = world.truth.resolution_value();
    let mut x0 = margin;
    for (v, &(a, b)) in views.iter().enumerate() {
        let px = |p: &[f64]| (x0 + (p[a] - lo[a]) * scale, top + (hi[b] - p[b]) * scale);
        c.fill_rect(x0 as i64, top as i64, (x0 + panel_w[v]) as i64, (top + span(b) * scale) as i64, [245, 245, 245]);
        for o in world.truth.occupied_centers() {
            let (x, y) = px(o.as_slice());
            let h = (0.5 * res * scale).max(0.5);
            c.fill_rect((x - h) as i64, (y - h) as i64, (x + h).ceil() as i64, (y + h).ceil() as i64, colors::OBSTACLE);
        }
        for t in &world.mission.target.points {
            let (x, y) = px(t.as_slice());
            c.disc(x, y, 1.5, colors::TARGET);
        }
        let paths =
            std::iter::once((&outcome.path, [30, 90, 220])).chain(outcome.optimum.iter().map(|o| (o, [20, 160, 60])));
        for (m, colour) in paths {
            for w in m.waypoints.windows(2) {
                let (p, q) = (px(&w[0]), px(&w[1]));
                c.line(p.0, p.1, q.0, q.1, 2, colour);
            }
            for w in &m.waypoints {
                let (x, y) = px(w);
                c.disc(x, y, 2.5, colour);
            }
        }
        let axes = ["x", "y", "z"];
        c.text(x0 as i64, (top - 12.0) as i64, &format!("{} right, {} up", axes[a], axes[b]), 1, colors::BLACK);
        x0 += panel_w[v] + margin;
    }
    let mut title = format!("planner {:.2} m (blue)", outcome.path.length_m);
    if let (Some(o), Some(r)) = (&outcome.optimum, outcome.ratio) {
        title.push_str(&format!(", optimum {:.2} m (green), ratio {r:.3}", o.length_m));
    }
    c.text(margin as i64, 8, &title, 2, colors::BLACK);
    c.save_png(png)
}

/// The human-readable summary `bestshot plan` prints.
pub fn summary(o: &Outcome) -> String {
    let mut s = String::new();
    let line = |s: &mut String, m: &Measured, label: &str| {
        s.push_str(&format!(
            "{label:<9}{}: {:.3} m, {} waypoints, {:.3} s, clearance {:.3} m\n",
            m.planner,
            m.length_m,
            m.waypoints.len(),
            m.time_s,
            m.clearance_m
        ));
    };
    line(&mut s, &o.path, "path");
    if let (Some(opt), Some(r)) = (&o.optimum, o.ratio) {
        line(&mut s, opt, "optimum");
        s.push_str(&format!("ratio    path / optimum = {r:.4}\n"));
    }
    s
}
