//! Frames turned into what the agent integrates: beams in the world frame.

use bestshot_core::bayes::Beam;
use bestshot_core::camera::{Camera, CameraParams};
use bestshot_core::math::{Frame, Vector};
use bestshot_proto::sensor::{CloudPoint, DepthFrameHeader, FrameError, PointCloudHeader, FLAG_MOVING, POINT_HIT};

fn invalid(field: &'static str, reason: impl Into<String>) -> FrameError {
    FrameError::Invalid { field, reason: reason.into() }
}

/// A frame (depth image or point cloud), validated and turned into beams
/// (world frame).
#[derive(Debug, Clone)]
pub struct SensorFrame<const D: usize> {
    /// The frame's number.
    pub sequence: u64,
    /// The simulation's tick (0 on a real robot).
    pub tick: u64,
    /// When it was taken, ns of the robot's clock.
    pub timestamp_ns: u64,
    /// When it was taken, s (`timestamp_ns` in seconds).
    pub time_s: f64,
    /// The sensor origin.
    pub position: Vector<D>,
    /// The vehicle's heading, rad.
    pub heading: f64,
    /// Whether the robot was moving.
    pub moving: bool,
    /// One beam per valid ray.
    pub beams: Vec<Beam<D>>,
}

impl<const D: usize> SensorFrame<D> {
    /// A frame from its header's fields (either layout) and its beams.
    fn new(
        sequence: u64,
        tick: u64,
        timestamp_ns: u64,
        position: Vector<D>,
        heading: f64,
        flags: u32,
        beams: Vec<Beam<D>>,
    ) -> Self {
        SensorFrame {
            sequence,
            tick,
            timestamp_ns,
            time_s: timestamp_ns as f64 * 1e-9,
            position,
            heading,
            moving: flags & FLAG_MOVING != 0,
            beams,
        }
    }
}

/// What a ray pattern depends on: width, height, and the bits of the two
/// fields of view and of the range.
type PatternKey = (u32, u32, u64, u64, u64);

/// Turns validated depths into beams, caching the ray pattern.
#[derive(Debug, Default)]
pub struct BeamDecoder<const D: usize> {
    pattern: Option<(PatternKey, Camera<D>)>,
    dirs: Vec<Vector<D>>,
}

impl<const D: usize> BeamDecoder<D> {
    /// Validates `header` and `depths`, then computes the beams.
    pub fn decode(&mut self, header: &DepthFrameHeader, depths: &[f32]) -> Result<SensorFrame<D>, FrameError> {
        header.validate::<D>(depths.len())?;
        let key =
            (header.width, header.height, header.fov[0].to_bits(), header.fov[1].to_bits(), header.max_range.to_bits());
        if self.pattern.as_ref().is_none_or(|(k, _)| *k != key) {
            let params = CameraParams {
                fov_deg: header.fov.iter().take(D - 1).map(|f| f.to_degrees()).collect(),
                range: header.max_range,
                rays: if D == 2 {
                    vec![header.width as usize]
                } else {
                    vec![header.width as usize, header.height as usize]
                },
                capture_radius: 1.0,
                obstacle_radius: None,
            };
            let camera = Camera::<D>::new(&params).map_err(|e| invalid("fov", e.to_string()))?;
            self.pattern = Some((key, camera));
        }
        let (_, camera) = self.pattern.as_ref().expect("just set");
        let forward = Vector::<D>::from_fn(|a, _| header.forward[a]);
        let frame = Frame::looking_along(&forward).ok_or_else(|| invalid("forward", "the optical axis is zero"))?;
        camera.ray_directions(&frame, &mut self.dirs);
        let position = Vector::<D>::from_fn(|a, _| header.position[a]);
        let range = header.max_range;
        let beams = self
            .dirs
            .iter()
            .zip(depths)
            .filter_map(|(d, &t)| {
                let t = f64::from(t);
                if t.is_nan() || t <= 0.0 {
                    None
                } else if t.is_finite() && t <= range {
                    Some(Beam { end: position + d * t, hit: true })
                } else {
                    Some(Beam { end: position + d * range, hit: false })
                }
            })
            .collect();
        Ok(SensorFrame::new(
            header.sequence,
            header.tick,
            header.timestamp_ns,
            position,
            header.heading,
            header.flags,
            beams,
        ))
    }
}

/// Validates a point cloud and turns its points into beams from the origin.
pub fn points_to_frame<const D: usize>(
    header: &PointCloudHeader,
    points: &[CloudPoint],
) -> Result<SensorFrame<D>, FrameError> {
    header.validate::<D>(points)?;
    let position = Vector::<D>::from_fn(|a, _| header.origin[a]);
    let beams = points
        .iter()
        .map(|p| {
            let d = [p.x, p.y, p.z];
            Beam { end: position + Vector::<D>::from_fn(|a, _| f64::from(d[a])), hit: p.flags & POINT_HIT != 0 }
        })
        .collect();
    Ok(SensorFrame::new(
        header.sequence,
        header.tick,
        header.timestamp_ns,
        position,
        header.heading,
        header.flags,
        beams,
    ))
}
