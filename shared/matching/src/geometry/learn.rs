//! Learning a camera pair's fundamental matrix and time offset from the tracks
//! themselves ([`learn_geometry`]) and judging one ([`explain`]).
use nalgebra::{Matrix3, Point2};
use skywatch_assign::Assignment;
use skywatch_geometry::{fit_fundamental, sampson_error};

use crate::affinity::median;
use crate::geometry::clock::offset_step_ns;
use crate::{co_occurring_shifted, Correspondences, MatcherParams, TrackHistory};

/// How well a pair geometry (fundamental matrix `f`, time offset `shift_ns` of the
/// other camera) explains a window: the number of track pairs it explains under a
/// one-to-one assignment (median Sampson error of their co-occurring centres below
/// twice `f_threshold_px`), how many of those pairs' centres lie within
/// `f_threshold_px`, and their median error.
pub fn explain(
    refs: &[&TrackHistory],
    others: &[&TrackHistory],
    params: &MatcherParams,
    f: &Matrix3<f64>,
    shift_ns: i64,
) -> Explained {
    let cands = candidates(refs, others, params, shift_ns);
    let mut lap = Assignment::default();
    let good = explained_pairs(f, &cands, refs.len(), others.len(), params, &mut lap);
    let errs: Vec<f64> = good
        .iter()
        .flat_map(|&(k, _)| {
            let (pa, pb) = &cands[k].2;
            pa.iter().zip(pb).map(|(a, b)| sampson_error(f, a, b))
        })
        .collect();
    Explained {
        pairs: good.len(),
        inliers: errs.iter().filter(|e| **e < params.f_threshold_px).count(),
        median_px: median(errs),
    }
}

/// A track pair (index of the first camera's track, of the second camera's) and
/// its co-occurring centres.
type Candidate = (usize, usize, Correspondences);

/// The track pairs of two cameras with enough co-occurring centres (at `shift_ns`
/// added to the second camera's times) to judge a geometry by: twice
/// `min_overlap`, since learning needs longer overlaps than matching does.
fn candidates(
    refs: &[&TrackHistory],
    others: &[&TrackHistory],
    params: &MatcherParams,
    shift_ns: i64,
) -> Vec<Candidate> {
    let tol_ns = (params.sync_tolerance_ms * 1e6) as u64;
    let mut out = Vec::new();
    for (i, a) in refs.iter().enumerate() {
        for (j, b) in others.iter().enumerate() {
            let c = co_occurring_shifted(a, b, shift_ns, tol_ns, params.max_points_per_pair);
            if c.0.len() >= 2 * params.min_overlap {
                out.push((i, j, c));
            }
        }
    }
    out
}

/// A pair whose centres in one view lie (more than half of them) within this many
/// `f_threshold_px` of that view's epipole does not count for or against a
/// geometry.
///
/// Every epipolar line passes through the epipole, so such a pair fits the
/// matrix whatever the other view holds: a drone waiting on the ground, paired
/// with another camera's view of a flying one, makes the wrong pairing of two
/// objects fit exactly (a matrix with its epipoles at the two waiting views).
const EPIPOLE_GUARD: f64 = 5.0;

fn at_epipole(pts: &[Point2<f64>], epipole: Option<Point2<f64>>, radius: f64) -> bool {
    let Some(e) = epipole else {
        return false;
    };
    // Most tracks pass nowhere near it: one pass, no sort.
    let near = pts.iter().filter(|p| (*p - e).norm() < radius).count();
    2 * near > pts.len()
}

/// The candidates (index into `cands`, median Sampson error) that `f` explains
/// under the one-to-one assignment of an `n` x `m` cost matrix of median Sampson
/// errors: those below twice `f_threshold_px`.
fn explained_pairs(
    f: &Matrix3<f64>,
    cands: &[Candidate],
    n: usize,
    m: usize,
    params: &MatcherParams,
    lap: &mut Assignment,
) -> Vec<(usize, f64)> {
    const BIG: f64 = 1e6;
    let mut cost = vec![BIG; n * m];
    let mut index = vec![usize::MAX; n * m];
    let (ea, eb) = skywatch_geometry::epipoles(f);
    let guard = EPIPOLE_GUARD * params.f_threshold_px;
    for (k, (i, j, (pa, pb))) in cands.iter().enumerate() {
        index[i * m + j] = k;
        if at_epipole(pa, ea, guard) || at_epipole(pb, eb, guard) {
            continue;
        }
        let e = median(
            pa.iter()
                .zip(pb)
                .map(|(a, b)| sampson_error(f, a, b))
                .collect(),
        );
        cost[i * m + j] = e.min(BIG);
    }
    let thr = params.f_threshold_px * 2.0;
    let mut good = Vec::new();
    if n > 0 && m > 0 && lap.solve(&cost, n, m).is_ok() {
        for (i, c) in lap.row_to_col().iter().enumerate() {
            if let Some(j) = *c {
                if cost[i * m + j] < thr {
                    good.push((index[i * m + j], cost[i * m + j]));
                }
            }
        }
    }
    good
}

/// What [`explain`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explained {
    /// Track pairs the matrix explains one to one.
    pub pairs: usize,
    /// Centres of those pairs within `f_threshold_px`.
    pub inliers: usize,
    /// Median Sampson error of their centres, px.
    pub median_px: f64,
}

impl Explained {
    /// More pairs explained, then more centres within the threshold.
    pub(crate) fn better_than(&self, other: &Explained) -> bool {
        (self.pairs, self.inliers) > (other.pairs, other.inliers)
    }
}

/// Learns the geometry of a camera pair from the tracks themselves, with no
/// matches known: RANSAC over *pairs of tracks*. Each hypothesis fits a
/// fundamental matrix to the co-occurring centres of two candidate track pairs and
/// counts how many candidate pairs it explains under a one-to-one assignment
/// (median Sampson error below the threshold); wrong pairs do not agree on one
/// geometry, true ones do. The winner is refitted on all the pairs it explains,
/// then the capture-time offset of the pair of cameras is searched within
/// ±`max_offset_frames` frames of `centre_ns` (the offset expected now), in
/// half-frame steps. Nothing is learned when the best offset is at an end of
/// the search.
#[expect(
    clippy::too_many_lines,
    reason = "the offset search, RANSAC fit and acceptance test of one learning share the candidate pairs; one function follows the method"
)]
pub fn learn_geometry(
    refs: &[&TrackHistory],
    others: &[&TrackHistory],
    params: &MatcherParams,
    frame_ns: u64,
    max_offset_frames: i64,
    centre_ns: i64,
    seed: u64,
) -> Option<(Matrix3<f64>, i64, Explained)> {
    let tol_ns = (params.sync_tolerance_ms * 1e6) as u64;
    let cands = candidates(refs, others, params, centre_ns);
    if cands.len() < 2 {
        return None;
    }
    let (n, m) = (refs.len(), others.len());
    let mut lap = Assignment::default();
    let mut score = |f: &Matrix3<f64>| {
        let good = explained_pairs(f, &cands, n, m, params, &mut lap);
        let total: f64 = good.iter().map(|g| g.1).sum();
        let pairs: Vec<(usize, usize)> = good
            .iter()
            .map(|&(k, _)| (cands[k].0, cands[k].1))
            .collect();
        (pairs, total)
    };
    let mut rng = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut next = |k: usize| {
        rng = rng
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((rng >> 33) % k as u64) as usize
    };
    let mut best: Option<(Vec<(usize, usize)>, f64)> = None;
    let iterations = (params.ransac_iterations * 3).max(30);
    for _ in 0..iterations {
        let x = next(cands.len());
        let y = next(cands.len());
        let (cx, cy) = (&cands[x], &cands[y]);
        if cx.0 == cy.0 || cx.1 == cy.1 {
            continue;
        }
        let mut pa = cx.2 .0.clone();
        pa.extend_from_slice(&cy.2 .0);
        let mut pb = cx.2 .1.clone();
        pb.extend_from_slice(&cy.2 .1);
        if !skywatch_geometry::is_spread(&pa, 0.05) || !skywatch_geometry::is_spread(&pb, 0.05) {
            continue;
        }
        let Some(f) = skywatch_geometry::fundamental_8point(&pa, &pb) else {
            continue;
        };
        let (good, total) = score(&f);
        if best
            .as_ref()
            .is_none_or(|b| good.len() > b.0.len() || (good.len() == b.0.len() && total < b.1))
        {
            best = Some((good, total));
        }
    }
    let (good, _) = best?;
    if good.len() < 2 {
        return None;
    }
    // The time offset: least-squares fits of every explained pair at each
    // candidate shift; then one robust fit at the best shift.
    let points_at = |shift: i64| {
        let (mut pa, mut pb) = (Vec::new(), Vec::new());
        for &(i, j) in &good {
            let (a, b) = co_occurring_shifted(
                refs[i],
                others[j],
                shift,
                tol_ns,
                params.max_points_per_pair,
            );
            pa.extend(a);
            pb.extend(b);
        }
        (pa, pb)
    };
    let step = offset_step_ns(frame_ns);
    let mut best_shift: Option<(i64, f64)> = None;
    for half in -2 * max_offset_frames..=2 * max_offset_frames {
        let shift = centre_ns + half * step;
        let (pa, pb) = points_at(shift);
        if pa.len() < params.min_points_geometry {
            continue;
        }
        let Some(f) = skywatch_geometry::fundamental_8point(&pa, &pb) else {
            continue;
        };
        let err = median(
            pa.iter()
                .zip(&pb)
                .map(|(a, b)| sampson_error(&f, a, b))
                .collect(),
        );
        if best_shift.is_none_or(|b| err < b.1) {
            best_shift = Some((shift, err));
        }
    }
    let (shift, _) = best_shift?;
    // A best offset at an end of the search brackets no minimum: the error may
    // still fall beyond it, or (a target that hardly moves) not depend on the
    // offset at all.
    if max_offset_frames > 0 && (shift - centre_ns).abs() >= 2 * max_offset_frames * step {
        return None;
    }
    let (pa, pb) = points_at(shift);
    let fit = fit_fundamental(
        &pa,
        &pb,
        params.f_threshold_px,
        params.ransac_iterations * 2,
        seed,
    )
    .ok()?;
    let e = explain(refs, others, params, &fit.model, shift);
    Some((fit.model, shift, e))
}
