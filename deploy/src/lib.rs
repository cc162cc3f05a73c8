//! The `bestshot` command's library: subcommand implementations and the
//! pictures they write. `main.rs` only parses arguments and calls in here.

pub mod agent;
pub mod coordinator;
pub mod fleet_sim;
pub mod heatmap;
pub mod run;
pub mod status;
pub mod study;
pub mod viz;

/// The built-in default scenario (the paper's 2D simulation), used when no
/// `--scenario` is given.
pub const DEFAULT_SCENARIO: &str = include_str!("../scenarios/paper-2d.toml");
/// The name the built-in scenario is reported under.
pub const DEFAULT_SCENARIO_NAME: &str = "<built-in paper-2d.toml>";
