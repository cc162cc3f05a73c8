//! The `bestshot` command's library: the launcher of a simulated fleet
//! (`fleet_sim`, with fault injection), the single-robot mission
//! (`run`), the tools (`heatmap`, `study`, `status`) and the pictures
//! they write (`viz`). `main.rs` only parses arguments and calls in here;
//! the processes themselves live in `bestshot-agent`,
//! `bestshot-coordinator` and `bestshot-sim`.

pub mod dashboard;
pub mod deployment;
pub mod fleet_sim;
pub mod flood;
pub mod heatmap;
pub mod map;
pub mod photo;
pub mod plan;
pub mod run;
pub mod status;
pub mod study;
pub mod viz;

/// The built-in default scenario (the paper's 2D simulation), used when no
/// `--scenario` is given.
pub const DEFAULT_SCENARIO: &str = include_str!("../scenarios/paper-2d.toml");
/// Its mission, which it names.
pub const DEFAULT_MISSION: &str = include_str!("../missions/paper-2d.toml");
/// The name the built-in scenario is reported under.
pub const DEFAULT_SCENARIO_NAME: &str = "<built-in paper-2d.toml>";

/// Loads a scenario file, or the built-in one.
pub fn load_world(scenario: Option<&std::path::Path>) -> Result<bestshot_sim::AnyWorld, bestshot_sim::SpecError> {
    use bestshot_sim::{AnyWorld, Scenario};
    match scenario {
        Some(path) => AnyWorld::load(path),
        None => {
            let path = std::path::Path::new(DEFAULT_SCENARIO_NAME);
            let scenario = Scenario::parse_with(path, DEFAULT_SCENARIO, &|_| Ok(DEFAULT_MISSION.to_string()))?;
            AnyWorld::from_scenario(scenario, path)
        }
    }
}
