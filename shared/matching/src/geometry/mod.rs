//! Geometry learned per camera pair: fundamental matrices, time offsets and the
//! correspondences they are refitted from.
pub mod clock;
pub mod learn;

use std::collections::HashMap;

use nalgebra::{Matrix3, Point2};

use crate::Correspondences;
pub use clock::PairClock;

/// Accepted correspondences kept per camera pair for refitting.
pub(crate) const RESERVOIR: usize = 3000;

/// A camera pair: (first camera, second camera); with a reference camera it is
/// always first.
pub type PairKey = (u32, u32);

/// Geometry learned per camera pair (first → second).
#[derive(Debug, Default, Clone)]
pub struct PairGeometry {
    /// `f_other_ref` per camera pair (first camera, second camera).
    pub fundamental: HashMap<PairKey, Matrix3<f64>>,
    /// Inlier share of the last fit per other camera.
    pub inlier_share: HashMap<PairKey, f64>,
    /// Capture-time offset of each other camera against the reference that the
    /// last round used, ns (added to the other camera's times before pairing
    /// detections).
    pub offset_ns: HashMap<PairKey, i64>,
    /// Track pairs the learned geometry explained when it was learned, and the
    /// median Sampson error of their correspondences.
    pub learned_pairs: HashMap<PairKey, usize>,
    /// Median Sampson error of those correspondences when learned, px.
    pub learned_error: HashMap<PairKey, f64>,
    /// The time offset of each pair as the learnings found it over the run
    /// ([`PairClock`]): one offset most learnings agree on, or a drifting one.
    pub clock: HashMap<PairKey, PairClock>,
    /// When the current fundamental matrix of each pair was accepted (window end,
    /// ns) and at which offset; a clock model that no longer agrees with it
    /// replaces the matrix at the next learning.
    pub learned_at: HashMap<PairKey, (u64, i64)>,
    /// Association rounds run.
    pub rounds: u64,
    /// Camera pairs the last round built a cost matrix for (pairs without
    /// geometry yet, or without live tracks on both sides, are not in it).
    pub evaluated: Vec<PairKey>,
    /// Correspondences of accepted matches per other camera (at the learned time
    /// offset), the newest last.
    pub reservoir: HashMap<PairKey, Correspondences>,
}

impl PairGeometry {
    /// The time offset a round at `t_ns` uses for `pair` (added to the second
    /// camera's times), ns: the offset its fundamental matrix was learned at, or,
    /// when the pair's clock drifts, where the drift has taken it by `t_ns`.
    pub fn offset_at(&self, pair: PairKey, t_ns: u64, step_ns: i64) -> i64 {
        match (self.clock.get(&pair), self.learned_at.get(&pair)) {
            (Some(c), _) if c.drifting() => c.at(t_ns, step_ns),
            (_, Some(&(_, offset))) => offset,
            _ => 0,
        }
    }
}

/// Side of the image cells over which [`thin_reservoir`] spreads what it keeps,
/// px of the first image.
const RESERVOIR_CELL_PX: f64 = 96.0;

/// Cuts a pair's accepted correspondences (oldest first) down to `cap` while
/// keeping the image covered: every cell of the first image keeps its newest
/// correspondences up to one quota, the largest that fits `cap`. Dropping the
/// oldest instead would leave only the part of the image the targets crossed
/// last, and a refit on it explains that part and nothing else.
pub fn thin_reservoir(res: &mut Correspondences, cap: usize) {
    if res.0.len() <= cap {
        return;
    }
    let cell = |p: &Point2<f64>| {
        (
            (p.x / RESERVOIR_CELL_PX).floor() as i64,
            (p.y / RESERVOIR_CELL_PX).floor() as i64,
        )
    };
    let mut count: HashMap<(i64, i64), usize> = HashMap::new();
    for p in &res.0 {
        *count.entry(cell(p)).or_default() += 1;
    }
    // The largest quota q with Σ min(count, q) ≤ cap.
    let mut counts: Vec<usize> = count.values().copied().collect();
    counts.sort_unstable();
    let (mut quota, mut below) = (0usize, 0usize);
    for (i, &c) in counts.iter().enumerate() {
        let rest = counts.len() - i;
        // Cells from i on all hold at least c: a quota q in [prev, c] uses
        // below + rest·q.
        let q = ((cap - below) / rest).min(c);
        quota = q;
        if q < c {
            break;
        }
        below += c;
    }
    let mut kept: HashMap<(i64, i64), usize> = HashMap::new();
    let mut keep = vec![false; res.0.len()];
    for i in (0..res.0.len()).rev() {
        let k = kept.entry(cell(&res.0[i])).or_default();
        if *k < quota {
            *k += 1;
            keep[i] = true;
        }
    }
    let mut i = 0;
    res.0.retain(|_| (keep[i], i += 1).0);
    let mut i = 0;
    res.1.retain(|_| (keep[i], i += 1).0);
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn a_full_reservoir_keeps_the_part_of_the_image_crossed_long_ago() {
        // 3000 correspondences on the left of the image, then 3000 on the right.
        let mut res: Correspondences = (Vec::new(), Vec::new());
        for i in 0..6000 {
            let x = if i < 3000 { 100.0 } else { 1500.0 } + (i % 300) as f64;
            let p = Point2::new(x, 200.0 + (i % 500) as f64);
            res.0.push(p);
            res.1.push(Point2::new(p.x + i as f64 * 1e-3, p.y));
        }
        thin_reservoir(&mut res, 3000);
        assert!(res.0.len() <= 3000 && res.0.len() > 2500, "{}", res.0.len());
        assert_eq!(res.0.len(), res.1.len());
        let left = res.0.iter().filter(|p| p.x < 800.0).count();
        assert!(
            left > 1000 && res.0.len() - left > 1000,
            "left {left} of {}",
            res.0.len()
        );
        // Within a part of the image the newest are kept, in their order.
        let ages: Vec<f64> = res.1.iter().zip(&res.0).map(|(b, a)| b.x - a.x).collect();
        assert!(ages.windows(2).all(|w| w[0] < w[1]));
        let old: Vec<f64> = ages.iter().copied().filter(|&a| a < 3.0).collect();
        assert!(old.iter().sum::<f64>() / old.len() as f64 > 1.5);
    }
}
