//! `bestshot heatmap`: score every viewpoint on a grid, like the paper's
//! Figs. 7 and 8, and write `heatmap.csv` and `heatmap.png`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context;
use bestshot_core::aim::AimParams;
use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_core::scorer::{Method, Score, Scorer};
use bestshot_sim::World;
use rayon::prelude::*;
use tracing::info;

use crate::viz::{colors, viridis, Canvas};

/// Which grid to score.
#[derive(Debug, Clone, Copy)]
pub struct HeatmapOptions {
    /// Grid step, metres.
    pub step: f64,
    /// 3D: the axis held fixed (0 = x, 1 = y, 2 = z).
    pub slice_axis: usize,
    /// 3D: the fixed coordinate.
    pub slice_at: f64,
    /// Orientations tried per angle in each cell ([`AimParams::best_on_grid`]);
    /// 1 keeps the camera on the look-at point.
    pub aim_steps: usize,
}

/// The scored grid.
#[derive(Debug, Clone)]
pub struct Heatmap<const D: usize> {
    /// The two world axes spanned by the grid (u, v).
    pub axes: [usize; 2],
    /// Number of cells along u and v.
    pub n: [usize; 2],
    /// Viewpoint of every cell, row-major (v outer).
    pub positions: Vec<Vector<D>>,
    /// Score of every cell with its best orientation, `None` where the
    /// viewpoint is inside an obstacle or the target.
    pub scores: Vec<Option<Score>>,
    /// Unit viewing direction of every cell's best orientation (zero where
    /// masked).
    pub directions: Vec<Vector<D>>,
    /// The look-at point orientations are offsets from.
    pub look_at: Vector<D>,
    /// Options used.
    pub options: HeatmapOptions,
}

impl<const D: usize> Heatmap<D> {
    /// Index and score of the best cell.
    pub fn best(&self) -> Option<(usize, Score)> {
        self.scores
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.map(|s| (i, s)))
            .max_by(|a, b| a.1.g.total_cmp(&b.1.g).then(b.0.cmp(&a.0)))
    }
}

/// Scores the grid, each cell with the best orientation `aim` allows on a
/// grid of `options.aim_steps` offsets per angle. `progress(done, total)` is
/// called after each band of rows.
pub fn compute<const D: usize>(
    world: &World<D>,
    scorer: &Scorer<D>,
    aim: &AimParams,
    options: HeatmapOptions,
    progress: &dyn Fn(usize, usize),
) -> anyhow::Result<Heatmap<D>> {
    let axes = if D == 2 {
        [0, 1]
    } else {
        match options.slice_axis {
            0 => [1, 2],
            1 => [0, 2],
            _ => [0, 1],
        }
    };
    let mut n = [0usize; 2];
    for k in 0..2 {
        let a = axes[k];
        n[k] = ((world.mission.hi[a] - world.mission.lo[a]) / options.step).floor() as usize;
        anyhow::ensure!(n[k] >= 1 && n[k] <= 4000, "heatmap step {} gives {} cells on axis {a}", options.step, n[k]);
    }
    let mut positions = Vec::with_capacity(n[0] * n[1]);
    for iv in 0..n[1] {
        for iu in 0..n[0] {
            let mut p = (world.mission.lo + world.mission.hi) / 2.0;
            if D == 3 {
                p[options.slice_axis] = options.slice_at;
            }
            p[axes[0]] = world.mission.lo[axes[0]] + (iu as f64 + 0.5) * options.step;
            p[axes[1]] = world.mission.lo[axes[1]] + (iv as f64 + 0.5) * options.step;
            positions.push(p);
        }
    }
    let look_at = scorer.default_look_at();
    let total = positions.len();
    let mut scores = Vec::with_capacity(total);
    let mut directions = Vec::with_capacity(total);
    let band = (total / 20).max(n[0]);
    for chunk in positions.chunks(band) {
        let part: Vec<Option<(Score, Vector<D>)>> = chunk
            .par_iter()
            .map(|p| {
                if world.truth.state(p) == CellState::Occupied || world.inside_target(p) || *p == look_at {
                    return Ok(None);
                }
                let (at, s) = aim.best_on_grid(scorer, p, &look_at, options.aim_steps)?;
                Ok::<_, anyhow::Error>(Some((s, at - p)))
            })
            .collect::<Result<_, _>>()?;
        for cell in part {
            scores.push(cell.map(|c| c.0));
            directions.push(cell.map_or(Vector::<D>::zeros(), |c| c.1));
        }
        progress(scores.len(), total);
    }
    Ok(Heatmap { axes, n, positions, scores, directions, look_at, options })
}

/// Writes `x,y[,z],valid,G,gamma_d,gamma_s,gain,target_hits,dir_x,dir_y[,dir_z]`
/// (the best orientation's unit viewing direction); masked cells have
/// `valid = 0` and empty score fields.
pub fn write_csv<const D: usize>(map: &Heatmap<D>, path: &Path) -> anyhow::Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let (coords, dirs) = if D == 2 { ("x,y", "dir_x,dir_y") } else { ("x,y,z", "dir_x,dir_y,dir_z") };
    writeln!(w, "{coords},valid,G,gamma_d,gamma_s,gain,target_hits,{dirs}")?;
    for ((p, s), dir) in map.positions.iter().zip(&map.scores).zip(&map.directions) {
        let c: Vec<String> = p.iter().map(|v| format!("{v:.3}")).collect();
        match s {
            Some(s) => {
                let d: Vec<String> = dir.iter().map(|v| format!("{v:.4}")).collect();
                writeln!(
                    w,
                    "{},1,{:.6},{:.6},{:.6},{:.6},{},{}",
                    c.join(","),
                    s.g,
                    s.gamma_d,
                    s.gamma_s,
                    s.gain,
                    s.target_hits,
                    d.join(",")
                )?
            }
            None => writeln!(w, "{},0,,,,,{}", c.join(","), ",".repeat(D - 1))?,
        }
    }
    w.flush().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// Renders the heatmap: G in viridis, obstacles dark grey, the target red,
/// masked cells light grey, the best orientation as an arrow in every few
/// cells (its projection on the picture's plane), the best cell marked, a
/// colour scale and a title.
pub fn render_png<const D: usize>(map: &Heatmap<D>, world: &World<D>, path: &Path) -> anyhow::Result<()> {
    let [nu, nv] = map.n;
    let scale = ((760 / nu.max(nv)).max(1)) as i64;
    let (margin, top, bar_w) = (40i64, 50i64, 110i64);
    let (w, h) = (nu as i64 * scale, nv as i64 * scale);
    let mut c = Canvas::new((w + 2 * margin + bar_w) as usize, (h + top + margin) as usize, colors::WHITE);
    let g_max = map.scores.iter().flatten().map(|s| s.g).fold(0.0, f64::max);
    let step = map.options.step;
    let [au, av] = map.axes;
    let to_px = |u: f64, v: f64| -> (f64, f64) {
        let x = margin as f64 + (u - world.mission.lo[au]) / step * scale as f64;
        let y = (top + h) as f64 - (v - world.mission.lo[av]) / step * scale as f64;
        (x, y)
    };
    for iv in 0..nv {
        for iu in 0..nu {
            let col = match map.scores[iv * nu + iu] {
                Some(s) => viridis(if g_max > 0.0 { s.g / g_max } else { 0.0 }),
                None => colors::MASKED,
            };
            let x0 = margin + iu as i64 * scale;
            let y0 = top + h - (iv as i64 + 1) * scale;
            c.fill_rect(x0, y0, x0 + scale, y0 + scale, col);
        }
    }
    // Obstacles: true occupied cells in the plane of the picture.
    let res = world.truth.resolution_value();
    for o in world.truth.occupied_centers() {
        if D == 3 && (o[map.options.slice_axis] - map.options.slice_at).abs() > res / 2.0 + 1e-9 {
            continue;
        }
        let (x0, y0) = to_px(o[au] - res / 2.0, o[av] + res / 2.0);
        let (x1, y1) = to_px(o[au] + res / 2.0, o[av] - res / 2.0);
        c.fill_rect(x0.floor() as i64, y0.floor() as i64, x1.ceil() as i64, y1.ceil() as i64, colors::OBSTACLE);
    }
    // Target points near the plane.
    let t_res = world.mission.target.resolution;
    let dot = (scale as f64 * t_res / step / 2.0).clamp(1.0, 3.0);
    for p in &world.mission.target.points {
        if D == 3 && (p[map.options.slice_axis] - map.options.slice_at).abs() > t_res {
            continue;
        }
        let (x, y) = to_px(p[au], p[av]);
        c.disc(x, y, dot, colors::TARGET);
    }
    // Arrows at least 14 px apart, each as long as the in-plane part of
    // its direction (a camera looking across the plane draws a short one).
    let every = (14 / scale).max(1) as usize;
    let len = 0.45 * (every as i64 * scale) as f64;
    for iv in (every / 2..nv).step_by(every) {
        for iu in (every / 2..nu).step_by(every) {
            let i = iv * nu + iu;
            if map.scores[i].is_none() {
                continue;
            }
            let (p, d) = (map.positions[i], map.directions[i]);
            let (x, y) = to_px(p[au], p[av]);
            let (dx, dy) = (d[au] * len, -d[av] * len);
            arrow(&mut c, x - 0.5 * dx, y - 0.5 * dy, x + 0.5 * dx, y + 0.5 * dy, colors::WHITE);
        }
    }
    let (lx, ly) = to_px(map.look_at[au], map.look_at[av]);
    c.disc(lx, ly, 3.0, colors::BLACK);
    let mut title = format!("{}: G heatmap", world.scenario.name);
    if let Some((i, s)) = map.best() {
        let p = map.positions[i];
        let (x, y) = to_px(p[au], p[av]);
        c.marker(x, y, 7.0, colors::MARKER);
        let coords: Vec<String> = p.iter().map(|v| format!("{v:.1}")).collect();
        title = format!("{title}  best ({}) G={:.1}", coords.join(", "), s.g);
    }
    c.text(margin, 12, &title, 2, colors::BLACK);
    if D == 3 {
        let axis = ["x", "y", "z"][map.options.slice_axis];
        c.text(margin, 32, &format!("slice {axis} = {:.2}", map.options.slice_at), 1, colors::BLACK);
    }
    // Colour scale.
    let bx = margin + w + 20;
    for y in 0..h {
        let t = 1.0 - y as f64 / (h - 1).max(1) as f64;
        c.fill_rect(bx, top + y, bx + 20, top + y + 1, viridis(t));
    }
    c.text(bx + 26, top, &format!("{g_max:.1}"), 1, colors::BLACK);
    c.text(bx + 26, top + h - 7, "0", 1, colors::BLACK);
    c.text(bx, top + h + 8, "G", 2, colors::BLACK);
    c.save_png(path)
}

/// A line from `(x0, y0)` with a head at `(x1, y1)`.
fn arrow(c: &mut Canvas, x0: f64, y0: f64, x1: f64, y1: f64, col: crate::viz::Rgb) {
    c.line(x0, y0, x1, y1, 1, col);
    let (dx, dy) = (x1 - x0, y1 - y0);
    let n = dx.hypot(dy);
    if n < 2.0 {
        c.disc(x1, y1, 1.0, col);
        return;
    }
    let (ux, uy) = (dx / n, dy / n);
    let head = (0.4 * n).min(5.0);
    for side in [-1.0, 1.0] {
        let (hx, hy) = (x1 - head * (ux - side * 0.6 * uy), y1 - head * (uy + side * 0.6 * ux));
        c.line(x1, y1, hx, hy, 1, col);
    }
}

/// What `bestshot heatmap` was asked for (the scenario's `[heatmap]`
/// fills in what is `None`).
#[derive(Debug, Clone)]
pub struct Request {
    /// Grid step, metres.
    pub step: Option<f64>,
    /// 3D: the axis held fixed (0 = x, 1 = y, 2 = z).
    pub slice_axis: Option<usize>,
    /// 3D: the fixed coordinate.
    pub slice_at: Option<f64>,
    /// The fast path or the paper's reference.
    pub method: Method,
    /// Orientations tried per angle in each cell (1: the look-at only).
    pub aim_steps: usize,
    /// Output directory.
    pub out: PathBuf,
}

/// Scores the grid, writes `heatmap.png` and `heatmap.csv`, and logs the best view.
pub fn run<const D: usize>(world: &World<D>, args: &Request) -> anyhow::Result<()> {
    let method = args.method;
    let spec = &world.scenario.truth.heatmap;
    let step = args.step.unwrap_or(spec.step);
    anyhow::ensure!(step.is_finite() && step > 0.0, "--step: {step} is not a positive length");
    let slice_axis = match args.slice_axis {
        Some(a) => a,
        None => ["x", "y", "z"].iter().position(|a| *a == spec.slice_axis).unwrap_or(2),
    };
    let slice_at = if D == 3 {
        let v = args
            .slice_at
            .or(spec.slice_at)
            .unwrap_or((world.mission.lo[slice_axis] + world.mission.hi[slice_axis]) / 2.0);
        anyhow::ensure!(
            v.is_finite() && v >= world.mission.lo[slice_axis] && v <= world.mission.hi[slice_axis],
            "--slice-at: {v} is outside the world [{}, {}]",
            world.mission.lo[slice_axis],
            world.mission.hi[slice_axis]
        );
        v
    } else {
        0.0
    };
    let mut scorer = world.scorer(method)?;
    scorer.set_obstacles(&world.truth);
    info!(
        scenario = %world.scenario.name,
        target_points = world.mission.target.len(),
        rays = scorer.camera().n_rays(),
        ?method,
        "scoring heatmap"
    );
    let start = Instant::now();
    let progress = |done: usize, total: usize| {
        let secs = start.elapsed().as_secs_f64();
        info!("heatmap {done}/{total} cells ({:.0}%), {:.1} s", 100.0 * done as f64 / total as f64, secs);
    };
    anyhow::ensure!((1..=33).contains(&args.aim_steps), "--aim-steps: {} is not in 1..=33", args.aim_steps);
    let aim = world.mission.spec.mission.aim;
    let options = HeatmapOptions { step, slice_axis, slice_at, aim_steps: args.aim_steps };
    let map = compute(world, &scorer, &aim, options, &progress)?;
    let csv = args.out.join("heatmap.csv");
    let png = args.out.join("heatmap.png");
    write_csv(&map, &csv)?;
    render_png(&map, world, &png)?;
    if let Some((i, s)) = map.best() {
        let p: Vec<String> = map.positions[i].iter().map(|v| format!("{v:.2}")).collect();
        info!(
            "best viewpoint ({}) G={:.3} gamma_d={:.3} gamma_s={:.3} gain={:.1} of {} target points",
            p.join(", "),
            s.g,
            s.gamma_d,
            s.gamma_s,
            s.gain,
            world.mission.target.len()
        );
    }
    info!("wrote {} and {}", png.display(), csv.display());
    Ok(())
}
