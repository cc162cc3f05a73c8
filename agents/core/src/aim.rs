//! Camera orientation as a decision variable.
//!
//! The paper's camera looks at one point (for us, the centre of what is
//! left to photograph: [`crate::scorer::Scorer::default_look_at`]), so its
//! search runs over positions only. A real camera turns: a yaw (2D), or a
//! yaw and a pitch within a gimbal's range (3D). Here an orientation is an
//! *offset* from the direction towards the look-at point, `(yaw, pitch)` in
//! radians: offset `(0, 0)` is the paper's camera, and a swarm searching
//! offsets starts where the paper's camera looks and needs no prior on
//! where the target is. The absolute pitch (the angle above the horizontal)
//! is clamped into the gimbal's limits.
//!
//! A swarm searches `[position, yaw, pitch]` as one vector of
//! [`AIM_DIMS`] entries: `D` coordinates, then yaw at index `D`, then pitch
//! at `D + 1` (3D only). Unused entries are fixed at 0 (the swarm leaves an
//! axis with equal bounds alone), so 2D and 3D share one swarm type.

use serde::Deserialize;

use crate::error::CoreError;
use crate::math::Vector;
use crate::scorer::{Score, Scorer};

/// Entries of a search vector: up to 3 coordinates, yaw, pitch.
pub const AIM_DIMS: usize = 5;

/// A search vector: `D` coordinates, yaw offset, pitch offset, zeros.
pub type AimVector = Vector<AIM_DIMS>;

/// `[mission.aim]`: how far the camera may turn from the look-at direction.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AimParams {
    /// Whether the swarm searches the orientation with the position. Off
    /// by default: the paper's camera, which always faces the look-at
    /// point (measured in `docs/results.md`, "Every face": at the paper's
    /// swarm budget the two extra dimensions cost more than they gain).
    /// The heatmap shows the best orientation within the ranges either way.
    pub search: bool,
    /// Largest yaw offset either way, degrees, in `[0, 180]`.
    pub yaw_deg: f64,
    /// 3D: largest pitch offset either way, degrees, in `[0, 90]`.
    pub pitch_deg: f64,
    /// 3D: the gimbal's absolute pitch range `[min, max]`, degrees above
    /// the horizontal, within `[-90, 90]`.
    pub pitch_limits_deg: [f64; 2],
}

impl Default for AimParams {
    fn default() -> Self {
        AimParams { search: false, yaw_deg: 45.0, pitch_deg: 30.0, pitch_limits_deg: [-90.0, 90.0] }
    }
}

impl AimParams {
    /// The paper's camera: no offsets, no gimbal limit.
    pub fn fixed() -> Self {
        AimParams { search: false, yaw_deg: 0.0, pitch_deg: 0.0, pitch_limits_deg: [-90.0, 90.0] }
    }

    /// The default ranges, searched by the swarm.
    pub fn searched() -> Self {
        AimParams { search: true, ..AimParams::default() }
    }

    /// Checks the ranges; errors name the key under `aim.`.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.yaw_deg.is_finite() && (0.0..=180.0).contains(&self.yaw_deg)) {
            return Err(CoreError::invalid("aim.yaw_deg", format!("{} is not in [0, 180] degrees", self.yaw_deg)));
        }
        if !(self.pitch_deg.is_finite() && (0.0..=90.0).contains(&self.pitch_deg)) {
            return Err(CoreError::invalid("aim.pitch_deg", format!("{} is not in [0, 90] degrees", self.pitch_deg)));
        }
        let [lo, hi] = self.pitch_limits_deg;
        if !(lo.is_finite() && hi.is_finite() && -90.0 <= lo && lo <= hi && hi <= 90.0) {
            return Err(CoreError::invalid(
                "aim.pitch_limits_deg",
                format!("{:?} is not a range [min, max] within [-90, 90] degrees", self.pitch_limits_deg),
            ));
        }
        Ok(())
    }

    /// The offset ranges `(yaw, pitch)` in radians for a `D`-dimensional
    /// camera (pitch is 0 in 2D).
    pub fn ranges<const D: usize>(&self) -> (f64, f64) {
        let pitch = if D == 3 { self.pitch_deg.to_radians() } else { 0.0 };
        (self.yaw_deg.to_radians(), pitch)
    }

    /// The swarm's search box over `[lo, hi]`: with this orientation range
    /// if `search` is on, else with the orientation fixed at the look-at.
    pub fn search_box<const D: usize>(&self, lo: &Vector<D>, hi: &Vector<D>) -> (AimVector, AimVector) {
        let (yaw, pitch) = if self.search { self.ranges::<D>() } else { (0.0, 0.0) };
        (join(lo, -yaw, -pitch), join(hi, yaw, pitch))
    }

    /// The unit viewing direction from `position` with offsets `(yaw,
    /// pitch)` from the direction towards `look_at`; `None` if the two
    /// points coincide.
    pub fn direction<const D: usize>(
        &self,
        position: &Vector<D>,
        look_at: &Vector<D>,
        yaw: f64,
        pitch: f64,
    ) -> Option<Vector<D>> {
        let base = look_at - position;
        let norm = base.norm();
        if !(norm.is_finite() && norm > 1e-12) {
            return None;
        }
        let heading = base[1].atan2(base[0]) + yaw;
        let mut dir = Vector::<D>::zeros();
        if D == 2 {
            dir[0] = heading.cos();
            dir[1] = heading.sin();
        } else {
            let [lo, hi] = self.pitch_limits_deg.map(f64::to_radians);
            let elevation = (base[2].atan2(base[0].hypot(base[1])) + pitch).clamp(lo, hi);
            dir[0] = elevation.cos() * heading.cos();
            dir[1] = elevation.cos() * heading.sin();
            dir[2] = elevation.sin();
        }
        Some(dir)
    }

    /// The point a camera at `position` with offsets `(yaw, pitch)` looks
    /// at, one metre along its optical axis (what [`Scorer::score`] and the
    /// photo record take).
    pub fn look_point<const D: usize>(
        &self,
        position: &Vector<D>,
        look_at: &Vector<D>,
        yaw: f64,
        pitch: f64,
    ) -> Option<Vector<D>> {
        self.direction(position, look_at, yaw, pitch).map(|d| position + d)
    }

    /// Where the paper's camera (no offsets) at `position` looks when the
    /// robot aims it at `look_at`: that point itself, unless the gimbal's
    /// pitch limits stop it short, then one metre along the clamped axis
    /// (what the swarm scored, [`AimParams::look_point`] at offset 0).
    pub fn paper_look<const D: usize>(&self, position: &Vector<D>, look_at: &Vector<D>) -> Vector<D> {
        let toward = look_at - position;
        match self.direction(position, look_at, 0.0, 0.0) {
            Some(dir) if (dir - toward.normalize()).norm() > 1e-9 => position + dir,
            _ => *look_at,
        }
    }

    /// The best orientation from `position` on a grid of `n` offsets per
    /// angle (both ends included), and the look-at view: its look point and
    /// score. Ties keep the look-at view.
    pub fn best_on_grid<const D: usize>(
        &self,
        scorer: &Scorer<D>,
        position: &Vector<D>,
        look_at: &Vector<D>,
        n: usize,
    ) -> Result<(Vector<D>, Score), CoreError> {
        let (yaw_range, pitch_range) = self.ranges::<D>();
        let steps = |range: f64| -> Vec<f64> {
            if range <= 0.0 || n <= 1 {
                return vec![0.0];
            }
            (0..n).map(|k| -range + 2.0 * range * k as f64 / (n - 1) as f64).collect()
        };
        // The look-at view first: ties keep it.
        let mut offsets = vec![(0.0, 0.0)];
        for &pitch in &steps(pitch_range) {
            offsets.extend(steps(yaw_range).into_iter().map(|yaw| (yaw, pitch)));
        }
        let mut best: Option<(Vector<D>, Score)> = None;
        for (yaw, pitch) in offsets {
            let look = self
                .look_point(position, look_at, yaw, pitch)
                .ok_or_else(|| CoreError::invalid("viewpoint.look_at", "coincides with the position"))?;
            let s = scorer.score(position, &look)?;
            if best.as_ref().is_none_or(|(_, b)| s.g > b.g) {
                best = Some((look, s));
            }
        }
        best.ok_or_else(|| CoreError::invalid("aim", "no orientation to score"))
    }
}

/// A search vector from a position and offsets.
pub fn join<const D: usize>(position: &Vector<D>, yaw: f64, pitch: f64) -> AimVector {
    let mut v = AimVector::zeros();
    for a in 0..D {
        v[a] = position[a];
    }
    v[D] = yaw;
    if D == 3 {
        v[D + 1] = pitch;
    }
    v
}

/// The position and offsets `(yaw, pitch)` of a search vector.
pub fn split<const D: usize>(v: &AimVector) -> (Vector<D>, f64, f64) {
    let position = Vector::<D>::from_fn(|a, _| v[a]);
    let pitch = if D == 3 { v[D + 1] } else { 0.0 };
    (position, v[D], pitch)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Vector2, Vector3};

    #[test]
    fn zero_offsets_look_at_the_point_and_offsets_turn_the_camera() {
        let aim = AimParams::default();
        let d = aim.direction(&Vector2::new(0.0, 0.0), &Vector2::new(0.0, 5.0), 0.0, 0.0).unwrap();
        assert!((d - Vector2::new(0.0, 1.0)).norm() < 1e-12);
        // A positive yaw turns counter-clockwise.
        let d = aim.direction(&Vector2::new(0.0, 0.0), &Vector2::new(0.0, 5.0), 0.5, 0.0).unwrap();
        assert!((d - Vector2::new(-(0.5f64).sin(), 0.5f64.cos())).norm() < 1e-12);
        let p = Vector3::new(1.0, 2.0, 3.0);
        let at = Vector3::new(4.0, 6.0, 3.0);
        let d = aim.direction(&p, &at, 0.0, 0.0).unwrap();
        assert!((d - (at - p).normalize()).norm() < 1e-12);
        let up = aim.direction(&p, &at, 0.0, 0.3).unwrap();
        assert!((up.z - 0.3f64.sin()).abs() < 1e-12 && (up.norm() - 1.0).abs() < 1e-12);
        assert!(aim.direction(&p, &p, 0.0, 0.0).is_none());
    }

    #[test]
    fn the_gimbal_clamps_the_pitch() {
        let aim = AimParams { pitch_limits_deg: [-30.0, 10.0], ..AimParams::default() };
        // Straight down is out of range: the camera tilts only 30 degrees.
        let d = aim.direction(&Vector3::new(0.0, 0.0, 10.0), &Vector3::new(1e-3, 0.0, 0.0), 0.0, 0.0).unwrap();
        assert!((d.z.asin().to_degrees() + 30.0).abs() < 1e-9, "{d:?}");
        let d = aim.direction(&Vector3::new(0.0, 0.0, 0.0), &Vector3::new(5.0, 0.0, 0.0), 0.0, 1.0).unwrap();
        assert!((d.z.asin().to_degrees() - 10.0).abs() < 1e-9, "{d:?}");
    }

    #[test]
    fn the_paper_camera_looks_at_its_point_unless_the_gimbal_stops_it() {
        let free = AimParams::default();
        let (p, at) = (Vector3::new(0.0, 0.0, 10.0), Vector3::new(3.0, 0.0, 0.0));
        assert_eq!(free.paper_look(&p, &at), at);
        assert_eq!(free.paper_look(&Vector2::new(1.0, 1.0), &Vector2::new(4.0, 5.0)), Vector2::new(4.0, 5.0));
        let limited = AimParams { pitch_limits_deg: [-30.0, 10.0], ..AimParams::default() };
        let look = limited.paper_look(&p, &at);
        assert_eq!(Some(look), limited.look_point(&p, &at, 0.0, 0.0));
        assert!((((look - p).z).asin().to_degrees() + 30.0).abs() < 1e-9, "{look:?}");
    }

    #[test]
    fn search_vectors_round_trip_and_2d_has_no_pitch() {
        let p = Vector3::new(1.0, 2.0, 3.0);
        let v = join(&p, 0.25, -0.5);
        assert_eq!(split::<3>(&v), (p, 0.25, -0.5));
        let q = Vector2::new(7.0, 8.0);
        let v = join(&q, 0.25, -0.5);
        assert_eq!(split::<2>(&v), (q, 0.25, 0.0));
        assert_eq!((v[3], v[4]), (0.0, 0.0));
        let (lo, hi) = AimParams::searched().search_box(&q, &(q * 2.0));
        assert_eq!((lo[2], lo[3], hi[4]), (-(45f64.to_radians()), 0.0, 0.0));
        let (lo, hi) = AimParams::default().search_box(&q, &(q * 2.0));
        assert_eq!((lo[2], hi[2]), (0.0, 0.0));
    }

    #[test]
    fn bad_ranges_are_named() {
        let e = AimParams { yaw_deg: 200.0, ..AimParams::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("aim.yaw_deg"), "{e}");
        let e = AimParams { pitch_limits_deg: [10.0, -10.0], ..AimParams::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("aim.pitch_limits_deg"), "{e}");
        assert!(AimParams::fixed().validate().is_ok());
    }
}
