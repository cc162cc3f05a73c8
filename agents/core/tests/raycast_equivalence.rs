//! The fast grid traversal returns the same first hit as Algorithm 1 (the
//! reference) for every ray, on random 2D and 3D scenes.

use bestshot_core::math::Vector;
use bestshot_core::raycast::{cast_reference, surface_cells, HitKind, SphereGrid, SphereScene};
use proptest::prelude::*;

fn scene_and_rays<const D: usize>(
    target: Vec<Vec<f64>>,
    obstacles: Vec<Vec<f64>>,
    radii: (f64, f64),
    origin: Vec<f64>,
    dirs: Vec<Vec<f64>>,
) -> (SphereScene<D>, Vector<D>, Vec<Vector<D>>) {
    let v = |c: &Vec<f64>| Vector::<D>::from_column_slice(&c[..D]);
    let t: Vec<Vector<D>> = target.iter().map(v).collect();
    let o: Vec<Vector<D>> = obstacles.iter().map(v).collect();
    let dirs = dirs.iter().map(v).filter(|d| d.norm() > 1e-3).map(|d| d.normalize()).collect();
    (SphereScene::new(&t, &o, radii.0, radii.1), v(&origin), dirs)
}

fn coords(n: std::ops::Range<usize>) -> impl Strategy<Value = Vec<Vec<f64>>> {
    prop::collection::vec(prop::collection::vec(-10.0f64..10.0, 3), n)
}

fn check<const D: usize>(scene: SphereScene<D>, p: Vector<D>, dirs: Vec<Vector<D>>, cell: f64, d_max: f64) {
    let mut reference = Vec::new();
    cast_reference(&scene, &p, &dirs, d_max, &mut reference);
    let grid = SphereGrid::new(scene, cell);
    let mut fast = Vec::new();
    grid.cast(&p, &dirs, d_max, &mut fast);
    for (k, (r, f)) in reference.iter().zip(&fast).enumerate() {
        assert_eq!(r.kind, f.kind, "ray {k}: {:?}", dirs[k]);
        assert_eq!(r.distance, f.distance, "ray {k}");
        assert_eq!(r.point, f.point, "ray {k}");
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn fast_equals_reference_2d(
        target in coords(1..60),
        obstacles in coords(0..60),
        radii in (0.05f64..1.5, 0.05f64..1.5),
        origin in prop::collection::vec(-12.0f64..12.0, 3),
        dirs in coords(1..40),
        cell in 0.1f64..3.0,
        d_max in 1.0f64..30.0,
    ) {
        let (scene, p, dirs) = scene_and_rays::<2>(target, obstacles, radii, origin, dirs);
        check(scene, p, dirs, cell, d_max);
    }

    #[test]
    fn fast_equals_reference_3d(
        target in coords(1..80),
        obstacles in coords(0..80),
        radii in (0.05f64..1.5, 0.05f64..1.5),
        origin in prop::collection::vec(-12.0f64..12.0, 3),
        dirs in coords(1..40),
        cell in 0.1f64..3.0,
        d_max in 1.0f64..30.0,
    ) {
        let (scene, p, dirs) = scene_and_rays::<3>(target, obstacles, radii, origin, dirs);
        check(scene, p, dirs, cell, d_max);
    }

    /// Dense lattices (like real targets and maps), where ties and
    /// overlapping spheres are common.
    #[test]
    fn fast_equals_reference_on_lattices(
        n in 2usize..12,
        spacing in 0.2f64..1.0,
        radius in 0.1f64..0.8,
        origin in prop::collection::vec(-3.0f64..3.0, 3),
        dirs in coords(1..40),
    ) {
        let mut pts = Vec::new();
        for i in 0..n {
            for j in 0..n {
                pts.push(vec![i as f64 * spacing, 4.0, j as f64 * spacing]);
                pts.push(vec![i as f64 * spacing, 2.0 + j as f64 * spacing * 0.5, 1.0]);
            }
        }
        let (target, obstacles) = pts.split_at(pts.len() / 2);
        let (scene, p, dirs) = scene_and_rays::<3>(target.to_vec(), obstacles.to_vec(), (radius, radius), origin, dirs);
        check(scene, p, dirs, spacing, 20.0);
    }

    /// Rays along the axes and in the coordinate planes (components exactly
    /// zero), from origins on the lattice's planes, inside and outside the
    /// grid's box: where a ray runs along cell walls or starts on one, and
    /// rounding decides which cell it is in.
    #[test]
    fn rays_along_axes_and_cell_walls_hit_what_the_reference_hits(
        n in 2usize..8,
        spacing in prop::sample::select(vec![0.25f64, 0.5, 1.0, 0.3]),
        radius in 0.1f64..0.6,
        origin in prop::collection::vec(-4i32..12, 3),
        half_steps in prop::collection::vec(any::<bool>(), 3),
        dirs in prop::collection::vec((prop::collection::vec(-1.0f64..1.0, 3), 0u8..7), 1..40),
    ) {
        let mut pts = Vec::new();
        for i in 0..n {
            for j in 0..n {
                pts.push(vec![i as f64 * spacing, 3.0 * spacing, j as f64 * spacing]);
                pts.push(vec![i as f64 * spacing, j as f64 * spacing, 1.0]);
            }
        }
        let (target, obstacles) = pts.split_at(pts.len() / 2);
        let origin: Vec<f64> = origin
            .iter()
            .zip(&half_steps)
            .map(|(&o, &half)| o as f64 * spacing * 0.5 + if half { 0.0 } else { spacing * 0.25 })
            .collect();
        // Zero the components the mask's bits name (never all three).
        let dirs: Vec<Vec<f64>> = dirs
            .into_iter()
            .map(|(d, mask)| d.iter().enumerate().map(|(a, &v)| if mask >> a & 1 == 1 { 0.0 } else { v }).collect())
            .collect();
        let radii = (radius, radius);
        let (scene, p, rays) = scene_and_rays::<3>(target.to_vec(), obstacles.to_vec(), radii, origin.clone(), dirs.clone());
        check(scene, p, rays, spacing, 20.0);
        let (scene, p, rays) = scene_and_rays::<2>(target.to_vec(), obstacles.to_vec(), radii, origin, dirs);
        check(scene, p, rays, spacing, 20.0);
    }

    /// Two clusters apart (like the paper's obstacle in front of its
    /// target), seen from outside the grid's box: a ray walks one box's
    /// stretch, crosses the empty space between, and walks the other's.
    #[test]
    fn rays_from_outside_across_the_gap_between_two_clusters_hit_what_the_reference_hits(
        n in 2usize..9,
        spacing in 0.25f64..0.8,
        radius_factor in 0.5f64..1.0,
        gap in 1.0f64..8.0,
        origin in prop::collection::vec(-6.0f64..8.0, 3),
        dirs in coords(1..60),
    ) {
        let radius = spacing * radius_factor;
        let mut near = Vec::new();
        let mut far = Vec::new();
        for i in 0..n {
            for j in 0..n {
                // A half-width slab in front, a full one behind it.
                if i < n / 2 + 1 {
                    near.push(vec![i as f64 * spacing, 0.0, j as f64 * spacing]);
                }
                far.push(vec![i as f64 * spacing, gap + spacing, j as f64 * spacing]);
            }
        }
        // In front of the near slab, outside the box along y.
        let origin = vec![origin[0], -1.5 - origin[1].abs(), origin[2]];
        // Mostly towards +y, so that rays pass both slabs.
        let dirs: Vec<Vec<f64>> = dirs.into_iter().map(|d| vec![d[0], d[1].abs() + 0.5, d[2]]).collect();
        let (scene, p, rays) = scene_and_rays::<3>(far, near, (radius, radius), origin, dirs);
        check(scene, p, rays, spacing, 30.0);
    }

    /// A solid obstacle cast as its shell ([`surface_cells`]) gives every
    /// ray the same first hit as Algorithm 1 against every cell, from any
    /// viewpoint outside the spheres.
    #[test]
    fn a_solid_obstacle_cast_as_its_shell_hits_like_every_cell(
        size in prop::collection::vec(1usize..7, 3),
        res in 0.25f64..1.0,
        radius_factor in 0.8661f64..1.3,
        origin in prop::collection::vec(-8.0f64..12.0, 3),
        dirs in coords(1..60),
        flat in any::<bool>(),
    ) {
        let dims = if flat { 2 } else { 3 };
        let radius = res * radius_factor;
        let mut cells = Vec::new();
        for i in 0..size[0] {
            for j in 0..size[1] {
                for k in 0..if dims == 3 { size[2] } else { 1 } {
                    cells.push(vec![(i as f64 + 0.5) * res, (j as f64 + 0.5) * res, (k as f64 + 0.5) * res]);
                }
            }
        }
        let target = vec![vec![-1.0, 2.0, 1.0], vec![-1.0, 2.5, 1.0]];
        if dims == 3 {
            shell_check::<3>(target, cells, radius, res, origin, dirs);
        } else {
            shell_check::<2>(target, cells, radius, res, origin, dirs);
        }
    }
}

fn shell_check<const D: usize>(
    target: Vec<Vec<f64>>,
    cells: Vec<Vec<f64>>,
    radius: f64,
    res: f64,
    origin: Vec<f64>,
    dirs: Vec<Vec<f64>>,
) {
    let (scene, p, dirs) = scene_and_rays::<D>(target, cells, (0.3, radius), origin, dirs);
    let all: Vec<Vector<D>> = scene.centers[scene.n_target..].to_vec();
    if scene.centers.iter().enumerate().any(|(i, c)| (c - p).norm() <= if i < scene.n_target { 0.3 } else { radius }) {
        return; // the viewpoint is inside a sphere
    }
    let shell = surface_cells(&all, res, radius);
    let mut reference = Vec::new();
    cast_reference(&scene, &p, &dirs, 25.0, &mut reference);
    let grid = SphereGrid::new(
        SphereScene::new(&scene.centers[..scene.n_target], &shell, scene.target_radius, radius),
        res.max(radius),
    );
    let mut fast = Vec::new();
    grid.cast(&p, &dirs, 25.0, &mut fast);
    let class = |k: HitKind| match k {
        HitKind::Target(i) => (0, i),
        HitKind::Obstacle(_) => (1, 0),
        HitKind::Miss => (2, 0),
    };
    for (k, (r, f)) in reference.iter().zip(&fast).enumerate() {
        assert_eq!(class(r.kind), class(f.kind), "ray {k}: {:?}", dirs[k]);
        assert_eq!(r.distance, f.distance, "ray {k}");
        assert_eq!(r.point, f.point, "ray {k}");
    }
}

#[test]
fn a_solid_block_keeps_only_its_shell() {
    let res = 0.5;
    let cells: Vec<Vector<3>> = (0..27)
        .map(|f| Vector::<3>::new((f % 3) as f64 + 0.5, ((f / 3) % 3) as f64 + 0.5, (f / 9) as f64 + 0.5) * res)
        .collect();
    assert_eq!(surface_cells(&cells, res, 0.45).len(), 26, "the centre cell of a 3 x 3 x 3 block is hidden");
    assert_eq!(surface_cells(&cells, res, 0.40).len(), 27, "below res sqrt(3) / 2 every cell is kept");
}
