//! Scoring a replay's tracks: the class each labelled track is reported as,
//! the drone alert, the calibration error, and the figures of pooled counts.

use serde::Serialize;
use skywatch_classify::calibrate::{confidence_pair, expected_calibration_error};
use skywatch_classify::motion::MotionCues;
use skywatch_classify::{AlertRule, Calibration, ClassBelief};
use skywatch_contract::{ObjectClass, NUM_CLASSES};

use super::{Snap, VideoReplay};

/// What the class of a track is compared with: the four classes and `unknown`.
pub const REPORTED: usize = NUM_CLASSES + 1;

/// Additive counts of one or more videos under one temperature.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrackClassCounts {
    /// Ground-truth tracks per true class.
    pub gt_tracks: [u64; NUM_CLASSES],
    /// Of those, tracks the system followed (paired with a system track).
    pub tracked: [u64; NUM_CLASSES],
    /// Followed tracks: [truth][reported], reported `unknown` last (also a
    /// followed track that got no snapshot).
    pub confusion: [[u64; REPORTED]; NUM_CLASSES],
    /// Per snapshot of a followed track: [truth][the snapshot's best class].
    pub crop_confusion: [[u64; NUM_CLASSES]; NUM_CLASSES],
    /// Drone tracks whose system track raised the alert.
    pub alerts_on_drones: u64,
    /// Alerts raised on followed tracks of another class.
    pub alerts_on_other_targets: u64,
    /// Alerts raised on false tracks.
    pub alerts_on_false_tracks: u64,
    /// System tracks paired with no ground truth.
    pub false_tracks: u64,
    /// Of those, reported as a target class (aircraft, drone or bird).
    pub false_tracks_called_target: u64,
    /// Seconds from a followed track's first confirmed frame to the first
    /// snapshot after which its reported class is right.
    pub seconds_to_class: Vec<f64>,
    /// (confidence, right) of every snapshot of a followed track.
    pub crop_pairs: Vec<(f32, bool)>,
    /// (confidence, right) of every followed track's final class.
    pub track_pairs: Vec<(f32, bool)>,
}

impl TrackClassCounts {
    pub fn add(&mut self, o: &TrackClassCounts) {
        for c in 0..NUM_CLASSES {
            self.gt_tracks[c] += o.gt_tracks[c];
            self.tracked[c] += o.tracked[c];
            for r in 0..REPORTED {
                self.confusion[c][r] += o.confusion[c][r];
            }
            for r in 0..NUM_CLASSES {
                self.crop_confusion[c][r] += o.crop_confusion[c][r];
            }
        }
        self.alerts_on_drones += o.alerts_on_drones;
        self.alerts_on_other_targets += o.alerts_on_other_targets;
        self.alerts_on_false_tracks += o.alerts_on_false_tracks;
        self.false_tracks += o.false_tracks;
        self.false_tracks_called_target += o.false_tracks_called_target;
        self.seconds_to_class.extend_from_slice(&o.seconds_to_class);
        self.crop_pairs.extend_from_slice(&o.crop_pairs);
        self.track_pairs.extend_from_slice(&o.track_pairs);
    }
}

/// How a system track's snapshots fuse, snapshot after snapshot.
pub struct Fused {
    /// The belief as told after the last snapshot.
    pub last: ClassBelief,
    /// The first snapshot's frame after which the reported class is `truth`.
    pub right_from: Option<u64>,
    /// Whether the alert rule fired after some snapshot.
    pub alerted: bool,
}

pub fn fuse(
    (snaps, end): (&[Snap], Option<&MotionCues>),
    cal: &Calibration,
    rule: &AlertRule,
    unknown_below: f32,
    truth: Option<ObjectClass>,
) -> Fused {
    let mut b = ClassBelief::default();
    let mut right_from = None;
    let mut alerted = false;
    for s in snaps {
        b.add(&cal.applied(s.probs));
        let told = cal.track_belief(&b, Some(&s.cues));
        alerted |= rule.fires(&told);
        if right_from.is_none()
            && truth.is_some()
            && told.reported(unknown_below).map(|r| r.0) == truth
        {
            right_from = Some(s.frame);
        }
    }
    Fused {
        last: cal.track_belief(&b, end),
        right_from,
        alerted,
    }
}

/// The counts of one video under calibration `cal`.
pub fn score_video(
    v: &VideoReplay,
    cal: &Calibration,
    rule: &AlertRule,
    unknown_below: f32,
) -> TrackClassCounts {
    let mut out = TrackClassCounts::default();
    let none: Vec<Snap> = Vec::new();
    let (gt_class, first_frame, pairs) = (&v.gt_class, &v.first_frame, &v.pairs);
    for c in gt_class.values() {
        out.gt_tracks[*c as usize] += 1;
    }
    let rule_class = rule.class.as_str();
    for (g, h, _) in pairs {
        let Some(&truth) = gt_class.get(g) else {
            continue;
        };
        let t = truth as usize;
        out.tracked[t] += 1;
        let snaps = v.snaps.get(h).unwrap_or(&none);
        let f = fuse(
            (snaps, v.cues.get(h)),
            cal,
            rule,
            unknown_below,
            Some(truth),
        );
        let reported = f.last.reported(unknown_below).map(|r| r.0 as usize);
        out.confusion[t][reported.unwrap_or(NUM_CLASSES)] += 1;
        if let Some((best, p)) = f.last.best() {
            out.track_pairs.push((p, best == truth));
        }
        if let (Some(at), Some(start)) = (f.right_from, first_frame.get(h)) {
            out.seconds_to_class
                .push(at.saturating_sub(*start) as f64 / v.fps.max(1.0));
        }
        if f.alerted {
            if truth.name() == rule_class {
                out.alerts_on_drones += 1;
            } else {
                out.alerts_on_other_targets += 1;
            }
        }
        for s in snaps {
            let p = cal.applied(s.probs);
            let pair = confidence_pair(&p, t);
            out.crop_pairs.push(pair);
            let best = (0..NUM_CLASSES)
                .max_by(|a, b| p[*a].total_cmp(&p[*b]))
                .unwrap_or(0);
            out.crop_confusion[t][best] += 1;
        }
    }
    let paired: std::collections::BTreeSet<u64> = pairs.iter().map(|p| p.1).collect();
    for h in first_frame.keys().filter(|h| !paired.contains(h)) {
        out.false_tracks += 1;
        let snaps = v.snaps.get(h).unwrap_or(&none);
        let f = fuse((snaps, v.cues.get(h)), cal, rule, unknown_below, None);
        if f.alerted {
            out.alerts_on_false_tracks += 1;
        }
        if f.last
            .reported(unknown_below)
            .is_some_and(|(c, _)| c != ObjectClass::Cloud)
        {
            out.false_tracks_called_target += 1;
        }
    }
    out
}

/// Precision, recall and F1 of one class of a confusion matrix.
#[derive(Debug, Clone, Serialize)]
pub struct ClassFigures {
    pub class: &'static str,
    /// Ground-truth tracks (snapshots, for the per-crop figures) of the class.
    pub support: u64,
    pub precision: Option<f64>,
    pub recall: Option<f64>,
    pub f1: f64,
}

pub fn ratio(a: u64, b: u64) -> Option<f64> {
    (b > 0).then(|| a as f64 / b as f64)
}

/// Per class figures of the classes with support, and their macro F1.
pub fn class_figures(
    rows: &[[u64; NUM_CLASSES]; NUM_CLASSES],
    extra: &[u64; NUM_CLASSES],
) -> (Vec<ClassFigures>, f64) {
    let mut out = Vec::new();
    for c in ObjectClass::ALL {
        let i = c as usize;
        let support = rows[i].iter().sum::<u64>() + extra[i];
        if support == 0 {
            continue;
        }
        let tp = rows[i][i];
        let predicted: u64 = rows.iter().map(|r| r[i]).sum();
        let precision = ratio(tp, predicted);
        let recall = ratio(tp, support);
        let f1 = match (precision, recall) {
            (Some(p), Some(r)) if p + r > 0.0 => 2.0 * p * r / (p + r),
            _ => 0.0,
        };
        out.push(ClassFigures {
            class: c.name(),
            support,
            precision,
            recall,
            f1,
        });
    }
    let macro_f1 = if out.is_empty() {
        0.0
    } else {
        out.iter().map(|f| f.f1).sum::<f64>() / out.len() as f64
    };
    (out, macro_f1)
}

/// The figures of pooled counts.
#[derive(Debug, Clone, Serialize)]
pub struct TrackClassFigures {
    pub gt_tracks: u64,
    pub tracked: u64,
    /// Followed tracks: [truth][reported], `unknown` last.
    pub confusion: [[u64; REPORTED]; NUM_CLASSES],
    /// Per track (followed tracks; a track reported `unknown` counts as a miss
    /// of its class).
    pub per_track: Vec<ClassFigures>,
    pub track_macro_f1: f64,
    /// Share of followed tracks reported `unknown`.
    pub unknown_share: f64,
    /// Per snapshot of a followed track (the snapshot's own best class).
    pub per_crop: Vec<ClassFigures>,
    pub crop_macro_f1: f64,
    pub snapshots: usize,
    /// Median and 90th percentile of the seconds from confirmation to the
    /// right class, over the followed tracks that got it.
    pub seconds_to_class_p50: Option<f64>,
    pub seconds_to_class_p90: Option<f64>,
    /// Followed tracks whose reported class was never right.
    pub never_right: u64,
    /// Drone alert: alerted drone tracks / all alerts, and / all drone tracks.
    pub alert_precision: Option<f64>,
    pub alert_recall: Option<f64>,
    pub alerts_on_other_targets: u64,
    pub alerts_on_false_tracks: u64,
    pub false_tracks: u64,
    pub false_tracks_called_target: u64,
    /// Expected calibration error (10 bins) of the snapshots' and of the
    /// tracks' final probabilities.
    pub crop_ece: f64,
    pub track_ece: f64,
}

pub fn quantile(v: &[f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    Some(s[((q * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)])
}

impl TrackClassCounts {
    /// The figures of these counts (`drone`: the alerting class's index).
    pub fn figures(&self, alert_class: usize) -> TrackClassFigures {
        let mut track_rows = [[0u64; NUM_CLASSES]; NUM_CLASSES];
        let mut unknown = [0u64; NUM_CLASSES];
        for c in 0..NUM_CLASSES {
            track_rows[c].copy_from_slice(&self.confusion[c][..NUM_CLASSES]);
            unknown[c] = self.confusion[c][NUM_CLASSES];
        }
        let (per_track, track_macro_f1) = class_figures(&track_rows, &unknown);
        let (per_crop, crop_macro_f1) = class_figures(&self.crop_confusion, &[0; NUM_CLASSES]);
        let tracked: u64 = self.tracked.iter().sum();
        let right: u64 = self.seconds_to_class.len() as u64;
        let alerts =
            self.alerts_on_drones + self.alerts_on_other_targets + self.alerts_on_false_tracks;
        TrackClassFigures {
            gt_tracks: self.gt_tracks.iter().sum(),
            tracked,
            confusion: self.confusion,
            per_track,
            track_macro_f1,
            unknown_share: ratio(unknown.iter().sum(), tracked).unwrap_or(0.0),
            per_crop,
            crop_macro_f1,
            snapshots: self.crop_pairs.len(),
            seconds_to_class_p50: quantile(&self.seconds_to_class, 0.5),
            seconds_to_class_p90: quantile(&self.seconds_to_class, 0.9),
            never_right: tracked.saturating_sub(right),
            alert_precision: ratio(self.alerts_on_drones, alerts),
            alert_recall: ratio(self.alerts_on_drones, self.gt_tracks[alert_class]),
            alerts_on_other_targets: self.alerts_on_other_targets,
            alerts_on_false_tracks: self.alerts_on_false_tracks,
            false_tracks: self.false_tracks,
            false_tracks_called_target: self.false_tracks_called_target,
            crop_ece: expected_calibration_error(&self.crop_pairs, 10),
            track_ece: expected_calibration_error(&self.track_pairs, 10),
        }
    }
}

/// One block of the report: the per-class table and the figures of `fig`.
pub fn render_figures(title: &str, fig: &TrackClassFigures) -> String {
    let f3 = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    let mut s = String::new();
    s.push_str(&format!(
        "\n{title}: {} of {} ground-truth tracks followed, {} snapshots\n",
        fig.tracked, fig.gt_tracks, fig.snapshots
    ));
    s.push_str(&format!(
        "{:<10} {:>8} {:>9} {:>9} {:>6}   {:>9} {:>9} {:>6}   reported as {}\n",
        "class",
        "tracks",
        "precision",
        "recall",
        "F1",
        "crops",
        "precision",
        "F1",
        ObjectClass::ALL
            .iter()
            .map(|c| c.name())
            .chain(["unknown"])
            .collect::<Vec<_>>()
            .join(" / ")
    ));
    for t in &fig.per_track {
        let c = fig.per_crop.iter().find(|c| c.class == t.class);
        let row = ObjectClass::ALL
            .iter()
            .find(|k| k.name() == t.class)
            .map_or([0; REPORTED], |k| fig.confusion[*k as usize]);
        s.push_str(&format!(
            "{:<10} {:>8} {:>9} {:>9} {:>6.3}   {:>9} {:>9} {:>6}   {}\n",
            t.class,
            t.support,
            f3(t.precision),
            f3(t.recall),
            t.f1,
            c.map_or(0, |c| c.support),
            f3(c.and_then(|c| c.precision)),
            f3(c.map(|c| c.f1)),
            row.map(|v| v.to_string()).join(" / "),
        ));
    }
    s.push_str(&format!(
        "macro F1 per track {:.3} (unknown {:.1} %), per snapshot {:.3}\n",
        fig.track_macro_f1,
        100.0 * fig.unknown_share,
        fig.crop_macro_f1
    ));
    s.push_str(&format!(
        "seconds from confirmation to the right class: p50 {}, p90 {}; never right {}\n",
        f3(fig.seconds_to_class_p50),
        f3(fig.seconds_to_class_p90),
        fig.never_right
    ));
    s.push_str(&format!(
        "drone alert per track: precision {}, recall {} ({} on other targets, {} on false tracks)\n",
        f3(fig.alert_precision),
        f3(fig.alert_recall),
        fig.alerts_on_other_targets,
        fig.alerts_on_false_tracks
    ));
    s.push_str(&format!(
        "false tracks {} ({} reported as a target); ECE per snapshot {:.3}, per track {:.3}\n",
        fig.false_tracks, fig.false_tracks_called_target, fig.crop_ece, fig.track_ece
    ));
    s
}
