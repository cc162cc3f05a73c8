//! Conversions between the core's `D`-dimensional vectors and the wire's
//! coordinate lists (three entries, the third 0 in 2D).

use bestshot_core::math::Vector;

/// A wire coordinate list as a vector (missing entries 0).
pub fn to_vector<const D: usize>(v: &[f64]) -> Vector<D> {
    Vector::<D>::from_fn(|a, _| v.get(a).copied().unwrap_or(0.0))
}

/// A vector as the wire's three coordinates (the third 0 in 2D).
pub fn to3<const D: usize>(v: &Vector<D>) -> [f64; 3] {
    std::array::from_fn(|a| if a < D { v[a] } else { 0.0 })
}

/// A cell key widened to the wire's three indices (the third 0 in 2D).
pub fn key3<const D: usize>(key: &[i32; D]) -> [i32; 3] {
    std::array::from_fn(|a| if a < D { key[a] } else { 0 })
}
