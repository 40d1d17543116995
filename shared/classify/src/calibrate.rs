//! Calibrated confidence: temperature scaling of a model's snapshot
//! probabilities, fitted on labelled snapshots the model was not trained on,
//! and the expected calibration error that says whether a probability of 0.9
//! is right nine times in ten.
//!
//! Two steps, each one number fitted on held-out labelled data:
//! - each snapshot's probabilities are tempered by `temperature` (fitted on the
//!   snapshots' negative log-likelihood): the classifier stage publishes these;
//! - a track's class is made from its tempered snapshots by `track_pool`
//!   (`mean`: their running mean, `log`: log-linear pooling,
//!   [`ClassBelief::pooled`]) and tempered again by `track_temperature` (fitted
//!   on the tracks' final classes): the tracker publishes these, and the
//!   unknown rule, the alert rule and the snapshot policy read them.
//!
//! A model's calibration lives beside it, `<model stem>.calibration.json`
//! (written by `skywatch eval classifier --tracks --write-calibration`). A model
//! without one is used as it is (temperatures 1, running mean).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use skywatch_contract::NUM_CLASSES;

use crate::fusion::ClassBelief;
use crate::model::ModelError;
use crate::motion::{MotionCues, MotionModel};

/// How a track's snapshots make its class.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrackPool {
    /// The running mean of the snapshots' probabilities.
    #[default]
    Mean,
    /// Log-linear pooling ([`ClassBelief::pooled`]).
    Log,
}

/// Temperature scaling of class probabilities: `p_i ∝ p_i^(1/T)` (the same as
/// dividing the logits by `T`). `T > 1` softens an overconfident model, `T < 1`
/// sharpens an underconfident one; the most probable class never changes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// The snapshots' temperature, in [`Calibration::RANGE`].
    pub temperature: f32,
    /// How a track's tempered snapshots make its class.
    #[serde(default)]
    pub track_pool: TrackPool,
    /// The temperature of a track's pooled class, in [`Calibration::RANGE`].
    #[serde(default = "one")]
    pub track_temperature: f32,
    /// How a track moves, fused with its look ([`MotionModel::fuse`]); none:
    /// the look alone.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub motion: Option<MotionModel>,
    /// Free text: which snapshots and tracks it was fitted on.
    #[serde(default)]
    pub fitted_on: String,
}

fn one() -> f32 {
    1.0
}

impl Default for Calibration {
    fn default() -> Self {
        Self {
            temperature: 1.0,
            track_pool: TrackPool::Mean,
            track_temperature: 1.0,
            motion: None,
            fitted_on: String::new(),
        }
    }
}

/// Smallest probability taken into a logarithm (a class the model rules out
/// entirely would give an infinite loss).
const FLOOR: f64 = 1e-7;

impl Calibration {
    /// Temperatures accepted and searched.
    pub const RANGE: (f32, f32) = (0.05, 20.0);

    /// A calibration of temperature `t`.
    pub fn with_temperature(t: f32) -> Self {
        Self {
            temperature: t,
            ..Self::default()
        }
    }

    /// The calibration file of `model`: `<stem>.calibration.json` beside it.
    pub fn path_beside(model: &Path) -> PathBuf {
        model.with_extension("calibration.json")
    }

    /// Reads the calibration beside `model`; `None` when there is none. A file
    /// that is not a calibration, or whose temperature is out of range, is an
    /// error naming it.
    pub fn load_beside(model: &Path) -> Result<Option<Self>, ModelError> {
        let path = Self::path_beside(model);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(bad_file(&path, e.to_string())),
        };
        let c: Calibration = serde_json::from_str(&text).map_err(|e| bad_file(&path, e))?;
        let (lo, hi) = Self::RANGE;
        for (key, t) in [
            ("temperature", c.temperature),
            ("track_temperature", c.track_temperature),
        ] {
            if !(t.is_finite() && (lo..=hi).contains(&t)) {
                return Err(bad_file(&path, format!("{key} {t} outside {lo}..={hi}")));
            }
        }
        if c.motion.as_ref().is_some_and(|m| !m.is_valid()) {
            return Err(bad_file(
                &path,
                "motion: values must be finite, std > 0, fusion_weight >= 0",
            ));
        }
        Ok(Some(c))
    }

    /// A track's class probabilities from its belief over tempered snapshots:
    /// pooled by `track_pool`, tempered by `track_temperature`. All zeros
    /// before any snapshot.
    pub fn track_probs(&self, b: &ClassBelief) -> [f32; NUM_CLASSES] {
        if b.votes == 0 {
            return [0.0; NUM_CLASSES];
        }
        match self.track_pool {
            TrackPool::Mean => temper(b.probs, self.track_temperature),
            TrackPool::Log => b.pooled(self.track_temperature),
        }
    }

    /// The belief as the operator is told it: [`Calibration::track_probs`] on
    /// the same snapshots, fused with the track's motion `cues` when the
    /// calibration has a motion model.
    pub fn track_belief(&self, b: &ClassBelief, cues: Option<&MotionCues>) -> ClassBelief {
        let look = self.track_probs(b);
        let probs = match (&self.motion, cues) {
            (Some(m), Some(c)) => m.fuse(&look, c),
            _ => look,
        };
        ClassBelief::new(probs, b.votes)
    }

    /// Writes the calibration to `path` (JSON).
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        std::fs::write(path, text + "\n")
    }

    /// Tempers a snapshot's `p` in place by `temperature`. Probabilities that
    /// are not a distribution (any value not finite or negative, or summing to
    /// 0) are left as they are.
    pub fn apply(&self, p: &mut [f32; NUM_CLASSES]) {
        *p = temper(*p, self.temperature);
    }

    /// The tempered copy of a snapshot's `p`.
    pub fn applied(&self, p: [f32; NUM_CLASSES]) -> [f32; NUM_CLASSES] {
        temper(p, self.temperature)
    }
}

/// `p` tempered by `t`; left as it is when it is not a distribution.
pub fn temper(mut p: [f32; NUM_CLASSES], t: f32) -> [f32; NUM_CLASSES] {
    if t == 1.0 || p.iter().any(|v| !v.is_finite() || *v < 0.0) {
        return p;
    }
    let inv = 1.0 / t as f64;
    let mut q = [0.0f64; NUM_CLASSES];
    for (q, v) in q.iter_mut().zip(p.iter()) {
        *q = if *v > 0.0 {
            ((*v as f64).ln() * inv).exp()
        } else {
            0.0
        };
    }
    let s: f64 = q.iter().sum();
    if !(s.is_finite() && s > 0.0) {
        return p;
    }
    for (v, q) in p.iter_mut().zip(q) {
        *v = (q / s) as f32;
    }
    p
}

fn bad_file(path: &Path, reason: impl std::fmt::Display) -> ModelError {
    ModelError::Calibration {
        file: path.display().to_string(),
        reason: reason.to_string(),
    }
}

/// Mean negative log-likelihood of the true classes of `samples` (probabilities,
/// true class index) after temperature `t`.
pub fn nll(samples: &[([f32; NUM_CLASSES], usize)], t: f32) -> f64 {
    if samples.is_empty() {
        return 0.0;
    }
    let inv = 1.0 / t as f64;
    // log q_truth = log p_truth / T − log Σ_i p_i^(1/T), in f64 throughout (a
    // near-certain model's loss stays distinct between temperatures).
    let sum: f64 = samples
        .iter()
        .map(|(p, truth)| {
            let logs = p.map(|v| (v as f64).max(FLOOR).ln() * inv);
            let max = logs.iter().copied().fold(f64::MIN, f64::max);
            let norm = max + logs.iter().map(|l| (l - max).exp()).sum::<f64>().ln();
            norm - logs.get(*truth).copied().unwrap_or(FLOOR.ln() * inv)
        })
        .sum();
    sum / samples.len() as f64
}

/// The temperature of least [`nll`] over snapshot `samples`. 1 when there are
/// no samples.
pub fn fit_temperature(samples: &[([f32; NUM_CLASSES], usize)]) -> f32 {
    if samples.is_empty() {
        return 1.0;
    }
    least_loss_temperature(|t| nll(samples, t))
}

/// Mean negative log-likelihood of the true classes of `tracks` (belief over
/// tempered snapshots, true class index) when their class is pooled by `pool`
/// and tempered by `t`.
pub fn track_nll(tracks: &[(ClassBelief, usize)], pool: TrackPool, t: f32) -> f64 {
    if tracks.is_empty() {
        return 0.0;
    }
    let c = Calibration {
        track_pool: pool,
        track_temperature: t,
        ..Calibration::default()
    };
    let sum: f64 = tracks
        .iter()
        .map(|(b, truth)| {
            let p = c.track_probs(b);
            -(p.get(*truth).copied().unwrap_or(0.0) as f64)
                .max(FLOOR)
                .ln()
        })
        .sum();
    sum / tracks.len() as f64
}

/// The track temperature of least [`track_nll`] under `pool`, and that loss.
/// (1, 0) when there are no tracks.
pub fn fit_track(tracks: &[(ClassBelief, usize)], pool: TrackPool) -> (f32, f64) {
    if tracks.is_empty() {
        return (1.0, 0.0);
    }
    let t = least_loss_temperature(|t| track_nll(tracks, pool, t));
    (t, track_nll(tracks, pool, t))
}

/// The temperature of least `loss`, searched on a log scale over
/// [`Calibration::RANGE`] (golden-section search: a temperature's loss is
/// unimodal in log T for a fixed set of samples).
fn least_loss_temperature(loss: impl Fn(f32) -> f64) -> f32 {
    let (lo, hi) = Calibration::RANGE;
    let x = golden_min((lo as f64).ln(), (hi as f64).ln(), |x| loss(x.exp() as f32));
    (x.exp() as f32).clamp(lo, hi)
}

/// The `x` in `[lo, hi]` of least `f` by golden-section search (for a
/// unimodal `f`), to within 1e-4.
pub fn golden_min(lo: f64, hi: f64, f: impl Fn(f64) -> f64) -> f64 {
    let (mut a, mut b) = (lo, hi);
    let g = (5f64.sqrt() - 1.0) / 2.0;
    let mut c = b - g * (b - a);
    let mut d = a + g * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    while b - a > 1e-4 {
        if fc < fd {
            b = d;
            d = c;
            fd = fc;
            c = b - g * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + g * (b - a);
            fd = f(d);
        }
    }
    (a + b) / 2.0
}

/// Expected calibration error of (confidence, correct) pairs over `bins`
/// equal-width bins of confidence: Σ_b (n_b / n) · |accuracy_b − mean
/// confidence_b|. 0 when there are no pairs.
pub fn expected_calibration_error(pairs: &[(f32, bool)], bins: usize) -> f64 {
    let bins = bins.max(1);
    let mut n = vec![0usize; bins];
    let mut conf = vec![0.0f64; bins];
    let mut right = vec![0usize; bins];
    for &(c, ok) in pairs {
        if !c.is_finite() {
            continue;
        }
        let c = c.clamp(0.0, 1.0) as f64;
        let b = ((c * bins as f64) as usize).min(bins - 1);
        n[b] += 1;
        conf[b] += c;
        right[b] += ok as usize;
    }
    let total: usize = n.iter().sum();
    if total == 0 {
        return 0.0;
    }
    (0..bins)
        .filter(|&b| n[b] > 0)
        .map(|b| {
            let nb = n[b] as f64;
            (nb / total as f64) * (right[b] as f64 / nb - conf[b] / nb).abs()
        })
        .sum()
}

/// The (confidence, correct) pair of probabilities `p` whose truth is `truth`.
pub fn confidence_pair(p: &[f32; NUM_CLASSES], truth: usize) -> (f32, bool) {
    let (best, conf) = p
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, v)| (i, *v))
        .unwrap_or((usize::MAX, 0.0));
    (conf, best == truth)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tempering_softens_or_sharpens_without_changing_the_best_class() {
        let p = [0.7, 0.2, 0.1, 0.0];
        let soft = Calibration::with_temperature(2.0).applied(p);
        let sharp = Calibration::with_temperature(0.5).applied(p);
        assert!(soft[0] < 0.7 && soft[0] > soft[1] && sharp[0] > 0.7);
        assert!((soft.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        assert_eq!(soft[3], 0.0);
        // T = 2 is the square root, renormalised.
        let r = (0.7f32.sqrt()) / (0.7f32.sqrt() + 0.2f32.sqrt() + 0.1f32.sqrt());
        assert!((soft[0] - r).abs() < 1e-5);
        let mut bad = [f32::NAN, 0.5, 0.5, 0.0];
        Calibration::with_temperature(2.0).apply(&mut bad);
        assert!(bad[0].is_nan() && bad[1] == 0.5);
    }

    /// Snapshots of a model that says 0.95 for its best class but is right only
    /// `right` times in `n`.
    fn overconfident(n: usize, right: usize) -> Vec<([f32; NUM_CLASSES], usize)> {
        (0..n)
            .map(|i| {
                let truth = if i < right { 0 } else { 1 };
                ([0.95, 0.03, 0.01, 0.01], truth)
            })
            .collect()
    }

    #[test]
    fn the_fitted_temperature_makes_the_confidence_match_the_accuracy() {
        let s = overconfident(100, 70);
        let t = fit_temperature(&s);
        assert!(t > 1.5, "an overconfident model is softened, T {t}");
        let before: Vec<_> = s.iter().map(|(p, y)| confidence_pair(p, *y)).collect();
        let c = Calibration::with_temperature(t);
        let after: Vec<_> = s
            .iter()
            .map(|(p, y)| confidence_pair(&c.applied(*p), *y))
            .collect();
        let (e0, e1) = (
            expected_calibration_error(&before, 10),
            expected_calibration_error(&after, 10),
        );
        assert!((e0 - 0.25).abs() < 1e-6, "0.95 said, 0.70 right: {e0}");
        assert!(e1 < 0.05, "after tempering {e1}");
        assert!(nll(&s, t) < nll(&s, 1.0));
        // A model right every time is sharpened to the edge of the range.
        assert!(fit_temperature(&overconfident(50, 50)) < 0.1);
        assert_eq!(fit_temperature(&[]), 1.0);
    }

    #[test]
    fn a_track_temperature_is_fitted_to_how_often_pooled_tracks_are_right() {
        // Tracks of four agreeing snapshots at 0.7: right 9 times in 10.
        let mut b = ClassBelief::default();
        for _ in 0..4 {
            b.add(&[0.7, 0.1, 0.1, 0.1]);
        }
        let tracks: Vec<(ClassBelief, usize)> =
            (0..100).map(|i| (b, if i < 90 { 0 } else { 1 })).collect();
        for pool in [TrackPool::Mean, TrackPool::Log] {
            let (t, loss) = fit_track(&tracks, pool);
            let c = Calibration {
                track_pool: pool,
                track_temperature: t,
                ..Calibration::default()
            };
            let p = c.track_probs(&b)[0];
            assert!((p - 0.9).abs() < 0.02, "{pool:?}: T {t} gives {p}");
            assert!(loss <= track_nll(&tracks, pool, 1.0));
        }
        assert_eq!(fit_track(&[], TrackPool::Log), (1.0, 0.0));
    }

    #[test]
    fn the_calibration_beside_a_model_is_read_and_a_bad_one_is_refused_by_name() {
        let dir = std::env::temp_dir().join(format!("skywatch-calib-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let model = dir.join("m.onnx");
        assert!(Calibration::load_beside(&model).unwrap().is_none());
        let c = Calibration {
            temperature: 1.5,
            track_pool: TrackPool::Log,
            track_temperature: 3.0,
            motion: None,
            fitted_on: "test".into(),
        };
        c.save(&Calibration::path_beside(&model)).unwrap();
        assert_eq!(Calibration::load_beside(&model).unwrap(), Some(c));
        std::fs::write(Calibration::path_beside(&model), r#"{"temperature": 0}"#).unwrap();
        let e = Calibration::load_beside(&model).unwrap_err().to_string();
        assert!(
            e.contains("m.calibration.json") && e.contains("temperature"),
            "{e}"
        );
        std::fs::write(
            Calibration::path_beside(&model),
            r#"{"temperature": 1, "track_temperature": -1}"#,
        )
        .unwrap();
        let e = Calibration::load_beside(&model).unwrap_err().to_string();
        assert!(e.contains("track_temperature"), "{e}");
        std::fs::write(Calibration::path_beside(&model), r#"{"temperature": 1}"#).unwrap();
        let plain = Calibration::load_beside(&model).unwrap().unwrap();
        assert_eq!(
            (plain.track_pool, plain.track_temperature),
            (TrackPool::Mean, 1.0)
        );
        std::fs::write(Calibration::path_beside(&model), "not json").unwrap();
        assert!(Calibration::load_beside(&model).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
