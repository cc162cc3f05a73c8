//! The camera model: field of view per image axis `Phi_i`, range `d_max`,
//! ray pattern `U` (rays per image axis) and capture radius `c_r`.
//!
//! Rays are spread uniformly in angle across each image axis, endpoints
//! included, so a target spanning the whole frame spans exactly `Phi_i`
//! (eq. 3 of the paper). In 3D the pattern is a grid of (horizontal,
//! vertical) angles; the ray for `(phi_1, phi_2)` is the pinhole direction
//! `forward + tan(phi_1) right + tan(phi_2) up`, normalised, so its angle
//! along each image axis is exactly `phi_i`.

use serde::Deserialize;

use crate::error::CoreError;
use crate::math::{Frame, Vector};

/// Camera and ray-pattern parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraParams {
    /// Field of view per image axis in degrees (1 entry in 2D, 2 in 3D).
    pub fov_deg: Vec<f64>,
    /// Maximum range `d_max` of the rays, metres.
    pub range: f64,
    /// Rays per image axis (1 entry in 2D, 2 in 3D); at least 2 each.
    pub rays: Vec<usize>,
    /// Capture radius `c_r` of the ray-sphere test around target points, metres.
    pub capture_radius: f64,
    /// Radius of the sphere around each occupied map cell; defaults to
    /// `capture_radius` (the paper uses one `c_r` for both).
    #[serde(default)]
    pub obstacle_radius: Option<f64>,
}

/// A validated camera with its precomputed ray pattern in camera coordinates.
#[derive(Debug, Clone)]
pub struct Camera<const D: usize> {
    /// Field of view per image axis, radians; unused entries are zero.
    pub fov: [f64; 2],
    /// `d_max`.
    pub range: f64,
    /// Rays per image axis; unused entries are 1.
    pub rays: [usize; 2],
    /// `c_r` for target points.
    pub capture_radius: f64,
    /// Sphere radius for obstacle cells.
    pub obstacle_radius: f64,
    /// Image-axis angles `phi_i` of every ray, row-major over the pattern.
    pub angles: Vec<[f64; 2]>,
    /// Ray directions in the camera frame: component along `forward` first,
    /// then along each image axis.
    local_dirs: Vec<[f64; 3]>,
    /// `tan(fov / 2 + 1e-9)` per image axis, infinite from 90 degrees on
    /// (the test of [`Camera::shows`], without an arctangent per point).
    half_fov_tan: [f64; 2],
}

impl<const D: usize> Camera<D> {
    /// Validates parameters and builds the ray pattern.
    pub fn new(p: &CameraParams) -> Result<Self, CoreError> {
        crate::math::check_dimension::<D>()?;
        let n_axes = D - 1;
        if p.fov_deg.len() != n_axes {
            return Err(CoreError::invalid(
                "camera.fov_deg",
                format!("expected {n_axes} entries for a {D}D camera, got {}", p.fov_deg.len()),
            ));
        }
        if p.rays.len() != n_axes {
            return Err(CoreError::invalid(
                "camera.rays",
                format!("expected {n_axes} entries for a {D}D camera, got {}", p.rays.len()),
            ));
        }
        let mut fov = [0.0; 2];
        let mut rays = [1usize; 2];
        for i in 0..n_axes {
            let f = p.fov_deg[i];
            let max = if D == 2 { 360.0 } else { 179.0 };
            if !(f.is_finite() && f > 0.0 && f < max) {
                return Err(CoreError::invalid(
                    format!("camera.fov_deg[{i}]"),
                    format!("{f} is not in (0, {max}) degrees"),
                ));
            }
            fov[i] = f.to_radians();
            if !(2..=4096).contains(&p.rays[i]) {
                return Err(CoreError::invalid(
                    format!("camera.rays[{i}]"),
                    format!("{} is not in 2..=4096", p.rays[i]),
                ));
            }
            rays[i] = p.rays[i];
        }
        for (name, v) in [("camera.range", p.range), ("camera.capture_radius", p.capture_radius)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(CoreError::invalid(name, format!("{v} is not a positive length")));
            }
        }
        let obstacle_radius = p.obstacle_radius.unwrap_or(p.capture_radius);
        if !(obstacle_radius.is_finite() && obstacle_radius > 0.0) {
            return Err(CoreError::invalid(
                "camera.obstacle_radius",
                format!("{obstacle_radius} is not a positive length"),
            ));
        }
        let axis_angle = |i: usize, k: usize| -fov[i] / 2.0 + fov[i] * k as f64 / (rays[i] - 1) as f64;
        let mut angles = Vec::with_capacity(rays[0] * rays[1]);
        let mut local_dirs = Vec::with_capacity(rays[0] * rays[1]);
        for k1 in 0..rays[1] {
            for k0 in 0..rays[0] {
                let phi0 = axis_angle(0, k0);
                if D == 2 {
                    angles.push([phi0, 0.0]);
                    local_dirs.push([phi0.cos(), phi0.sin(), 0.0]);
                } else {
                    let phi1 = axis_angle(1, k1);
                    let (a, b) = (phi0.tan(), phi1.tan());
                    let n = (1.0 + a * a + b * b).sqrt();
                    angles.push([phi0, phi1]);
                    local_dirs.push([1.0 / n, a / n, b / n]);
                }
            }
        }
        // A 2D camera may see 180 degrees or more: no bound along its axis.
        let half_fov_tan =
            fov.map(
                |f| if f / 2.0 + 1e-9 < std::f64::consts::FRAC_PI_2 { (f / 2.0 + 1e-9).tan() } else { f64::INFINITY },
            );
        Ok(Camera {
            fov,
            range: p.range,
            rays,
            capture_radius: p.capture_radius,
            obstacle_radius,
            angles,
            local_dirs,
            half_fov_tan,
        })
    }

    /// The number of rays `|U|`.
    pub fn n_rays(&self) -> usize {
        self.local_dirs.len()
    }

    /// Whether a point at offset `v` from the camera (in world
    /// coordinates) is in the picture: within `range` and inside the field
    /// of view of every image axis. A ray near the frame's edge or at the
    /// end of its range can still pass within `c_r` of a point just outside;
    /// the photo does not show that point.
    pub fn shows(&self, frame: &Frame<D>, v: &Vector<D>) -> bool {
        let fwd = v.dot(&frame.forward);
        if fwd <= 0.0 || v.norm() > self.range {
            return false;
        }
        (0..D - 1).all(|i| v.dot(&frame.axes[i]).abs() <= fwd * self.half_fov_tan[i])
    }

    /// Unit ray directions `U` in world coordinates for a camera frame.
    pub fn ray_directions(&self, frame: &Frame<D>, out: &mut Vec<Vector<D>>) {
        out.clear();
        for l in &self.local_dirs {
            let mut d = frame.forward * l[0] + frame.axes[0] * l[1];
            if D == 3 {
                d += frame.axes[1] * l[2];
            }
            out.push(d);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params(fov: Vec<f64>, rays: Vec<usize>) -> CameraParams {
        CameraParams { fov_deg: fov, range: 25.0, rays, capture_radius: 0.4, obstacle_radius: None }
    }

    #[test]
    fn pattern_spans_the_field_of_view_exactly() {
        let cam = Camera::<3>::new(&params(vec![90.0, 60.0], vec![16, 8])).unwrap();
        assert_eq!(cam.n_rays(), 128);
        let frame = Frame::<3>::looking_along(&Vector::<3>::new(0.0, 1.0, 0.0)).unwrap();
        let mut dirs = Vec::new();
        cam.ray_directions(&frame, &mut dirs);
        for (d, a) in dirs.iter().zip(&cam.angles) {
            assert!((d.norm() - 1.0).abs() < 1e-12);
            // Horizontal angle: atan(right component / forward component).
            let h = (d.dot(&frame.axes[0]) / d.dot(&frame.forward)).atan();
            let v = (d.dot(&frame.axes[1]) / d.dot(&frame.forward)).atan();
            assert!((h - a[0]).abs() < 1e-12 && (v - a[1]).abs() < 1e-12);
        }
        let max_h = cam.angles.iter().map(|a| a[0]).fold(f64::MIN, f64::max);
        assert!((max_h - 45f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn zero_or_wrong_sized_fov_is_rejected() {
        let e = Camera::<2>::new(&params(vec![0.0], vec![16])).unwrap_err();
        assert!(e.to_string().contains("camera.fov_deg[0]"), "{e}");
        assert!(Camera::<3>::new(&params(vec![90.0], vec![16, 16])).is_err());
        assert!(Camera::<2>::new(&params(vec![f64::NAN], vec![16])).is_err());
        assert!(Camera::<2>::new(&params(vec![90.0], vec![1])).is_err());
    }
}
