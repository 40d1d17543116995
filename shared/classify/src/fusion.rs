//! Fusion of class probabilities: per track over its snapshots, per global track
//! over its cameras, and the rule that raises an alert.

use serde::{Deserialize, Serialize};
use skywatch_contract::{ObjectClass, NUM_CLASSES};

/// The fused class of a track: the running mean of its snapshots' probabilities
/// (the last `MEMORY` snapshots weigh most, so a track whose look changes — a
/// bird turning, a cloud edge becoming a drone — is not held by its past forever),
/// and the running mean of their logarithms, from which [`ClassBelief::pooled`]
/// weighs the evidence of several snapshots.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClassBelief {
    /// The fused probabilities, [`ObjectClass`] order.
    pub probs: [f32; NUM_CLASSES],
    /// Snapshots fused.
    pub votes: u32,
    /// Running mean of ln p per class (p floored at [`ClassBelief::LOG_FLOOR`]);
    /// zero for a belief made by [`ClassBelief::new`].
    pub log_mean: [f32; NUM_CLASSES],
}

impl ClassBelief {
    /// Snapshots over which the mean runs before it becomes exponential.
    pub const MEMORY: u32 = 20;

    /// Smallest probability taken into the logarithm: one snapshot that rules
    /// a class out does not veto it for good.
    pub const LOG_FLOOR: f32 = 1e-3;

    /// A belief with these probabilities resting on `votes` snapshots.
    pub fn new(probs: [f32; NUM_CLASSES], votes: u32) -> Self {
        Self {
            probs,
            votes,
            log_mean: [0.0; NUM_CLASSES],
        }
    }

    /// Adds one snapshot's probabilities (ignored unless finite, non-negative and
    /// summing to about 1).
    pub fn add(&mut self, p: &[f32; NUM_CLASSES]) {
        let sum: f32 = p.iter().sum();
        if p.iter().any(|v| !v.is_finite() || *v < 0.0) || (sum - 1.0).abs() > 0.01 {
            return;
        }
        self.votes = self.votes.saturating_add(1);
        let k = self.votes.min(Self::MEMORY) as f32;
        for ((q, l), v) in self.probs.iter_mut().zip(&mut self.log_mean).zip(p) {
            *q += (v / sum - *q) / k;
            *l += ((v / sum).max(Self::LOG_FLOOR).ln() - *l) / k;
        }
    }

    /// Log-linear pooling of the snapshots: `p_c ∝ exp(n · mean ln p_c / T)`
    /// with `n` the snapshots within memory. Agreeing snapshots add up to more
    /// certainty than any one of them; `T` (fitted: [`crate::Calibration`])
    /// discounts them for not being independent. All zeros before any snapshot.
    pub fn pooled(&self, temperature: f32) -> [f32; NUM_CLASSES] {
        let mut out = [0.0f32; NUM_CLASSES];
        if self.votes == 0 || !(temperature.is_finite() && temperature > 0.0) {
            return out;
        }
        let n = self.votes.min(Self::MEMORY) as f32;
        let max = self.log_mean.iter().copied().fold(f32::MIN, f32::max);
        for (o, l) in out.iter_mut().zip(&self.log_mean) {
            *o = (n * (l - max) / temperature).exp();
        }
        let s: f32 = out.iter().sum();
        out.iter_mut().for_each(|o| *o /= s);
        out
    }

    /// The most probable class and its probability; `None` before any snapshot.
    pub fn best(&self) -> Option<(ObjectClass, f32)> {
        if self.votes == 0 {
            return None;
        }
        let (i, p) = self
            .probs
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))?;
        Some((ObjectClass::from_index(i)?, *p))
    }

    /// The class an operator is told: the best one, unless its probability is
    /// below `unknown_below` (then `None`, reported as `unknown`).
    pub fn reported(&self, unknown_below: f32) -> Option<(ObjectClass, f32)> {
        self.best().filter(|(_, p)| *p >= unknown_below)
    }

    /// Whether the best class reaches `min_prob` over at least `min_votes` snapshots.
    pub fn is_certain(&self, min_prob: f32, min_votes: u32) -> bool {
        self.votes >= min_votes && self.best().is_some_and(|(_, p)| p >= min_prob)
    }

    /// Fusion of several tracks of one object (one per camera): the mean of their
    /// probabilities weighted by their number of snapshots.
    pub fn merge(beliefs: impl IntoIterator<Item = ClassBelief>) -> ClassBelief {
        let mut out = ClassBelief::default();
        let mut weight = 0.0f32;
        for b in beliefs {
            if b.votes == 0 {
                continue;
            }
            let w = b.votes.min(Self::MEMORY) as f32;
            for (o, p) in out.probs.iter_mut().zip(&b.probs) {
                *o += w * p;
            }
            weight += w;
            out.votes = out.votes.saturating_add(b.votes);
        }
        if weight > 0.0 {
            for o in &mut out.probs {
                *o /= weight;
            }
        }
        out
    }
}

/// The class of a MOTChallenge class column as the Halmstad labels and the
/// synthetic scene write it: 1 airplane, 2 bird, 3 drone, 4 helicopter (airplane
/// and helicopter are both aircraft).
pub fn class_of_mot(class: i64) -> Option<ObjectClass> {
    match class {
        1 | 4 => Some(ObjectClass::Aircraft),
        2 => Some(ObjectClass::Bird),
        3 => Some(ObjectClass::Drone),
        _ => None,
    }
}

/// When a global track raises an alert (`[alerts]` of the pipeline config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlertRule {
    /// Class that alerts (`aircraft`, `drone`, `bird` or `cloud`).
    pub class: String,
    /// Fused probability the class must reach.
    pub min_prob: f32,
    /// Snapshots (over all cameras) the fused class must rest on.
    pub min_votes: u32,
}

impl Default for AlertRule {
    fn default() -> Self {
        Self {
            class: "drone".into(),
            min_prob: 0.8,
            min_votes: 3,
        }
    }
}

impl AlertRule {
    /// The first value out of range: its key within `[alerts]` and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if self.target().is_none() {
            return Err((
                "class".into(),
                format!(
                    "'{}' is not a class (aircraft, drone, bird, cloud)",
                    self.class
                ),
            ));
        }
        if !(self.min_prob.is_finite() && self.min_prob > 0.0 && self.min_prob <= 1.0) {
            return Err(("min_prob".into(), "must be in (0, 1]".into()));
        }
        if self.min_votes == 0 {
            return Err(("min_votes".into(), "must be >= 1".into()));
        }
        Ok(())
    }

    fn target(&self) -> Option<ObjectClass> {
        ObjectClass::ALL
            .into_iter()
            .find(|c| c.name() == self.class)
    }

    /// Whether a fused class is a confident member of the alerting class.
    pub fn fires(&self, b: &ClassBelief) -> bool {
        match (self.target(), b.best()) {
            (Some(t), Some((c, p))) => c == t && p >= self.min_prob && b.votes >= self.min_votes,
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fusion_is_the_mean_of_the_snapshots_and_ignores_bad_ones() {
        let mut b = ClassBelief::default();
        assert_eq!(b.best(), None);
        b.add(&[0.0, 1.0, 0.0, 0.0]);
        b.add(&[0.0, 0.5, 0.5, 0.0]);
        b.add(&[f32::NAN, 0.0, 0.0, 1.0]);
        b.add(&[0.3, 0.3, 0.3, 0.3]);
        assert_eq!(b.votes, 2);
        assert!((b.probs[1] - 0.75).abs() < 1e-6 && (b.probs[2] - 0.25).abs() < 1e-6);
        assert_eq!(b.best().unwrap().0, ObjectClass::Drone);
        assert!(!b.is_certain(0.8, 2));
        assert!(b.is_certain(0.7, 2));
        assert!(!b.is_certain(0.7, 3));
        assert_eq!(b.reported(0.7).unwrap().0, ObjectClass::Drone);
        assert_eq!(b.reported(0.8), None);
    }

    #[test]
    fn an_old_belief_gives_way_to_a_changed_look_within_its_memory() {
        let mut b = ClassBelief::default();
        for _ in 0..200 {
            b.add(&[0.0, 0.0, 1.0, 0.0]);
        }
        for _ in 0..ClassBelief::MEMORY {
            b.add(&[0.0, 1.0, 0.0, 0.0]);
        }
        assert_eq!(b.best().unwrap().0, ObjectClass::Drone);
    }

    #[test]
    fn pooling_makes_agreeing_snapshots_surer_than_each_and_splits_on_disagreement() {
        let mut b = ClassBelief::default();
        assert_eq!(b.pooled(1.0), [0.0; NUM_CLASSES]);
        b.add(&[0.1, 0.7, 0.1, 0.1]);
        let one = b.pooled(1.0);
        assert!(
            (one[1] - 0.7).abs() < 1e-4,
            "one snapshot is itself: {one:?}"
        );
        for _ in 0..3 {
            b.add(&[0.1, 0.7, 0.1, 0.1]);
        }
        let four = b.pooled(1.0);
        assert!(four[1] > 0.99, "{four:?}");
        // Discounted by a temperature of 4, four snapshots weigh one.
        assert!((b.pooled(4.0)[1] - 0.7).abs() < 1e-3);
        let mut split = ClassBelief::default();
        split.add(&[0.0, 0.9, 0.1, 0.0]);
        split.add(&[0.0, 0.1, 0.9, 0.0]);
        let p = split.pooled(1.0);
        assert!(
            (p[1] - 0.5).abs() < 1e-4 && (p[2] - 0.5).abs() < 1e-4,
            "{p:?}"
        );
    }

    #[test]
    fn cameras_are_fused_by_their_number_of_snapshots() {
        let a = ClassBelief::new([0.0, 1.0, 0.0, 0.0], 3);
        let b = ClassBelief::new([0.0, 0.0, 1.0, 0.0], 1);
        let none = ClassBelief::default();
        let m = ClassBelief::merge([a, b, none]);
        assert_eq!(m.votes, 4);
        assert!((m.probs[1] - 0.75).abs() < 1e-6);
        assert!((m.probs.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(ClassBelief::merge([none]), ClassBelief::default());
    }

    #[test]
    fn an_alert_needs_the_class_the_probability_and_the_votes() {
        let rule = AlertRule::default();
        assert!(rule.validate().is_ok());
        assert!(rule.fires(&ClassBelief::new([0.05, 0.9, 0.05, 0.0], 3)));
        assert!(!rule.fires(&ClassBelief::new([0.05, 0.9, 0.05, 0.0], 2)));
        assert!(!rule.fires(&ClassBelief::new([0.25, 0.7, 0.05, 0.0], 9)));
        assert!(!rule.fires(&ClassBelief::new([0.0, 0.0, 1.0, 0.0], 9)));
        let bad = AlertRule {
            class: "ufo".into(),
            ..AlertRule::default()
        };
        assert_eq!(bad.validate().unwrap_err().0, "class");
        assert!(!bad.fires(&ClassBelief::new([0.0, 1.0, 0.0, 0.0], 9)));
    }
}
