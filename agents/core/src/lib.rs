//! `bestshot-core`: the pure algorithms of bestshot.
//!
//! This crate scores camera viewpoints exactly as the paper "Take Your Best
//! Shot" (Gao, Bramblett, Bezzo, ICRA 2025) does, in 2D and in 3D from one
//! source: the target model ([`target`]), the camera and its ray pattern
//! ([`camera`]), ray casting against target and obstacle coordinates
//! ([`raycast`], Algorithm 1 as the reference and a grid traversal as the
//! fast path), the discount factors `gamma_d` and `gamma_s` ([`metric`]), the
//! Gaussian-process coverage belief ([`gp`]) and the viewpoint score
//! `G = gamma_d * gamma_s * gain` ([`scorer`]).
//!
//! Architecture invariant: this crate does no I/O and knows nothing of zenoh,
//! iceoryx2, tokio or files. Given its inputs (and a seed, where randomness is
//! involved) it is deterministic. Mesh *parsing* lives here because it takes
//! bytes, not paths.

pub mod aim;
pub mod baselines;
pub mod bayes;
pub mod camera;
pub mod error;
pub mod gp;
pub mod math;
pub mod mesh;
pub mod metric;
pub mod occupancy;
pub mod plan;
pub mod pso;
pub mod raycast;
pub mod rng;
pub mod scorer;
pub mod shortest;
pub mod stats;
pub mod target;

pub use error::CoreError;
