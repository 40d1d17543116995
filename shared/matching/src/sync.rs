//! The association run synchronously, one round at a time ([`SyncMatcher`]).
use std::collections::HashSet;

use crate::{associate, IdBook, MatcherParams, PairGeometry, Reid, TrackKey, TrackStore};

/// The association run synchronously, one round at a time, over a store of track
/// histories: what the evaluation replays use. (The matcher process runs the same
/// steps with the association on a worker thread.)
#[derive(Debug)]
pub struct SyncMatcher {
    /// The association's parameters.
    pub params: MatcherParams,
    /// The tracks' histories.
    pub store: TrackStore,
    /// The global ids.
    pub book: IdBook,
    /// What each camera pair's geometry has learned.
    pub geometry: PairGeometry,
    frame_ns: u64,
}

impl SyncMatcher {
    /// A matcher for cameras with frames `frame_ns` apart.
    pub fn new(params: MatcherParams, frame_ns: u64) -> Self {
        Self {
            store: TrackStore::new(params.history_len),
            book: IdBook::new(1).with_reid(Reid::from_params(&params)),
            geometry: PairGeometry::default(),
            params,
            frame_ns,
        }
    }

    /// A lone track first seen before this gets an id of its own at `now_ns`.
    pub fn lonely_deadline(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub((self.params.assign_delay_s * 1e9) as u64)
    }

    /// One round at capture time `now_ns`: ages tracks out, associates the
    /// trailing window, applies the matches and gives lone tracks their ids.
    /// Returns the time the association took, ns.
    pub fn round(&mut self, now_ns: u64) -> u64 {
        let gone = self
            .store
            .age_out(now_ns, (self.params.track_timeout_s * 1e9) as u64);
        self.book.forget(&gone);
        let window_ns = self.params.window_frames as u64 * self.frame_ns;
        let window = self.store.window(now_ns.saturating_sub(window_ns));
        let t0 = std::time::Instant::now();
        let matches = associate(&window, &self.params, &mut self.geometry, self.frame_ns);
        let took = t0.elapsed().as_nanos() as u64;
        let seen: HashSet<TrackKey> = window.iter().map(|h| h.key).collect();
        let deadline = self.lonely_deadline(now_ns);
        self.book.apply(
            &matches,
            &seen,
            &self.geometry.evaluated,
            &self.store.tracks,
            now_ns,
            deadline,
        );
        self.assign_lonely(now_ns);
        took
    }

    /// Gives the tracks still without an id after the lone-track delay their ids,
    /// as the matcher process does on every batch between rounds.
    pub fn assign_lonely(&mut self, now_ns: u64) {
        let deadline = self.lonely_deadline(now_ns);
        self.book
            .assign_lonely(&self.store.tracks, deadline, now_ns);
    }
}
