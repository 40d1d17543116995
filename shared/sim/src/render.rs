//! Rendering of one camera of the scene into a caller's buffer.
//!
//! The static part (sky gradient, tree line, snowy ground) is computed once per
//! camera. Per frame, one fused pass writes background + drifting clouds (a
//! periodic texture shifted by whole pixels, masked to the sky) + sensor noise
//! (a precomputed table read at a per-frame offset), all with saturating byte
//! arithmetic that the compiler vectorises. Targets are then drawn in their small
//! boxes as anti-aliased, blurred silhouettes.

use crate::rng::{fbm, hash64, Rng};
use crate::{project_target, CameraModel, Scene, Target, TargetKind};

/// Period of the cloud texture in x, pixels.
const CLOUD_PERIOD: usize = 2048;

/// Renders frames of one camera.
#[derive(Debug, Clone)]
pub struct CameraRenderer {
    width: usize,
    height: usize,
    camera: CameraModel,
    targets: Vec<Target>,
    fps: f64,
    seed: u64,
    /// Background minus the noise mean.
    background: Vec<u8>,
    /// 0xFF where the sky is, 0 elsewhere.
    sky: Vec<u8>,
    /// Cloud brightness, `(CLOUD_PERIOD + width) x height`, wraps in x.
    clouds: Vec<u8>,
    cloud_stride: usize,
    /// Cloud drift, pixels per frame (whole-pixel steps).
    cloud_speed: f64,
    noise: Vec<u8>,
}

impl CameraRenderer {
    /// Precomputes the static parts of camera `cam` (tens of ms at 720p).
    pub fn new(scene: &Scene, cam: usize) -> Option<Self> {
        let camera = scene.cameras.get(cam)?.clone();
        let cfg = &scene.config;
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let seed = camera_seed(cfg.seed, cam);
        let mut rng = Rng::new(seed);
        let noise_levels = noise_table(&mut rng, w * h + 65_536, cfg.noise_sigma);
        let noise_mean = noise_levels.1;
        let tree_seed = rng.next_u64();
        let ground_seed = rng.next_u64();
        let sky_top = rng.range(120.0, 140.0);
        let sky_horizon = rng.range(170.0, 190.0);
        let mut background = vec![0u8; w * h];
        let mut sky = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let d = camera.ray(x as f64 + 0.5, y as f64 + 0.5);
                let el = d.z.asin().to_degrees();
                let az = d.y.atan2(d.x);
                let tree_el = 0.5
                    + 2.2
                        * fbm(
                            tree_seed,
                            az * 900.0,
                            0.0,
                            40.0,
                            900.0 * std::f64::consts::TAU,
                            4,
                        );
                let v = if el < 0.0 {
                    // Snow: bright, faint texture of the ground seen at grazing angle.
                    let g = fbm(ground_seed, x as f64, y as f64 * 3.0, 64.0, 0.0, 3);
                    214.0 + 14.0 * g
                } else if el < tree_el {
                    let g = fbm(tree_seed ^ 1, x as f64, y as f64, 6.0, 0.0, 2);
                    48.0 + 30.0 * g
                } else {
                    sky[y * w + x] = 0xFF;
                    let k = (el / 40.0).clamp(0.0, 1.0);
                    sky_horizon + (sky_top - sky_horizon) * k
                };
                background[y * w + x] = (v - noise_mean as f64).clamp(0.0, 255.0) as u8;
            }
        }
        let cloud_stride = CLOUD_PERIOD + w;
        let mut clouds = vec![0u8; cloud_stride * h];
        if cfg.clouds {
            let cseed = rng.next_u64();
            let eseed = rng.next_u64();
            let cover = rng.range(0.52, 0.6);
            let amp = rng.range(30.0, 45.0);
            for y in 0..h {
                for x in 0..CLOUD_PERIOD {
                    let n = fbm(
                        cseed,
                        x as f64,
                        y as f64 * 1.6,
                        256.0,
                        CLOUD_PERIOD as f64,
                        6,
                    );
                    // Edge softness varies: most edges are soft, some are sharp
                    // enough to fire the detector when the cloud moves a pixel.
                    let e = fbm(eseed, x as f64, y as f64, 128.0, CLOUD_PERIOD as f64, 2);
                    let soft = 0.004 + 0.09 * e * e;
                    let t = ((n - cover) / soft).clamp(0.0, 1.0);
                    let v = (t * t * (3.0 - 2.0 * t) * amp) as u8;
                    clouds[y * cloud_stride + x] = v;
                }
                let row = &mut clouds[y * cloud_stride..(y + 1) * cloud_stride];
                row.copy_within(0..w, CLOUD_PERIOD);
            }
        }
        Some(Self {
            width: w,
            height: h,
            camera,
            targets: scene.targets.clone(),
            fps: cfg.fps,
            seed,
            background,
            sky,
            clouds,
            cloud_stride,
            cloud_speed: rng.range(0.15, 0.45) * if rng.coin() { 1.0 } else { -1.0 },
            noise: noise_levels.0,
        })
    }

    /// [`Self::new`], through a cache file in `dir`: the precomputed state is
    /// loaded when the file was written for this very scene and camera (checked by
    /// a key of the configuration, the sizes and a checksum), else computed and
    /// written. A restarted capture is back in milliseconds instead of the
    /// precomputation's ~0.65 s at 720p. Any problem with the file means a
    /// recomputation, never an error.
    pub fn new_cached(scene: &Scene, cam: usize, dir: &std::path::Path) -> Option<Self> {
        let key = hash64(
            format!("{:?}/{cam}/{}", scene.config, env!("CARGO_PKG_VERSION"))
                .bytes()
                .fold(0xCBF2_9CE4_8422_2325u64, |h, b| {
                    (h ^ b as u64).wrapping_mul(0x100_0000_01B3)
                }),
        );
        let path = dir.join(format!("sim-cam{cam}-{key:016x}.bin"));
        if let Some(r) = std::fs::read(&path)
            .ok()
            .and_then(|b| Self::from_cache(scene, cam, key, &b))
        {
            return Some(r);
        }
        let r = Self::new(scene, cam)?;
        let _ = std::fs::create_dir_all(dir);
        let tmp = path.with_extension(format!("tmp{}", std::process::id()));
        if std::fs::write(&tmp, r.to_cache(key)).is_err() || std::fs::rename(&tmp, &path).is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        Some(r)
    }

    const CACHE_MAGIC: &'static [u8; 8] = b"SKYSIMR1";

    fn to_cache(&self, key: u64) -> Vec<u8> {
        let parts = [&self.background, &self.sky, &self.clouds, &self.noise];
        let mut out = Vec::with_capacity(64 + parts.iter().map(|p| p.len()).sum::<usize>());
        out.extend_from_slice(Self::CACHE_MAGIC);
        out.extend_from_slice(&key.to_le_bytes());
        out.extend_from_slice(&self.cloud_speed.to_le_bytes());
        for p in parts {
            out.extend_from_slice(&(p.len() as u64).to_le_bytes());
        }
        out.extend_from_slice(&checksum(parts).to_le_bytes());
        for p in parts {
            out.extend_from_slice(p);
        }
        out
    }

    fn from_cache(scene: &Scene, cam: usize, key: u64, b: &[u8]) -> Option<Self> {
        let word = |i: usize| -> Option<u64> {
            Some(u64::from_le_bytes(b.get(i..i + 8)?.try_into().ok()?))
        };
        if b.get(..8)? != Self::CACHE_MAGIC || word(8)? != key {
            return None;
        }
        let cloud_speed = f64::from_bits(word(16)?);
        let lens: Vec<usize> = (0..4)
            .map(|k| word(24 + 8 * k).map(|v| v as usize))
            .collect::<Option<_>>()?;
        let sum = word(56)?;
        let cfg = &scene.config;
        let (w, h) = (cfg.width as usize, cfg.height as usize);
        let cloud_stride = CLOUD_PERIOD + w;
        if lens[0] != w * h
            || lens[1] != w * h
            || lens[2] != cloud_stride * h
            || lens[3] != w * h + 65_536
            || b.len() != 64 + lens.iter().sum::<usize>()
        {
            return None;
        }
        let mut at = 64;
        let mut take = |n: usize| {
            let v = b[at..at + n].to_vec();
            at += n;
            v
        };
        let (background, sky, clouds, noise) =
            (take(lens[0]), take(lens[1]), take(lens[2]), take(lens[3]));
        if checksum([&background, &sky, &clouds, &noise]) != sum || !cloud_speed.is_finite() {
            return None;
        }
        Some(Self {
            width: w,
            height: h,
            camera: scene.cameras.get(cam)?.clone(),
            targets: scene.targets.clone(),
            fps: cfg.fps,
            seed: camera_seed(cfg.seed, cam),
            background,
            sky,
            clouds,
            cloud_stride,
            cloud_speed,
            noise,
        })
    }

    /// Frame width, px.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Frame height, px.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Renders frame `frame` (0-based) into `out` with row stride `stride`.
    /// Returns false when `out` is too small.
    pub fn render(&self, frame: u64, out: &mut [u8], stride: usize) -> bool {
        let (w, h) = (self.width, self.height);
        if stride < w || out.len() < stride * (h - 1) + w {
            return false;
        }
        let t = (frame as f64 + self.camera.offset_frames as f64) / self.fps;
        let scene_frame = frame as i64 + self.camera.offset_frames as i64;
        let shift = (self.cloud_speed * scene_frame as f64)
            .floor()
            .rem_euclid(CLOUD_PERIOD as f64) as usize;
        let noise_off =
            (hash64(self.seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15)) % 65_536) as usize;
        for y in 0..h {
            let o = &mut out[y * stride..y * stride + w];
            let bg = &self.background[y * w..(y + 1) * w];
            let sky = &self.sky[y * w..(y + 1) * w];
            let cl = &self.clouds[y * self.cloud_stride + shift..y * self.cloud_stride + shift + w];
            let nz = &self.noise[noise_off + y * w..noise_off + (y + 1) * w];
            for i in 0..w {
                o[i] = bg[i].saturating_add(cl[i] & sky[i]).saturating_add(nz[i]);
            }
        }
        for tg in &self.targets {
            self.draw_target(tg, t, out, stride);
        }
        true
    }

    fn draw_target(&self, tg: &Target, t: f64, out: &mut [u8], stride: usize) {
        let Some(b) = project_target(&self.camera, tg, t) else {
            return;
        };
        // Unclipped silhouette size.
        let bw = (self.camera.focal * tg.size.0 * tg.flap(t) / b.depth).max(1.5);
        let bh = (self.camera.focal * tg.size.1 / b.depth).max(1.5);
        let (u, v) = (b.u, b.v);
        // Ellipses (dx, dy, a, b) relative to the centre, in pixels.
        let mut parts: [(f64, f64, f64, f64); 4] = [(0.0, 0.0, 0.0, 0.0); 4];
        let n;
        let sigma;
        match tg.kind {
            TargetKind::Drone => {
                parts[0] = (0.0, 0.0, 0.22 * bw, 0.5 * bh);
                parts[1] = (0.0, -0.05 * bh, 0.5 * bw, 0.2 * bh);
                parts[2] = (-0.38 * bw, -0.3 * bh, 0.12 * bw, 0.2 * bh);
                parts[3] = (0.38 * bw, -0.3 * bh, 0.12 * bw, 0.2 * bh);
                n = 4;
                sigma = 1.1; // small and blurry
            }
            TargetKind::Aircraft => {
                parts[0] = (0.0, 0.0, 0.5 * bw, 0.22 * bh);
                parts[1] = (0.05 * bw, 0.0, 0.1 * bw, 0.5 * bh);
                parts[2] = (-0.42 * bw, -0.2 * bh, 0.06 * bw, 0.3 * bh);
                n = 3;
                sigma = 0.7;
            }
            TargetKind::Bird => {
                parts[0] = (-0.25 * bw, -0.15 * bh, 0.25 * bw, 0.3 * bh);
                parts[1] = (0.25 * bw, -0.15 * bh, 0.25 * bw, 0.3 * bh);
                parts[2] = (0.0, 0.1 * bh, 0.12 * bw, 0.4 * bh);
                n = 3;
                sigma = 0.8;
            }
        }
        let pad = 2.0 * sigma + 1.0;
        let x0 = (u - bw / 2.0 - pad).floor().max(0.0) as usize;
        let y0 = (v - bh / 2.0 - pad).floor().max(0.0) as usize;
        let x1 = ((u + bw / 2.0 + pad).ceil() as usize).min(self.width);
        let y1 = ((v + bh / 2.0 + pad).ceil() as usize).min(self.height);
        let tone = tg.tone as f64;
        for y in y0..y1 {
            for x in x0..x1 {
                let px = x as f64 + 0.5 - u;
                let py = y as f64 + 0.5 - v;
                let mut alpha: f64 = 0.0;
                for &(dx, dy, a, bb) in &parts[..n] {
                    let a = a.max(0.35);
                    let bb = bb.max(0.35);
                    let r = (((px - dx) / a).powi(2) + ((py - dy) / bb).powi(2)).sqrt();
                    let edge = (1.0 - r) * a.min(bb);
                    alpha = alpha.max((0.5 + edge / sigma).clamp(0.0, 1.0));
                }
                if alpha > 0.0 {
                    let o = &mut out[y * stride + x];
                    *o = (*o as f64 * (1.0 - alpha) + tone * alpha).round() as u8;
                }
            }
        }
    }
}

/// Seed of camera `cam`'s static content and noise.
fn camera_seed(scene_seed: u64, cam: usize) -> u64 {
    hash64(scene_seed ^ (cam as u64 + 1).wrapping_mul(0xA24B_AED4_963E_E407))
}

/// Checksum of the cached buffers.
fn checksum(parts: [&Vec<u8>; 4]) -> u64 {
    parts
        .iter()
        .flat_map(|p| p.iter())
        .fold(0u64, |h, &b| h.rotate_left(5) ^ b as u64)
}

/// Table of noise values with standard deviation ≈ `sigma` around a mean (the
/// returned byte), as the sum of four uniform variates.
fn noise_table(rng: &mut Rng, len: usize, sigma: f32) -> (Vec<u8>, u8) {
    if sigma <= 0.0 {
        return (vec![0; len], 0);
    }
    // Sum of 4 uniform integers in 0..k has variance 4·(k²-1)/12.
    let k = ((3.0 * sigma as f64 * sigma as f64 + 1.0).sqrt().round() as u64).max(2);
    let mut v = Vec::with_capacity(len);
    let mut bits = 0u64;
    let mut left = 0;
    for _ in 0..len {
        let mut s = 0u64;
        for _ in 0..4 {
            if left == 0 {
                bits = rng.next_u64();
                left = 4;
            }
            s += (bits & 0xFFFF) % k;
            bits >>= 16;
            left -= 1;
        }
        v.push(s as u8);
    }
    (v, (2 * (k - 1)) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SceneConfig;

    fn small_scene() -> Scene {
        Scene::new(&SceneConfig {
            cameras: 2,
            width: 320,
            height: 180,
            ..Default::default()
        })
        .unwrap()
    }

    #[test]
    fn rendering_is_deterministic_and_differs_between_frames() {
        let s = small_scene();
        let r = CameraRenderer::new(&s, 1).unwrap();
        let mut a = vec![0u8; 320 * 180];
        let mut b = vec![0u8; 320 * 180];
        assert!(r.render(10, &mut a, 320));
        assert!(r.render(10, &mut b, 320));
        assert_eq!(a, b);
        assert!(r.render(11, &mut b, 320));
        assert_ne!(a, b);
    }

    #[test]
    fn a_cached_renderer_renders_the_same_frames_and_a_damaged_cache_is_recomputed() {
        let scene = small_scene();
        let dir = std::env::temp_dir().join(format!("skywatch-sim-cache-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let fresh = CameraRenderer::new(&scene, 1).unwrap();
        let first = CameraRenderer::new_cached(&scene, 1, &dir).unwrap();
        let second = CameraRenderer::new_cached(&scene, 1, &dir).unwrap();
        let (w, h) = (fresh.width(), fresh.height());
        let mut a = vec![0u8; w * h];
        let mut b = vec![0u8; w * h];
        for frame in [0u64, 17, 400] {
            fresh.render(frame, &mut a, w);
            second.render(frame, &mut b, w);
            assert_eq!(a, b, "frame {frame}");
            first.render(frame, &mut b, w);
            assert_eq!(a, b, "frame {frame}");
        }
        // Damage the file: it is ignored and rewritten.
        let file = std::fs::read_dir(&dir)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let mut bytes = std::fs::read(&file).unwrap();
        let n = bytes.len();
        bytes[n - 10] ^= 0xFF;
        std::fs::write(&file, &bytes).unwrap();
        let again = CameraRenderer::new_cached(&scene, 1, &dir).unwrap();
        again.render(17, &mut b, w);
        fresh.render(17, &mut a, w);
        assert_eq!(a, b);
        std::fs::write(&file, b"short").unwrap();
        assert!(CameraRenderer::new_cached(&scene, 1, &dir).is_some());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn noise_alone_stays_below_the_detector_threshold() {
        let s = Scene::new(&SceneConfig {
            cameras: 1,
            width: 320,
            height: 180,
            drones: 0,
            aircraft: 0,
            birds: 0,
            clouds: false,
            ..Default::default()
        })
        .unwrap();
        let r = CameraRenderer::new(&s, 0).unwrap();
        let mut a = vec![0u8; 320 * 180];
        let mut b = vec![0u8; 320 * 180];
        r.render(0, &mut a, 320);
        r.render(1, &mut b, 320);
        let max = a.iter().zip(&b).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
        assert!(max > 0 && max < 30, "max noise difference {max}");
    }

    #[test]
    fn target_pixels_are_darker_than_the_sky_around_them() {
        let s = small_scene();
        let r = CameraRenderer::new(&s, 0).unwrap();
        let mut img = vec![0u8; 320 * 180];
        let frame = (0..300)
            .find(|&f| s.truth(0, f).iter().any(|b| b.w >= 3.0))
            .expect("some target is visible");
        r.render(frame, &mut img, 320);
        let b = s.truth(0, frame).into_iter().find(|b| b.w >= 3.0).unwrap();
        let centre = img[b.v as usize * 320 + b.u as usize];
        let sky_like = img[(b.v as usize).saturating_sub(12) * 320 + b.u as usize];
        assert!(centre + 25 < sky_like, "centre {centre} vs {sky_like}");
    }

    #[test]
    fn buffer_too_small_is_refused() {
        let s = small_scene();
        let r = CameraRenderer::new(&s, 0).unwrap();
        let mut img = vec![0u8; 100];
        assert!(!r.render(0, &mut img, 320));
    }
}
