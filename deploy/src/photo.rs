//! `bestshot photo`: the photo a camera at a given pose would take, from
//! ground truth.

use bestshot_sim::photo::Photo;
use bestshot_sim::World;

/// Parses `x,y[,z]` for option `--name`.
pub fn parse_point<const D: usize>(name: &str, text: &str) -> anyhow::Result<nalgebra::SVector<f64, D>> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    anyhow::ensure!(parts.len() == D, "--{name}: expected {D} comma-separated coordinates, got {:?}", text);
    let mut v = nalgebra::SVector::<f64, D>::zeros();
    for (i, p) in parts.iter().enumerate() {
        v[i] = p.parse::<f64>().map_err(|_| anyhow::anyhow!("--{name}: {p:?} is not a number"))?;
        anyhow::ensure!(v[i].is_finite(), "--{name}: {p:?} is not finite");
    }
    Ok(v)
}

/// Renders the photo from `from` (`x,y[,z]`) looking at `look_at` (the
/// target's centroid if `None`), `width` x `height` pixels, with the
/// mission's field of view.
pub fn render<const D: usize>(
    world: &World<D>,
    from: &str,
    look_at: Option<&str>,
    width: usize,
    height: usize,
) -> anyhow::Result<Photo> {
    let from = parse_point::<D>("from", from)?;
    let look_at = match look_at {
        Some(t) => parse_point::<D>("look-at", t)?,
        None => world.mission.target.centroid(),
    };
    anyhow::ensure!((look_at - from).norm() > 1e-9, "--look-at: coincides with --from");
    let fov = &world.mission.spec.camera.fov_deg;
    Ok(bestshot_sim::photo::render(world, &from, &look_at, fov, width, height))
}
