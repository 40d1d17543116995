//! Bounded histories of local tracks ([`TrackStore`]) and what the association
//! reads from them.
use std::collections::{HashMap, VecDeque};

use serde::Serialize;
use skywatch_contract::{TrackLifecycle, TrackState, APPEARANCE_DIM, NUM_CLASSES};

/// A track seen this recently counts as live when ids are handed on, ns.
pub(crate) const LIVE_NS: u64 = 500_000_000;

/// A local track: camera and local id.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct TrackKey {
    /// The camera.
    pub camera: u32,
    /// The track's id in that camera.
    pub local_id: u64,
}

/// One observation of a track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obs {
    /// Capture time, ns.
    pub t_ns: u64,
    /// Box centre, px.
    pub cx: f64,
    /// Box centre, px.
    pub cy: f64,
    /// Larger side of the box, px.
    pub size: f64,
}

/// History of one local track.
#[derive(Debug, Clone)]
pub struct TrackHistory {
    /// Which track.
    pub key: TrackKey,
    /// The newest observations, oldest first.
    pub obs: VecDeque<Obs>,
    /// Observations over the track's whole life (`obs` keeps the newest only).
    pub seen: u64,
    pub(crate) app_sum: [f64; APPEARANCE_DIM],
    pub(crate) app_n: u32,
    /// Capture time of the first observation, ns.
    pub first_seen_ns: u64,
    /// Capture time of the newest observation, ns.
    pub last_seen_ns: u64,
    /// Fused class probabilities, [`skywatch_contract::ObjectClass`] order.
    pub class_probs: [f32; NUM_CLASSES],
    /// Snapshots fused into them.
    pub class_votes: u32,
}

impl TrackHistory {
    /// A track with no observation yet.
    pub fn empty() -> Self {
        Self {
            key: TrackKey {
                camera: 0,
                local_id: 0,
            },
            obs: VecDeque::new(),
            seen: 0,
            app_sum: [0.0; APPEARANCE_DIM],
            app_n: 0,
            first_seen_ns: 0,
            last_seen_ns: 0,
            class_probs: [0.0; NUM_CLASSES],
            class_votes: 0,
        }
    }

    /// Mean appearance vector, if any was seen.
    pub fn appearance(&self) -> Option<[f64; APPEARANCE_DIM]> {
        (self.app_n > 0).then(|| {
            let mut m = self.app_sum;
            for v in m.iter_mut() {
                *v /= self.app_n as f64;
            }
            m
        })
    }
    /// Seen within the last 0.5 s before `now_ns`: still followed by its camera.
    pub fn is_live(&self, now_ns: u64) -> bool {
        now_ns.saturating_sub(self.last_seen_ns) < LIVE_NS
    }

    /// Mean time between the held observations, s (1/30 s until there are two):
    /// observation counts of cameras with different frame rates compare as time.
    pub fn frame_period_s(&self) -> f64 {
        match (self.obs.front(), self.obs.back()) {
            (Some(a), Some(b)) if self.obs.len() >= 2 && b.t_ns > a.t_ns => {
                (b.t_ns - a.t_ns) as f64 * 1e-9 / (self.obs.len() - 1) as f64
            }
            _ => 1.0 / 30.0,
        }
    }

    /// Mean box size over the kept observations, px (0 without any).
    pub fn mean_size(&self) -> f64 {
        if self.obs.is_empty() {
            return 0.0;
        }
        self.obs.iter().map(|o| o.size).sum::<f64>() / self.obs.len() as f64
    }
}

/// Histories of every live local track.
#[derive(Debug, Default)]
pub struct TrackStore {
    /// The histories by track.
    pub tracks: HashMap<TrackKey, TrackHistory>,
    history_len: usize,
}

impl TrackStore {
    /// A store keeping `history_len` observations per track.
    pub fn new(history_len: usize) -> Self {
        Self {
            tracks: HashMap::new(),
            history_len: history_len.max(8),
        }
    }

    /// Adds the confirmed, matched tracks of one batch.
    pub fn add_batch(&mut self, camera: u32, capture_ns: u64, tracks: &[TrackState]) {
        for t in tracks {
            if t.state != TrackLifecycle::Confirmed as u32 || t.missed != 0 || t.local_id == 0 {
                continue;
            }
            let key = TrackKey {
                camera,
                local_id: t.local_id,
            };
            let h = self.tracks.entry(key).or_insert_with(|| TrackHistory {
                key,
                obs: VecDeque::with_capacity(64),
                seen: 0,
                app_sum: [0.0; APPEARANCE_DIM],
                app_n: 0,
                first_seen_ns: capture_ns,
                last_seen_ns: capture_ns,
                class_probs: [0.0; NUM_CLASSES],
                class_votes: 0,
            });
            if h.obs.len() == self.history_len {
                h.obs.pop_front();
            }
            h.obs.push_back(Obs {
                t_ns: capture_ns,
                cx: (t.x + t.w / 2.0) as f64,
                cy: (t.y + t.h / 2.0) as f64,
                size: t.w.max(t.h) as f64,
            });
            h.seen += 1;
            h.last_seen_ns = h.last_seen_ns.max(capture_ns);
            if t.appearance.iter().any(|v| *v != 0.0) {
                for (s, v) in h.app_sum.iter_mut().zip(&t.appearance) {
                    *s += *v as f64;
                }
                h.app_n += 1;
            }
            if t.class_votes > 0 {
                h.class_probs = t.class_probs;
                h.class_votes = t.class_votes;
            }
        }
    }

    /// Forgets tracks not seen since `now_ns - timeout_ns`; returns their keys.
    pub fn age_out(&mut self, now_ns: u64, timeout_ns: u64) -> Vec<TrackKey> {
        let old: Vec<TrackKey> = self
            .tracks
            .values()
            .filter(|h| now_ns.saturating_sub(h.last_seen_ns) > timeout_ns)
            .map(|h| h.key)
            .collect();
        for k in &old {
            self.tracks.remove(k);
        }
        old
    }

    /// Copies of the tracks seen after `since_ns`, observations restricted to it.
    pub fn window(&self, since_ns: u64) -> Vec<TrackHistory> {
        self.tracks
            .values()
            .filter(|h| h.last_seen_ns >= since_ns)
            .map(|h| {
                let mut c = h.clone();
                while c.obs.front().is_some_and(|o| o.t_ns < since_ns) {
                    c.obs.pop_front();
                }
                c
            })
            .filter(|h| !h.obs.is_empty())
            .collect()
    }
}
