//! The simulated depth sensor: a ray pattern cast against ground truth,
//! producing the beams an agent integrates into its occupancy map. This is
//! the only way ground truth reaches an agent (invariant 2).

use bestshot_core::bayes::Beam;
use bestshot_core::camera::{Camera, CameraParams};
use bestshot_core::math::{Frame, Vector};
use bestshot_core::rng::Rng;
use bestshot_core::CoreError;

use crate::world::World;

/// A depth sensor: field of view, range, beams per axis, range noise.
#[derive(Debug, Clone)]
pub struct DepthSensor<const D: usize> {
    pattern: Camera<D>,
    noise_std: f64,
}

impl<const D: usize> DepthSensor<D> {
    /// A sensor with the given field of view (degrees per image axis),
    /// range, beams per axis and Gaussian range noise (standard deviation,
    /// metres; 0 for none).
    pub fn new(fov_deg: &[f64], range: f64, beams: &[usize], noise_std: f64) -> Result<Self, CoreError> {
        let params = CameraParams {
            fov_deg: fov_deg.to_vec(),
            range,
            rays: beams.to_vec(),
            capture_radius: 1.0,
            obstacle_radius: None,
        };
        let pattern = Camera::<D>::new(&params).map_err(|e| match e {
            CoreError::Invalid { field, reason } => {
                CoreError::Invalid { field: field.replace("camera", "sensor"), reason }
            }
            other => other,
        })?;
        if !(noise_std.is_finite() && noise_std >= 0.0) {
            return Err(CoreError::invalid("sensor.noise_std", format!("{noise_std} is not a non-negative length")));
        }
        Ok(DepthSensor { pattern, noise_std })
    }

    /// The maximum range.
    pub fn range(&self) -> f64 {
        self.pattern.range
    }

    /// Field of view per image axis, rad (the second 0 in 2D).
    pub fn fov(&self) -> [f64; 2] {
        if D == 2 {
            [self.pattern.fov[0], 0.0]
        } else {
            self.pattern.fov
        }
    }

    /// Rays per image axis (width, height; height 1 in 2D).
    pub fn rays(&self) -> [usize; 2] {
        if D == 2 {
            [self.pattern.rays[0], 1]
        } else {
            self.pattern.rays
        }
    }

    /// One depth image from `origin` looking along `forward`: the range
    /// along each ray of the pattern (row-major), `+inf` where nothing is
    /// within range. [`Self::frame`] is the same frame as beams.
    pub fn depths(&self, world: &World<D>, origin: &Vector<D>, forward: &Vector<D>, rng: &mut Rng) -> Vec<f32> {
        self.depths_of(self.scan(world, origin, forward), rng)
    }

    /// One frame from `origin` looking along `forward`: a beam per ray,
    /// ending at the first true surface (plus noise) or at maximum range.
    pub fn frame(&self, world: &World<D>, origin: &Vector<D>, forward: &Vector<D>, rng: &mut Rng) -> Vec<Beam<D>> {
        self.frame_of(origin, self.scan(world, origin, forward), rng)
    }

    /// The rays of one frame cast against ground truth, before noise: the
    /// part of a frame that needs no random draw, so the frames of several
    /// robots can be cast side by side and noised one after the other, in
    /// the order a single stream of draws requires.
    pub fn scan(&self, world: &World<D>, origin: &Vector<D>, forward: &Vector<D>) -> Scan<D> {
        let mut dirs = Vec::new();
        if let Some(frame) = Frame::looking_along(forward) {
            self.pattern.ray_directions(&frame, &mut dirs);
        }
        let range = self.pattern.range;
        let rays = dirs.into_iter().map(|d| (d, world.raycast(origin, &d, range).map(|hit| hit.t))).collect();
        Scan { rays }
    }

    /// [`Self::depths`] of a scan: its noise drawn from `rng`.
    pub fn depths_of(&self, scan: Scan<D>, rng: &mut Rng) -> Vec<f32> {
        self.noised(scan, rng).map(|(_, t)| t.map_or(f32::INFINITY, |t| t as f32)).collect()
    }

    /// [`Self::frame`] of a scan taken from `origin`: its noise drawn from `rng`.
    pub fn frame_of(&self, origin: &Vector<D>, scan: Scan<D>, rng: &mut Rng) -> Vec<Beam<D>> {
        let range = self.pattern.range;
        self.noised(scan, rng)
            .map(|(d, t)| match t {
                Some(t) => Beam { end: origin + d * t, hit: true },
                None => Beam { end: origin + d * range, hit: false },
            })
            .collect()
    }

    /// Each ray's direction and the range of its first true surface plus
    /// noise (one draw per return, in ray order), within range; `None`
    /// when nothing is within range.
    fn noised<'a>(&self, scan: Scan<D>, rng: &'a mut Rng) -> impl Iterator<Item = (Vector<D>, Option<f64>)> + 'a {
        let (range, noise_std) = (self.pattern.range, self.noise_std);
        scan.rays.into_iter().map(move |(d, t)| {
            let t = t.map(|t| {
                let noise = if noise_std > 0.0 { noise_std * gaussian(rng) } else { 0.0 };
                (t + noise).clamp(0.0, range)
            });
            (d, t)
        })
    }
}

/// One frame's rays cast against ground truth, before the sensor's noise
/// ([`DepthSensor::scan`]): each ray's direction and the range of its first
/// true surface, `None` when nothing is within range.
#[derive(Debug, Clone)]
pub struct Scan<const D: usize> {
    rays: Vec<(Vector<D>, Option<f64>)>,
}

/// A standard normal draw (Box-Muller).
fn gaussian(rng: &mut Rng) -> f64 {
    let u1 = rng.next_f64().max(1e-300);
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}
