//! The camera that renders a photo from ground truth, so a person sees what
//! each photo shows: the target in brick red, obstacles in grey, the ground
//! green, the sky blue; surfaces shaded by the angle they are seen at and
//! faded with distance (depth cue).
//!
//! In 3D every pixel is a pinhole ray. A 2D world has no heights, so a 2D
//! photo is drawn like a ray-casting game: every image column is one ray
//! across the horizontal field of view, and what it hits is drawn as a wall
//! of nominal height (0.4 times the target's largest extent, the camera at
//! half that height) whose apparent size falls with distance.

use bestshot_core::math::{Frame, Vector};

use crate::truth::Surface;
use crate::world::World;

/// An 8-bit RGB image, row-major from the top-left corner.
#[derive(Debug, Clone, PartialEq)]
pub struct Photo {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `3 * width * height` bytes.
    pub rgb: Vec<u8>,
    /// Pixels showing the target.
    pub target_pixels: usize,
}

const TARGET: [f64; 3] = [196.0, 72.0, 52.0];
const GROUND: [f64; 3] = [118.0, 150.0, 96.0];
const SKY_TOP: [f64; 3] = [120.0, 165.0, 225.0];
const SKY_LOW: [f64; 3] = [205.0, 222.0, 240.0];
/// Nominal wall height of a 2D world, as a fraction of the target's extent.
const WALL_HEIGHT_OF_EXTENT: f64 = 0.4;

fn obstacle_colour(k: usize) -> [f64; 3] {
    let g = 110.0 + 25.0 * (k % 4) as f64;
    [g, g, g + 8.0]
}

fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn shade(base: [f64; 3], cos: f64, t: f64, range: f64) -> [f64; 3] {
    let lit = base.map(|c| c * (0.45 + 0.55 * cos.abs()));
    mix(lit, SKY_LOW, (t / range).clamp(0.0, 1.0) * 0.55)
}

/// Renders the view from `origin` looking at `look_at` with the given field
/// of view (degrees: horizontal, and in 3D vertical) and image size.
pub fn render<const D: usize>(
    world: &World<D>,
    origin: &Vector<D>,
    look_at: &Vector<D>,
    fov_deg: &[f64],
    width: usize,
    height: usize,
) -> Photo {
    let mut photo = Photo { width, height, rgb: vec![0; 3 * width * height], target_pixels: 0 };
    let Some(frame) = Frame::looking_along(&(look_at - origin)) else { return photo };
    let range = (world.mission.hi - world.mission.lo).norm();
    let tan_h = (fov_deg[0].to_radians() / 2.0).tan();
    let mut put = |x: usize, y: usize, c: [f64; 3], target: bool| {
        let i = 3 * (y * width + x);
        for k in 0..3 {
            photo.rgb[i + k] = c[k].round().clamp(0.0, 255.0) as u8;
        }
        if target {
            photo.target_pixels += 1;
        }
    };
    if D == 3 {
        let tan_v = (fov_deg.get(1).copied().unwrap_or(fov_deg[0]).to_radians() / 2.0).tan();
        for y in 0..height {
            for x in 0..width {
                let u = ((x as f64 + 0.5) / width as f64 * 2.0 - 1.0) * tan_h;
                let v = (1.0 - (y as f64 + 0.5) / height as f64 * 2.0) * tan_v;
                let d = (frame.forward + frame.axes[0] * u + frame.axes[1] * v).normalize();
                let (c, is_target) = match world.raycast(origin, &d, range) {
                    Some(hit) => {
                        let cos = hit.normal.dot(&d);
                        match hit.surface {
                            Surface::Target => (shade(TARGET, cos, hit.t, range), true),
                            Surface::Obstacle(k) => (shade(obstacle_colour(k), cos, hit.t, range), false),
                            Surface::Ground => {
                                let p = origin + d * hit.t;
                                let checker = ((p[0].floor() + p[1].floor()) as i64).rem_euclid(2) as f64;
                                (shade(GROUND.map(|c| c * (0.92 + 0.08 * checker)), 1.0, hit.t, range), false)
                            }
                        }
                    }
                    None => (mix(SKY_LOW, SKY_TOP, d[2].max(0.0)), false),
                };
                put(x, y, c, is_target);
            }
        }
    } else {
        let focal = (height as f64 / 2.0) / tan_h;
        let horizon = height as f64 / 2.0;
        let (lo, hi) = world.mission.target.bounds();
        let wall = WALL_HEIGHT_OF_EXTENT * (hi - lo).amax().max(1e-3);
        let eye = wall / 2.0;
        for x in 0..width {
            let u = ((x as f64 + 0.5) / width as f64 * 2.0 - 1.0) * tan_h;
            let d = (frame.forward + frame.axes[0] * u).normalize();
            // Perpendicular distance keeps straight walls straight.
            let hit = world.raycast(origin, &d, range);
            for y in 0..height {
                let row = y as f64 + 0.5;
                let sky_or_ground = if row < horizon {
                    mix(SKY_TOP, SKY_LOW, row / horizon)
                } else {
                    mix(SKY_LOW, GROUND, ((row - horizon) / horizon * 4.0).min(1.0))
                };
                let (c, is_target) = match hit {
                    Some(h) => {
                        let depth = (h.t * d.dot(&frame.forward)).max(1e-3);
                        let top = horizon - focal * (wall - eye) / depth;
                        let bottom = horizon + focal * eye / depth;
                        if row >= top && row <= bottom {
                            let cos = h.normal.dot(&d);
                            match h.surface {
                                Surface::Target => (shade(TARGET, cos, h.t, range), true),
                                Surface::Obstacle(k) => (shade(obstacle_colour(k), cos, h.t, range), false),
                                Surface::Ground => (sky_or_ground, false),
                            }
                        } else {
                            (sky_or_ground, false)
                        }
                    }
                    None => (sky_or_ground, false),
                };
                put(x, y, c, is_target);
            }
        }
    }
    photo
}
