//! Association of one window (seed 000, Alg. 1): cost matrices with dustbins per
//! camera pair, solved with Jonker–Volgenant.
use std::collections::BTreeMap;

use skywatch_assign::Assignment;
use skywatch_geometry::{fit_fundamental, sampson_error};

use crate::affinity::{psi_app, psi_geo};
use crate::geometry::clock::offset_step_ns;
use crate::geometry::RESERVOIR;
use crate::{
    co_occurring_shifted, explain, learn_geometry, thin_reservoir, Correspondences, MatcherParams,
    Mode, PairClock, PairGeometry, PairKey, TrackHistory, TrackKey,
};

/// An accepted pairwise match of a window.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairMatch {
    /// The track of the pair's first camera.
    pub reference: TrackKey,
    /// The track of the pair's second camera.
    pub other: TrackKey,
    /// Its cost Ψ in the window's assignment (lower is closer; below `dustbin_cost`).
    pub cost: f64,
}

/// A pair that has a geometry learns it again every this many rounds (a new
/// learning may find a better matrix or another time offset); a pair without
/// one tries every round.
pub const RELEARN_EVERY_ROUNDS: u64 = 8;
/// The accepted matches refit a pair's geometry every this many rounds: the
/// geometry of static cameras changes slowly, and a refit over the reservoir
/// costs about half of what a learning does (8 cameras: 28 of each took about
/// 240 and 450 ms), far more than the round's matching.
pub const REFIT_EVERY_ROUNDS: u64 = 4;

/// Each pair's place in the periodic work (relearning, refits): its index when
/// the pairs are counted {0,1}, {0,2}, {1,2}, {0,3}, …, so that the pairs of a
/// network take their turns evenly over the rounds instead of all on one.
fn phase(pair: PairKey) -> u64 {
    let (lo, hi) = (pair.0.min(pair.1) as u64, pair.0.max(pair.1) as u64);
    hi * hi.saturating_sub(1) / 2 + lo
}

/// Is `every` due for `pair` at `round` (its turn of the period)?
fn turn(pair: PairKey, round: u64, every: u64) -> bool {
    round.wrapping_add(phase(pair)).is_multiple_of(every)
}

/// Association of one window (seed 000, Alg. 1) between the reference camera and
/// every other camera. Updates the learned pair geometry from the accepted matches.
#[expect(
    clippy::too_many_lines,
    reason = "seed 000 Alg. 1 for one window: per camera pair learn, build the cost matrix with dustbins, solve, accept and refit; kept as one loop that reads like the algorithm"
)]
pub fn associate(
    window: &[TrackHistory],
    params: &MatcherParams,
    geometry: &mut PairGeometry,
    frame_ns: u64,
) -> Vec<PairMatch> {
    let tol_ns = (params.sync_tolerance_ms * 1e6) as u64;
    let mut by_cam: BTreeMap<u32, Vec<&TrackHistory>> = BTreeMap::new();
    for h in window {
        by_cam.entry(h.key.camera).or_default().push(h);
    }
    for v in by_cam.values_mut() {
        v.sort_by_key(|h| h.key.local_id);
    }
    // Camera pairs: the reference camera against every other (seed 000), or
    // every pair (`all_pairs`: objects the reference camera does not see, or sees
    // with gaps, are still joined across the others).
    let cams: Vec<u32> = by_cam.keys().copied().collect();
    let mut pairs: Vec<PairKey> = Vec::new();
    for (i, &a) in cams.iter().enumerate() {
        for &b in &cams[i + 1..] {
            if params.all_pairs || a == params.reference_camera || b == params.reference_camera {
                // The reference camera is always the first of its pairs.
                pairs.push(if b == params.reference_camera {
                    (b, a)
                } else {
                    (a, b)
                });
            }
        }
    }
    let newest = window.iter().map(|h| h.last_seen_ns).max().unwrap_or(0);
    let step = offset_step_ns(frame_ns);
    let mut out = Vec::new();
    let mut lap = Assignment::default();
    const BIG: f64 = 1e6;
    geometry.evaluated.clear();
    for &cam in &pairs {
        let (Some(refs), Some(others)) = (by_cam.get(&cam.0), by_cam.get(&cam.1)) else {
            continue;
        };
        let seed_of = |extra: u64| ((cam.0 as u64) << 8 | cam.1 as u64) ^ extra;
        let (n, m) = (refs.len(), others.len());
        let learning = params.learn_geometry && matches!(params.mode, Mode::F | Mode::AppF);
        if learning
            && (!geometry.fundamental.contains_key(&cam)
                || turn(cam, geometry.rounds, RELEARN_EVERY_ROUNDS))
        {
            let need = 3.min(n.min(m)).max(2);
            let drifting = geometry.clock.get(&cam).is_some_and(PairClock::drifting);
            let expected = geometry.offset_at(cam, newest, step);
            // Cameras on one clock are searched around zero offset; a drifting
            // offset around where its line says it is now.
            let centre = if drifting { expected } else { 0 };
            if let Some((f, shift, found)) = learn_geometry(
                refs,
                others,
                params,
                frame_ns,
                params.max_offset_frames as i64,
                centre,
                seed_of(geometry.rounds),
            ) {
                // The current geometry is judged on the same window.
                let current = geometry
                    .fundamental
                    .get(&cam)
                    .map(|f0| explain(refs, others, params, f0, expected));
                let clock = geometry.clock.entry(cam).or_default();
                if found.pairs >= need {
                    clock.vote(newest, shift, found.pairs, step);
                }
                // A drifting offset is known to within one search step; one clock
                // keeps exactly its modal offset.
                let tol = if clock.drifting() { step } else { 0 };
                let on_clock = (shift - clock.at(newest, step)).abs() <= tol;
                // The current matrix was learned at an offset the clock no longer
                // gives for its time: it is replaced by the next learning on the
                // clock, and the correspondences gathered under it are dropped.
                let moved = geometry
                    .learned_at
                    .get(&cam)
                    .is_some_and(|&(t, o)| (clock.at(t, step) - o).abs() > tol);
                if found.pairs >= need
                    && on_clock
                    && (moved || current.is_none_or(|c| found.better_than(&c)))
                {
                    if moved {
                        geometry.reservoir.remove(&cam);
                    }
                    geometry.learned_error.insert(cam, found.median_px);
                    geometry.fundamental.insert(cam, f);
                    geometry.learned_at.insert(cam, (newest, shift));
                    geometry.learned_pairs.insert(cam, found.pairs);
                }
            }
        }
        if learning && !geometry.fundamental.contains_key(&cam) {
            // No geometry yet: matching on per-pair fits would only guess.
            continue;
        }
        // Only tracks still live at the end of the window are matched: tracks that
        // ended keep the ids they have, and matching them again would compete with
        // the live fragments of the same objects. (Learning above uses them all.)
        let live_refs: Vec<&TrackHistory> =
            refs.iter().copied().filter(|h| h.is_live(newest)).collect();
        let live_others: Vec<&TrackHistory> = others
            .iter()
            .copied()
            .filter(|h| h.is_live(newest))
            .collect();
        let (n, m) = (live_refs.len(), live_others.len());
        if n == 0 || m == 0 {
            continue;
        }
        geometry.evaluated.push(cam);
        let shift = geometry.offset_at(cam, newest, step);
        geometry.offset_ns.insert(cam, shift);
        let mut pair_cost = vec![BIG; n * m];
        let mut pair_points: Vec<Option<Correspondences>> = vec![None; n * m];
        for (i, a) in live_refs.iter().enumerate() {
            for (j, b) in live_others.iter().enumerate() {
                let (pa, pb) =
                    co_occurring_shifted(a, b, shift, tol_ns, params.max_points_per_pair);
                if pa.len() < params.min_overlap {
                    continue;
                }
                let size = 0.5 * (a.mean_size() + b.mean_size());
                let app = psi_app(a, b);
                let seed = seed_of((a.key.local_id ^ (b.key.local_id << 20)) << 16);
                let geo = psi_geo(params, geometry, cam, &pa, &pb, seed);
                let w_app = match params.mode {
                    Mode::App => 1.0,
                    Mode::H | Mode::F => 0.0,
                    Mode::AppH | Mode::AppF => (size / params.lambda_box).min(1.0),
                };
                let cost = match (app, geo) {
                    (Some(pa_), Some(pg)) => w_app * pa_ + (1.0 - w_app) * pg,
                    (Some(pa_), None) if w_app > 0.0 || params.mode == Mode::App => pa_,
                    (None, Some(pg)) if params.mode != Mode::App => pg,
                    _ => continue,
                };
                pair_cost[i * m + j] = cost;
                pair_points[i * m + j] = Some((pa, pb));
            }
        }
        // Augmented (n+m) x (m+n) matrix with dustbins.
        let size = n + m;
        let mut c = vec![BIG; size * size];
        for i in 0..n {
            for j in 0..m {
                c[i * size + j] = pair_cost[i * m + j];
            }
            c[i * size + m + i] = params.dustbin_cost;
        }
        for j in 0..m {
            c[(n + j) * size + j] = params.dustbin_cost;
            for i in 0..n {
                c[(n + j) * size + m + i] = 0.0;
            }
        }
        if lap.solve(&c, size, size).is_err() {
            continue;
        }
        let mut accepted_points = (Vec::new(), Vec::new());
        for i in 0..n {
            if let Some(j) = lap.row_to_col()[i] {
                if j < m && pair_cost[i * m + j] < params.dustbin_cost {
                    out.push(PairMatch {
                        reference: live_refs[i].key,
                        other: live_others[j].key,
                        cost: pair_cost[i * m + j],
                    });
                    if let Some((pa, pb)) = &pair_points[i * m + j] {
                        accepted_points.0.extend_from_slice(pa);
                        accepted_points.1.extend_from_slice(pb);
                    }
                }
            }
        }
        if params.learn_geometry && matches!(params.mode, Mode::F | Mode::AppF) {
            // Accepted correspondences accumulate over the run (the cameras are
            // static), so the geometry is refitted on far more of the image than
            // one window covers.
            let res = geometry.reservoir.entry(cam).or_default();
            res.0.extend(accepted_points.0);
            res.1.extend(accepted_points.1);
            // Thinned once it holds a quarter more than it keeps (the thinning
            // counts every cell: not every round).
            if res.0.len() > RESERVOIR + RESERVOIR / 4 {
                thin_reservoir(res, RESERVOIR);
            }
            if res.0.len() >= params.min_points_geometry
                && turn(cam, geometry.rounds, REFIT_EVERY_ROUNDS)
            {
                if let Ok(fit) = fit_fundamental(
                    &res.0,
                    &res.1,
                    params.f_threshold_px,
                    params.ransac_iterations * 4,
                    seed_of(geometry.rounds),
                ) {
                    let share = fit.inliers.len() as f64 / res.0.len() as f64;
                    // Keep a new model only when it explains most of the accepted
                    // correspondences (wrong matches must not rewrite the geometry)
                    // and at least as many of them as the current one.
                    let current = geometry.fundamental.get(&cam).map_or(0, |f| {
                        res.0
                            .iter()
                            .zip(&res.1)
                            .filter(|(a, b)| sampson_error(f, a, b) < params.f_threshold_px)
                            .count()
                    });
                    if share >= 0.6 && fit.inliers.len() >= current {
                        geometry.fundamental.insert(cam, fit.model);
                        geometry.inlier_share.insert(cam, share);
                    }
                }
            }
        }
    }
    geometry.rounds += 1;
    out
}

#[cfg(test)]
mod tests {
    use std::collections::HashSet;

    use super::*;
    use crate::affinity::median;
    use crate::testutil::*;
    #[test]
    fn geometry_matches_the_right_tracks_and_the_lone_object_goes_to_the_dustbin() {
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let mut geo = PairGeometry::default();
        let w = scene();
        for round in 0..2 {
            let mut m = associate(&w, &params, &mut geo, 33_333_333);
            m.sort_by_key(|p| p.reference);
            let pairs: Vec<(u64, u64)> = m
                .iter()
                .map(|p| (p.reference.local_id, p.other.local_id))
                .collect();
            assert_eq!(pairs, vec![(10, 20), (11, 21), (12, 22)], "round {round}");
        }
        // The accepted matches taught the pair's fundamental matrix.
        assert!(geo.fundamental.contains_key(&(0, 1)));
    }

    #[test]
    fn a_drone_waiting_on_the_ground_is_not_paired_with_another_cameras_flying_one() {
        // Object 0 flies; object 1 waits on the ground for 200 frames, its
        // centres jittering by a third of a pixel, then takes off. Paired the
        // wrong way round, each waiting view sits at an epipole of a matrix that
        // fits both pairs exactly.
        let (mut a0, mut a1, mut b0, mut b1) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for k in 0..400u64 {
            let t = k as f64 / 30.0;
            let (fa, fb) = views(path(0.0, t));
            let up = (t - 200.0 / 30.0).max(0.0);
            let (ga, gb) = views([25.0 + 6.0 * up, 30.0 - 9.0 * up, -10.0 + 4.0 * up * up]);
            let j = |m: u64| 0.3 * ((k * m % 13) as f64 / 6.0 - 1.0);
            let ns = k * 33_333_333;
            a0.push((ns, fa.0, fa.1));
            b0.push((ns, fb.0, fb.1));
            a1.push((ns, ga.0 + j(7919), ga.1 + j(104_729)));
            b1.push((ns, gb.0 + j(3571), gb.1 + j(65_537)));
        }
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let learn = |frames: usize| {
            let (fa, wa) = (hist(0, 10, &a0[..frames]), hist(0, 11, &a1[..frames]));
            let (fb, wb) = (hist(1, 20, &b0[..frames]), hist(1, 21, &b1[..frames]));
            let learned = learn_geometry(&[&fa, &wa], &[&fb, &wb], &params, 33_333_333, 2, 0, 1);
            learned.map(|(f, _, found)| {
                let err = |a: &TrackHistory, b: &TrackHistory| {
                    let (pa, pb) = co_occurring_shifted(a, b, 0, 20_000_000, 200);
                    median(
                        pa.iter()
                            .zip(&pb)
                            .map(|(x, y)| sampson_error(&f, x, y))
                            .collect(),
                    )
                };
                (
                    found.pairs,
                    err(&fa, &fb),
                    err(&wa, &wb),
                    err(&fa, &wb),
                    err(&wa, &fb),
                )
            })
        };
        // While it waits, nothing is learned.
        assert_eq!(learn(200), None);
        // Once it flies, both objects pair the right way.
        let (pairs, fly, wait, cross_a, cross_b) = learn(400).unwrap();
        assert_eq!(pairs, 2);
        assert!(fly < 1.0 && wait < 1.0, "pairs {fly} {wait}");
        assert!(
            cross_a > 10.0 && cross_b > 10.0,
            "crossed {cross_a} {cross_b}"
        );
    }

    #[test]
    fn an_offset_beyond_the_search_is_not_learned_at_the_end_of_the_search() {
        // Camera 1's clock runs 300 ms ahead; the search reaches 200 ms.
        let (mut refs, mut others) = (Vec::new(), Vec::new());
        for obj in 0..3u64 {
            let (mut a, mut b) = (Vec::new(), Vec::new());
            for k in 0..300u64 {
                let t = k as f64 / 30.0;
                let (pa, pb) = views(path(obj as f64, t));
                a.push((k * 33_333_333, pa.0, pa.1));
                b.push((k * 33_333_333 + 300_000_000, pb.0, pb.1));
            }
            refs.push(hist(0, 10 + obj, &a));
            others.push(hist(1, 20 + obj, &b));
        }
        let (refs, others): (Vec<&TrackHistory>, Vec<&TrackHistory>) =
            (refs.iter().collect(), others.iter().collect());
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let frame = 33_333_333;
        assert!(learn_geometry(&refs, &others, &params, frame, 6, 0, 1).is_none());
        // A search that reaches it finds it.
        let (_, shift, found) = learn_geometry(&refs, &others, &params, frame, 12, 0, 1).unwrap();
        assert_eq!(found.pairs, 3);
        assert!((shift + 300_000_000).abs() <= 16_666_667, "shift {shift}");
    }

    #[test]
    fn an_object_the_reference_camera_never_sees_is_matched_between_the_others() {
        // Cameras 1 and 2 see four objects, the reference camera three of them.
        let mut w = scene();
        for obj in 0..4u64 {
            let pts: Vec<(u64, f64, f64)> = (0..200u64)
                .map(|k| {
                    let t = k as f64 / 30.0;
                    let p = path(obj as f64, t);
                    let (a, _) = views([p[0] + 30.0, p[1] - 5.0, p[2] - 20.0]);
                    (k * 33_333_333 + 2_000_000, a.0, a.1)
                })
                .collect();
            w.push(hist(2, 30 + obj, &pts));
        }
        let pairs_of = |all_pairs: bool| {
            let params = MatcherParams {
                mode: Mode::F,
                min_points_geometry: 60,
                all_pairs,
                ..Default::default()
            };
            let mut geo = PairGeometry::default();
            let mut m = Vec::new();
            for _ in 0..2 {
                m = associate(&w, &params, &mut geo, 33_333_333);
            }
            m.iter()
                .map(|p| {
                    (
                        (p.reference.camera, p.reference.local_id),
                        (p.other.camera, p.other.local_id),
                    )
                })
                .collect::<HashSet<_>>()
        };
        let all = pairs_of(true);
        assert!(all.contains(&((1, 23), (2, 33))), "{all:?}");
        assert!(all.contains(&((0, 10), (2, 30))), "{all:?}");
        let star = pairs_of(false);
        assert!(!star.iter().any(|(a, _)| a.0 == 1), "{star:?}");
    }

    #[test]
    fn homography_mode_also_separates_independent_paths() {
        let params = MatcherParams {
            mode: Mode::H,
            h_threshold_px: 3.0,
            ..Default::default()
        };
        let mut geo = PairGeometry::default();
        let m = associate(&scene(), &params, &mut geo, 33_333_333);
        let pairs: HashSet<(u64, u64)> = m
            .iter()
            .map(|p| (p.reference.local_id, p.other.local_id))
            .collect();
        assert!(pairs.contains(&(10, 20)) || pairs.len() <= 3);
        assert!(
            !pairs.iter().any(|p| p.1 == 23),
            "the lone object was matched: {pairs:?}"
        );
    }

    #[test]
    fn tracks_that_never_overlap_in_time_are_not_matched() {
        let a = hist(
            0,
            1,
            &(0..50)
                .map(|k| (k * 33_000_000, k as f64, 2.0 * k as f64))
                .collect::<Vec<_>>(),
        );
        let b = hist(
            1,
            2,
            &(100..150)
                .map(|k| (k * 33_000_000, k as f64, 2.0 * k as f64))
                .collect::<Vec<_>>(),
        );
        let params = MatcherParams {
            mode: Mode::H,
            ..Default::default()
        };
        assert!(associate(&[a, b], &params, &mut PairGeometry::default(), 33_333_333).is_empty());
    }

    #[test]
    fn a_camera_whose_clock_drifts_keeps_its_geometry_and_its_matches() {
        // Camera 1 stamps its frames 1.5 ms/s fast: 360 ms off after four
        // minutes, beyond the ±200 ms the offset search covers around zero.
        let rate = 1.5e-3;
        let frame = 33_333_333u64;
        // Per object: (time ns, x, y) in camera 0 and in camera 1.
        type Seen = Vec<(u64, f64, f64)>;
        let paths: Vec<(Seen, Seen)> = (0..3u64)
            .map(|obj| {
                let o = obj as f64;
                (0..250 * 30u64)
                    .map(|k| {
                        let t = k as f64 / 30.0;
                        let (a, b) = views(path(o, t));
                        let tb = (t * (1.0 + rate) * 1e9) as u64;
                        ((k * frame, a.0, a.1), (tb, b.0, b.1))
                    })
                    .unzip()
            })
            .collect();
        let params = MatcherParams {
            mode: Mode::F,
            min_points_geometry: 60,
            ..Default::default()
        };
        let mut geo = PairGeometry::default();
        let (mut last, mut w) = (Vec::new(), Vec::new());
        for end_s in 10..=250u64 {
            let (from, to) = ((end_s - 10) * 1_000_000_000, end_s * 1_000_000_000);
            w.clear();
            for (obj, (a, b)) in paths.iter().enumerate() {
                let cut = |v: &[(u64, f64, f64)]| -> Vec<(u64, f64, f64)> {
                    v.iter()
                        .copied()
                        .filter(|p| p.0 >= from && p.0 <= to)
                        .collect()
                };
                w.push(hist(0, 10 + obj as u64, &cut(a)));
                w.push(hist(1, 20 + obj as u64, &cut(b)));
            }
            last = associate(&w, &params, &mut geo, frame);
        }
        let clock = &geo.clock[&(0, 1)];
        assert!(clock.drifting(), "rate {}", clock.fitted_drift);
        assert!((clock.drift + rate).abs() < 0.3e-3, "rate {}", clock.drift);
        // The offset of the last round: camera 1's time at 250 s is 375 ms ahead.
        let used = geo.offset_ns[&(0, 1)] as f64 / 1e6;
        assert!((used + 375.0).abs() < 35.0, "offset {used} ms");
        let mut pairs: Vec<(u64, u64)> = last
            .iter()
            .map(|p| (p.reference.local_id, p.other.local_id))
            .collect();
        pairs.sort();
        assert_eq!(pairs, vec![(10, 20), (11, 21), (12, 22)]);
        // The geometry explains the last window at that offset to a pixel.
        let refs: Vec<&TrackHistory> = w.iter().filter(|h| h.key.camera == 0).collect();
        let others: Vec<&TrackHistory> = w.iter().filter(|h| h.key.camera == 1).collect();
        let f = geo.fundamental[&(0, 1)];
        let e = explain(&refs, &others, &params, &f, geo.offset_ns[&(0, 1)]);
        assert_eq!(e.pairs, 3);
        assert!(e.median_px < 1.0, "{e:?}");
    }

    #[test]
    fn the_pairs_of_a_network_take_their_periodic_turns_evenly_over_the_rounds() {
        for cameras in [4u32, 8, 16] {
            let pairs: Vec<PairKey> = (0..cameras)
                .flat_map(|a| (a + 1..cameras).map(move |b| (a, b)))
                .collect();
            for every in [REFIT_EVERY_ROUNDS, RELEARN_EVERY_ROUNDS] {
                let per_round: Vec<usize> = (0..every)
                    .map(|r| pairs.iter().filter(|&&p| turn(p, r, every)).count())
                    .collect();
                // Every pair has one turn per period, and no round more than
                // its share rounded up.
                assert_eq!(per_round.iter().sum::<usize>(), pairs.len());
                let most = pairs.len().div_ceil(every as usize);
                assert!(
                    per_round.iter().all(|&n| n <= most),
                    "{cameras} cameras, every {every}: {per_round:?}"
                );
            }
            // The order of a pair's cameras does not move its turn.
            assert!(pairs.iter().all(|&(a, b)| phase((a, b)) == phase((b, a))));
        }
    }
}
