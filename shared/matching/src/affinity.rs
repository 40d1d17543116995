//! Co-occurring centres of two tracks and the affinities Ψ_app and Ψ_geo of
//! seed 000 built from them.
use nalgebra::Point2;
use skywatch_geometry::{fit_fundamental, fit_homography, sampson_error, transfer_error};

use crate::{MatcherParams, Mode, Obs, PairGeometry, PairKey, TrackHistory};

/// Corresponding centres in two images.
pub type Correspondences = (Vec<Point2<f64>>, Vec<Point2<f64>>);

/// Co-occurring centres of two tracks (nearest capture times within `tol_ns`),
/// evenly subsampled to at most `max` pairs.
pub fn co_occurring(
    a: &TrackHistory,
    b: &TrackHistory,
    tol_ns: u64,
    max: usize,
) -> Correspondences {
    co_occurring_shifted(a, b, 0, tol_ns, max)
}

/// Like [`co_occurring`], with `shift_ns` added to the times of `b`.
pub fn co_occurring_shifted(
    a: &TrackHistory,
    b: &TrackHistory,
    shift_ns: i64,
    tol_ns: u64,
    max: usize,
) -> Correspondences {
    let mut pa = Vec::new();
    let mut pb = Vec::new();
    let bo: Vec<&Obs> = b.obs.iter().collect();
    let tb = |o: &Obs| o.t_ns as i64 + shift_ns;
    let mut j = 0;
    for oa in &a.obs {
        let ta = oa.t_ns as i64;
        while j + 1 < bo.len() && tb(bo[j + 1]) <= ta {
            j += 1;
        }
        let mut best: Option<(&Obs, u64)> = None;
        for k in [j, j + 1] {
            if let Some(ob) = bo.get(k) {
                let d = tb(ob).abs_diff(ta);
                if d <= tol_ns && best.is_none_or(|x| x.1 > d) {
                    best = Some((ob, d));
                }
            }
        }
        let best = best.map(|b| b.0);
        if let Some(ob) = best {
            pa.push(Point2::new(oa.cx, oa.cy));
            pb.push(Point2::new(ob.cx, ob.cy));
        }
    }
    if pa.len() > max && max > 0 {
        let step = pa.len() as f64 / max as f64;
        let idx: Vec<usize> = (0..max).map(|i| (i as f64 * step) as usize).collect();
        pa = idx.iter().map(|&i| pa[i]).collect();
        pb = idx.iter().map(|&i| pb[i]).collect();
    }
    (pa, pb)
}

pub(crate) fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::INFINITY;
    }
    // The element a sort would put in the middle, without the sort.
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Geometric affinity of a pair in 0..=1, or None when the geometry is degenerate.
pub(crate) fn psi_geo(
    params: &MatcherParams,
    geometry: &PairGeometry,
    pair: PairKey,
    pa: &[Point2<f64>],
    pb: &[Point2<f64>],
    seed: u64,
) -> Option<f64> {
    let err = match params.mode {
        Mode::App => return None,
        Mode::H | Mode::AppH => {
            let fit = fit_homography(
                pa,
                pb,
                params.h_threshold_px,
                params.ransac_iterations,
                seed,
            )
            .ok()?;
            median(
                pa.iter()
                    .zip(pb)
                    .map(|(a, b)| transfer_error(&fit.model, a, b))
                    .collect(),
            )
        }
        Mode::F | Mode::AppF => {
            if let Some(f) = geometry.fundamental.get(&pair) {
                median(
                    pa.iter()
                        .zip(pb)
                        .map(|(a, b)| sampson_error(f, a, b))
                        .collect(),
                )
            } else {
                let fit = fit_fundamental(
                    pa,
                    pb,
                    params.f_threshold_px,
                    params.ransac_iterations,
                    seed,
                )
                .ok()?;
                median(
                    pa.iter()
                        .zip(pb)
                        .map(|(a, b)| sampson_error(&fit.model, a, b))
                        .collect(),
                )
            }
        }
    };
    Some((err / params.geo_scale_px).min(1.0))
}

pub(crate) fn psi_app(a: &TrackHistory, b: &TrackHistory) -> Option<f64> {
    let (ma, mb) = (a.appearance()?, b.appearance()?);
    let d: f64 = ma
        .iter()
        .zip(&mb)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    Some((d / 2.0).min(1.0))
}
