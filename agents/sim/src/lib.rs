//! `bestshot-sim`: the simulated world.
//!
//! It owns the scenario files (TOML, validated with errors naming the file,
//! the key and what is wrong) and the ground truth built from them: the
//! target geometry, the true obstacles and their rasterization into an
//! occupancy grid. Ground truth reaches an agent only as sensor frames
//! (invariant 2); tools such as `bestshot heatmap` and tests read it to
//! *judge* or to draw.

pub mod photo;
pub mod scenario;
pub mod sensor;
pub mod truth;
pub mod vehicle;
pub mod world;

pub use bestshot_mission::{Shape, SpecError};
pub use scenario::{Scenario, WorldTruth};
pub use world::{AnyWorld, World};
