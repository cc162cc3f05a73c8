//! `bestshot-mission`: mission files, what a fleet shares and a real
//! deployment ships to each robot and to the coordinator: the target model
//! (polygons, facades, boxes, OBJ/STL meshes), the camera, the metric, the
//! GP, the agent's mission and planner parameters, the coordinator's region
//! settings, and the operating area.
//!
//! A mission never holds the world's truth (obstacles, start positions,
//! sensor noise): a simulated world is a mission plus that truth
//! (`bestshot_sim::Scenario`), and agents and the coordinator load missions
//! only (architecture invariant 2, guarded by `tests/tests/tidy.rs`).
//! Reading files is this crate's only I/O.

pub mod error;
pub mod mission;
pub mod params;
pub mod shape;
pub mod spec;

pub use error::SpecError;
pub use mission::{AnyMission, Mission};
pub use params::{MissionParams, RegionParams};
pub use shape::Shape;
pub use spec::MissionSpec;
