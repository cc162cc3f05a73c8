//! `map.png`: the map the robots knew at the end (top view; in 3D the
//! highest belief in each column), the true obstacles outlined, the target
//! (green where captured, red where not), and each robot's track and photo
//! viewpoints in its colour.

use std::path::Path;

use bestshot_core::math::Vector;
use bestshot_core::occupancy::{CellState, OccupancyQuery};
use bestshot_sim::World;

use crate::viz::{colors, Canvas};

/// One robot's track on `map.png`.
#[derive(Debug, Clone)]
pub struct Track<const D: usize> {
    /// Positions, in order.
    pub trajectory: Vec<Vector<D>>,
    /// Photo viewpoints and where they looked.
    pub viewpoints: Vec<(Vector<D>, Vector<D>)>,
}

/// Colours of robots' tracks on `map.png`, by robot index.
pub const TRACK_COLOURS: [[u8; 3]; 6] =
    [[30, 90, 220], [200, 40, 160], [20, 150, 150], [230, 120, 0], [110, 60, 200], [120, 120, 20]];

/// Draws `map.png`: the robots' map (`map`), the true obstacles, the target
/// (green where `covered`), and each robot's track and photos in its colour.
pub fn render_map<const D: usize>(
    world: &World<D>,
    map: &bestshot_core::bayes::BayesMap<D>,
    tracks: &[Track<D>],
    covered: &[bool],
    path: &Path,
) -> anyhow::Result<()> {
    let res = world.truth.resolution_value();
    let (nx, ny) = (
        ((world.mission.hi[0] - world.mission.lo[0]) / res).ceil() as usize,
        ((world.mission.hi[1] - world.mission.lo[1]) / res).ceil() as usize,
    );
    let scale = ((800 / nx.max(ny)).max(1)) as i64;
    let (margin, top) = (30i64, 40i64);
    let mut c = Canvas::new(
        nx * scale as usize + 2 * margin as usize,
        ny * scale as usize + (top + margin) as usize,
        colors::WHITE,
    );
    let to_px = |x: f64, y: f64| -> (f64, f64) {
        (
            margin as f64 + (x - world.mission.lo[0]) / res * scale as f64,
            (top as f64) + (world.mission.hi[1] - y) / res * scale as f64,
        )
    };
    let z_levels: Vec<f64> = if D == 3 {
        let n = ((world.mission.hi[2].min(world.mission.lo[2] + 30.0) - world.mission.lo[2]) / res).ceil() as usize;
        (0..n).map(|k| world.mission.lo[2] + (k as f64 + 0.5) * res).collect()
    } else {
        vec![0.0]
    };
    for iy in 0..ny {
        for ix in 0..nx {
            let mut state = CellState::Unknown;
            for &z in &z_levels {
                let mut p = world.mission.lo;
                p[0] += (ix as f64 + 0.5) * res;
                p[1] += (iy as f64 + 0.5) * res;
                if D == 3 {
                    p[2] = z;
                }
                match map.state(&p) {
                    CellState::Occupied => {
                        if D == 2 || z > world.mission.lo[2] + res {
                            state = CellState::Occupied;
                            break;
                        }
                    }
                    CellState::Free => state = CellState::Free,
                    CellState::Unknown => {}
                }
            }
            let col = match state {
                CellState::Occupied => [40, 40, 40],
                CellState::Free => [235, 235, 235],
                CellState::Unknown => [175, 175, 185],
            };
            let (x0, y0) = to_px(world.mission.lo[0] + ix as f64 * res, world.mission.lo[1] + (iy + 1) as f64 * res);
            c.fill_rect(x0 as i64, y0 as i64, x0 as i64 + scale, y0 as i64 + scale, col);
        }
    }
    // True obstacles: an orange outline of each occupied ground-truth cell.
    for o in world.truth.occupied_centers() {
        let (x, y) = to_px(o[0], o[1]);
        c.disc(x, y, (scale as f64 * 0.25).max(0.6), [255, 140, 0]);
    }
    for (p, done) in world.mission.target.points.iter().zip(covered) {
        let (x, y) = to_px(p[0], p[1]);
        c.disc(x, y, 1.5, if *done { [20, 160, 60] } else { colors::TARGET });
    }
    let mut photos = 0;
    for (r, track) in tracks.iter().enumerate() {
        let colour = TRACK_COLOURS[r % TRACK_COLOURS.len()];
        for w in track.trajectory.windows(2) {
            let (a, b) = (to_px(w[0][0], w[0][1]), to_px(w[1][0], w[1][1]));
            c.line(a.0, a.1, b.0, b.1, 2, colour);
        }
        for (p, look) in &track.viewpoints {
            photos += 1;
            let (x, y) = to_px(p[0], p[1]);
            let (lx, ly) = to_px(look[0], look[1]);
            let (dx, dy) = (lx - x, ly - y);
            let n = (dx * dx + dy * dy).sqrt().max(1e-9);
            let marker = if tracks.len() == 1 { colors::MARKER } else { colour };
            c.line(x, y, x + dx / n * 25.0, y + dy / n * 25.0, 2, marker);
            c.marker(x, y, 6.0, marker);
            c.text(x as i64 + 8, y as i64 + 6, &format!("{photos}"), 2, colors::BLACK);
        }
    }
    let captured = covered.iter().filter(|c| **c).count();
    c.text(
        margin,
        12,
        &format!(
            "{}: {} photos, coverage {:.1}%",
            world.scenario.name,
            photos,
            100.0 * captured as f64 / covered.len() as f64
        ),
        2,
        colors::BLACK,
    );
    c.save_png(path)
}
