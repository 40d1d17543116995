//! Snapshots of suspicious tracks: which tracks, how often, and the crop.
//!
//! A track is suspicious when it is confirmed (optionally), has at least
//! `min_hits` matched detections, lies inside the zone polygon (when one is set)
//! and moves at least `min_speed_px` per frame. Its first snapshot is taken as soon
//! as it is suspicious; further ones at most once per `interval_s` while its fused
//! class is uncertain, and once per `refresh_s` after that (0 = never again).

use serde::{Deserialize, Serialize};
use skywatch_contract::MAX_SNAPSHOT_DIM;

use crate::fusion::ClassBelief;

/// When and how snapshots are taken (`[snapshots]` of the pipeline config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SnapshotPolicy {
    /// Take snapshots at all.
    pub enabled: bool,
    /// Only confirmed tracks (tentative ones never).
    pub confirmed_only: bool,
    /// At least this many matched detections.
    pub min_hits: u32,
    /// Zone polygon in frame pixels (`[[x, y], ...]`, at least 3 points); the box
    /// centre must lie inside. Empty: the whole frame.
    pub zone: Vec<[f32; 2]>,
    /// Speed of the box centre of at least this many pixels per frame (0 = any).
    pub min_speed_px: f32,
    /// At most one snapshot per track per this many seconds while its class is
    /// uncertain.
    pub interval_s: f64,
    /// Once the class is certain, one snapshot per this many seconds (0 = none).
    pub refresh_s: f64,
    /// The class is certain when its fused probability reaches this …
    pub certain_prob: f32,
    /// … over at least this many snapshots.
    pub certain_votes: u32,
    /// Margin around the box on each side, as a share of the box's longer side.
    pub margin: f32,
    /// Smallest crop side, px (tiny targets get context around them).
    pub min_side: u32,
    /// Largest side of the published crop, px; bigger crops are averaged down.
    pub max_side: u32,
}

impl Default for SnapshotPolicy {
    fn default() -> Self {
        Self {
            enabled: true,
            confirmed_only: true,
            min_hits: 5,
            zone: Vec::new(),
            min_speed_px: 0.0,
            interval_s: 0.5,
            refresh_s: 5.0,
            certain_prob: 0.8,
            certain_votes: 3,
            margin: 0.5,
            min_side: 32,
            max_side: 128,
        }
    }
}

impl SnapshotPolicy {
    /// The first value out of range: its key within `[snapshots]` and why.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if !(self.interval_s.is_finite() && self.interval_s > 0.0) {
            return bad("interval_s", "must be a number > 0");
        }
        if !(self.refresh_s.is_finite() && self.refresh_s >= 0.0) {
            return bad("refresh_s", "must be a number >= 0");
        }
        if !(self.certain_prob.is_finite() && self.certain_prob > 0.0 && self.certain_prob <= 1.0) {
            return bad("certain_prob", "must be in (0, 1]");
        }
        if !(self.margin.is_finite() && (0.0..=4.0).contains(&self.margin)) {
            return bad("margin", "must be in 0..=4");
        }
        if !(self.min_speed_px.is_finite() && self.min_speed_px >= 0.0) {
            return bad("min_speed_px", "must be a number >= 0");
        }
        if self.max_side < 8 || self.max_side > MAX_SNAPSHOT_DIM {
            return bad("max_side", "must be 8..=512");
        }
        if self.min_side == 0 || self.min_side > self.max_side * 4 {
            return bad("min_side", "must be 1..=4*max_side");
        }
        if !self.zone.is_empty() && self.zone.len() < 3 {
            return bad("zone", "needs at least 3 points (or none)");
        }
        if self.zone.iter().flatten().any(|v| !v.is_finite()) {
            return bad("zone", "points must be finite numbers");
        }
        Ok(())
    }

    /// Whether a track with these properties is suspicious.
    pub fn is_suspicious(&self, t: &TrackView) -> bool {
        if !self.enabled || (self.confirmed_only && !t.confirmed) || t.hits < self.min_hits {
            return false;
        }
        if self.min_speed_px > 0.0 && t.vx.hypot(t.vy) < self.min_speed_px {
            return false;
        }
        self.zone.is_empty() || point_in_polygon(t.x + t.w * 0.5, t.y + t.h * 0.5, &self.zone)
    }
}

/// What the snapshot rule needs to know of a track.
#[derive(Debug, Clone, Copy, Default)]
pub struct TrackView {
    /// Local track id.
    pub id: u64,
    /// Confirmed (not tentative)?
    pub confirmed: bool,
    /// Frames with a matched detection.
    pub hits: u32,
    /// Box left, px.
    pub x: f32,
    /// Box top, px.
    pub y: f32,
    /// Box width, px.
    pub w: f32,
    /// Box height, px.
    pub h: f32,
    /// Velocity of the box centre, px per frame.
    pub vx: f32,
    /// Velocity of the box centre, px per frame.
    pub vy: f32,
}

/// Even-odd rule.
pub fn point_in_polygon(x: f32, y: f32, poly: &[[f32; 2]]) -> bool {
    let mut inside = false;
    let mut j = poly.len() - 1;
    for i in 0..poly.len() {
        let (xi, yi) = (poly[i][0], poly[i][1]);
        let (xj, yj) = (poly[j][0], poly[j][1]);
        if (yi > y) != (yj > y) && x < (xj - xi) * (y - yi) / (yj - yi) + xi {
            inside = !inside;
        }
        j = i;
    }
    inside
}

/// Per-track time of the last snapshot; bounded by the number of live tracks.
#[derive(Debug, Default)]
pub struct SnapshotScheduler {
    last: Vec<(u64, u64)>,
}

impl SnapshotScheduler {
    /// A scheduler for at most `capacity` tracks at a time.
    pub fn new(capacity: usize) -> Self {
        Self {
            last: Vec::with_capacity(capacity),
        }
    }

    /// Whether track `t` gets a snapshot at `now_ns`; records it if so.
    pub fn due(
        &mut self,
        policy: &SnapshotPolicy,
        t: &TrackView,
        belief: &ClassBelief,
        now_ns: u64,
    ) -> bool {
        if !policy.is_suspicious(t) {
            return false;
        }
        let certain = belief.is_certain(policy.certain_prob, policy.certain_votes);
        let period_s = if certain {
            policy.refresh_s
        } else {
            policy.interval_s
        };
        match self.last.iter_mut().find(|(id, _)| *id == t.id) {
            None => {
                if self.last.len() < self.last.capacity() {
                    self.last.push((t.id, now_ns));
                    true
                } else {
                    false
                }
            }
            Some((_, last)) => {
                if period_s <= 0.0 {
                    return false;
                }
                if now_ns.saturating_sub(*last) as f64 >= period_s * 1e9 {
                    *last = now_ns;
                    true
                } else {
                    false
                }
            }
        }
    }

    /// Forgets tracks that no longer exist.
    pub fn retain(&mut self, mut alive: impl FnMut(u64) -> bool) {
        self.last.retain(|(id, _)| alive(*id));
    }

    /// Forgets every track (tracker reset).
    pub fn clear(&mut self) {
        self.last.clear();
    }
}

/// A crop rectangle in frame pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CropRect {
    /// Left, px.
    pub x: u32,
    /// Top, px.
    pub y: u32,
    /// Width, px.
    pub w: u32,
    /// Height, px.
    pub h: u32,
}

/// The square crop around a box `[left, top, width, height]`: side = longer box side × (1 + 2·margin), at least
/// `min_side`, moved inside the frame where it fits and clipped where it does not.
/// `None` when the box lies outside the frame or is not finite.
pub fn crop_rect(
    bbox: [f32; 4],
    (frame_w, frame_h): (u32, u32),
    margin: f32,
    min_side: u32,
) -> Option<CropRect> {
    let [bx, by, bw, bh] = bbox;
    if ![bx, by, bw, bh].iter().all(|v| v.is_finite()) || frame_w == 0 || frame_h == 0 {
        return None;
    }
    let (cx, cy) = (bx + bw * 0.5, by + bh * 0.5);
    if cx < 0.0 || cy < 0.0 || cx >= frame_w as f32 || cy >= frame_h as f32 {
        return None;
    }
    let side = (bw.max(bh).max(1.0) * (1.0 + 2.0 * margin))
        .round()
        .max(min_side as f32);
    let side_w = (side as u32).min(frame_w);
    let side_h = (side as u32).min(frame_h);
    let place = |c: f32, s: u32, limit: u32| -> u32 {
        let start = (c - s as f32 * 0.5).round().max(0.0) as u32;
        start.min(limit - s)
    };
    Some(CropRect {
        x: place(cx, side_w, frame_w),
        y: place(cy, side_h, frame_h),
        w: side_w,
        h: side_h,
    })
}

/// Copies `rect` of a gray frame into `out`, averaging blocks of f×f pixels when
/// the rectangle is larger than `max_side` (f = ceil(longer side / max_side)).
/// Returns the output size; `out` must hold it (checked: `None` if too small).
pub fn copy_crop(
    frame: &[u8],
    frame_w: u32,
    frame_h: u32,
    stride: usize,
    rect: CropRect,
    max_side: u32,
    out: &mut [u8],
) -> Option<(u32, u32)> {
    if rect.w == 0
        || rect.h == 0
        || rect.x + rect.w > frame_w
        || rect.y + rect.h > frame_h
        || stride < frame_w as usize
        || frame.len() < stride * (frame_h as usize - 1) + frame_w as usize
    {
        return None;
    }
    let f = rect.w.max(rect.h).div_ceil(max_side.max(1)).max(1);
    let (ow, oh) = (rect.w / f, rect.h / f);
    if ow == 0 || oh == 0 || out.len() < (ow * oh) as usize {
        return None;
    }
    let (x0, y0) = (rect.x as usize, rect.y as usize);
    if f == 1 {
        for r in 0..oh as usize {
            let src = &frame[(y0 + r) * stride + x0..][..ow as usize];
            out[r * ow as usize..][..ow as usize].copy_from_slice(src);
        }
    } else {
        let f = f as usize;
        let area = (f * f) as u32;
        for r in 0..oh as usize {
            for c in 0..ow as usize {
                let mut sum = 0u32;
                for dy in 0..f {
                    let row = &frame[(y0 + r * f + dy) * stride + x0 + c * f..][..f];
                    sum += row.iter().map(|&v| v as u32).sum::<u32>();
                }
                out[r * ow as usize + c] = ((sum + area / 2) / area) as u8;
            }
        }
    }
    Some((ow, oh))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(id: u64, hits: u32) -> TrackView {
        TrackView {
            id,
            confirmed: true,
            hits,
            x: 100.0,
            y: 100.0,
            w: 10.0,
            h: 10.0,
            vx: 2.0,
            vy: 0.0,
        }
    }

    #[test]
    fn snapshots_come_at_most_once_per_interval_while_the_class_is_uncertain() {
        let p = SnapshotPolicy::default();
        let mut s = SnapshotScheduler::new(8);
        let unknown = ClassBelief::default();
        let t = view(1, 10);
        let ms = 1_000_000u64;
        assert!(s.due(&p, &t, &unknown, 0));
        assert!(!s.due(&p, &t, &unknown, 100 * ms));
        assert!(!s.due(&p, &t, &unknown, 499 * ms));
        assert!(s.due(&p, &t, &unknown, 500 * ms));
        // Certain: only the refresh period.
        let mut sure = ClassBelief::default();
        for _ in 0..3 {
            sure.add(&[0.0, 0.95, 0.05, 0.0]);
        }
        assert!(!s.due(&p, &t, &sure, 1500 * ms));
        assert!(s.due(&p, &t, &sure, 5500 * ms));
    }

    #[test]
    fn tracks_below_the_hit_count_outside_the_zone_or_too_slow_get_no_snapshot() {
        let mut p = SnapshotPolicy::default();
        let mut s = SnapshotScheduler::new(8);
        let b = ClassBelief::default();
        assert!(!s.due(&p, &view(1, 4), &b, 0));
        p.zone = vec![[0.0, 0.0], [50.0, 0.0], [50.0, 50.0], [0.0, 50.0]];
        assert!(!s.due(&p, &view(2, 10), &b, 0));
        p.zone = vec![[0.0, 0.0], [500.0, 0.0], [500.0, 500.0]];
        assert!(s.due(&p, &view(3, 10), &b, 0));
        p.zone.clear();
        p.min_speed_px = 3.0;
        assert!(!s.due(&p, &view(4, 10), &b, 0));
        let mut tentative = view(5, 10);
        tentative.confirmed = false;
        p.min_speed_px = 0.0;
        assert!(!s.due(&p, &tentative, &b, 0));
    }

    #[test]
    fn the_scheduler_never_grows_beyond_its_capacity() {
        let p = SnapshotPolicy::default();
        let mut s = SnapshotScheduler::new(2);
        let b = ClassBelief::default();
        assert!(s.due(&p, &view(1, 10), &b, 0));
        assert!(s.due(&p, &view(2, 10), &b, 0));
        assert!(!s.due(&p, &view(3, 10), &b, 0));
        s.retain(|id| id != 1);
        assert!(s.due(&p, &view(3, 10), &b, 0));
    }

    #[test]
    fn crop_is_a_square_around_the_box_kept_inside_the_frame() {
        let r = crop_rect([100.0, 100.0, 10.0, 6.0], (640, 480), 0.5, 32).unwrap();
        assert_eq!((r.w, r.h), (32, 32));
        assert_eq!((r.x, r.y), (105 - 16, 103 - 16));
        let big = crop_rect([0.0, 0.0, 60.0, 40.0], (640, 480), 0.5, 32).unwrap();
        assert_eq!((big.x, big.y, big.w, big.h), (0, 0, 120, 120));
        let edge = crop_rect([630.0, 470.0, 8.0, 8.0], (640, 480), 0.5, 32).unwrap();
        assert_eq!((edge.x + edge.w, edge.y + edge.h), (640, 480));
        assert!(crop_rect([-50.0, 0.0, 10.0, 10.0], (640, 480), 0.5, 32).is_none());
        assert!(crop_rect([f32::NAN, 0.0, 10.0, 10.0], (640, 480), 0.5, 32).is_none());
        let tiny_frame = crop_rect([2.0, 2.0, 4.0, 4.0], (16, 12), 0.5, 32).unwrap();
        assert_eq!((tiny_frame.w, tiny_frame.h), (16, 12));
    }

    #[test]
    fn large_crops_are_block_averaged_down_to_the_largest_side() {
        let (w, h) = (64u32, 64u32);
        let frame: Vec<u8> = (0..w * h).map(|i| ((i % w) * 4) as u8).collect();
        let mut out = vec![0u8; 32 * 32];
        let rect = CropRect {
            x: 0,
            y: 0,
            w: 64,
            h: 64,
        };
        let (ow, oh) = copy_crop(&frame, w, h, w as usize, rect, 32, &mut out).unwrap();
        assert_eq!((ow, oh), (32, 32));
        // Columns 0 and 1 (values 0 and 4) average to 2.
        assert_eq!(out[0], 2);
        assert_eq!(out[31], ((62 * 4 + 63 * 4 + 1) / 2) as u8);
        let small = CropRect {
            x: 3,
            y: 5,
            w: 4,
            h: 2,
        };
        let (ow, oh) = copy_crop(&frame, w, h, w as usize, small, 32, &mut out).unwrap();
        assert_eq!((ow, oh), (4, 2));
        assert_eq!(&out[..4], &[12, 16, 20, 24]);
        let outside = CropRect {
            x: 60,
            y: 0,
            w: 8,
            h: 8,
        };
        assert!(copy_crop(&frame, w, h, w as usize, outside, 32, &mut out).is_none());
        assert!(copy_crop(&frame, w, h, w as usize, rect, 32, &mut out[..10]).is_none());
    }
}
