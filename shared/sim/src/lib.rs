#![warn(missing_docs)]
//! # skywatch-sim
//!
//! The embedded default source of skywatch: a 3D airspace seen by N static cameras
//! with different, unknown poses and intrinsics. It holds multirotor drones (small,
//! blurry, erratic), a fixed-wing aircraft (fast, larger, straight passes), birds
//! (flapping, dipping), slow large low-contrast clouds whose sharper edges fire the
//! frame-difference detector, a homogeneous sky over snowy ground and a tree line,
//! and sensor noise. Everything is a deterministic function of the seed and the
//! frame number, so a restarted capture process continues the same scene and the
//! ground truth can be regenerated without rendering.
//!
//! ```
//! use skywatch_sim::{Scene, SceneConfig};
//! let scene = Scene::new(&SceneConfig { cameras: 2, ..Default::default() }).unwrap();
//! let truth = scene.truth(0, 30);
//! assert!(truth.iter().all(|b| b.w >= 1.0 && b.h >= 1.0));
//! ```

mod render;
pub mod rng;

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

pub use render::CameraRenderer;
use rng::Rng;

/// Configuration of the synthetic scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// Everything derives from this seed.
    pub seed: u64,
    /// Number of cameras.
    pub cameras: usize,
    /// Frame width, px.
    pub width: u32,
    /// Frame height, px.
    pub height: u32,
    /// Frame rate of every camera.
    pub fps: f64,
    /// Drones in the airspace.
    pub drones: usize,
    /// Aircraft passes across the cameras' common view.
    pub aircraft: usize,
    /// Birds.
    pub birds: usize,
    /// Moving clouds on.
    pub clouds: bool,
    /// Standard deviation of the sensor noise, grey levels (0..=8).
    pub noise_sigma: f32,
    /// Per-camera time offset in frames (camera c's frame k shows scene time
    /// `(k + offset[c]) / fps`); when empty, drawn from the seed within
    /// `±max_offset_frames` (camera 0 has 0).
    pub camera_offsets_frames: Vec<i32>,
    /// Bound of the drawn offsets, frames.
    pub max_offset_frames: i32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            seed: 7,
            cameras: 4,
            width: 1280,
            height: 720,
            fps: 30.0,
            drones: 3,
            aircraft: 1,
            birds: 2,
            clouds: true,
            noise_sigma: 2.0,
            camera_offsets_frames: Vec::new(),
            max_offset_frames: 3,
        }
    }
}

/// Errors of a scene configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SceneError {
    /// A value out of range.
    #[error("scene.{key}: {reason}")]
    Invalid {
        /// The key within `[scene]`.
        key: &'static str,
        /// Why.
        reason: String,
    },
}

fn invalid(key: &'static str, reason: impl Into<String>) -> SceneError {
    SceneError::Invalid {
        key,
        reason: reason.into(),
    }
}

impl SceneConfig {
    /// Checks every value, naming the bad key.
    pub fn validate(&self) -> Result<(), SceneError> {
        if self.cameras == 0 || self.cameras > 16 {
            return Err(invalid("cameras", "must be 1..=16"));
        }
        if !(64..=4096).contains(&self.width) || !(64..=4096).contains(&self.height) {
            return Err(invalid("width", "width and height must be 64..=4096"));
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 240.0) {
            return Err(invalid("fps", "must be in (0, 240]"));
        }
        if self.drones + self.aircraft + self.birds > 40 {
            return Err(invalid("drones", "at most 40 targets in all"));
        }
        if !(0.0..=8.0).contains(&self.noise_sigma) {
            return Err(invalid("noise_sigma", "must be 0..=8"));
        }
        if !self.camera_offsets_frames.is_empty()
            && self.camera_offsets_frames.len() != self.cameras
        {
            return Err(invalid(
                "camera_offsets_frames",
                format!("needs one entry per camera ({})", self.cameras),
            ));
        }
        if !(0..=300).contains(&self.max_offset_frames) {
            return Err(invalid("max_offset_frames", "must be 0..=300"));
        }
        Ok(())
    }
}

/// Kind of a target; `mot_class` is the class column of the ground truth (the
/// Halmstad codes: 1 aircraft, 2 bird, 3 drone).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetKind {
    /// A drone.
    Drone,
    /// An aircraft.
    Aircraft,
    /// A bird.
    Bird,
}

impl TargetKind {
    /// The class column of the ground truth.
    pub fn mot_class(self) -> u32 {
        match self {
            TargetKind::Aircraft => 1,
            TargetKind::Bird => 2,
            TargetKind::Drone => 3,
        }
    }
    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            TargetKind::Drone => "drone",
            TargetKind::Aircraft => "aircraft",
            TargetKind::Bird => "bird",
        }
    }
}

/// A pinhole camera: `point_in_cam = cam_from_world * (p - centre)`, x right, y
/// down, z forward.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    /// Position, metres (east, north, up).
    pub centre: Vector3<f64>,
    /// Rotation from world to camera axes.
    pub cam_from_world: Matrix3<f64>,
    /// Focal length, px.
    pub focal: f64,
    /// Principal point, px.
    pub cx: f64,
    /// Principal point, px.
    pub cy: f64,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// This camera's time offset, frames (see `SceneConfig::camera_offsets_frames`).
    pub offset_frames: i32,
}

impl CameraModel {
    /// Pixel position and depth of a world point, if in front of the camera.
    pub fn project(&self, p: &Vector3<f64>) -> Option<(f64, f64, f64)> {
        let q = self.cam_from_world * (p - self.centre);
        if q.z <= 1.0 {
            return None;
        }
        Some((
            self.focal * q.x / q.z + self.cx,
            self.focal * q.y / q.z + self.cy,
            q.z,
        ))
    }

    /// World direction of the ray through pixel `(u, v)`.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        let d = Vector3::new((u - self.cx) / self.focal, (v - self.cy) / self.focal, 1.0);
        (self.cam_from_world.transpose() * d).normalize()
    }
}

#[derive(Debug, Clone)]
enum Motion {
    /// Centre plus sums of sinusoids per axis (slow wander + fast jitter).
    Wander {
        centre: Vector3<f64>,
        terms: Vec<(Vector3<f64>, f64, Vector3<f64>)>, // amplitude, omega, phase
    },
    /// Repeated straight passes: each pass of `duration` s starts at `start` with
    /// `velocity`, then `gap` s out of sight.
    Passes {
        start: Vector3<f64>,
        velocity: Vector3<f64>,
        duration: f64,
        gap: f64,
    },
    /// Circling with a vertical dip.
    Circle {
        centre: Vector3<f64>,
        radius: f64,
        omega: f64,
        phase: f64,
        dip_amp: f64,
        dip_omega: f64,
    },
}

/// One object flying in the scene.
#[derive(Debug, Clone)]
pub struct Target {
    /// What it is.
    pub kind: TargetKind,
    /// Identity of the object (aircraft passes get `id + 1000 * pass`).
    pub id: u32,
    /// Physical width and height, metres.
    pub size: (f64, f64),
    /// Grey level of the body.
    pub tone: u8,
    /// Wing-beat frequency (birds), Hz.
    pub flap_hz: f64,
    motion: Motion,
}

impl Target {
    /// Position at time `t` s and the identity it has then (None when an aircraft
    /// is between passes).
    pub fn state(&self, t: f64) -> Option<(Vector3<f64>, u32)> {
        match &self.motion {
            Motion::Wander { centre, terms } => {
                let mut p = *centre;
                for (a, w, ph) in terms {
                    p.x += a.x * (w * t + ph.x).sin();
                    p.y += a.y * (w * t + ph.y).sin();
                    p.z += a.z * (w * t + ph.z).sin();
                }
                Some((p, self.id))
            }
            Motion::Passes {
                start,
                velocity,
                duration,
                gap,
            } => {
                let period = duration + gap;
                let tt = t.rem_euclid(period);
                let pass = (t / period).floor() as i64;
                if tt > *duration {
                    return None;
                }
                let id = self.id + 1000 * pass.rem_euclid(1_000_000) as u32;
                // Alternate direction each pass.
                let (s, v) = if pass.rem_euclid(2) == 0 {
                    (*start, *velocity)
                } else {
                    (start + velocity * *duration, -velocity)
                };
                Some((s + v * tt, id))
            }
            Motion::Circle {
                centre,
                radius,
                omega,
                phase,
                dip_amp,
                dip_omega,
            } => {
                let a = omega * t + phase;
                Some((
                    centre
                        + Vector3::new(
                            radius * a.cos(),
                            radius * a.sin(),
                            dip_amp * (dip_omega * t).sin(),
                        ),
                    self.id,
                ))
            }
        }
    }

    /// Width scale of the silhouette at time `t` (wing beats of birds).
    pub fn flap(&self, t: f64) -> f64 {
        if self.kind == TargetKind::Bird {
            0.45 + 0.55 * (std::f64::consts::PI * self.flap_hz * t).sin().abs()
        } else {
            1.0
        }
    }
}

/// Ground truth of one target in one camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthBox {
    /// The target's id (the ground truth's id column).
    pub id: u32,
    /// What it is.
    pub kind: TargetKind,
    /// Box left (pixels), clipped to the image.
    pub x: f64,
    /// Box top, px.
    pub y: f64,
    /// Box width, px.
    pub w: f64,
    /// Box height, px.
    pub h: f64,
    /// Projected centre (unclipped), px.
    pub u: f64,
    /// Projected centre (unclipped), px.
    pub v: f64,
    /// Depth in front of the camera, metres.
    pub depth: f64,
    /// World position, metres (east, north, up).
    pub world: Vector3<f64>,
}

/// The scene: cameras and targets.
#[derive(Debug, Clone)]
pub struct Scene {
    /// What it was built from.
    pub config: SceneConfig,
    /// Its cameras, by id.
    pub cameras: Vec<CameraModel>,
    /// Its targets.
    pub targets: Vec<Target>,
}

impl Scene {
    #[expect(
        clippy::too_many_lines,
        reason = "cameras, drones, aircraft and birds are drawn from one random stream in a fixed order, which fixes the scene; one function keeps that order visible"
    )]
    /// The scene `config` describes (the same one for the same config); an
    /// error names a value out of range.
    pub fn new(config: &SceneConfig) -> Result<Self, SceneError> {
        config.validate()?;
        let mut rng = Rng::new(config.seed ^ 0x5eed_5ca1_ab1e);
        let n = config.cameras;
        let base_az = rng.range(0.0, std::f64::consts::TAU);
        let span = if n > 1 { 100f64.to_radians() } else { 0.0 };
        let mut cameras = Vec::with_capacity(n);
        for c in 0..n {
            let az = base_az + span * c as f64 / (n.max(2) - 1) as f64 + rng.range(-0.12, 0.12);
            let radius = rng.range(160.0, 220.0);
            let centre = Vector3::new(radius * az.cos(), radius * az.sin(), rng.range(1.5, 3.0));
            let target = Vector3::new(
                rng.range(-15.0, 15.0),
                rng.range(-15.0, 15.0),
                rng.range(40.0, 50.0),
            );
            let roll = rng.range(-3.0f64, 3.0).to_radians();
            let focal = rng.range(880.0, 1250.0);
            let cam_from_world = look_at(&centre, &target, roll);
            let offset = if !config.camera_offsets_frames.is_empty() {
                config.camera_offsets_frames[c]
            } else if c == 0 || config.max_offset_frames == 0 {
                0
            } else {
                rng.int(-config.max_offset_frames, config.max_offset_frames)
            };
            cameras.push(CameraModel {
                centre,
                cam_from_world,
                focal,
                cx: config.width as f64 / 2.0 + rng.range(-12.0, 12.0),
                cy: config.height as f64 / 2.0 + rng.range(-10.0, 10.0),
                width: config.width,
                height: config.height,
                offset_frames: offset,
            });
        }
        let mut targets = Vec::new();
        let mut id = 1;
        for _ in 0..config.drones {
            let centre = Vector3::new(
                rng.range(-45.0, 45.0),
                rng.range(-45.0, 45.0),
                rng.range(55.0, 90.0),
            );
            let mut terms = Vec::new();
            for k in 0..3 {
                let (amp, w) = match k {
                    0 => (rng.range(18.0, 32.0), rng.range(0.12, 0.22)),
                    1 => (rng.range(6.0, 12.0), rng.range(0.35, 0.6)),
                    _ => (rng.range(0.6, 1.4), rng.range(1.8, 3.2)), // erratic jitter
                };
                terms.push((
                    Vector3::new(amp, amp * rng.range(0.6, 1.0), amp * rng.range(0.15, 0.35)),
                    w,
                    Vector3::new(
                        rng.range(0.0, std::f64::consts::TAU),
                        rng.range(0.0, std::f64::consts::TAU),
                        rng.range(0.0, std::f64::consts::TAU),
                    ),
                ));
            }
            let span = rng.range(0.6, 1.1);
            targets.push(Target {
                kind: TargetKind::Drone,
                id,
                size: (span, span * rng.range(0.55, 0.75)),
                tone: rng.int(30, 70) as u8,
                flap_hz: 0.0,
                motion: Motion::Wander { centre, terms },
            });
            id += 1;
        }
        // Aircraft fly straight passes on the far side of the airspace, across the
        // cameras' common view.
        let view = base_az + span / 2.0;
        let far = -Vector3::new(view.cos(), view.sin(), 0.0);
        for _ in 0..config.aircraft {
            let heading = view + std::f64::consts::FRAC_PI_2 + rng.range(-0.5, 0.5);
            let speed = rng.range(45.0, 65.0);
            let alt = rng.range(85.0, 120.0);
            let half = 450.0;
            let dir = Vector3::new(heading.cos(), heading.sin(), 0.0);
            let through = far * rng.range(100.0, 170.0) + Vector3::new(0.0, 0.0, alt);
            let start = through - dir * half;
            targets.push(Target {
                kind: TargetKind::Aircraft,
                id,
                size: (rng.range(9.0, 12.0), rng.range(2.0, 2.8)),
                tone: rng.int(45, 85) as u8,
                flap_hz: 0.0,
                motion: Motion::Passes {
                    start,
                    velocity: dir * speed,
                    duration: 2.0 * half / speed,
                    gap: rng.range(6.0, 10.0),
                },
            });
            id += 1;
        }
        for _ in 0..config.birds {
            targets.push(Target {
                kind: TargetKind::Bird,
                id,
                size: (rng.range(0.8, 1.3), rng.range(0.2, 0.3)),
                tone: rng.int(25, 60) as u8,
                flap_hz: rng.range(2.5, 4.5),
                motion: Motion::Circle {
                    centre: Vector3::new(
                        rng.range(-35.0, 35.0),
                        rng.range(-35.0, 35.0),
                        rng.range(45.0, 80.0),
                    ),
                    radius: rng.range(20.0, 45.0),
                    omega: rng.range(0.2, 0.35) * if rng.coin() { 1.0 } else { -1.0 },
                    phase: rng.range(0.0, std::f64::consts::TAU),
                    dip_amp: rng.range(3.0, 8.0),
                    dip_omega: rng.range(0.5, 1.1),
                },
            });
            id += 1;
        }
        Ok(Self {
            config: config.clone(),
            cameras,
            targets,
        })
    }

    /// Scene time of frame `frame` of camera `cam`, seconds.
    pub fn time_of(&self, cam: usize, frame: u64) -> f64 {
        (frame as f64 + self.cameras[cam].offset_frames as f64) / self.config.fps
    }

    /// Ground-truth boxes of camera `cam` at frame `frame` (0-based).
    pub fn truth(&self, cam: usize, frame: u64) -> Vec<TruthBox> {
        let mut out = Vec::new();
        let Some(camera) = self.cameras.get(cam) else {
            return out;
        };
        let t = self.time_of(cam, frame);
        for tg in &self.targets {
            if let Some(b) = project_target(camera, tg, t) {
                out.push(b);
            }
        }
        out
    }
}

/// Box of a target in a camera at time `t`, clipped to the image; None when out of
/// sight.
pub(crate) fn project_target(camera: &CameraModel, tg: &Target, t: f64) -> Option<TruthBox> {
    let (p, id) = tg.state(t)?;
    let (u, v, depth) = camera.project(&p)?;
    let w = (camera.focal * tg.size.0 * tg.flap(t) / depth).max(1.5);
    let h = (camera.focal * tg.size.1 / depth).max(1.5);
    let (wi, hi) = (camera.width as f64, camera.height as f64);
    let x0 = (u - w / 2.0).max(0.0);
    let y0 = (v - h / 2.0).max(0.0);
    let x1 = (u + w / 2.0).min(wi);
    let y1 = (v + h / 2.0).min(hi);
    if u < 0.0 || v < 0.0 || u >= wi || v >= hi || x1 - x0 < 1.0 || y1 - y0 < 1.0 {
        return None;
    }
    Some(TruthBox {
        id,
        kind: tg.kind,
        x: x0,
        y: y0,
        w: x1 - x0,
        h: y1 - y0,
        u,
        v,
        depth,
        world: p,
    })
}

/// Rotation that points the camera's z axis from `eye` to `target`, with the image
/// x axis horizontal (then rolled by `roll`).
fn look_at(eye: &Vector3<f64>, target: &Vector3<f64>, roll: f64) -> Matrix3<f64> {
    let z = (target - eye).normalize();
    let up = Vector3::new(0.0, 0.0, 1.0);
    let x = z.cross(&up).normalize(); // right
    let y = z.cross(&x); // down
    let (s, c) = roll.sin_cos();
    let xr = x * c + y * s;
    let yr = -x * s + y * c;
    Matrix3::from_rows(&[xr.transpose(), yr.transpose(), z.transpose()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_gives_the_same_scene_and_another_seed_a_different_one() {
        let a = Scene::new(&SceneConfig::default()).unwrap();
        let b = Scene::new(&SceneConfig::default()).unwrap();
        assert_eq!(a.truth(2, 100), b.truth(2, 100));
        let c = Scene::new(&SceneConfig {
            seed: 8,
            ..Default::default()
        })
        .unwrap();
        assert_ne!(a.truth(2, 100), c.truth(2, 100));
    }

    #[test]
    fn every_camera_sees_targets_of_every_kind_in_the_default_scene() {
        let s = Scene::new(&SceneConfig::default()).unwrap();
        for cam in 0..4 {
            let mut kinds = std::collections::HashSet::new();
            let mut sizes = Vec::new();
            for f in (0..1800).step_by(5) {
                for b in s.truth(cam, f) {
                    kinds.insert(b.kind);
                    sizes.push(b.w.max(b.h));
                }
            }
            assert_eq!(kinds.len(), 3, "camera {cam} sees {kinds:?}");
            let max = sizes.iter().cloned().fold(0.0, f64::max);
            let min = sizes.iter().cloned().fold(1e9, f64::min);
            assert!((1.5..6.0).contains(&min), "camera {cam} smallest {min}");
            assert!((15.0..45.0).contains(&max), "camera {cam} largest {max}");
        }
    }

    #[test]
    fn projection_of_the_look_at_point_lands_near_the_principal_point() {
        let eye = Vector3::new(100.0, 0.0, 2.0);
        let target = Vector3::new(0.0, 0.0, 50.0);
        let cam = CameraModel {
            centre: eye,
            cam_from_world: look_at(&eye, &target, 0.0),
            focal: 1000.0,
            cx: 640.0,
            cy: 360.0,
            width: 1280,
            height: 720,
            offset_frames: 0,
        };
        let (u, v, _) = cam.project(&target).unwrap();
        assert!((u - 640.0).abs() < 1e-6 && (v - 360.0).abs() < 1e-6);
        // A point higher up appears higher in the image (smaller v).
        let (_, v2, _) = cam
            .project(&(target + Vector3::new(0.0, 0.0, 10.0)))
            .unwrap();
        assert!(v2 < v);
    }

    #[test]
    fn bad_scene_values_name_their_key() {
        let e = SceneConfig {
            cameras: 0,
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("scene.cameras"));
        let e = SceneConfig {
            camera_offsets_frames: vec![0, 1],
            ..Default::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("camera_offsets_frames"));
    }
}
