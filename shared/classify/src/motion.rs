//! Motion cues: how a track moves, as a few numbers kept up frame by frame in
//! constant memory, and a small model (multinomial logistic regression over
//! them) that gives class probabilities to fuse with the snapshots' look.
//!
//! The cues are measured on the box the tracker follows, in image pixels and
//! relative to the object's size, so they hold at any distance: its mean log
//! size and how much that size varies (wing beats, a turning airframe), its
//! speed and acceleration in sizes per frame, how straight its path is, and
//! the mean log aspect ratio of its box.

use serde::{Deserialize, Serialize};
use skywatch_contract::NUM_CLASSES;

fn one() -> f32 {
    1.0
}

/// Number of motion features.
pub const FEATURES: usize = 6;

/// Names of the features, in order.
pub const FEATURE_NAMES: [&str; FEATURES] = [
    "log_size",
    "size_variation",
    "speed_per_size",
    "accel_per_size",
    "straightness",
    "log_aspect",
];

/// Running sums of one track's motion (no allocation, no history).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MotionCues {
    n: u32,
    sum_log_size: f64,
    sum_log_size2: f64,
    sum_log_aspect: f64,
    steps: u32,
    sum_speed: f64,
    accels: u32,
    sum_accel: f64,
    path: f64,
    first: (f64, f64),
    last: (f64, f64),
    last_v: Option<(f64, f64)>,
    last_frame: u64,
}

impl MotionCues {
    /// Takes in the box `(x, y, w, h)` the track has in frame `frame`. Boxes of
    /// consecutive frames give speed and acceleration; a gap restarts them.
    pub fn update(&mut self, frame: u64, (x, y, w, h): (f32, f32, f32, f32)) {
        if ![x, y, w, h].iter().all(|v| v.is_finite()) || w <= 0.0 || h <= 0.0 {
            return;
        }
        let (w, h) = (w as f64, h as f64);
        let c = (x as f64 + w / 2.0, y as f64 + h / 2.0);
        let size = (w * h).sqrt().max(1.0);
        let ls = size.ln();
        if self.n == 0 {
            self.first = c;
        } else if frame == self.last_frame + 1 {
            let v = ((c.0 - self.last.0) / size, (c.1 - self.last.1) / size);
            let speed = v.0.hypot(v.1);
            self.sum_speed += speed;
            self.steps += 1;
            self.path += (c.0 - self.last.0).hypot(c.1 - self.last.1);
            if let Some(p) = self.last_v {
                self.sum_accel += (v.0 - p.0).hypot(v.1 - p.1);
                self.accels += 1;
            }
            self.last_v = Some(v);
        } else {
            self.last_v = None;
        }
        self.n += 1;
        self.sum_log_size += ls;
        self.sum_log_size2 += ls * ls;
        self.sum_log_aspect += (w / h).ln();
        self.last = c;
        self.last_frame = frame;
    }

    /// Frames taken in.
    pub fn frames(&self) -> u32 {
        self.n
    }

    /// The features ([`FEATURE_NAMES`]); zeros before any box.
    pub fn features(&self) -> [f32; FEATURES] {
        if self.n == 0 {
            return [0.0; FEATURES];
        }
        let n = self.n as f64;
        let mean = self.sum_log_size / n;
        let var = (self.sum_log_size2 / n - mean * mean).max(0.0);
        let speed = if self.steps > 0 {
            self.sum_speed / self.steps as f64
        } else {
            0.0
        };
        let accel = if self.accels > 0 {
            self.sum_accel / self.accels as f64
        } else {
            0.0
        };
        let net = (self.last.0 - self.first.0).hypot(self.last.1 - self.first.1);
        let straight = if self.path > 0.0 {
            (net / self.path).min(1.0)
        } else {
            0.0
        };
        [
            mean as f32,
            var.sqrt() as f32,
            speed as f32,
            accel as f32,
            straight as f32,
            (self.sum_log_aspect / n) as f32,
        ]
    }
}

/// Multinomial logistic regression from standardised motion features to the
/// classes ([`skywatch_contract::ObjectClass`] order), and the weight its
/// log-probabilities get when fused with a track's look.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionModel {
    /// Feature means the model standardises with.
    pub mean: [f32; FEATURES],
    /// Feature standard deviations (> 0).
    pub std: [f32; FEATURES],
    /// Per class: a weight per feature, then the bias.
    pub weights: [[f32; FEATURES + 1]; NUM_CLASSES],
    /// Weight of the motion's log-probabilities in the fusion (0: the look
    /// alone).
    pub fusion_weight: f32,
    /// Weight of the look's log-probabilities in the fusion (1: as they are;
    /// fitted with `fusion_weight` so the fused class stays calibrated).
    #[serde(default = "one")]
    pub look_weight: f32,
    /// Fewest frames a track needs before its motion counts.
    pub min_frames: u32,
}

impl MotionModel {
    /// Whether every value is finite and every std positive.
    pub fn is_valid(&self) -> bool {
        self.mean.iter().all(|v| v.is_finite())
            && self.std.iter().all(|v| v.is_finite() && *v > 0.0)
            && self.weights.iter().flatten().all(|v| v.is_finite())
            && self.fusion_weight.is_finite()
            && self.fusion_weight >= 0.0
            && self.look_weight.is_finite()
            && self.look_weight > 0.0
    }

    /// Class probabilities of features `f`.
    pub fn probs(&self, f: &[f32; FEATURES]) -> [f32; NUM_CLASSES] {
        let z = standardise(f, &self.mean, &self.std);
        let mut logits = [0.0f64; NUM_CLASSES];
        for (l, w) in logits.iter_mut().zip(&self.weights) {
            *l = w[FEATURES] as f64 + (0..FEATURES).map(|k| w[k] as f64 * z[k]).sum::<f64>();
        }
        softmax(&logits).map(|p| p as f32)
    }

    /// The look `look` (a track's calibrated class probabilities) fused with the
    /// motion of `cues`: `p_c ∝ look_c^look_weight · motion_c^fusion_weight`.
    /// The look as it is while the track has fewer than `min_frames` frames or
    /// no look yet.
    pub fn fuse(&self, look: &[f32; NUM_CLASSES], cues: &MotionCues) -> [f32; NUM_CLASSES] {
        let s: f32 = look.iter().sum();
        if s <= 0.0 || cues.frames() < self.min_frames || self.fusion_weight == 0.0 {
            return *look;
        }
        let m = self.probs(&cues.features());
        let (a, w) = (self.look_weight as f64, self.fusion_weight as f64);
        let mut out = [0.0f64; NUM_CLASSES];
        for ((o, l), p) in out.iter_mut().zip(look).zip(&m) {
            *o = a * (*l as f64).max(1e-6).ln() + w * (*p as f64).max(1e-6).ln();
        }
        softmax(&out).map(|p| p as f32)
    }

    /// Fits the regression on `(features, class)` samples: features
    /// standardised by their own mean and std, L2 penalty `l2` on the feature
    /// weights, full-batch gradient descent to convergence. `None` with fewer
    /// than two classes among the samples.
    pub fn fit(samples: &[([f32; FEATURES], usize)], l2: f64) -> Option<Self> {
        let mut seen = [false; NUM_CLASSES];
        for (_, c) in samples {
            seen[(*c).min(NUM_CLASSES - 1)] = true;
        }
        if seen.iter().filter(|s| **s).count() < 2 {
            return None;
        }
        let n = samples.len() as f64;
        let mut mean = [0.0f32; FEATURES];
        let mut std = [0.0f32; FEATURES];
        for k in 0..FEATURES {
            let m = samples.iter().map(|s| s.0[k] as f64).sum::<f64>() / n;
            let v = samples
                .iter()
                .map(|s| (s.0[k] as f64 - m).powi(2))
                .sum::<f64>()
                / n;
            mean[k] = m as f32;
            std[k] = (v.sqrt() as f32).max(1e-3);
        }
        let z: Vec<[f64; FEATURES]> = samples
            .iter()
            .map(|s| standardise(&s.0, &mean, &std))
            .collect();
        let mut w = [[0.0f64; FEATURES + 1]; NUM_CLASSES];
        let lr = 0.5;
        for _ in 0..3000 {
            let mut grad = [[0.0f64; FEATURES + 1]; NUM_CLASSES];
            for (x, (_, y)) in z.iter().zip(samples) {
                let mut logits = [0.0f64; NUM_CLASSES];
                for (l, wc) in logits.iter_mut().zip(&w) {
                    *l = wc[FEATURES] + (0..FEATURES).map(|k| wc[k] * x[k]).sum::<f64>();
                }
                let p = softmax(&logits);
                for c in 0..NUM_CLASSES {
                    let e = p[c] - if c == *y { 1.0 } else { 0.0 };
                    for k in 0..FEATURES {
                        grad[c][k] += e * x[k] / n;
                    }
                    grad[c][FEATURES] += e / n;
                }
            }
            let mut step = 0.0f64;
            for c in 0..NUM_CLASSES {
                for k in 0..=FEATURES {
                    let g = grad[c][k] + if k < FEATURES { l2 * w[c][k] } else { 0.0 };
                    w[c][k] -= lr * g;
                    step = step.max((lr * g).abs());
                }
            }
            if step < 1e-6 {
                break;
            }
        }
        Some(Self {
            mean,
            std,
            weights: w.map(|r| r.map(|v| v as f32)),
            fusion_weight: 1.0,
            look_weight: 1.0,
            min_frames: 10,
        })
    }
}

fn standardise(
    f: &[f32; FEATURES],
    mean: &[f32; FEATURES],
    std: &[f32; FEATURES],
) -> [f64; FEATURES] {
    let mut z = [0.0f64; FEATURES];
    for k in 0..FEATURES {
        z[k] = if f[k].is_finite() {
            ((f[k] - mean[k]) / std[k]) as f64
        } else {
            0.0
        };
    }
    z
}

fn softmax(z: &[f64; NUM_CLASSES]) -> [f64; NUM_CLASSES] {
    let m = z.iter().copied().fold(f64::MIN, f64::max);
    let e = z.map(|v| (v - m).exp());
    let s: f64 = e.iter().sum();
    e.map(|v| v / s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_straight_steady_track_and_a_wavering_one_differ_in_their_cues() {
        let mut straight = MotionCues::default();
        let mut waver = MotionCues::default();
        for f in 0..30u64 {
            let t = f as f32;
            straight.update(f, (100.0 + 2.0 * t, 50.0, 10.0, 10.0));
            let flap = if f % 2 == 0 { 6.0 } else { 10.0 };
            waver.update(
                f,
                (100.0 + 2.0 * t, 50.0 + 4.0 * (t * 1.3).sin(), flap, flap),
            );
        }
        let s = straight.features();
        let w = waver.features();
        assert_eq!(straight.frames(), 30);
        assert!((s[0] - 10f32.ln()).abs() < 1e-5, "{s:?}");
        assert!(
            s[1] < 1e-3 && (s[2] - 0.2).abs() < 1e-5 && s[3] < 1e-5,
            "{s:?}"
        );
        assert!((s[4] - 1.0).abs() < 1e-5 && s[5].abs() < 1e-6, "{s:?}");
        assert!(w[1] > 0.2 && w[3] > s[3] + 0.1 && w[4] < 0.95, "{w:?}");
        // A bad box is ignored; a gap restarts speed without a jump.
        let mut gap = straight;
        gap.update(31, (f32::NAN, 0.0, 1.0, 1.0));
        gap.update(40, (500.0, 50.0, 10.0, 10.0));
        assert_eq!(gap.frames(), 31);
        assert!((gap.features()[2] - 0.2).abs() < 1e-5);
        assert_eq!(MotionCues::default().features(), [0.0; FEATURES]);
    }

    #[test]
    fn the_regression_learns_classes_that_move_differently_and_fusion_weighs_it() {
        // Class 0 slow, class 2 fast (speed feature), noise elsewhere.
        let mut samples = Vec::new();
        for i in 0..200 {
            let jitter = ((i * 37 % 17) as f32 / 17.0 - 0.5) * 0.1;
            let mut f = [1.0 + jitter, 0.1, 0.05 + jitter.abs(), 0.01, 0.9, 0.0];
            let class = if i % 2 == 0 { 0 } else { 2 };
            if class == 2 {
                f[2] += 0.5;
            }
            samples.push((f, class));
        }
        let mut m = MotionModel::fit(&samples, 1e-3).unwrap();
        assert!(m.is_valid());
        let right = samples
            .iter()
            .filter(|(f, c)| {
                let p = m.probs(f);
                (0..NUM_CLASSES).max_by(|a, b| p[*a].total_cmp(&p[*b])) == Some(*c)
            })
            .count();
        assert_eq!(right, samples.len());
        // Fusion: an unsure look is decided by the motion; weight 0 is the look.
        let mut cues = MotionCues::default();
        for f in 0..20u64 {
            cues.update(f, (10.0 + 6.0 * f as f32, 10.0, 10.0, 10.0));
        }
        let look = [0.45, 0.1, 0.45, 0.0];
        let fused = m.fuse(&look, &cues);
        assert!(fused[2] > 0.6, "fast: {fused:?}");
        m.fusion_weight = 0.0;
        assert_eq!(m.fuse(&look, &cues), look);
        m.fusion_weight = 1.0;
        assert_eq!(m.fuse(&[0.0; NUM_CLASSES], &cues), [0.0; NUM_CLASSES]);
        assert!(MotionModel::fit(&samples[..1], 1e-3).is_none());
    }
}
