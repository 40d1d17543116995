//! Multi-object tracker of seed 001 with the online form of seed 000's tracklet
//! linking.
//!
//! Per frame: predict every track (constant-velocity Kalman), build the cost matrix
//! of Euclidean distances between predicted centres and detections, solve it with
//! Jonker–Volgenant, accept pairs closer than the gate `D_V` (and, with
//! `size_gate`, of a similar size), update matched tracks,
//! start tentative tracks from unmatched detections, age unmatched tracks. A track
//! is confirmed after `confirm_hits` hits, coasts as lost while unmatched, and is
//! removed after `F_S` idle frames. A tentative track is dropped as soon as it
//! misses more than `tentative_max_missed` frames in a row (clutter rarely
//! persists).
//!
//! Linking: a removed confirmed track stays dormant for `link_window_frames`. When a
//! new track is confirmed and its start lies where a dormant (or long-lost) track
//! would be by now, moving with a similar velocity, the new track takes the old id:
//! short tracks are chained into long ones as they happen.

use serde::{Deserialize, Serialize};

use crate::kalman::Kalman;
use skywatch_assign::Assignment;

/// Tracker parameters (seed-001 defaults where the paper gives one).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerParams {
    /// Kalman process noise `Q` (times identity).
    pub process_noise: f64,
    /// Kalman measurement noise `R` (times identity).
    pub measurement_noise: f64,
    /// Largest distance between prediction and detection for a valid match (`D_V`), px.
    pub gate_px: f64,
    /// Frames a track may go without a detection before removal (`F_S`).
    pub max_idle_frames: u32,
    /// Hits that confirm a track (hits of clutter measurements do not count).
    pub confirm_hits: u32,
    /// Distance a tentative track must have moved since its first detection before
    /// it is confirmed, px (0: no such condition). With camera-motion compensation
    /// positions are relative to the background, so clutter that only moves with
    /// the panning image (masts, lamps, tree tops) never qualifies.
    pub confirm_min_travel_px: f64,
    /// Consecutive misses after which a tentative track is dropped.
    pub tentative_max_missed: u32,
    /// Frames a removed confirmed track can still be linked to a new one.
    pub link_window_frames: u32,
    /// Largest distance between a dormant track's extrapolation and a new track's
    /// start for linking, px (grows by half a pixel per frame of gap).
    pub link_gate_px: f64,
    /// Largest velocity difference for linking, px per frame.
    pub link_max_velocity_change: f64,
    /// Added to `link_gate_px` per px of the new track's larger side: the centre
    /// of a large object (a helicopter's difference blob) jumps by a share of its
    /// size, a point target's does not.
    pub link_gate_per_size: f64,
    /// Added to `link_max_velocity_change` per px of the new track's larger side,
    /// px per frame.
    pub link_velocity_per_size: f64,
    /// Smoothing of box width/height (0 = newest only, 1 = frozen).
    pub size_smoothing: f32,
    /// Largest change of size between a track and a detection it may take, as a
    /// ratio of their larger sides each plus [`SIZE_GATE_FLOOR_PX`] (0: no such
    /// gate; a value between 0 and 1 acts as its inverse). Keeps a track on a
    /// still target from following a far larger blob (tree-line flicker, a
    /// passing cloud edge) that comes within `gate_px`.
    pub size_gate: f64,
    /// Tracks kept at most (the oldest tentative ones are dropped first).
    pub max_tracks: usize,
}

impl Default for TrackerParams {
    /// The values of every camera (docs/configuration.md): the seed-001 tracker
    /// ([`TrackerParams::plain`]) made to hold on clutter, still targets and
    /// large objects.
    fn default() -> Self {
        Self {
            confirm_hits: 10,        // clutter lives a few frames, targets for seconds
            tentative_max_missed: 3, // a target held still leaves the difference now and then
            gate_px: 30.0,
            size_gate: 2.0,          // nor a far larger blob next to a still target
            link_gate_per_size: 1.0, // a large helicopter's blob centre jumps by
            link_velocity_per_size: 0.1, // a share of its size
            max_idle_frames: 40,
            ..Self::plain()
        }
    }
}

impl TrackerParams {
    /// The seed-001 tracker (`Q` 10, `R` 0.001, `D_V` 75, `F_S` 20, 3 hits).
    pub fn plain() -> Self {
        Self {
            process_noise: 10.0,
            measurement_noise: 0.001,
            gate_px: 75.0,
            max_idle_frames: 20,
            confirm_hits: 3,
            confirm_min_travel_px: 0.0,
            tentative_max_missed: 1,
            link_window_frames: 60,
            link_gate_px: 40.0,
            link_max_velocity_change: 4.0,
            link_gate_per_size: 0.0,
            link_velocity_per_size: 0.0,
            size_smoothing: 0.3,
            size_gate: 0.0,
            max_tracks: 64,
        }
    }

    /// [`TrackerParams::size_gate`] as a ratio of at least 1 (its inverse for
    /// a value between 0 and 1); 0 when off.
    fn size_ratio(&self) -> f64 {
        match self.size_gate {
            g if g > 0.0 && g < 1.0 => 1.0 / g,
            g => g,
        }
    }

    /// The first value out of range: its key within `[tracker]` and why
    /// (`max_tracks` is capped by the message contract, checked by its user).
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        for (key, v) in [
            ("process_noise", self.process_noise),
            ("measurement_noise", self.measurement_noise),
            ("gate_px", self.gate_px),
            ("link_gate_px", self.link_gate_px),
            ("link_max_velocity_change", self.link_max_velocity_change),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, "must be a number > 0");
            }
        }
        if self.confirm_hits == 0 {
            return bad("confirm_hits", "must be >= 1");
        }
        if !(self.confirm_min_travel_px.is_finite() && self.confirm_min_travel_px >= 0.0) {
            return bad("confirm_min_travel_px", "must be a number >= 0");
        }
        if self.max_tracks == 0 {
            return bad("max_tracks", "must be 1..=64");
        }
        if !(0.0..=1.0).contains(&self.size_smoothing) {
            return bad("size_smoothing", "must be 0..=1");
        }
        for (key, v) in [
            ("link_gate_per_size", self.link_gate_per_size),
            ("link_velocity_per_size", self.link_velocity_per_size),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(key, "must be a number >= 0");
            }
        }
        if !(self.size_gate.is_finite() && (self.size_gate == 0.0 || self.size_gate >= 1.0)) {
            return bad("size_gate", "must be 0 (off) or a ratio >= 1");
        }
        Ok(())
    }
}

/// A box: left, top, width, height, px.
type Bbox = (f32, f32, f32, f32);

/// Is the point inside the box (edges included)?
fn inside((x, y): (f32, f32), b: Bbox) -> bool {
    x >= b.0 && x <= b.0 + b.2 && y >= b.1 && y <= b.1 + b.3
}

/// Centre of a box.
fn centre_of(b: Bbox) -> (f32, f32) {
    (b.0 + b.2 * 0.5, b.1 + b.3 * 0.5)
}

/// Is the centre of each box inside the other (two boxes of one object, of
/// comparable extent: a far larger box never contains its centre in a small
/// one's)?
fn one_object(a: Bbox, b: Bbox) -> bool {
    inside(centre_of(a), b) && inside(centre_of(b), a)
}

/// Do boxes (left, top, width, height) overlap by over half their union?
fn boxes_overlap_by_half(a: Bbox, b: Bbox) -> bool {
    let ix = (a.0 + a.2).min(b.0 + b.2) - a.0.max(b.0);
    let iy = (a.1 + a.3).min(b.1 + b.3) - a.1.max(b.1);
    let inter = ix.max(0.0) * iy.max(0.0);
    2.0 * inter > a.2 * a.3 + b.2 * b.3 - inter
}

/// Added to both larger sides that [`TrackerParams::size_gate`] compares, px: a
/// target a pixel or two across may double its extent from frame to frame.
pub const SIZE_GATE_FLOOR_PX: f64 = 8.0;

/// The side of a box that [`TrackerParams::size_gate`] compares: its larger
/// side plus [`SIZE_GATE_FLOOR_PX`].
fn gate_side(w: f32, h: f32) -> f64 {
    w.max(h) as f64 + SIZE_GATE_FLOOR_PX
}

/// One detection as the tracker sees it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Box left, px.
    pub x: f32,
    /// Box top, px.
    pub y: f32,
    /// Box width, px.
    pub w: f32,
    /// Box height, px.
    pub h: f32,
    /// Quality in 0..=1.
    pub score: f32,
    /// Seen against a textured background (ground, trees, buildings): it may
    /// update a track but does not count towards confirming one.
    pub clutter: bool,
    /// A learned check called it a target (a sky-search candidate the snapshot
    /// classifier accepted): the track it updates or starts is confirmed at once.
    pub verified: bool,
    /// The head of a contrail (see [`crate::streak`]), not a whole object: the
    /// track it updates is followed by its head where nothing else is found.
    pub head: bool,
}

impl Measurement {
    /// Centre of the box, px.
    pub fn centre(&self) -> (f64, f64) {
        (
            (self.x + self.w * 0.5) as f64,
            (self.y + self.h * 0.5) as f64,
        )
    }

    /// Box (left, top, width, height).
    pub fn bbox(&self) -> (f32, f32, f32, f32) {
        (self.x, self.y, self.w, self.h)
    }

    /// Do the two describe one object: boxes overlapping by over half their
    /// union?
    pub fn same_object(&self, other: &Measurement) -> bool {
        boxes_overlap_by_half(self.bbox(), other.bbox())
    }
}

/// Lifecycle of a track.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Not confirmed yet.
    Tentative,
    /// Confirmed and matched this frame.
    Confirmed,
    /// Confirmed, not matched this frame.
    Lost,
}

/// A track after the latest step.
#[derive(Debug, Clone, PartialEq)]
pub struct Track {
    /// Public id; 0 while tentative (ids are spent on confirmed tracks only).
    pub id: u64,
    /// Where it is in its life.
    pub phase: Phase,
    /// Its filter (centre and velocity).
    pub kf: Kalman,
    /// Smoothed box width, px.
    pub w: f32,
    /// Smoothed box height, px.
    pub h: f32,
    /// Frames since it started.
    pub age: u32,
    /// Frames with a matched measurement.
    pub hits: u32,
    /// Hits by measurements that are not clutter (what confirms a track).
    pub clean_hits: u32,
    /// Consecutive frames without a matched measurement.
    pub missed: u32,
    /// Score of the last matched measurement.
    pub score: f32,
    /// Index of the measurement matched this frame, if any.
    pub matched: Option<usize>,
    /// Frame of the first detection.
    pub first_frame: u64,
    /// Position at the first detection.
    first_pos: (f64, f64),
    /// Frame of the newest matched measurement.
    pub last_frame: u64,
    /// Was this track ever confirmed?
    ever_confirmed: bool,
    /// Has a learned check looked at it while tentative?
    pub(crate) checked: bool,
    /// Did that check call it clutter? Clean hits then confirm it no more.
    pub(crate) rejected: bool,
    /// Has a learned check looked at it before it had the clean hits for
    /// `checked` (on its hits against texture)? Such a look rejects nothing.
    pub(crate) checked_early: bool,
    /// A measurement of it was the head of a contrail (it stays one).
    pub head: bool,
    /// Frames of the current run in which its box and another confirmed
    /// track's have been on one object with one of them matched (see
    /// [`Tracker::merge_duplicates`]).
    shared: u32,
}

impl Track {
    /// Box (left, top, width, height) at the filtered centre.
    pub fn bbox(&self) -> (f32, f32, f32, f32) {
        let (cx, cy) = self.kf.position();
        (
            cx as f32 - self.w * 0.5,
            cy as f32 - self.h * 0.5,
            self.w,
            self.h,
        )
    }
}

#[derive(Debug, Clone, Copy)]
struct Dormant {
    id: u64,
    last_frame: u64,
    pos: (f64, f64),
    vel: (f64, f64),
}

/// Events of one step that a caller may log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackEvent {
    /// A track got its id.
    Confirmed {
        /// The id.
        id: u64,
    },
    /// A new track continued a removed one under its id.
    Linked {
        /// The id taken over.
        id: u64,
        /// Frames between the two.
        gap_frames: u64,
    },
    /// A track ended.
    Removed {
        /// Its id.
        id: u64,
    },
}

/// The tracker; reuse it across frames.
#[derive(Debug)]
pub struct Tracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    dormant: Vec<Dormant>,
    next_id: u64,
    frame: u64,
    lap: Assignment,
    cost: Vec<f64>,
    det_used: Vec<bool>,
    /// Measurements found by the rescue search this frame (indexed after the
    /// detections).
    rescued: Vec<Measurement>,
    events: Vec<TrackEvent>,
}

impl Tracker {
    /// `first_id`: the first public id this tracker hands out (a restarted tracker
    /// continues in a fresh range so ids never collide within a run).
    pub fn new(params: TrackerParams, first_id: u64) -> Self {
        Self {
            params,
            tracks: Vec::with_capacity(params.max_tracks * 2),
            dormant: Vec::with_capacity(64),
            next_id: first_id.max(1),
            frame: 0,
            lap: Assignment::default(),
            cost: Vec::with_capacity(4096),
            det_used: Vec::with_capacity(256),
            rescued: Vec::with_capacity(16),
            events: Vec::with_capacity(16),
        }
    }

    /// What it was built with.
    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// Tracks after the latest step.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Events of the latest step.
    pub fn events(&self) -> &[TrackEvent] {
        &self.events
    }

    /// Moves every track (and dormant track) by the camera's global motion
    /// `(dx, dy)` of the coming frame, so predictions stay on the objects.
    pub fn shift_all(&mut self, dx: f64, dy: f64) {
        for t in self.tracks.iter_mut() {
            t.kf.x[0] += dx;
            t.kf.x[1] += dy;
            t.first_pos.0 += dx;
            t.first_pos.1 += dy;
        }
        for d in self.dormant.iter_mut() {
            d.pos.0 += dx;
            d.pos.1 += dy;
        }
    }

    /// Moves every track by a camera motion that is not a translation (zoom,
    /// roll): `to(x, y)` is where the point `(x, y)` of the last frame is in
    /// the new one; boxes keep their sizes. Velocities turn and scale with the
    /// motion's linear part, `linear = (a, b)` of `x' = a·x − b·y`, `y' = b·x + a·y`.
    pub fn warp_all(&mut self, to: impl Fn(f64, f64) -> (f64, f64), (a, b): (f64, f64)) {
        for t in self.tracks.iter_mut() {
            let (x, y) = to(t.kf.x[0], t.kf.x[1]);
            let (vx, vy) = (t.kf.x[2], t.kf.x[3]);
            t.kf.x[0] = x;
            t.kf.x[1] = y;
            t.kf.x[2] = a * vx - b * vy;
            t.kf.x[3] = b * vx + a * vy;
            t.first_pos = to(t.first_pos.0, t.first_pos.1);
        }
        for d in self.dormant.iter_mut() {
            d.pos = to(d.pos.0, d.pos.1);
        }
    }

    /// Forgets every track (a gap in the frame stream); ids keep increasing.
    pub fn reset(&mut self) {
        for t in &self.tracks {
            if t.id != 0 {
                self.events.push(TrackEvent::Removed { id: t.id });
            }
        }
        self.tracks.clear();
        self.dormant.clear();
    }

    /// Processes the detections of the next frame (`frame` increases by one per
    /// call; a larger jump coasts the tracks over the missing frames).
    pub fn step(&mut self, frame: u64, dets: &[Measurement]) {
        self.step_with_rescue(frame, dets, |_| None);
    }

    /// Like [`Tracker::step`]; a confirmed track that no detection matched is
    /// offered to `rescue`, which may return a measurement found another way (a
    /// local search of the current frame around the prediction). Keeps still or
    /// slow targets, which leave no frame difference, on their track.
    pub fn step_with_rescue<F: FnMut(&Track) -> Option<Measurement>>(
        &mut self,
        frame: u64,
        dets: &[Measurement],
        mut rescue: F,
    ) {
        self.events.clear();
        self.rescued.clear();
        let skipped = frame.saturating_sub(self.frame + 1).min(5);
        self.frame = frame;
        for t in self.tracks.iter_mut() {
            for _ in 0..=skipped {
                t.kf.predict();
            }
            t.age += 1;
            t.matched = None;
        }
        self.associate(dets);
        let n = dets.len();
        for t in self.tracks.iter_mut() {
            if t.matched.is_none() && t.ever_confirmed {
                let Some(m) = rescue(t) else { continue };
                // An object another track took this frame (by its detection or
                // its own rescue) is not this track's: two tracks fed one
                // measurement would stay one box for good. It coasts instead.
                let taken = dets
                    .iter()
                    .zip(&self.det_used)
                    .filter(|(_, used)| **used)
                    .map(|(d, _)| d)
                    .chain(&self.rescued)
                    .any(|d| d.same_object(&m));
                if !taken {
                    t.matched = Some(n + self.rescued.len());
                    self.rescued.push(m);
                }
            }
        }
        self.update_lifecycle(dets);
    }

    fn associate(&mut self, dets: &[Measurement]) {
        let n = self.tracks.len();
        let m = dets.len();
        self.det_used.clear();
        self.det_used.resize(m, false);
        if n == 0 || m == 0 {
            return;
        }
        let gate = self.params.gate_px;
        let size_gate = self.params.size_ratio();
        // Pairs beyond the gate get a cost no valid pair can reach, so they are
        // only chosen when nothing else is possible and then rejected.
        let forbidden = gate * 4.0 + 1e3;
        self.cost.clear();
        for t in &self.tracks {
            let (px, py) = t.kf.position();
            let ts = gate_side(t.w, t.h);
            for d in dets {
                let (dx, dy) = d.centre();
                let dist = ((px - dx).powi(2) + (py - dy).powi(2)).sqrt();
                let ratio = gate_side(d.w, d.h) / ts;
                let sized = size_gate <= 0.0 || (ratio <= size_gate && ratio * size_gate >= 1.0);
                self.cost.push(if dist < gate && sized {
                    dist
                } else {
                    forbidden
                });
            }
        }
        if self.lap.solve(&self.cost, n, m).is_err() {
            return;
        }
        for (ti, dj) in self.lap.row_to_col().iter().enumerate() {
            if let Some(dj) = *dj {
                if self.cost[ti * m + dj] < forbidden {
                    self.tracks[ti].matched = Some(dj);
                    self.det_used[dj] = true;
                }
            }
        }
    }

    #[expect(
        clippy::too_many_lines,
        reason = "one pass over the tracks promotes, demotes and removes tracks, then starts new ones and caps the count, in the order seed 001 gives; the steps share the frame state"
    )]
    fn update_lifecycle(&mut self, dets: &[Measurement]) {
        let p = self.params;
        let alpha = p.size_smoothing.clamp(0.0, 1.0);
        let frame = self.frame;
        let rescued = &self.rescued;
        for t in self.tracks.iter_mut() {
            if let Some(j) = t.matched {
                let d = if j < dets.len() {
                    dets[j]
                } else {
                    rescued[j - dets.len()]
                };
                let (cx, cy) = d.centre();
                t.kf.update(cx, cy);
                t.w = alpha * t.w + (1.0 - alpha) * d.w;
                t.h = alpha * t.h + (1.0 - alpha) * d.h;
                t.hits += 1;
                t.clean_hits += u32::from(!d.clutter);
                t.missed = 0;
                t.score = d.score;
                t.head |= d.head;
                t.last_frame = frame;
            } else {
                t.missed += 1;
            }
        }
        self.merge_duplicates();
        // Promote, demote, remove.
        let mut i = 0;
        while i < self.tracks.len() {
            let t = &self.tracks[i];
            let remove = if t.ever_confirmed {
                t.missed > p.max_idle_frames
            } else {
                t.missed > p.tentative_max_missed
            };
            if remove {
                let t = self.tracks.swap_remove(i);
                if t.ever_confirmed {
                    self.events.push(TrackEvent::Removed { id: t.id });
                    let (vx, vy) = t.kf.velocity();
                    let (x, y) = t.kf.position();
                    // Position at its last hit, so extrapolation starts from data.
                    let back = (frame - t.last_frame) as f64;
                    self.dormant.push(Dormant {
                        id: t.id,
                        last_frame: t.last_frame,
                        pos: (x - vx * back, y - vy * back),
                        vel: (vx, vy),
                    });
                }
                continue;
            }
            i += 1;
        }
        self.dormant
            .retain(|d| frame.saturating_sub(d.last_frame) <= p.link_window_frames as u64);
        let travelled = |t: &Track| {
            let (x, y) = t.kf.position();
            let d2 = (x - t.first_pos.0).powi(2) + (y - t.first_pos.1).powi(2);
            d2 >= p.confirm_min_travel_px.powi(2)
        };
        for i in 0..self.tracks.len() {
            let t = &self.tracks[i];
            if t.matched.is_some() {
                let earned = t.clean_hits >= p.confirm_hits && !t.rejected && travelled(t);
                // Rescued measurements (indices past `dets`) are never verified.
                let verified = t
                    .matched
                    .and_then(|j| dets.get(j))
                    .is_some_and(|d| d.verified);
                if !t.ever_confirmed && (earned || verified) {
                    self.confirm(i);
                }
                let t = &mut self.tracks[i];
                if t.ever_confirmed {
                    t.phase = Phase::Confirmed;
                }
            } else if self.tracks[i].ever_confirmed {
                self.tracks[i].phase = Phase::Lost;
            }
        }
        // New tentative tracks; none on a part of an object a confirmed track
        // holds this frame (a large object's difference falls apart in pieces):
        // a detection whose centre is inside its box, of a size its size gate
        // would let it take (a far smaller one is an object of its own).
        let g = p.size_ratio();
        for (j, d) in dets.iter().enumerate() {
            let (cx, cy) = d.centre();
            let part_of_held = || {
                g > 0.0
                    && self.tracks.iter().any(|t| {
                        t.phase == Phase::Confirmed
                            && inside((cx as f32, cy as f32), t.bbox())
                            && gate_side(d.w, d.h) * g >= gate_side(t.w, t.h)
                    })
            };
            if self.det_used[j] || part_of_held() {
                continue;
            }
            self.tracks.push(Track {
                id: 0,
                phase: Phase::Tentative,
                kf: Kalman::new(
                    cx,
                    cy,
                    p.process_noise,
                    p.measurement_noise,
                    p.measurement_noise.max(1.0),
                    100.0,
                ),
                w: d.w,
                h: d.h,
                age: 1,
                hits: 1,
                clean_hits: u32::from(!d.clutter),
                missed: 0,
                score: d.score,
                matched: Some(j),
                first_frame: frame,
                first_pos: (cx, cy),
                last_frame: frame,
                ever_confirmed: false,
                checked: false,
                rejected: false,
                checked_early: false,
                head: d.head,
                shared: 0,
            });
            if d.verified {
                self.confirm(self.tracks.len() - 1);
            }
        }
        if self.tracks.len() > p.max_tracks {
            // Keep confirmed tracks first, then the tentative ones with most hits.
            self.tracks.sort_by_key(|t| {
                (
                    std::cmp::Reverse(t.ever_confirmed),
                    std::cmp::Reverse(t.hits),
                )
            });
            self.tracks.truncate(p.max_tracks);
        }
    }

    /// Two confirmed tracks on one object (the parts of a large object's
    /// difference taking turns at the detection, or two tracks that met on a
    /// blob) become one: once the centre of each box has been inside the
    /// other for `confirm_hits` frames with one of them matched (frames where
    /// neither is matched do not break the run; the evidence a track needs to
    /// exist), the later-confirmed one ends and the earlier one keeps its id,
    /// taking the later one's state when only that one holds this frame's
    /// measurement. Crossing targets share a spot for a frame or two only.
    fn merge_duplicates(&mut self) {
        for i in 0..self.tracks.len() {
            let a = &self.tracks[i];
            // 0: no other confirmed track on its object; 1: one, but neither
            // was matched this frame (the count holds); 2: one, and matched.
            let mut shares = 0;
            if a.ever_confirmed {
                for (j, b) in self.tracks.iter().enumerate() {
                    if j != i && b.ever_confirmed && one_object(a.bbox(), b.bbox()) {
                        shares =
                            shares.max(1 + u8::from(a.matched.is_some() || b.matched.is_some()));
                    }
                }
            }
            let t = &mut self.tracks[i];
            t.shared = match shares {
                0 => 0,
                1 => t.shared,
                _ => t.shared + 1,
            };
        }
        let need = self.params.confirm_hits;
        let mut i = 0;
        while i < self.tracks.len() {
            let partner = (0..self.tracks.len()).find(|&j| {
                let (a, b) = (&self.tracks[i], &self.tracks[j]);
                j != i && a.shared >= need && b.shared >= need && one_object(a.bbox(), b.bbox())
            });
            let Some(j) = partner else {
                i += 1;
                continue;
            };
            // Ids grow with confirmation (a linked id is older still).
            let (mut keep, end) = if self.tracks[i].id < self.tracks[j].id {
                (i, j)
            } else {
                (j, i)
            };
            let gone = self.tracks.swap_remove(end);
            if keep == self.tracks.len() {
                keep = end; // the last track, moved into the freed slot
            }
            let kept = &mut self.tracks[keep];
            if gone.matched.is_some() && kept.matched.is_none() {
                kept.kf = gone.kf;
                (kept.w, kept.h, kept.matched) = (gone.w, gone.h, gone.matched);
                (kept.missed, kept.last_frame, kept.score) = (0, gone.last_frame, gone.score);
            }
            kept.hits = kept.hits.max(gone.hits);
            kept.head |= gone.head;
            self.events.push(TrackEvent::Removed { id: gone.id });
            // Index `i` now holds another track (or the kept one): look again.
        }
    }

    /// Confirms the tentative track at `idx` of [`Tracker::tracks`] now (its hits
    /// earned it, or a learned check called it a target): a linked or fresh id,
    /// phase confirmed when it was matched this frame; no-op for a confirmed one
    /// or a bad index.
    pub fn confirm(&mut self, idx: usize) {
        if self.tracks.get(idx).is_none_or(|t| t.ever_confirmed) {
            return;
        }
        let id = self.link_or_new_id(idx);
        let t = &mut self.tracks[idx];
        (t.id, t.ever_confirmed) = (id, true);
        if t.matched.is_some() {
            t.phase = Phase::Confirmed;
        }
    }

    /// Marks the track at `idx` as looked at by a learned check; a `rejected`
    /// one is confirmed by clean hits no more.
    pub(crate) fn mark_checked(&mut self, idx: usize, rejected: bool) {
        if let Some(t) = self.tracks.get_mut(idx) {
            (t.checked, t.rejected) = (true, rejected);
        }
    }

    /// Marks the track at `idx` as looked at on its hits of any kind, before its
    /// clean hits were enough for [`Tracker::mark_checked`]'s look.
    pub(crate) fn mark_checked_early(&mut self, idx: usize) {
        if let Some(t) = self.tracks.get_mut(idx) {
            t.checked_early = true;
        }
    }

    /// Id for a track being confirmed: a dormant or long-lost track's id when the
    /// motion is consistent, else a fresh one.
    fn link_or_new_id(&mut self, idx: usize) -> u64 {
        let p = self.params;
        let t = &self.tracks[idx];
        let (vx, vy) = t.kf.velocity();
        let start_frame = t.first_frame;
        let start = t.first_pos;
        let mut best: Option<(f64, usize, bool)> = None; // (dist, index, is_dormant)
        let size = t.w.max(t.h) as f64;
        let (gate, max_dv) = (
            p.link_gate_px + p.link_gate_per_size * size,
            p.link_max_velocity_change + p.link_velocity_per_size * size,
        );
        let mut consider =
            |pos: (f64, f64), vel: (f64, f64), last: u64, index: usize, dormant: bool| {
                if last >= start_frame {
                    return;
                }
                let gap = (start_frame - last) as f64;
                let px = pos.0 + vel.0 * gap;
                let py = pos.1 + vel.1 * gap;
                let dist = ((px - start.0).powi(2) + (py - start.1).powi(2)).sqrt();
                let dv = ((vel.0 - vx).powi(2) + (vel.1 - vy).powi(2)).sqrt();
                if dist < gate + 0.5 * gap && dv < max_dv && best.is_none_or(|b| dist < b.0) {
                    best = Some((dist, index, dormant));
                }
            };
        for (k, d) in self.dormant.iter().enumerate() {
            consider(d.pos, d.vel, d.last_frame, k, true);
        }
        for (k, o) in self.tracks.iter().enumerate() {
            if k != idx && o.phase == Phase::Lost && o.missed >= 2 {
                let (ox, oy) = o.kf.position();
                let (ovx, ovy) = o.kf.velocity();
                let back = (self.frame - o.last_frame) as f64;
                consider(
                    (ox - ovx * back, oy - ovy * back),
                    (ovx, ovy),
                    o.last_frame,
                    k,
                    false,
                );
            }
        }
        match best {
            Some((_, k, true)) => {
                let d = self.dormant.swap_remove(k);
                self.events.push(TrackEvent::Linked {
                    id: d.id,
                    gap_frames: start_frame - d.last_frame,
                });
                d.id
            }
            Some((_, k, false)) => {
                let id = self.tracks[k].id;
                let gap = start_frame - self.tracks[k].last_frame;
                // The lost track hands its id over and ends here.
                self.tracks[k].missed = u32::MAX / 2;
                self.tracks[k].id = 0;
                self.tracks[k].ever_confirmed = false;
                self.tracks[k].phase = Phase::Tentative;
                self.events.push(TrackEvent::Linked {
                    id,
                    gap_frames: gap,
                });
                id
            }
            None => {
                let id = self.next_id;
                self.next_id += 1;
                self.events.push(TrackEvent::Confirmed { id });
                id
            }
        }
    }
}

#[cfg(test)]
mod tests;
