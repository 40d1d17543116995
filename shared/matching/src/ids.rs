//! Global ids carried across association rounds ([`IdBook`]): evidence per track
//! pair, objects joined by their strongest links, ids handed on one to one.
use std::collections::{BTreeMap, HashMap, HashSet};

use crate::store::LIVE_NS;
use crate::{MatcherParams, PairKey, PairMatch, TrackHistory, TrackKey};

/// A track's global id as a matcher saves it for its successor, with the
/// observations it had of the track.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct SavedId {
    /// The local track.
    pub key: TrackKey,
    /// Its global id.
    pub gid: u64,
    /// Observations the saving matcher had of it.
    pub seen: u32,
}

/// Share of the evidence of a track pair renewed by each round that sees both.
const EVIDENCE_RATE: f64 = 0.5;
/// Share of the evidence of a track pair lost in a round that saw both and put
/// them in the dustbins without matching either of them elsewhere: a pair
/// geometry that fails to explain them is weak evidence against a link, a
/// conflicting match is strong evidence ([`EVIDENCE_RATE`]).
const EVIDENCE_WEAR: f64 = 0.1;
/// Evidence a pair needs to be linked.
const EVIDENCE_LINK: f64 = 0.5;
/// Evidence a pair already joined under one id needs to stay linked (one round
/// that misses the pair does not split its object).
const EVIDENCE_KEEP: f64 = 0.2;
/// Evidence below this is forgotten.
const EVIDENCE_FORGET: f64 = 0.05;

/// Global ids of local tracks, carried forward across association rounds.
///
/// Each round's matches are evidence, not decisions: a pair of tracks of two
/// cameras gains evidence in every round that matches it. A round that evaluated
/// their camera pair and saw both without matching them takes half of it when it
/// matched either track to another track of the other camera (a conflict), and a
/// tenth when it left both in the dustbins (the pair geometry did not explain
/// them). A forgotten track hands its links on to the partners it joined (see
/// [`IdBook::forget`]). Pairs with evidence of at least 0.5 join their tracks
/// into objects, strongest first (live pairs before pairs with an ended track),
/// as long as an object never holds two live tracks of one camera. Ids are then
/// handed on: every object takes, one to one, the id its live members have carried
/// longest (weighted by their observations, counted as time so that cameras
/// with different frame rates weigh alike), so an id follows the object through
/// fragmented local tracks in any camera, an early wrong match is undone as soon as
/// the evidence turns, and two objects never share an id. A track whose id changes
/// is counted in `relabels` (the metrics count it as an id switch).
#[derive(Debug, Default)]
pub struct IdBook {
    gid_of: HashMap<TrackKey, u64>,
    evidence: HashMap<(TrackKey, TrackKey), f64>,
    /// Observations a previous matcher had of a track (taken over with its id),
    /// so its weight does not start from zero.
    prior: HashMap<TrackKey, f64>,
    next: u64,
    /// Local tracks whose global id changed (a lone track joining its object, or
    /// a wrong link undone).
    pub relabels: u64,
    reid: Reid,
    /// Newest observation of each id per camera: (capture ns, centre).
    last_at: HashMap<u64, BTreeMap<u32, (u64, f64, f64)>>,
    /// Capture time at which each id was handed out.
    born: HashMap<u64, u64>,
    /// Ids an object got back after it was out of every view.
    pub reidentified: u64,
}

/// Re-identification of objects that were out of every view (see
/// [`MatcherParams::reid_window_s`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Reid {
    /// Longest time out of every view after which an id is given back, ns (0: off).
    pub window_ns: u64,
    /// Distance from the last position allowed, px ...
    pub gate_px: f64,
    /// ... plus this much per second away, px.
    pub gate_px_per_s: f64,
}

impl Reid {
    /// The re-identification `p` asks for.
    pub fn from_params(p: &MatcherParams) -> Self {
        Self {
            window_ns: (p.reid_window_s.max(0.0) * 1e9) as u64,
            gate_px: p.reid_gate_px.max(0.0),
            gate_px_per_s: p.reid_gate_px_per_s.max(0.0),
        }
    }
}

impl IdBook {
    /// An empty book handing out ids from `first_id` on.
    pub fn new(first_id: u64) -> Self {
        Self {
            next: first_id.max(1),
            ..Default::default()
        }
    }

    /// Re-identifies objects that were out of every view (off by default).
    pub fn with_reid(mut self, reid: Reid) -> Self {
        self.reid = reid;
        self
    }

    /// The global id of a local track, if it has one.
    pub fn gid(&self, key: &TrackKey) -> Option<u64> {
        self.gid_of.get(key).copied()
    }

    fn fresh(&mut self, now_ns: u64) -> u64 {
        let g = self.next;
        self.next += 1;
        if self.reid.window_ns > 0 {
            self.born.insert(g, now_ns);
        }
        g
    }

    /// Notes where every id was last seen in each camera, and forgets ids out
    /// of sight longer than the re-identification window.
    fn note_positions(&mut self, tracks: &HashMap<TrackKey, TrackHistory>, now_ns: u64) {
        if self.reid.window_ns == 0 {
            return;
        }
        for (k, g) in &self.gid_of {
            let Some(o) = tracks.get(k).and_then(|h| h.obs.back()) else {
                continue;
            };
            let at = self.last_at.entry(*g).or_default();
            let e = at.entry(k.camera).or_insert((o.t_ns, o.cx, o.cy));
            if o.t_ns >= e.0 {
                *e = (o.t_ns, o.cx, o.cy);
            }
        }
        let window = self.reid.window_ns;
        self.last_at.retain(|_, at| {
            at.values()
                .any(|(t, _, _)| now_ns.saturating_sub(*t) <= window)
        });
        self.born.retain(|_, t| now_ns.saturating_sub(*t) <= window);
    }

    /// Ids no live track carries that were seen within the re-identification
    /// window, with the time each was last seen.
    fn lost_ids(&self, tracks: &HashMap<TrackKey, TrackHistory>, now_ns: u64) -> Vec<(u64, u64)> {
        if self.reid.window_ns == 0 {
            return Vec::new();
        }
        let held: HashSet<u64> = self
            .gid_of
            .iter()
            .filter(|(k, _)| tracks.get(k).is_some_and(|h| h.is_live(now_ns)))
            .map(|(_, g)| *g)
            .collect();
        let mut v: Vec<(u64, u64)> = self
            .last_at
            .iter()
            .filter(|(g, _)| !held.contains(g))
            .filter_map(|(g, at)| at.values().map(|(t, _, _)| *t).max().map(|t| (*g, t)))
            .filter(|(_, t)| now_ns.saturating_sub(*t) <= self.reid.window_ns)
            .collect();
        v.sort();
        v
    }

    /// How well the live `members` of an object continue the lost id `gid`
    /// (last seen at `lost_ns`): the smallest gated distance, over the cameras
    /// that saw both, between where the id was last seen and where a member was
    /// first seen (1 = at the gate); `None` when no camera passes the gate or a
    /// member was already seen while the id was.
    fn reid_cost(
        &self,
        gid: u64,
        lost_ns: u64,
        members: &[TrackKey],
        tracks: &HashMap<TrackKey, TrackHistory>,
    ) -> Option<f64> {
        let at = self.last_at.get(&gid)?;
        let mut best: Option<f64> = None;
        for k in members {
            let h = tracks.get(k)?;
            if h.first_seen_ns + LIVE_NS < lost_ns {
                return None;
            }
            // The first observation is known only while the history is whole.
            let (Some(first), true) = (h.obs.front(), h.seen == h.obs.len() as u64) else {
                continue;
            };
            let Some(&(t0, x0, y0)) = at.get(&k.camera) else {
                continue;
            };
            let dt = first.t_ns.saturating_sub(t0) as f64 * 1e-9;
            let gate = self.reid.gate_px + self.reid.gate_px_per_s * dt;
            let d = ((first.cx - x0).powi(2) + (first.cy - y0).powi(2)).sqrt();
            if gate > 0.0 && d <= gate {
                let c = d / gate;
                best = Some(best.map_or(c, |b: f64| b.min(c)));
            }
        }
        best
    }

    /// Evidence of the pair (reference track, other track), 0 when none.
    pub fn evidence(&self, reference: &TrackKey, other: &TrackKey) -> f64 {
        self.evidence
            .get(&(*reference, *other))
            .copied()
            .unwrap_or(0.0)
    }

    /// Applies the matches of a round over the tracks of `window` (the keys the
    /// round saw) and the camera pairs it `evaluated` (only those can count
    /// against a pair: a camera pair without geometry yet matches nothing);
    /// `tracks`: every track the matcher holds; `now_ns`: the newest capture time;
    /// a lone track first seen before `deadline_ns` gets an id of its own.
    #[expect(
        clippy::too_many_lines,
        reason = "evidence update, object joining and id hand-on are three passes over the same maps within one round; their order is the method (see IdBook)"
    )]
    pub fn apply(
        &mut self,
        matches: &[PairMatch],
        window: &HashSet<TrackKey>,
        evaluated: &[PairKey],
        tracks: &HashMap<TrackKey, TrackHistory>,
        now_ns: u64,
        deadline_ns: u64,
    ) {
        // Evidence.
        let live = |k: &TrackKey| tracks.get(k).is_some_and(|h| h.is_live(now_ns));
        let matched: HashSet<(TrackKey, TrackKey)> =
            matches.iter().map(|m| (m.reference, m.other)).collect();
        let seen_pair = |a: &TrackKey, b: &TrackKey| {
            evaluated
                .iter()
                .any(|&(x, y)| (x, y) == (a.camera, b.camera) || (y, x) == (a.camera, b.camera))
        };
        // Only pairs the round could have matched (both tracks live: ended
        // tracks are not in its cost matrices) count against a link.
        let partner_in = |k: &TrackKey, cam: u32| {
            matches.iter().any(|m| {
                (m.reference == *k && m.other.camera == cam)
                    || (m.other == *k && m.reference.camera == cam)
            })
        };
        for (pair, e) in self.evidence.iter_mut() {
            if window.contains(&pair.0)
                && window.contains(&pair.1)
                && live(&pair.0)
                && live(&pair.1)
                && seen_pair(&pair.0, &pair.1)
                && !matched.contains(pair)
            {
                if partner_in(&pair.0, pair.1.camera) || partner_in(&pair.1, pair.0.camera) {
                    *e *= 1.0 - EVIDENCE_RATE;
                } else {
                    *e *= 1.0 - EVIDENCE_WEAR;
                }
            }
        }
        for p in &matched {
            let e = self.evidence.entry(*p).or_insert(0.0);
            *e = *e * (1.0 - EVIDENCE_RATE) + EVIDENCE_RATE;
        }
        // Links of tracks that aged out go with `forget`; a track merely not seen
        // in this round keeps its links.
        self.evidence.retain(|_, e| *e >= EVIDENCE_FORGET);
        // Objects: track pairs with enough evidence, strongest first (pairs of
        // live tracks before pairs with a track that ended), joined as long as
        // the object never holds two live tracks of one camera.
        let mut edges: Vec<(bool, f64, TrackKey, TrackKey)> = self
            .evidence
            .iter()
            .filter(|(&(a, b), &e)| {
                e >= EVIDENCE_LINK
                    || (e >= EVIDENCE_KEEP
                        && self.gid_of.contains_key(&a)
                        && self.gid_of.get(&a) == self.gid_of.get(&b))
            })
            .map(|(&(a, b), &e)| (live(&a) && live(&b), e, a, b))
            .collect();
        edges.sort_by(|x, y| {
            y.0.cmp(&x.0)
                .then(y.1.total_cmp(&x.1))
                .then(x.2.cmp(&y.2))
                .then(x.3.cmp(&y.3))
        });
        let mut keys: Vec<TrackKey> = tracks.keys().copied().collect();
        keys.sort();
        let index: HashMap<TrackKey, usize> =
            keys.iter().enumerate().map(|(i, k)| (*k, i)).collect();
        let mut parent: Vec<usize> = (0..keys.len()).collect();
        let mut live_cams: Vec<HashSet<u32>> = keys
            .iter()
            .map(|k| live(k).then_some(k.camera).into_iter().collect())
            .collect();
        fn root(parent: &mut [usize], mut i: usize) -> usize {
            while parent[i] != i {
                parent[i] = parent[parent[i]];
                i = parent[i];
            }
            i
        }
        for (_, _, a, b) in edges {
            let (Some(&ia), Some(&ib)) = (index.get(&a), index.get(&b)) else {
                continue;
            };
            let (ra, rb) = (root(&mut parent, ia), root(&mut parent, ib));
            if ra == rb || !live_cams[ra].is_disjoint(&live_cams[rb]) {
                continue;
            }
            parent[rb] = ra;
            let moved = std::mem::take(&mut live_cams[rb]);
            live_cams[ra].extend(moved);
        }
        let mut by_root: BTreeMap<usize, Vec<TrackKey>> = BTreeMap::new();
        for (i, k) in keys.iter().enumerate() {
            let r = root(&mut parent, i);
            by_root.entry(r).or_default().push(*k);
        }
        let groups: Vec<Vec<TrackKey>> = by_root.into_values().collect();
        // Hand the ids on, one to one, by the weight of the members carrying them.
        let mut claims: Vec<(f64, usize, u64)> = Vec::new();
        for (gi, g) in groups.iter().enumerate() {
            let mut w: BTreeMap<u64, f64> = BTreeMap::new();
            for k in g {
                if let Some(id) = self.gid_of.get(k) {
                    let n = tracks.get(k).map_or(0.0, |h| {
                        let seen = (h.seen as f64).max(self.prior.get(k).copied().unwrap_or(0.0));
                        (seen + 1.0) * h.frame_period_s()
                    });
                    *w.entry(*id).or_default() += if live(k) { n } else { 1e-3 * n };
                }
            }
            claims.extend(w.into_iter().map(|(id, w)| (w, gi, id)));
        }
        claims.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
        let mut label: Vec<Option<u64>> = vec![None; groups.len()];
        let mut taken: HashSet<u64> = HashSet::new();
        for (_, gi, id) in claims {
            if label[gi].is_none() && !taken.contains(&id) {
                label[gi] = Some(id);
                taken.insert(id);
            }
        }
        // Objects with a live member that need an id, or carry one handed out
        // after another id was lost, may take a lost id back (closest first).
        let lost = self.lost_ids(tracks, now_ns);
        let mut live_members: Vec<Vec<TrackKey>> = groups
            .iter()
            .map(|g| g.iter().copied().filter(|k| live(k)).collect())
            .collect();
        let due = |g: &[TrackKey], book: &Self| {
            g.len() >= 2
                || g.iter().any(|k| {
                    book.gid_of.contains_key(k)
                        || tracks
                            .get(k)
                            .is_some_and(|h| h.first_seen_ns <= deadline_ns)
                })
        };
        if !lost.is_empty() {
            let mut offers: Vec<(f64, usize, u64)> = Vec::new();
            for (gi, g) in groups.iter().enumerate() {
                if live_members[gi].is_empty() {
                    continue;
                }
                let young = label[gi].and_then(|id| self.born.get(&id).copied());
                if label[gi].is_some() && young.is_none() || !due(g, self) {
                    continue;
                }
                for &(id, lost_ns) in &lost {
                    if young.is_some_and(|b| b < lost_ns) {
                        continue;
                    }
                    if let Some(c) = self.reid_cost(id, lost_ns, &live_members[gi], tracks) {
                        offers.push((c, gi, id));
                    }
                }
            }
            offers.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
            // A lost id may still label the ended tracks that carried it.
            let mut taken: HashSet<u64> = (0..groups.len())
                .filter(|&gi| !live_members[gi].is_empty())
                .filter_map(|gi| label[gi])
                .collect();
            let mut done: HashSet<usize> = HashSet::new();
            for (_, gi, id) in offers {
                if done.contains(&gi) || taken.contains(&id) {
                    continue;
                }
                if let Some(old) = label[gi] {
                    self.born.remove(&old);
                }
                label[gi] = Some(id);
                taken.insert(id);
                done.insert(gi);
                self.reidentified += 1;
            }
        }
        for (gi, g) in groups.iter().enumerate() {
            let id = match label[gi] {
                Some(id) => id,
                None => {
                    // An object with no live member keeps the ids it had.
                    if std::mem::take(&mut live_members[gi]).is_empty() || !due(g, self) {
                        continue;
                    }
                    self.fresh(now_ns)
                }
            };
            for k in g {
                if let Some(old) = self.gid_of.insert(*k, id) {
                    if old != id {
                        self.relabels += 1;
                    }
                }
            }
        }
        self.note_positions(tracks, now_ns);
    }

    /// Gives an id of its own to every track still without one after the delay
    /// (`first_seen` older than `deadline_ns`).
    /// (A lost id it continues, see [`Reid`], before a new one.)
    pub fn assign_lonely(
        &mut self,
        tracks: &HashMap<TrackKey, TrackHistory>,
        deadline_ns: u64,
        now_ns: u64,
    ) {
        let mut keys: Vec<TrackKey> = tracks
            .values()
            .filter(|h| h.first_seen_ns <= deadline_ns && !self.gid_of.contains_key(&h.key))
            .map(|h| h.key)
            .collect();
        if keys.is_empty() {
            return;
        }
        keys.sort();
        let mut lost = self.lost_ids(tracks, now_ns);
        for k in keys {
            let best = lost
                .iter()
                .enumerate()
                .filter_map(|(i, &(id, t))| Some((self.reid_cost(id, t, &[k], tracks)?, i)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            let g = match best {
                Some((_, i)) => {
                    self.reidentified += 1;
                    lost.remove(i).0
                }
                None => self.fresh(now_ns),
            };
            self.gid_of.insert(k, g);
        }
    }

    /// Forgets tracks that aged out (their ids stay retired unless a live member
    /// of their object carries them on).
    ///
    /// The links of a forgotten track pass to its partners: two tracks of one
    /// object that were joined only through it (typically both matched to the
    /// reference camera's track, which then ended) stay joined, with the weaker
    /// of their two links as evidence. Rounds that see both and do not match them
    /// wear that evidence down as any other, so the object is not broken up only
    /// because the track that joined it is gone.
    pub fn forget(&mut self, keys: &[TrackKey]) {
        let gone: HashSet<&TrackKey> = keys.iter().collect();
        let mut passed: Vec<(TrackKey, TrackKey, f64)> = Vec::new();
        for k in keys {
            let Some(gid) = self.gid_of.get(k) else {
                continue;
            };
            let mut partners: Vec<(TrackKey, f64)> = self
                .evidence
                .iter()
                .filter_map(|(&(a, b), &e)| {
                    let other = if a == *k {
                        b
                    } else if b == *k {
                        a
                    } else {
                        return None;
                    };
                    (e >= EVIDENCE_KEEP
                        && !gone.contains(&other)
                        && self.gid_of.get(&other) == Some(gid))
                    .then_some((other, e))
                })
                .collect();
            partners.sort_by_key(|x| x.0);
            for (i, &(p, ep)) in partners.iter().enumerate() {
                for &(q, eq) in &partners[i + 1..] {
                    if p.camera != q.camera {
                        passed.push((p, q, ep.min(eq)));
                    }
                }
            }
        }
        for k in keys {
            self.gid_of.remove(k);
            self.prior.remove(k);
        }
        self.evidence
            .retain(|(r, o), _| !gone.contains(r) && !gone.contains(o));
        for (p, q, e) in passed {
            // Either order may already hold the pair's evidence.
            let key = if self.evidence.contains_key(&(q, p)) {
                (q, p)
            } else {
                (p, q)
            };
            let x = self.evidence.entry(key).or_insert(0.0);
            *x = x.max(e);
        }
    }

    /// The ids of the tracks in `tracks` (what a restarted matcher needs to keep
    /// them), sorted.
    pub fn export(&self, tracks: &HashMap<TrackKey, TrackHistory>) -> Vec<SavedId> {
        let mut v: Vec<SavedId> = self
            .gid_of
            .iter()
            .filter_map(|(k, g)| {
                let h = tracks.get(k)?;
                let seen = (h.seen as f64).max(self.prior.get(k).copied().unwrap_or(0.0));
                Some(SavedId {
                    key: *k,
                    gid: *g,
                    seen: seen as u32,
                })
            })
            .collect();
        v.sort();
        v
    }

    /// The links of the tracks in `tracks`: (track, track, evidence), sorted.
    pub fn export_links(
        &self,
        tracks: &HashMap<TrackKey, TrackHistory>,
    ) -> Vec<(TrackKey, TrackKey, f64)> {
        let mut v: Vec<(TrackKey, TrackKey, f64)> = self
            .evidence
            .iter()
            .filter(|((a, b), _)| tracks.contains_key(a) && tracks.contains_key(b))
            .map(|((a, b), e)| (*a, *b, *e))
            .collect();
        v.sort_by_key(|x| (x.0, x.1));
        v
    }

    /// Takes over the ids and links a previous matcher had (see
    /// [`IdBook::export`], [`IdBook::export_links`]); new ids still come from this
    /// book's own range.
    pub fn restore(&mut self, ids: &[SavedId], links: &[(TrackKey, TrackKey, f64)]) {
        for s in ids {
            self.gid_of.insert(s.key, s.gid);
            self.prior.insert(s.key, s.seen as f64);
        }
        for (a, b, e) in links {
            if e.is_finite() {
                self.evidence.insert((*a, *b), e.clamp(0.0, 1.0));
            }
        }
    }

    /// Live members per global id.
    pub fn groups(&self, live: &HashSet<TrackKey>) -> BTreeMap<u64, Vec<TrackKey>> {
        let mut out: BTreeMap<u64, Vec<TrackKey>> = BTreeMap::new();
        for (k, g) in &self.gid_of {
            if live.contains(k) {
                out.entry(*g).or_default().push(*k);
            }
        }
        for v in out.values_mut() {
            v.sort();
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::*;
    fn key(c: u32, id: u64) -> TrackKey {
        TrackKey {
            camera: c,
            local_id: id,
        }
    }

    fn pm(r: TrackKey, o: TrackKey) -> PairMatch {
        PairMatch {
            reference: r,
            other: o,
            cost: 0.1,
        }
    }

    /// Tracks seen from `t0` to `t1` (s), one observation per 0.1 s.
    fn tracks_of(spec: &[(TrackKey, f64, f64)]) -> HashMap<TrackKey, TrackHistory> {
        let at: Vec<_> = spec
            .iter()
            .map(|&(k, t0, t1)| (k, t0, t1, 1.0, 1.0))
            .collect();
        tracks_at(&at)
    }

    fn round(
        book: &mut IdBook,
        matches: &[PairMatch],
        tracks: &HashMap<TrackKey, TrackHistory>,
        now_s: f64,
    ) {
        let now = ((10.0 + now_s) * 1e9) as u64;
        let seen: HashSet<TrackKey> = tracks
            .values()
            .filter(|h| h.is_live(now))
            .map(|h| h.key)
            .collect();
        let mut cams: Vec<u32> = tracks.keys().map(|k| k.camera).collect();
        cams.sort();
        cams.dedup();
        let evaluated: Vec<PairKey> = cams
            .iter()
            .flat_map(|&a| cams.iter().filter(move |&&b| b > a).map(move |&b| (a, b)))
            .collect();
        book.apply(
            matches,
            &seen,
            &evaluated,
            tracks,
            now,
            now.saturating_sub(1_000_000_000),
        );
    }

    /// Tracks seen from `t0` to `t1` (s) at a fixed centre, one observation per 0.1 s.
    fn tracks_at(spec: &[(TrackKey, f64, f64, f64, f64)]) -> HashMap<TrackKey, TrackHistory> {
        spec.iter()
            .map(|&(k, t0, t1, x, y)| {
                let pts: Vec<(u64, f64, f64)> = (0..=((t1 - t0) * 10.0).round() as u64)
                    .map(|i| (((10.0 + t0 + i as f64 / 10.0) * 1e9) as u64, x, y))
                    .collect();
                (k, hist(k.camera, k.local_id, &pts))
            })
            .collect()
    }

    fn reid_book() -> IdBook {
        IdBook::new(1).with_reid(Reid::from_params(&MatcherParams {
            reid_window_s: 10.0,
            ..Default::default()
        }))
    }

    /// An object seen by cameras 0 and 1 until 3 s, out of every view until 5 s;
    /// then one new track where camera 0 lost it and one far away.
    fn reappearing_scene() -> HashMap<TrackKey, TrackHistory> {
        tracks_at(&[
            (key(0, 1), 0.0, 3.0, 100.0, 100.0),
            (key(1, 5), 0.0, 3.0, 400.0, 300.0),
            (key(0, 2), 5.0, 9.0, 130.0, 100.0),
            (key(0, 3), 5.0, 9.0, 900.0, 700.0),
        ])
    }

    /// Rounds to 3 s, each matching tracks 1 of camera 0 and 5 of camera 1.
    fn see_object_until_3_s(book: &mut IdBook, t: &HashMap<TrackKey, TrackHistory>) {
        for k in 0..6 {
            round(book, &[pm(key(0, 1), key(1, 5))], t, 0.5 + k as f64 * 0.5);
        }
    }

    fn play_reappearing_scene(book: &mut IdBook, t: &HashMap<TrackKey, TrackHistory>) {
        see_object_until_3_s(book, t);
        rounds_after_the_loss(book, t);
    }

    /// Rounds without matches every 0.5 s from 3.5 s to 7 s.
    fn rounds_after_the_loss(book: &mut IdBook, t: &HashMap<TrackKey, TrackHistory>) {
        for k in 0..8 {
            round(book, &[], t, 3.5 + k as f64 * 0.5);
        }
    }

    #[test]
    fn an_object_out_of_every_view_gets_its_id_back_where_it_reappears() {
        let t = reappearing_scene();
        let mut book = reid_book();
        play_reappearing_scene(&mut book, &t);
        let g = book.gid(&key(0, 1)).unwrap();
        assert_eq!(book.gid(&key(1, 5)), Some(g));
        assert_eq!(
            book.gid(&key(0, 2)),
            Some(g),
            "the object back near where it was lost"
        );
        let far = book.gid(&key(0, 3)).unwrap();
        assert_ne!(
            far, g,
            "a track far from where the object was lost is another object"
        );
        assert_eq!(book.reidentified, 1);
    }

    #[test]
    fn without_re_identification_a_reappearing_object_gets_a_new_id() {
        let t = reappearing_scene();
        let mut book = IdBook::new(1);
        play_reappearing_scene(&mut book, &t);
        let g = book.gid(&key(0, 1)).unwrap();
        assert!(book.gid(&key(0, 2)).is_some_and(|n| n != g));
        assert_eq!(book.reidentified, 0);
    }

    #[test]
    fn a_track_seen_while_the_lost_object_was_still_in_view_does_not_take_its_id() {
        // Camera 0's second track starts at 1 s near the object and outlives it.
        let t = tracks_at(&[
            (key(0, 1), 0.0, 3.0, 100.0, 100.0),
            (key(1, 5), 0.0, 3.0, 400.0, 300.0),
            (key(0, 2), 1.0, 9.0, 110.0, 100.0),
        ]);
        let mut book = reid_book();
        see_object_until_3_s(&mut book, &t);
        let own = book.gid(&key(0, 2)).unwrap();
        rounds_after_the_loss(&mut book, &t);
        assert_ne!(own, book.gid(&key(0, 1)).unwrap());
        assert_eq!(book.gid(&key(0, 2)), Some(own), "it keeps its own id");
        assert_eq!(book.reidentified, 0);
    }

    #[test]
    fn a_lone_track_given_its_id_between_rounds_also_continues_a_lost_object() {
        let t = reappearing_scene();
        let mut book = reid_book();
        see_object_until_3_s(&mut book, &t);
        let g = book.gid(&key(0, 1)).unwrap();
        // No round after the object was lost: the per-batch assignment alone.
        let now = (16.5 * 1e9) as u64;
        book.assign_lonely(&t, now - 1_000_000_000, now);
        assert_eq!(book.gid(&key(0, 2)), Some(g));
        assert!(book.gid(&key(0, 3)).is_some_and(|n| n != g));
    }

    #[test]
    fn one_round_that_misses_a_linked_pair_does_not_split_its_object() {
        let t = tracks_of(&[(key(0, 1), 0.0, 40.0), (key(1, 5), 0.0, 40.0)]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 1.0);
        round(&mut book, &[], &t, 1.5);
        assert_eq!(book.gid(&key(0, 1)), book.gid(&key(1, 5)));
        assert_eq!(book.relabels, 0);
        // Rounds that keep leaving the pair unmatched do split it, slowly.
        let mut now = 2.0;
        while book.gid(&key(0, 1)) == book.gid(&key(1, 5)) && now < 30.0 {
            round(&mut book, &[], &t, now);
            now += 0.5;
        }
        assert!(now > 5.0 && now < 30.0, "split after {now} s");
    }

    #[test]
    fn rounds_that_match_a_linked_track_elsewhere_split_its_pair_at_once() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 9.0),
            (key(1, 5), 0.0, 9.0),
            (key(1, 6), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 1.0);
        assert_eq!(book.gid(&key(0, 1)), book.gid(&key(1, 5)));
        // Two rounds that give the reference track to the other track of camera 1.
        round(&mut book, &[pm(key(0, 1), key(1, 6))], &t, 1.5);
        round(&mut book, &[pm(key(0, 1), key(1, 6))], &t, 2.0);
        round(&mut book, &[pm(key(0, 1), key(1, 6))], &t, 2.5);
        assert_eq!(book.gid(&key(0, 1)), book.gid(&key(1, 6)));
        assert_ne!(book.gid(&key(0, 1)), book.gid(&key(1, 5)));
    }

    #[test]
    fn tracks_joined_through_a_forgotten_reference_track_stay_one_object() {
        // Cameras 1 and 2 are matched only to the reference track, never to each
        // other; the reference track ends at 3 s and is forgotten.
        let t = tracks_of(&[
            (key(0, 1), 0.0, 3.0),
            (key(1, 5), 0.0, 9.0),
            (key(2, 7), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        for k in 0..5 {
            let now = 0.5 + k as f64 * 0.5;
            round(
                &mut book,
                &[pm(key(0, 1), key(1, 5)), pm(key(0, 1), key(2, 7))],
                &t,
                now,
            );
        }
        let g = book.gid(&key(1, 5));
        assert!(g.is_some() && g == book.gid(&key(2, 7)));
        book.forget(&[key(0, 1)]);
        let mut t2 = t.clone();
        t2.remove(&key(0, 1));
        for k in 0..6 {
            round(&mut book, &[], &t2, 5.0 + k as f64 * 0.5);
        }
        assert_eq!(book.gid(&key(1, 5)), g);
        assert_eq!(book.gid(&key(2, 7)), g);
        assert_eq!(book.relabels, 0);
    }

    #[test]
    fn matched_tracks_share_an_id_and_a_lone_track_joins_its_object_later() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(2, 9), 0.0, 5.0),
        ]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        let g = book.gid(&key(0, 1)).unwrap();
        assert_eq!(book.gid(&key(1, 5)), Some(g));
        assert_eq!(book.gid(&key(2, 9)), None, "a young lone track waits");
        // Camera 2's track waited too long and got an id of its own...
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 1.5);
        let own = book.gid(&key(2, 9)).unwrap();
        assert_ne!(own, g);
        // ...and joins the object once matched.
        round(
            &mut book,
            &[pm(key(0, 1), key(1, 5)), pm(key(0, 1), key(2, 9))],
            &t,
            2.0,
        );
        assert_eq!(book.gid(&key(2, 9)), Some(g));
        assert_eq!(book.gid(&key(1, 5)), Some(g));
        assert_eq!(book.relabels, 1);
    }

    #[test]
    fn a_wrong_early_link_is_undone_when_the_evidence_turns() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 9.0),
            (key(0, 2), 0.0, 9.0),
            (key(1, 5), 0.0, 9.0),
            (key(1, 6), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        // The first window pairs them the wrong way round...
        round(
            &mut book,
            &[pm(key(0, 1), key(1, 6)), pm(key(0, 2), key(1, 5))],
            &t,
            0.5,
        );
        assert_eq!(book.gid(&key(1, 6)), book.gid(&key(0, 1)));
        // ...every later one the right way.
        let right = [pm(key(0, 1), key(1, 5)), pm(key(0, 2), key(1, 6))];
        for k in 0..4 {
            round(&mut book, &right, &t, 1.0 + k as f64 * 0.5);
        }
        assert_eq!(book.gid(&key(1, 5)), book.gid(&key(0, 1)));
        assert_eq!(book.gid(&key(1, 6)), book.gid(&key(0, 2)));
        assert_ne!(book.gid(&key(0, 1)), book.gid(&key(0, 2)));
    }

    #[test]
    fn an_id_follows_its_object_across_a_broken_reference_track() {
        // Reference track 1 ends at 3 s, track 2 of the same object starts at 3.5 s;
        // camera 1 follows the object throughout.
        let t = tracks_of(&[
            (key(0, 1), 0.0, 3.0),
            (key(0, 2), 3.5, 9.0),
            (key(1, 5), 0.0, 9.0),
        ]);
        let mut book = IdBook::new(1);
        see_object_until_3_s(&mut book, &t);
        let g = book.gid(&key(1, 5)).unwrap();
        for k in 0..6 {
            round(
                &mut book,
                &[pm(key(0, 2), key(1, 5))],
                &t,
                4.0 + k as f64 * 0.5,
            );
        }
        assert_eq!(
            book.gid(&key(0, 2)),
            Some(g),
            "the new fragment takes the id"
        );
        assert_eq!(
            book.gid(&key(1, 5)),
            Some(g),
            "the continuing track keeps it"
        );
    }

    #[test]
    fn tracks_matched_only_between_non_reference_cameras_share_an_id() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(2, 9), 0.0, 5.0),
        ]);
        let mut book = IdBook::new(1);
        round(&mut book, &[pm(key(1, 5), key(2, 9))], &t, 0.5);
        assert!(book.gid(&key(1, 5)).is_some());
        assert_eq!(book.gid(&key(1, 5)), book.gid(&key(2, 9)));
        assert_eq!(
            book.gid(&key(0, 1)),
            None,
            "the unmatched young track waits"
        );
    }

    #[test]
    fn a_restored_book_keeps_the_ids_it_is_given_and_hands_out_new_ones_elsewhere() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(2, 9), 0.0, 5.0),
        ]);
        let mut old = IdBook::new(1);
        round(&mut old, &[pm(key(0, 1), key(1, 5))], &t, 0.5);
        let saved = old.export(&t);
        assert_eq!(saved.len(), 2);
        let mut book = IdBook::new(1_000_001);
        book.restore(&saved, &old.export_links(&t));
        // Its first rounds match nothing yet (no geometry): the links it took over
        // hold the objects together meanwhile.
        let none = |book: &mut IdBook, now: u64| {
            let seen: HashSet<TrackKey> = t.keys().copied().collect();
            book.apply(&[], &seen, &[], &t, now, now - 1_000_000_000);
        };
        none(&mut book, 11_500_000_000);
        none(&mut book, 12_000_000_000);
        assert_eq!(book.gid(&key(1, 5)), old.gid(&key(0, 1)));
        round(&mut book, &[pm(key(0, 1), key(1, 5))], &t, 2.0);
        assert_eq!(book.gid(&key(0, 1)), old.gid(&key(0, 1)));
        assert_eq!(book.gid(&key(1, 5)), old.gid(&key(0, 1)));
        assert!(book.gid(&key(2, 9)).unwrap() > 1_000_000);
    }

    #[test]
    fn two_live_tracks_of_one_camera_never_share_an_id() {
        let t = tracks_of(&[
            (key(0, 1), 0.0, 5.0),
            (key(1, 5), 0.0, 5.0),
            (key(1, 6), 0.0, 5.0),
        ]);
        let mut book = IdBook::new(1);
        for k in 0..4 {
            round(
                &mut book,
                &[pm(key(0, 1), key(1, 5)), pm(key(0, 1), key(1, 6))],
                &t,
                0.5 + k as f64 * 0.5,
            );
        }
        let live: HashSet<TrackKey> = t.keys().copied().collect();
        for (g, members) in book.groups(&live) {
            let cams: HashSet<u32> = members.iter().map(|k| k.camera).collect();
            assert_eq!(
                cams.len(),
                members.len(),
                "id {g} shared within a camera: {members:?}"
            );
        }
        assert!(book.gid(&key(1, 5)).is_some() && book.gid(&key(1, 6)).is_some());
    }
}
