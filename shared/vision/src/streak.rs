//! The head of a straight streak: an aircraft at the tip of its own contrail.
//!
//! A pan/tilt camera that follows a high aircraft holds it still at the tip of a
//! long, thin, straight trail. The frame difference shows almost nothing there and
//! every compactness test calls the trail a streak, not an object. What is labelled
//! (and what a classifier recognises) is the aircraft with the first stretch of its
//! trail, so this module finds the streak's principal axis, picks its head end and
//! returns the box of the streak's pixels within `head_px` of that end.
//!
//! Three passes over the region, no allocation.

use crate::detector::{GrayRef, PixelBox};

/// A streak is at least this many times longer than it is wide...
pub const MIN_ELONGATION: f32 = 6.0;
/// ...and at least this many times `head_px` long (a short one is an object).
pub const MIN_LENGTH_HEADS: f32 = 1.0;

/// Where a streak is cut: an end with a pixel within `px` of the border of
/// `inside` (the frame's edge, or the border of a searched region the trail
/// leaves it by) is not the head; of two ends not cut, the one that stands out
/// most from its background is (a trail spreads and fades behind the aircraft).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Cut {
    /// The region whose border cuts.
    pub inside: PixelBox,
    /// How close to that border an end counts as cut, px.
    pub px: u32,
}

/// Running sums of one end of the streak.
#[derive(Debug, Clone, Copy)]
struct End {
    boxed: PixelBox,
    pixels: u32,
    deviation: u64,
    touches: bool,
}

impl End {
    fn new() -> Self {
        Self {
            boxed: PixelBox {
                x0: u32::MAX,
                y0: u32::MAX,
                x1: 0,
                y1: 0,
            },
            pixels: 0,
            deviation: 0,
            touches: false,
        }
    }

    fn add(&mut self, x: u32, y: u32, d: u8, on_border: bool) {
        self.boxed.x0 = self.boxed.x0.min(x);
        self.boxed.y0 = self.boxed.y0.min(y);
        self.boxed.x1 = self.boxed.x1.max(x + 1);
        self.boxed.y1 = self.boxed.y1.max(y + 1);
        self.pixels += 1;
        self.deviation += d as u64;
        self.touches |= on_border;
    }
}

/// The box of the head of the streak formed in `region` of `img` by the pixels
/// whose deviation `deviation(x, y, value)` is at least `level`, with the number
/// of streak pixels in it; `None` when those pixels form no streak (too few, not
/// elongated, shorter than [`MIN_LENGTH_HEADS`] heads) or both ends are cut.
pub fn streak_head(
    img: GrayRef<'_>,
    region: PixelBox,
    level: u8,
    head_px: f32,
    cut: Cut,
    deviation: impl Fn(usize, usize, u8) -> u8,
) -> Option<(PixelBox, u32)> {
    let (w, h) = (img.width as u32, img.height as u32);
    let region = PixelBox {
        x0: region.x0.min(w),
        y0: region.y0.min(h),
        x1: region.x1.min(w),
        y1: region.y1.min(h),
    };
    let level = level.max(1);
    // First pass: moments of the streak pixels.
    let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
    for y in region.y0..region.y1 {
        let row = img.row(y as usize);
        for x in region.x0..region.x1 {
            if deviation(x as usize, y as usize, row[x as usize]) >= level {
                let (fx, fy) = (x as f64, y as f64);
                n += 1.0;
                sx += fx;
                sy += fy;
                sxx += fx * fx;
                syy += fy * fy;
                sxy += fx * fy;
            }
        }
    }
    if n < 8.0 {
        return None;
    }
    let (mx, my) = (sx / n, sy / n);
    let (cxx, cyy, cxy) = (sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my);
    // Eigen-decomposition of the 2x2 covariance: the major axis and the spread
    // across it.
    let half_trace = 0.5 * (cxx + cyy);
    let disc = (0.25 * (cxx - cyy).powi(2) + cxy * cxy).sqrt();
    let (major, minor) = (half_trace + disc, (half_trace - disc).max(0.0));
    let angle = 0.5 * (2.0 * cxy).atan2(cxx - cyy);
    let (ux, uy) = (angle.cos(), angle.sin());
    // A uniform bar of length L has variance L²/12 along it.
    let length = (12.0 * major).sqrt() as f32;
    let width = ((12.0 * minor).sqrt() as f32).max(1.0);
    if length < MIN_ELONGATION * width || length < MIN_LENGTH_HEADS * head_px {
        return None;
    }
    // Second pass: where the streak ends along the axis.
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for y in region.y0..region.y1 {
        let row = img.row(y as usize);
        for x in region.x0..region.x1 {
            if deviation(x as usize, y as usize, row[x as usize]) >= level {
                let t = (x as f64 - mx) * ux + (y as f64 - my) * uy;
                lo = lo.min(t);
                hi = hi.max(t);
            }
        }
    }
    // Third pass: the pixels within `head_px` of either end.
    let head = head_px as f64;
    let (mut low, mut high) = (End::new(), End::new());
    for y in region.y0..region.y1 {
        let row = img.row(y as usize);
        for x in region.x0..region.x1 {
            let d = deviation(x as usize, y as usize, row[x as usize]);
            if d < level {
                continue;
            }
            let t = (x as f64 - mx) * ux + (y as f64 - my) * uy;
            let c = cut.inside;
            let on_border =
                x < c.x0 + cut.px || y < c.y0 + cut.px || x + cut.px >= c.x1 || y + cut.px >= c.y1;
            if t <= lo + head {
                low.add(x, y, d, on_border);
            }
            if t >= hi - head {
                high.add(x, y, d, on_border);
            }
        }
    }
    let mean = |e: &End| e.deviation as f64 / e.pixels.max(1) as f64;
    let end = match (low.touches, high.touches) {
        (true, true) => return None,
        (true, false) => high,
        (false, true) => low,
        (false, false) if mean(&high) >= mean(&low) => high,
        (false, false) => low,
    };
    (end.pixels > 0).then_some((end.boxed, end.pixels))
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 200;
    const H: usize = 160;

    /// Sky of grey 100 with a straight trail from `from` to `to` whose brightness
    /// falls from `head` grey levels above the sky at `to` to `tail` at `from`,
    /// 2 px wide.
    fn trail(from: (f32, f32), to: (f32, f32), tail: f32, head: f32) -> Vec<u8> {
        let mut img = vec![100u8; W * H];
        let steps = 400;
        for i in 0..=steps {
            let s = i as f32 / steps as f32;
            let (x, y) = (from.0 + s * (to.0 - from.0), from.1 + s * (to.1 - from.1));
            let v = 100.0 + tail + s * (head - tail);
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let (px, py) = (x as usize + dx, y as usize + dy);
                if px < W && py < H {
                    img[py * W + px] = v as u8;
                }
            }
        }
        img
    }

    fn whole() -> PixelBox {
        PixelBox {
            x0: 0,
            y0: 0,
            x1: W as u32,
            y1: H as u32,
        }
    }

    fn frame_edge() -> Cut {
        Cut {
            inside: whole(),
            px: 3,
        }
    }

    fn off_sky(_: usize, _: usize, v: u8) -> u8 {
        v.abs_diff(100)
    }

    /// [`streak_head`] of `img` in `region` at level 10 with heads of 30 px.
    fn head_of(img: &[u8], region: PixelBox, cut: Cut) -> Option<(PixelBox, u32)> {
        streak_head(GrayRef::new(img, W, H, W), region, 10, 30.0, cut, off_sky)
    }

    /// `region` cut by its own border.
    fn cut_by(region: PixelBox) -> Cut {
        Cut {
            inside: region,
            px: 1,
        }
    }

    fn centre(b: &PixelBox) -> (f32, f32) {
        (0.5 * (b.x0 + b.x1) as f32, 0.5 * (b.y0 + b.y1) as f32)
    }

    #[test]
    fn the_head_of_a_fading_trail_is_its_bright_end() {
        let img = trail((20.0, 140.0), (150.0, 30.0), 12.0, 60.0);
        let (b, n) = head_of(&img, whole(), frame_edge()).expect("a head");
        let (cx, cy) = centre(&b);
        assert!(n > 10);
        // Within the last 30 px of the trail, next to (150, 30).
        assert!((cx - 140.0).abs() < 8.0 && (cy - 38.0).abs() < 8.0, "{b:?}");
        assert!(b.width() <= 32 && b.height() <= 32, "{b:?}");
    }

    #[test]
    fn a_trail_cut_by_the_frame_has_its_head_at_the_other_end() {
        // Brighter at the frame's left edge, where the trail is cut.
        let img = trail((0.0, 80.0), (120.0, 60.0), 60.0, 20.0);
        let (b, _) = head_of(&img, whole(), frame_edge()).expect("a head");
        assert!(centre(&b).0 > 95.0, "{b:?}");
    }

    #[test]
    fn inside_a_region_the_head_is_the_end_the_trail_does_not_leave_by() {
        // The region holds the head (at 150, 30) and the trail leaves it to the
        // lower left, where it is brighter: the region's border cuts that end.
        let img = trail((20.0, 140.0), (150.0, 30.0), 60.0, 20.0);
        let region = PixelBox {
            x0: 90,
            y0: 15,
            x1: 170,
            y1: 100,
        };
        let (b, _) = head_of(&img, region, cut_by(region)).expect("a head");
        let (cx, cy) = centre(&b);
        assert!((cx - 140.0).abs() < 8.0 && (cy - 38.0).abs() < 8.0, "{b:?}");
    }

    #[test]
    fn a_compact_object_or_a_short_bar_is_no_streak() {
        let mut img = vec![100u8; W * H];
        for y in 70..80 {
            for x in 90..100 {
                img[y * W + x] = 40;
            }
        }
        assert_eq!(head_of(&img, whole(), frame_edge()), None);
        // A bar 24 px long and 2 px wide: elongated, but shorter than a head of
        // 30 px.
        let bar = trail((60.0, 50.0), (84.0, 50.0), 40.0, 40.0);
        assert_eq!(head_of(&bar, whole(), frame_edge()), None);
        // Plain sky.
        let sky = vec![100u8; W * H];
        assert_eq!(head_of(&sky, whole(), frame_edge()), None);
    }

    #[test]
    fn a_trail_cut_at_both_ends_has_no_head() {
        let img = trail((0.0, 80.0), (199.0, 60.0), 40.0, 40.0);
        let region = PixelBox {
            x0: 60,
            y0: 40,
            x1: 140,
            y1: 100,
        };
        assert_eq!(head_of(&img, region, cut_by(region)), None);
    }
}
