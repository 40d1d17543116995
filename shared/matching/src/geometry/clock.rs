//! The capture-time offset of a camera pair over a run ([`PairClock`]): one
//! offset most learnings agree on, or a drift followed.
use std::collections::{BTreeMap, VecDeque};

use crate::affinity::median;

/// Drift rates below this are not followed (100 ppm: 60 ms in ten minutes, two
/// frames at 30 fps, which the search step and the sync tolerance absorb).
const MIN_DRIFT: f64 = 1e-4;
/// Learnings kept per camera pair for the clock model.
const CLOCK_VOTES: usize = 512;
/// Votes another offset needs, relative to the one in use, to replace it.
const MODAL_SWITCH: f64 = 1.25;
/// Learnings an offset needs before [`MODAL_SWITCH`] holds it.
const MODAL_SETTLED: usize = 3;

/// Resolution of the time offsets searched and followed: half a frame, ns. One
/// grid for learning and for the clock, so an offset learned equals one the clock
/// gives.
pub(crate) fn offset_step_ns(frame_ns: u64) -> i64 {
    frame_ns as i64 / 2
}

/// The capture-time offset of a camera pair over a run.
///
/// Every learning of the pair's geometry votes for the offset that explained its
/// window best. Cameras on one clock keep one offset, and the offset used is the
/// one most votes agree on (weighted by the track pairs each explained). Cameras
/// whose clocks run at different rates, or phones whose variable frame rate was
/// remapped to a nominal one, see the offset drift: when a line through the votes
/// (least squares, votes further than 2.5 robust deviations from it dropped) has a
/// slope of at least 100 ppm and four standard errors, the offset follows that
/// line instead, also past the last learning.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PairClock {
    /// (window end ns, offset ns, track pairs explained), oldest first.
    votes: VecDeque<(u64, i64, usize)>,
    /// The offset most votes agreed on when last fitted (kept against close
    /// contenders).
    modal_ns: Option<i64>,
    /// The offset, ns, at `t0_ns`.
    pub offset_ns: i64,
    /// Capture time the offset is given at, ns.
    pub t0_ns: u64,
    /// Rate of the offset followed, ns per ns (0: one offset).
    pub drift: f64,
    /// Slope of the line through the votes and its standard error, ns per ns
    /// (0 before a line could be fitted), whether followed or not.
    pub fitted_drift: f64,
    /// Standard error of `fitted_drift`, ns per ns.
    pub drift_sigma: f64,
}

impl PairClock {
    /// Adds the offset a learning found and refits; `step_ns` is the resolution of
    /// the offset search (offsets are reported on its grid).
    pub fn vote(&mut self, t_ns: u64, offset_ns: i64, pairs: usize, step_ns: i64) {
        self.votes.push_back((t_ns, offset_ns, pairs));
        if self.votes.len() > CLOCK_VOTES {
            self.votes.pop_front();
        }
        self.fit(step_ns);
    }

    /// Whether the offset follows a drift.
    pub fn drifting(&self) -> bool {
        self.drift != 0.0
    }

    /// The offset at `t_ns`, ns, on the grid of `step_ns`.
    pub fn at(&self, t_ns: u64, step_ns: i64) -> i64 {
        let raw = self.offset_ns as f64 + self.drift * (t_ns as f64 - self.t0_ns as f64);
        let step = step_ns.max(1) as f64;
        ((raw / step).round() * step) as i64
    }

    fn fit(&mut self, step_ns: i64) {
        let mut tally: BTreeMap<i64, usize> = BTreeMap::new();
        for &(_, o, n) in &self.votes {
            *tally.entry(o).or_default() += n;
        }
        let best = tally
            .iter()
            .max_by_key(|(o, n)| (**n, std::cmp::Reverse(o.abs())))
            .map_or((0, 0), |(o, n)| (*o, *n));
        // The offset in use, once settled, stays until a neighbouring one has a
        // quarter more votes: two neighbours with about as many votes explain the
        // cameras about as well and must not take turns (each change replaces the
        // pair's geometry). An offset further away with more votes, or one that
        // outvotes an offset only one or two learnings found (the first seconds
        // of a run), is a correction and is taken at once.
        let learnings = |m: i64| self.votes.iter().filter(|v| v.1 == m).count();
        let modal = match self.modal_ns.and_then(|m| Some((m, *tally.get(&m)?))) {
            Some((m, n))
                if (best.0 - m).abs() <= step_ns.max(1)
                    && learnings(m) >= MODAL_SETTLED
                    && best.1 as f64 <= MODAL_SWITCH * n as f64 =>
            {
                m
            }
            _ => best.0,
        };
        self.modal_ns = Some(modal);
        let t_last = self.votes.back().map_or(0, |v| v.0);
        (self.offset_ns, self.t0_ns, self.drift) = (modal, t_last, 0.0);
        (self.fitted_drift, self.drift_sigma) = (0.0, 0.0);
        if let Some((offset, rate, sigma)) = self.line(step_ns, t_last) {
            (self.fitted_drift, self.drift_sigma) = (rate, sigma);
            if rate.abs() >= MIN_DRIFT && rate.abs() >= 4.0 * sigma {
                (self.offset_ns, self.drift) = (offset, rate);
            }
        }
    }

    /// Trimmed least-squares line through the votes: (offset at `t_ref` ns, rate,
    /// standard error of the rate); `None` with fewer than 12 votes kept or less
    /// than a minute between the first and the last.
    fn line(&self, step_ns: i64, t_ref: u64) -> Option<(i64, f64, f64)> {
        // Seconds from t_ref and offsets in ms keep the sums well conditioned.
        let pts: Vec<(f64, f64)> = self
            .votes
            .iter()
            .map(|&(t, o, _)| ((t as f64 - t_ref as f64) / 1e9, o as f64 / 1e6))
            .collect();
        let floor_ms = step_ns.max(1) as f64 / 1e6;
        let mut keep = vec![true; pts.len()];
        let mut fit = None;
        for _ in 0..5 {
            let kept: Vec<(f64, f64)> = pts
                .iter()
                .zip(&keep)
                .filter(|(_, k)| **k)
                .map(|(p, _)| *p)
                .collect();
            let n = kept.len() as f64;
            let (t_min, t_max) = kept
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
            if kept.len() < 12 || t_max - t_min < 60.0 {
                return None;
            }
            let mt = kept.iter().map(|p| p.0).sum::<f64>() / n;
            let mo = kept.iter().map(|p| p.1).sum::<f64>() / n;
            let stt: f64 = kept.iter().map(|p| (p.0 - mt).powi(2)).sum();
            let sto: f64 = kept.iter().map(|p| (p.0 - mt) * (p.1 - mo)).sum();
            let slope = sto / stt;
            let icpt = mo - slope * mt;
            let resid = |p: &(f64, f64)| p.1 - (icpt + slope * p.0);
            let sse: f64 = kept.iter().map(|p| resid(p).powi(2)).sum();
            let sigma = (sse / (n - 2.0)).sqrt() / stt.sqrt();
            fit = Some((icpt, slope, sigma));
            let mad = 1.4826 * median(kept.iter().map(|p| resid(p).abs()).collect());
            let gate = 2.5 * mad.max(floor_ms);
            let next: Vec<bool> = pts.iter().map(|p| resid(p).abs() <= gate).collect();
            if next == keep {
                break;
            }
            keep = next;
        }
        // ms per s is ns per ns · 1e-3.
        fit.map(|(icpt, slope, sigma)| ((icpt * 1e6) as i64, slope * 1e-3, sigma * 1e-3))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    /// Offsets voted every 4 s for 240 s: `offset_ms(t_s)` plus a deterministic
    /// jitter of up to ±`jitter_ms` (the spread of real learnings).
    fn voted_clock(offset_ms: impl Fn(f64) -> f64, jitter_ms: f64) -> PairClock {
        let step = 16_666_666;
        let mut clock = PairClock::default();
        for k in 0..60u64 {
            let t = 4.0 * k as f64;
            let jitter = jitter_ms * (((k * 7919) % 11) as f64 / 5.0 - 1.0);
            let raw = (offset_ms(t) + jitter) * 1e6;
            let on_grid = (raw / step as f64).round() as i64 * step;
            clock.vote((t * 1e9) as u64, on_grid, 2, step);
        }
        clock
    }

    #[test]
    fn noisy_offsets_of_cameras_on_one_clock_keep_the_offset_most_learnings_agree_on() {
        let clock = voted_clock(|_| 50.0, 60.0);
        assert!(!clock.drifting(), "rate {}", clock.fitted_drift);
        let modal = clock.at(0, 16_666_666);
        assert_eq!(modal, clock.at(900_000_000_000, 16_666_666));
        assert!((modal as f64 / 1e6 - 50.0).abs() < 17.0, "{modal}");
    }

    #[test]
    fn a_drifting_offset_is_followed_past_the_last_learning() {
        // 1.2 ms/s, as a phone whose variable frame rate was remapped to 30 fps.
        let clock = voted_clock(|t| -100.0 + 1.2 * t, 60.0);
        assert!(clock.drifting());
        assert!((clock.drift * 1e3 - 1.2).abs() < 0.2, "{}", clock.drift);
        // Two minutes after the last learning (236 s) the offset is still tracked.
        let later = clock.at(356_000_000_000, 16_666_666) as f64 / 1e6;
        assert!((later - (-100.0 + 1.2 * 356.0)).abs() < 40.0, "{later}");
        // A few wild learnings do not bend it.
        let mut wild = clock.clone();
        for k in 0..4u64 {
            wild.vote(240_000_000_000 + k, -200_000_000, 2, 16_666_666);
        }
        assert!((wild.drift - clock.drift).abs() < 0.2e-3);
    }

    #[test]
    fn two_neighbouring_offsets_with_about_as_many_votes_do_not_take_turns() {
        // Votes a second apart (too short a run for a drift to be fitted).
        let step = 16_666_666;
        let mut clock = PairClock::default();
        for k in 0..10u64 {
            clock.vote(k * 1_000_000_000, 0, 2, step);
        }
        // One vote more for the neighbouring offset is not enough to move.
        for k in 10..21u64 {
            clock.vote(k * 1_000_000_000, step, 2, step);
            assert_eq!(clock.at(k * 1_000_000_000, step), 0, "vote {k}");
        }
        // A quarter more is.
        for k in 21..24u64 {
            clock.vote(k * 1_000_000_000, step, 2, step);
        }
        assert!(!clock.drifting());
        assert_eq!(clock.at(24_000_000_000, step), step);
    }

    #[test]
    fn an_offset_outvoted_by_the_second_learning_of_a_run_is_corrected_at_once() {
        let step = 16_666_666;
        // The first learning, on few tracks, finds a neighbour of the true offset.
        let mut clock = PairClock::default();
        clock.vote(1_000_000_000, 3 * step, 4, step);
        clock.vote(2_000_000_000, 4 * step, 5, step);
        assert_eq!(clock.at(2_000_000_000, step), 4 * step);
        // Far from the offset in use, more votes win even once it is settled.
        let mut clock = PairClock::default();
        for k in 0..5u64 {
            clock.vote(k * 1_000_000_000, 0, 2, step);
        }
        for k in 5..11u64 {
            clock.vote(k * 1_000_000_000, 3 * step, 2, step);
        }
        assert_eq!(clock.at(11_000_000_000, step), 3 * step);
    }
}
