//! `bestshot-agent`: one robot's agent.
//!
//! - [`planning`]: the robot's planning state ([`planning::Agent`]): its
//!   occupancy map, its coverage belief and swarm, the strategy that
//!   chooses photos, and each tick's decision to move or capture;
//! - [`planners`]: the paper's path planners behind one trait (hybrid A* in
//!   2D, RRT* in 3D);
//! - [`strategy`]: which photographing strategy flies (bestshot, orbit,
//!   frontier) and how an agent is built for a mission;
//! - [`resume`]: the agent's state file on the robot, from which a
//!   restarted agent resumes its mission;
//! - [`service`]: the agent process (`bestshot agent`): a loop over one
//!   closed event type (sensor frame, fleet message, shutdown) that feeds
//!   the planning state and publishes what it decides.
//!
//! It knows the world only through its mission file, its sensor frames
//! and its peers' messages (invariant 2): it does not depend on
//! `bestshot-sim` (guarded by `tests/tests/tidy.rs`).

pub mod lockstep;
pub mod planners;
pub mod planning;
pub mod resume;
pub mod service;
pub mod strategy;
