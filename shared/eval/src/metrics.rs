//! Tracking metrics.
//!
//! - CLEAR MOT (MOTA, MOTP, IDSW, FP, FN): per frame, correspondences of the
//!   previous frame are kept while their IoU stays ≥ 0.5, the rest are matched by
//!   the Hungarian method on 1 − IoU (pairs below 0.5 forbidden); a ground-truth
//!   object matched to another hypothesis than last time counts one ID switch.
//!   MOTA = 1 − (FN + FP + IDSW) / GT, MOTP = mean IoU of the matches.
//! - Identity metrics (IDF1, IDP, IDR): one global bipartite matching between
//!   ground-truth and hypothesis identities maximising the frames where the pair
//!   overlaps with IoU ≥ 0.5. IDF1 = 2·IDTP / (GT + HYP).
//! - Seed-001 track metrics (IoU threshold 20%, spatial 20%, temporal 15%): a GT
//!   track is detected when some system track T has Σ IoU·O / N ≥ 0.2 and Σ O / N
//!   ≥ 0.15 over the N frames of the GT track (O = IoU ≥ 0.2). TF: such tracks per
//!   detected GT track; CT: mean IoU of such a pair over the frames both exist; TME:
//!   mean centroid distance over those frames (px); TC: Σ O / N of the pair;
//!   TCM: Σ over GT tracks of the best TC / number of GT tracks.

use std::collections::{BTreeMap, HashMap};

use serde::Serialize;
use skywatch_assign::Assignment;

use crate::mot::{iou, MotRow};

/// CLEAR MOT and identity figures.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct MotMetrics {
    /// Identity F1: 2·IDTP / (ground-truth boxes + hypothesis boxes).
    pub idf1: f64,
    /// Identity precision: IDTP / hypothesis boxes.
    pub idp: f64,
    /// Identity recall: IDTP / ground-truth boxes.
    pub idr: f64,
    /// Multi-object tracking accuracy: 1 − (FN + FP + IDSW) / ground-truth boxes.
    pub mota: f64,
    /// Mean IoU of the matched boxes (CLEAR MOTP as overlap).
    pub motp: f64,
    /// Identity switches (CLEAR).
    pub idsw: u64,
    /// Hypothesis boxes matched to no ground truth.
    pub fp: u64,
    /// Ground-truth boxes matched to no hypothesis.
    pub fn_: u64,
    /// Ground-truth boxes.
    pub num_gt: u64,
    /// Hypothesis boxes.
    pub num_hyp: u64,
    /// Matched box pairs (CLEAR).
    pub matches: u64,
    /// Boxes matched under the one-to-one identity matching.
    pub idtp: u64,
}

/// Seed-001 track metrics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct TrackMetrics {
    /// Ground-truth tracks.
    pub gt_tracks: u64,
    /// Ground-truth tracks some system track passes both thresholds for (seed 001's
    /// true-positive tracks).
    pub detected_tracks: u64,
    /// `detected_tracks` as a percentage of `gt_tracks`.
    pub tp_tracks_pct: f64,
    /// Track fragmentation: system tracks passing for a detected ground-truth track
    /// (mean over detected tracks).
    pub tf: f64,
    /// Standard deviation of the fragmentation over detected tracks.
    pub tf_std: f64,
    /// Track closeness: IoU of a passing pair over the frames both exist (mean over
    /// pairs).
    pub ct: f64,
    /// Standard deviation of the closeness over pairs.
    pub ct_std: f64,
    /// Track matching error: centre distance of a passing pair over those frames, px
    /// (mean over pairs).
    pub tme: f64,
    /// Standard deviation of the matching error over pairs, px.
    pub tme_std: f64,
    /// Track completeness: share of the ground-truth track's frames a passing pair
    /// overlaps with IoU ≥ the threshold (mean over pairs).
    pub tc: f64,
    /// Standard deviation of the completeness over pairs.
    pub tc_std: f64,
    /// The best completeness of each ground-truth track, undetected ones counting 0,
    /// averaged over all ground-truth tracks.
    pub tcm: f64,
    /// System tracks that never overlap any ground truth with IoU ≥ 0.2.
    pub false_tracks: u64,
    /// System tracks evaluated.
    pub system_tracks: u64,
}

/// Thresholds of the seed-001 metrics.
#[derive(Debug, Clone, Copy)]
pub struct TrackThresholds {
    /// IoU at which a frame counts as overlapping (seed 001: 0.2).
    pub iou: f64,
    /// Σ IoU over the overlapping frames / the ground-truth track's frames that a
    /// pair needs (seed 001: 0.2).
    pub spatial: f64,
    /// Share of the ground-truth track's frames with IoU ≥ `iou` that a pair needs
    /// (seed 001: 0.15).
    pub temporal: f64,
}

impl Default for TrackThresholds {
    fn default() -> Self {
        Self {
            iou: 0.2,
            spatial: 0.2,
            temporal: 0.15,
        }
    }
}

fn by_frame(rows: &[MotRow]) -> BTreeMap<u64, Vec<usize>> {
    let mut m: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    for (i, r) in rows.iter().enumerate() {
        m.entry(r.frame).or_default().push(i);
    }
    m
}

/// CLEAR MOT and identity metrics at IoU ≥ `threshold` (0.5 in MOTChallenge).
#[expect(
    clippy::too_many_lines,
    reason = "CLEAR MOT and IDF1 counted in one pass over the frames, as the MOTChallenge devkit does"
)]
pub fn mot_metrics(gt: &[MotRow], hyp: &[MotRow], threshold: f64) -> MotMetrics {
    let gt_f = by_frame(gt);
    let hyp_f = by_frame(hyp);
    let mut frames: Vec<u64> = gt_f.keys().chain(hyp_f.keys()).copied().collect();
    frames.sort_unstable();
    frames.dedup();
    let empty = Vec::new();
    let mut last_match: HashMap<u64, u64> = HashMap::new(); // gt id -> hyp id
    let mut m = MotMetrics {
        num_gt: gt.len() as u64,
        num_hyp: hyp.len() as u64,
        ..Default::default()
    };
    let mut iou_sum = 0.0;
    let mut lap = Assignment::default();
    let mut cost = Vec::new();
    // Identity overlap counts.
    let mut pair_overlap: HashMap<(u64, u64), u64> = HashMap::new();
    for f in frames {
        let g = gt_f.get(&f).unwrap_or(&empty);
        let h = hyp_f.get(&f).unwrap_or(&empty);
        let mut ious = vec![0.0; g.len() * h.len()];
        for (i, &gi) in g.iter().enumerate() {
            for (j, &hj) in h.iter().enumerate() {
                let v = iou(&gt[gi], &hyp[hj]);
                ious[i * h.len() + j] = v;
                if v >= threshold {
                    *pair_overlap.entry((gt[gi].id, hyp[hj].id)).or_default() += 1;
                }
            }
        }
        let mut g_used = vec![false; g.len()];
        let mut h_used = vec![false; h.len()];
        // Keep last frame's correspondences.
        for (i, &gi) in g.iter().enumerate() {
            if let Some(&hid) = last_match.get(&gt[gi].id) {
                if let Some(j) = h.iter().enumerate().position(|(j, &hj)| {
                    !h_used[j] && hyp[hj].id == hid && ious[i * h.len() + j] >= threshold
                }) {
                    g_used[i] = true;
                    h_used[j] = true;
                    m.matches += 1;
                    iou_sum += ious[i * h.len() + j];
                }
            }
        }
        let gi_free: Vec<usize> = (0..g.len()).filter(|&i| !g_used[i]).collect();
        let hj_free: Vec<usize> = (0..h.len()).filter(|&j| !h_used[j]).collect();
        if !gi_free.is_empty() && !hj_free.is_empty() {
            cost.clear();
            for &i in &gi_free {
                for &j in &hj_free {
                    let v = ious[i * h.len() + j];
                    cost.push(if v >= threshold { 1.0 - v } else { 10.0 });
                }
            }
            if lap.solve(&cost, gi_free.len(), hj_free.len()).is_ok() {
                for (a, c) in lap.row_to_col().iter().enumerate() {
                    let Some(b) = *c else { continue };
                    let (i, j) = (gi_free[a], hj_free[b]);
                    let v = ious[i * h.len() + j];
                    if v < threshold {
                        continue;
                    }
                    g_used[i] = true;
                    h_used[j] = true;
                    m.matches += 1;
                    iou_sum += v;
                    let gid = gt[g[i]].id;
                    let hid = hyp[h[j]].id;
                    if let Some(prev) = last_match.insert(gid, hid) {
                        if prev != hid {
                            m.idsw += 1;
                        }
                    }
                }
            }
        }
        m.fn_ += g_used.iter().filter(|u| !**u).count() as u64;
        m.fp += h_used.iter().filter(|u| !**u).count() as u64;
    }
    m.mota = if m.num_gt > 0 {
        1.0 - (m.fn_ + m.fp + m.idsw) as f64 / m.num_gt as f64
    } else {
        0.0
    };
    m.motp = if m.matches > 0 {
        iou_sum / m.matches as f64
    } else {
        0.0
    };
    m.idtp = identity_matching(&pair_overlap);
    m.idf1 = if m.num_gt + m.num_hyp > 0 {
        2.0 * m.idtp as f64 / (m.num_gt + m.num_hyp) as f64
    } else {
        0.0
    };
    m.idp = if m.num_hyp > 0 {
        m.idtp as f64 / m.num_hyp as f64
    } else {
        0.0
    };
    m.idr = if m.num_gt > 0 {
        m.idtp as f64 / m.num_gt as f64
    } else {
        0.0
    };
    m
}

/// The identity correspondence of the IDF1: each ground-truth track paired with
/// at most one hypothesis track (and each hypothesis with at most one ground
/// truth) so that the frames where a pair overlaps with IoU ≥ `threshold` are
/// most in total. (gt id, hypothesis id, frames overlapping), by gt id; pairs
/// that never overlap are left out.
pub fn identity_pairs(gt: &[MotRow], hyp: &[MotRow], threshold: f64) -> Vec<(u64, u64, u64)> {
    let gt_f = by_frame(gt);
    let hyp_f = by_frame(hyp);
    let mut pair_overlap: HashMap<(u64, u64), u64> = HashMap::new();
    for (f, g) in &gt_f {
        let Some(h) = hyp_f.get(f) else { continue };
        for &gi in g {
            for &hj in h {
                if iou(&gt[gi], &hyp[hj]) >= threshold {
                    *pair_overlap.entry((gt[gi].id, hyp[hj].id)).or_default() += 1;
                }
            }
        }
    }
    let mut pairs = identity_assignment(&pair_overlap);
    pairs.sort_unstable();
    pairs
}

/// Max-weight bipartite matching of identities; returns the total overlap.
fn identity_matching(pair_overlap: &HashMap<(u64, u64), u64>) -> u64 {
    identity_assignment(pair_overlap).iter().map(|p| p.2).sum()
}

/// Max-weight bipartite matching of identities: the pairs (gt, hyp, overlap)
/// with an overlap.
fn identity_assignment(pair_overlap: &HashMap<(u64, u64), u64>) -> Vec<(u64, u64, u64)> {
    if pair_overlap.is_empty() {
        return Vec::new();
    }
    let mut gids: Vec<u64> = pair_overlap.keys().map(|k| k.0).collect();
    let mut hids: Vec<u64> = pair_overlap.keys().map(|k| k.1).collect();
    gids.sort_unstable();
    gids.dedup();
    hids.sort_unstable();
    hids.dedup();
    let gi: HashMap<u64, usize> = gids.iter().enumerate().map(|(i, &g)| (g, i)).collect();
    let hi: HashMap<u64, usize> = hids.iter().enumerate().map(|(i, &h)| (h, i)).collect();
    let (n, mm) = (gids.len(), hids.len());
    let max = pair_overlap.values().copied().max().unwrap_or(0) as f64;
    let mut cost = vec![max; n * mm];
    for (&(g, h), &c) in pair_overlap {
        cost[gi[&g] * mm + hi[&h]] = max - c as f64;
    }
    let mut lap = Assignment::default();
    if lap.solve(&cost, n, mm).is_err() {
        return Vec::new();
    }
    let mut pairs = Vec::new();
    for (r, c) in lap.row_to_col().iter().enumerate() {
        if let Some(c) = c {
            let o = pair_overlap.get(&(gids[r], hids[*c])).copied().unwrap_or(0);
            if o > 0 {
                pairs.push((gids[r], hids[*c], o));
            }
        }
    }
    pairs
}

#[derive(Default, Clone, Copy)]
struct PairStat {
    sum_iou_o: f64,
    n_o: u64,
    sum_iou_both: f64,
    sum_dist_both: f64,
    n_both: u64,
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0);
    }
    let m = v.iter().sum::<f64>() / v.len() as f64;
    let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
    (m, var.sqrt())
}

/// Seed-001 track metrics.
pub fn track_metrics(gt: &[MotRow], hyp: &[MotRow], th: TrackThresholds) -> TrackMetrics {
    let gt_f = by_frame(gt);
    let hyp_f = by_frame(hyp);
    let mut gt_len: BTreeMap<u64, u64> = BTreeMap::new();
    for r in gt {
        *gt_len.entry(r.id).or_default() += 1;
    }
    let mut hyp_ids: Vec<u64> = hyp.iter().map(|r| r.id).collect();
    hyp_ids.sort_unstable();
    hyp_ids.dedup();
    let mut touched: HashMap<u64, bool> = hyp_ids.iter().map(|&h| (h, false)).collect();
    let mut pairs: HashMap<(u64, u64), PairStat> = HashMap::new();
    for (f, g) in &gt_f {
        let Some(h) = hyp_f.get(f) else { continue };
        for &gi in g {
            for &hj in h {
                let (a, b) = (&gt[gi], &hyp[hj]);
                let v = iou(a, b);
                let st = pairs.entry((a.id, b.id)).or_default();
                let (ax, ay) = a.centre();
                let (bx, by) = b.centre();
                st.n_both += 1;
                st.sum_iou_both += v;
                st.sum_dist_both += ((ax - bx).powi(2) + (ay - by).powi(2)).sqrt();
                if v >= th.iou {
                    st.n_o += 1;
                    st.sum_iou_o += v;
                    touched.insert(b.id, true);
                }
            }
        }
    }
    let mut tf = Vec::new();
    let mut ct = Vec::new();
    let mut tme = Vec::new();
    let mut tc = Vec::new();
    let mut tcm_sum = 0.0;
    let mut detected = 0u64;
    for (&gid, &n) in &gt_len {
        let n = n as f64;
        let mut frags = 0;
        let mut best_tc: f64 = 0.0;
        for (&(g, _h), st) in pairs.iter().filter(|((g, _), _)| *g == gid) {
            let _ = g;
            let spatial = st.sum_iou_o / n;
            let temporal = st.n_o as f64 / n;
            if spatial >= th.spatial && temporal >= th.temporal {
                frags += 1;
                ct.push(st.sum_iou_both / st.n_both as f64);
                tme.push(st.sum_dist_both / st.n_both as f64);
                tc.push(temporal);
                best_tc = best_tc.max(temporal);
            }
        }
        if frags > 0 {
            detected += 1;
            tf.push(frags as f64);
        }
        tcm_sum += best_tc;
    }
    let n_gt = gt_len.len() as u64;
    let (tf_m, tf_s) = mean_std(&tf);
    let (ct_m, ct_s) = mean_std(&ct);
    let (tme_m, tme_s) = mean_std(&tme);
    let (tc_m, tc_s) = mean_std(&tc);
    TrackMetrics {
        gt_tracks: n_gt,
        detected_tracks: detected,
        tp_tracks_pct: if n_gt > 0 {
            100.0 * detected as f64 / n_gt as f64
        } else {
            0.0
        },
        tf: tf_m,
        tf_std: tf_s,
        ct: ct_m,
        ct_std: ct_s,
        tme: tme_m,
        tme_std: tme_s,
        tc: tc_m,
        tc_std: tc_s,
        tcm: if n_gt > 0 { tcm_sum / n_gt as f64 } else { 0.0 },
        false_tracks: touched.values().filter(|t| !**t).count() as u64,
        system_tracks: hyp_ids.len() as u64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn r(frame: u64, id: u64, x: f64) -> MotRow {
        MotRow {
            frame,
            id,
            x,
            y: 0.0,
            w: 10.0,
            h: 10.0,
            conf: 1.0,
            class: -1,
        }
    }

    #[test]
    fn each_ground_truth_track_is_paired_with_the_hypothesis_that_covers_it_longest() {
        // GT 1 is covered by hyp 7 for 6 frames, then by hyp 8 for 4; GT 2 by hyp 8
        // for 5 frames: the pairing takes 1-7 and 2-8, never one hyp twice.
        let mut gt: Vec<_> = (1..=10).map(|f| r(f, 1, 0.0)).collect();
        gt.extend((11..=15).map(|f| r(f, 2, 50.0)));
        let mut hyp: Vec<_> = (1..=6).map(|f| r(f, 7, 0.0)).collect();
        hyp.extend((7..=10).map(|f| r(f, 8, 0.0)));
        hyp.extend((11..=15).map(|f| r(f, 8, 50.0)));
        hyp.push(r(3, 9, 300.0));
        assert_eq!(identity_pairs(&gt, &hyp, 0.5), vec![(1, 7, 6), (2, 8, 5)]);
        assert_eq!(mot_metrics(&gt, &hyp, 0.5).idtp, 11);
        assert!(identity_pairs(&gt, &[], 0.5).is_empty());
    }

    #[test]
    fn perfect_tracking_scores_one_everywhere() {
        let gt: Vec<_> = (1..=10)
            .flat_map(|f| [r(f, 1, 0.0), r(f, 2, 50.0)])
            .collect();
        let hyp: Vec<_> = gt
            .iter()
            .map(|g| MotRow {
                id: g.id + 100,
                ..*g
            })
            .collect();
        let m = mot_metrics(&gt, &hyp, 0.5);
        assert_eq!(
            (m.idf1, m.mota, m.motp, m.idsw, m.fp, m.fn_),
            (1.0, 1.0, 1.0, 0, 0, 0)
        );
        let t = track_metrics(&gt, &hyp, TrackThresholds::default());
        assert_eq!(
            (t.tp_tracks_pct, t.tf, t.ct, t.tme, t.tc, t.tcm),
            (100.0, 1.0, 1.0, 0.0, 1.0, 1.0)
        );
        assert_eq!(t.false_tracks, 0);
    }

    #[test]
    fn identity_switch_halfway_is_worked_out_by_hand() {
        // One object over 10 frames; hypothesis id 7 for frames 1-5, id 8 for 6-10.
        let gt: Vec<_> = (1..=10).map(|f| r(f, 1, 0.0)).collect();
        let hyp: Vec<_> = (1..=10)
            .map(|f| r(f, if f <= 5 { 7 } else { 8 }, 0.0))
            .collect();
        let m = mot_metrics(&gt, &hyp, 0.5);
        // CLEAR: 10 matches, 1 switch: MOTA = 1 - 1/10.
        assert_eq!(m.idsw, 1);
        assert!((m.mota - 0.9).abs() < 1e-12);
        // ID: the best identity pairing covers 5 of 10 frames: IDF1 = 2*5/(10+10).
        assert_eq!(m.idtp, 5);
        assert!((m.idf1 - 0.5).abs() < 1e-12);
        // Seed-001: both halves pass spatial 0.5 >= 0.2 and temporal 0.5 >= 0.15.
        let t = track_metrics(&gt, &hyp, TrackThresholds::default());
        assert_eq!(t.tf, 2.0);
        assert!((t.tc - 0.5).abs() < 1e-12 && (t.tcm - 0.5).abs() < 1e-12);
    }

    #[test]
    fn misses_false_positives_and_shifted_boxes_are_worked_out_by_hand() {
        // GT: 4 frames. Hyp: frame 1 exact, frame 2 shifted by 5 px (IoU = 50/150 =
        // 1/3 < 0.5: one FN + one FP), frame 3 missing (FN), frame 4 exact plus a
        // far-away false box (FP).
        let gt: Vec<_> = (1..=4).map(|f| r(f, 1, 0.0)).collect();
        let hyp = vec![r(1, 5, 0.0), r(2, 5, 5.0), r(4, 5, 0.0), r(4, 6, 200.0)];
        let m = mot_metrics(&gt, &hyp, 0.5);
        assert_eq!((m.matches, m.fn_, m.fp, m.idsw), (2, 2, 2, 0));
        assert!((m.mota - (1.0 - 4.0 / 4.0)).abs() < 1e-12);
        // IDF1 = 2*2/(4+4).
        assert!((m.idf1 - 0.5).abs() < 1e-12);
        let t = track_metrics(&gt, &hyp, TrackThresholds::default());
        // Track 5 vs GT 1: O on frames 1,2,4 (IoU 1, 1/3, 1): temporal 3/4,
        // spatial (1 + 1/3 + 1)/4; CT over the 3 frames both exist = (7/3)/3;
        // TME = (0 + 5 + 0)/3.
        assert_eq!(t.tf, 1.0);
        assert!((t.tc - 0.75).abs() < 1e-12);
        assert!((t.ct - 7.0 / 9.0).abs() < 1e-12);
        assert!((t.tme - 5.0 / 3.0).abs() < 1e-12);
        assert_eq!(t.false_tracks, 1);
        assert_eq!(t.system_tracks, 2);
    }

    #[test]
    fn ground_truth_track_covered_too_briefly_is_not_detected() {
        // 20 frames of GT, the hypothesis covers 2 (10% < 15%).
        let gt: Vec<_> = (1..=20).map(|f| r(f, 1, 0.0)).collect();
        let hyp = vec![r(1, 9, 0.0), r(2, 9, 0.0)];
        let t = track_metrics(&gt, &hyp, TrackThresholds::default());
        assert_eq!((t.detected_tracks, t.tp_tracks_pct), (0, 0.0));
        assert!((t.tcm - 0.0).abs() < 1e-12);
    }
}
