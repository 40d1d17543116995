//! Boxes refined on the current frame: the object against its local background,
//! the object near a prediction, and the texture around a box.

use super::{grow_box, GrayRef, PixelBox};

/// Median of the pixels of `outer` outside `inner` (the local background).
fn ring_median(img: GrayRef<'_>, outer: &PixelBox, inner: &PixelBox) -> Option<u8> {
    let mut hist = [0u32; 256];
    let mut n = 0u32;
    for y in outer.y0..outer.y1 {
        let row = img.row(y as usize);
        for x in outer.x0..outer.x1 {
            if y >= inner.y0 && y < inner.y1 && x >= inner.x0 && x < inner.x1 {
                continue;
            }
            hist[row[x as usize] as usize] += 1;
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let mut acc = 0;
    for (v, &c) in hist.iter().enumerate() {
        acc += c;
        if acc * 2 >= n {
            return Some(v as u8);
        }
    }
    None
}

/// Strongest deviation from `bg` inside `region`.
fn peak_deviation(img: GrayRef<'_>, region: &PixelBox, bg: u8) -> u8 {
    let mut peak = 0u8;
    for y in region.y0..region.y1 {
        for &v in &img.row(y as usize)[region.x0 as usize..region.x1 as usize] {
            peak = peak.max(v.abs_diff(bg));
        }
    }
    peak
}

/// Extent of the pixels of `region` that deviate from `bg` by at least `level`.
fn extent_at(img: GrayRef<'_>, region: &PixelBox, bg: u8, level: u8) -> Option<PixelBox> {
    let mut out = PixelBox {
        x0: u32::MAX,
        y0: u32::MAX,
        x1: 0,
        y1: 0,
    };
    let (x0, x1) = (region.x0 as usize, region.x1 as usize);
    for y in region.y0..region.y1 {
        // The first and the last such pixel of the row: scans that stop early.
        let row = &img.row(y as usize)[x0..x1];
        let hit = |v: &u8| v.abs_diff(bg) >= level;
        let Some(first) = row.iter().position(hit) else {
            continue;
        };
        let last = row.iter().rposition(hit).unwrap_or(first);
        out.x0 = out.x0.min((x0 + first) as u32);
        out.x1 = out.x1.max((x0 + last + 1) as u32);
        out.y0 = out.y0.min(y);
        out.y1 = out.y1.max(y + 1);
    }
    (out.x1 > out.x0).then_some(out)
}

/// Looks for a compact object around an expected box (a track's prediction) in
/// `img` when the frame difference shows nothing (the object is still or moves
/// less than its size): the pixels of the region (the box grown by `margin`) that
/// deviate from the local background by at least half the strongest deviation,
/// which must reach `min_contrast`. Returns None when nothing stands out, or when
/// what stands out touches the region's border (an edge of a cloud or a tree line
/// rather than an object), or is far larger than `expected`.
pub fn find_object_near(
    img: GrayRef<'_>,
    expected: PixelBox,
    margin: u32,
    min_contrast: u8,
) -> Option<PixelBox> {
    let (w, h) = (img.width as i64, img.height as i64);
    let region = grow_box(&expected, margin as i64, w, h);
    if region.x1 <= region.x0 + 2 || region.y1 <= region.y0 + 2 {
        return None;
    }
    // Background: median of the region's outermost ring of pixels.
    let inner = grow_box(&region, -1, w, h);
    let bg = ring_median(img, &region, &inner)?;
    let peak = peak_deviation(img, &region, bg);
    if peak < min_contrast.max(1) {
        return None;
    }
    let out = extent_at(img, &region, bg, (peak / 2).max(1))?;
    let touches =
        out.x0 <= region.x0 || out.y0 <= region.y0 || out.x1 >= region.x1 || out.y1 >= region.y1;
    let area = (out.width() * out.height()) as u64;
    let expected_area = (expected.width().max(1) * expected.height().max(1)) as u64;
    if touches || area > 4 * expected_area + 16 {
        return None;
    }
    Some(out)
}

/// Texture of the background around an object: the mean absolute difference of
/// horizontally and vertically neighbouring pixels of `img` in the ring between
/// `object` grown by 2 px and grown by `2 + margin` px, in grey levels. Open sky
/// and plain cloud give about 0–2; grass, foliage, buildings and tree lines 5–20.
/// 0 when the ring is empty (an object filling the frame).
pub fn surround_texture(img: GrayRef<'_>, object: &PixelBox, margin: u32) -> f32 {
    let (w, h) = (img.width as i64, img.height as i64);
    let inner = grow_box(object, 2, w, h);
    let outer = grow_box(object, 2 + margin as i64, w, h);
    let mut sum = 0u64;
    let mut n = 0u64;
    for y in outer.y0..outer.y1.saturating_sub(1) {
        let row = img.row(y as usize);
        let below = img.row(y as usize + 1);
        let in_rows = y >= inner.y0 && y < inner.y1;
        for x in outer.x0..outer.x1.saturating_sub(1) {
            if in_rows && x >= inner.x0 && x < inner.x1 {
                continue;
            }
            let (x, v) = (x as usize, row[x as usize] as i32);
            sum += ((row[x + 1] as i32 - v).abs() + (below[x] as i32 - v).abs()) as u64;
            n += 2;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum as f32 / n as f32
    }
}

/// Side of the blocks [`plain_texture`] measures, px.
const PLAIN_BLOCK: usize = 16;
/// Step between those blocks, px.
const PLAIN_STEP: usize = 48;

/// `measure(x0, y0)` of the 16 × 16 blocks on a 48-px grid over a `w` × `h`
/// frame, at the tenth of the blocks with the least; `blocks` is the caller's
/// buffer. 0 for a frame that holds no block with a row and a column after it.
fn plainest_tenth(
    (w, h): (usize, usize),
    blocks: &mut Vec<f32>,
    mut measure: impl FnMut(usize, usize) -> f32,
) -> f32 {
    blocks.clear();
    if w <= PLAIN_BLOCK || h <= PLAIN_BLOCK {
        return 0.0;
    }
    for by in (0..h - PLAIN_BLOCK).step_by(PLAIN_STEP) {
        for bx in (0..w - PLAIN_BLOCK).step_by(PLAIN_STEP) {
            blocks.push(measure(bx, by));
        }
    }
    let k = blocks.len() / 10;
    let (_, v, _) = blocks.select_nth_unstable_by(k, f32::total_cmp);
    *v
}

/// The texture of the plainest part of the frame, in the units of
/// [`surround_texture`]: the mean absolute difference of neighbouring pixels
/// in 16 × 16 blocks on a 48-px grid, at the tenth of the blocks with the
/// least. In a camera that sees sky, that is the sky's own grain: sensor and
/// compression noise (about 0–1 grey levels on compressed video, 2.3 for
/// Gaussian noise of σ 2). `blocks` is the caller's buffer. 0 for a frame
/// smaller than one block.
pub fn plain_texture(img: GrayRef<'_>, blocks: &mut Vec<f32>) -> f32 {
    plainest_tenth((img.width, img.height), blocks, |bx, by| {
        let mut sum = 0u32;
        for y in by..by + PLAIN_BLOCK {
            let (row, below) = (img.row(y), img.row(y + 1));
            for x in bx..bx + PLAIN_BLOCK {
                let v = row[x] as i32;
                sum += ((row[x + 1] as i32 - v).abs() + (below[x] as i32 - v).abs()) as u32;
            }
        }
        sum as f32 / (2 * PLAIN_BLOCK * PLAIN_BLOCK) as f32
    })
}

/// The noise of the difference of two frames: the mean absolute difference of
/// `curr` and `prev` in the blocks of [`plain_texture`], at the tenth of the
/// blocks with the least (plain sky, where a small camera motion changes
/// nothing). Gaussian noise of σ per frame gives 1.13 σ. `blocks` is the
/// caller's buffer; 0 for frames of other sizes or smaller than one block.
pub fn plain_difference(prev: GrayRef<'_>, curr: GrayRef<'_>, blocks: &mut Vec<f32>) -> f32 {
    if prev.width != curr.width || prev.height != curr.height {
        blocks.clear();
        return 0.0;
    }
    plainest_tenth((curr.width, curr.height), blocks, |bx, by| {
        let mut sum = 0u32;
        for y in by..by + PLAIN_BLOCK {
            let (a, b) = (
                &prev.row(y)[bx..bx + PLAIN_BLOCK],
                &curr.row(y)[bx..bx + PLAIN_BLOCK],
            );
            sum += a
                .iter()
                .zip(b)
                .map(|(&p, &c)| p.abs_diff(c) as u32)
                .sum::<u32>();
        }
        sum as f32 / (PLAIN_BLOCK * PLAIN_BLOCK) as f32
    })
}

/// The extent of the object in `img` around `tight`: the background is the median
/// of a ring 3 px outside the box grown by 2 px; object pixels deviate from it by at
/// least `fraction` of the strongest deviation inside and by at least `floor`.
/// Returns `tight` unchanged when nothing stands out.
pub fn refine_box(img: GrayRef<'_>, tight: PixelBox, fraction: f32, floor: u8) -> PixelBox {
    let (w, h) = (img.width as i64, img.height as i64);
    let region = grow_box(&tight, 2, w, h);
    let ring = grow_box(&region, 3, w, h);
    let Some(bg) = ring_median(img, &ring, &region) else {
        return tight;
    };
    let peak = peak_deviation(img, &region, bg);
    if peak < floor.max(1) {
        return tight;
    }
    let level = ((peak as f32 * fraction).round() as u8).max(floor).max(1);
    extent_at(img, &region, bg, level).unwrap_or(tight)
}
