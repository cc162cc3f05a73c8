//! Dimension-generic math aliases, after parry's `math` module.
//!
//! Everything in the core is generic over `const D: usize` with `D` either 2
//! or 3. A viewpoint has `D` coordinates; its image has `D - 1` axes
//! (`N_IMAGE_AXES`), stored in fixed `[f64; 2]` arrays of which 2D uses the
//! first entry only (stable Rust has no `D - 1` in const generics).

use nalgebra::{SVector, Vector2, Vector3};

use crate::error::CoreError;

/// A point or vector in `D` dimensions (f64 throughout the core).
pub type Vector<const D: usize> = SVector<f64, D>;

/// The number of image axes of a camera in `D` dimensions: `n_d - 1`.
pub const fn n_image_axes(dim: usize) -> usize {
    dim - 1
}

/// Checks that `D` is a supported dimension.
pub fn check_dimension<const D: usize>() -> Result<(), CoreError> {
    if D == 2 || D == 3 {
        Ok(())
    } else {
        Err(CoreError::invalid("dimension", format!("{D} is not 2 or 3")))
    }
}

/// Checks that every coordinate of `v` is finite, naming `what` otherwise.
pub fn check_finite<const D: usize>(what: &str, v: &Vector<D>) -> Result<(), CoreError> {
    if v.iter().all(|c| c.is_finite()) {
        Ok(())
    } else {
        Err(CoreError::invalid(what, format!("{:?} has a non-finite coordinate", v.as_slice())))
    }
}

/// An orthonormal camera frame: `forward` and the `D - 1` image axes.
///
/// In 2D the image axis is `forward` turned clockwise (the camera's right).
/// In 3D the first image axis is horizontal (right, perpendicular to world
/// `z`) and the second points up; a camera looking straight up or down uses
/// world `x` as its right.
#[derive(Debug, Clone, Copy)]
pub struct Frame<const D: usize> {
    /// Unit optical axis.
    pub forward: Vector<D>,
    /// Unit image axes; entries past `D - 1` are zero.
    pub axes: [Vector<D>; 2],
}

impl<const D: usize> Frame<D> {
    /// Builds the frame looking along `forward` (need not be unit length).
    pub fn looking_along(forward: &Vector<D>) -> Option<Self> {
        let norm = forward.norm();
        if !(norm.is_finite() && norm > 1e-12) {
            return None;
        }
        let f = forward / norm;
        let mut axes = [Vector::<D>::zeros(); 2];
        if D == 2 {
            // Right of forward: (f.y, -f.x).
            axes[0][0] = f[1];
            axes[0][1] = -f[0];
        } else {
            let f3 = Vector3::new(f[0], f[1], f[2]);
            let mut right = f3.cross(&Vector3::z());
            if right.norm() < 1e-9 {
                right = Vector3::x();
            }
            right.normalize_mut();
            let up = right.cross(&f3);
            for k in 0..3 {
                axes[0][k] = right[k];
                axes[1][k] = up[k];
            }
        }
        Some(Frame { forward: f, axes })
    }
}

/// The 2D cross product (z component of the 3D one).
pub fn cross2(a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    a.x * b.y - a.y * b.x
}

/// Converts a slice into a `Vector<D>`, naming `what` if the length is wrong
/// or a coordinate is not finite.
pub fn vector_from_slice<const D: usize>(what: &str, s: &[f64]) -> Result<Vector<D>, CoreError> {
    if s.len() != D {
        return Err(CoreError::invalid(what, format!("expected {D} coordinates, got {}", s.len())));
    }
    let v = Vector::<D>::from_column_slice(s);
    check_finite(what, &v)?;
    Ok(v)
}

/// `x.floor() as i64`, exactly (saturating as `as` does, NaN to 0), without
/// the library call that `floor` is on x86-64's baseline instruction set
/// (6 % of a hybrid A* plan went to it).
#[inline(always)]
pub fn floor_i64(x: f64) -> i64 {
    let t = x as i64;
    t.saturating_sub(i64::from(t as f64 > x))
}

/// Calls `f` for every integer offset in `[-n, n]^D` (first axis fastest)
/// until `f` returns false; returns whether every offset was visited.
pub fn for_each_offset<const D: usize>(n: i64, mut f: impl FnMut([i64; D]) -> bool) -> bool {
    let mut offset = [-n; D];
    loop {
        if !f(offset) {
            return false;
        }
        let mut a = 0;
        while a < D && offset[a] == n {
            offset[a] = -n;
            a += 1;
        }
        if a == D {
            return true;
        }
        offset[a] += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floor_i64_is_floor_as_i64() {
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            -1.0 - f64::EPSILON,
            1.0 - f64::EPSILON / 2.0,
            2f64.powi(52) + 0.5,
            -(2f64.powi(52)) - 0.5,
            2f64.powi(53),
            2f64.powi(63),
            -(2f64.powi(63)),
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        let mut rng = crate::rng::Rng::new(3);
        xs.extend((0..10_000).map(|_| (rng.next_f64() - 0.5) * 1e4));
        xs.extend((0..1_000).map(|i| i as f64 * 0.1 - 50.0));
        for x in xs {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
    }

    #[test]
    fn offsets_cover_the_cube_once_and_stop_on_request() {
        let mut seen = Vec::new();
        assert!(for_each_offset::<2>(1, |o| {
            seen.push(o);
            true
        }));
        assert_eq!(seen.len(), 9);
        seen.sort();
        seen.dedup();
        assert_eq!(seen.len(), 9);
        let mut count = 0;
        assert!(!for_each_offset::<3>(2, |_| {
            count += 1;
            count < 10
        }));
        assert_eq!(count, 10);
    }
}
