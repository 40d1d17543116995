//! Appearance descriptor of a box: the box (at least 4x4 px) split into a 4x4 grid,
//! the mean intensity of each cell, minus the overall mean, scaled to unit length.
//! Invariant to brightness offset and contrast; zero when the box is flat.

use crate::detector::GrayRef;

/// Descriptor length.
pub const DIM: usize = 16;

/// Computes the descriptor of box `(x, y, w, h)` in `img` into `out`.
pub fn describe(img: GrayRef<'_>, x: f32, y: f32, w: f32, h: f32, out: &mut [f32; DIM]) {
    out.fill(0.0);
    if img.width == 0 || img.height == 0 || !(x.is_finite() && y.is_finite()) {
        return;
    }
    let w = w.max(4.0);
    let h = h.max(4.0);
    let cx = x + w * 0.5;
    let cy = y + h * 0.5;
    let x0 = (cx - w * 0.5).floor().max(0.0) as usize;
    let y0 = (cy - h * 0.5).floor().max(0.0) as usize;
    let x1 = ((cx + w * 0.5).ceil() as usize).min(img.width);
    let y1 = ((cy + h * 0.5).ceil() as usize).min(img.height);
    if x1 <= x0 + 1 || y1 <= y0 + 1 {
        return;
    }
    let mut sums = [0f32; DIM];
    let mut counts = [0f32; DIM];
    let (bw, bh) = ((x1 - x0) as f32, (y1 - y0) as f32);
    for yy in y0..y1 {
        let gy = (((yy - y0) as f32 / bh) * 4.0).min(3.0) as usize;
        let row = img.row(yy);
        for (xx, &v) in row.iter().enumerate().take(x1).skip(x0) {
            let gx = (((xx - x0) as f32 / bw) * 4.0).min(3.0) as usize;
            sums[gy * 4 + gx] += v as f32;
            counts[gy * 4 + gx] += 1.0;
        }
    }
    let mut mean = 0.0;
    for i in 0..DIM {
        if counts[i] > 0.0 {
            sums[i] /= counts[i];
        }
        mean += sums[i];
    }
    mean /= DIM as f32;
    let mut norm = 0.0;
    for i in 0..DIM {
        out[i] = sums[i] - mean;
        norm += out[i] * out[i];
    }
    let norm = norm.sqrt();
    if norm > 1e-3 {
        for v in out.iter_mut() {
            *v /= norm;
        }
    } else {
        out.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn descriptor_ignores_brightness_and_contrast_and_is_unit_length() {
        let (w, h) = (16, 16);
        let a: Vec<u8> = (0..w * h).map(|i| ((i % w) * 8) as u8).collect();
        let b: Vec<u8> = a.iter().map(|&v| v / 2 + 40).collect();
        let mut da = [0.0; DIM];
        let mut db = [0.0; DIM];
        describe(GrayRef::new(&a, w, h, w), 0.0, 0.0, 16.0, 16.0, &mut da);
        describe(GrayRef::new(&b, w, h, w), 0.0, 0.0, 16.0, 16.0, &mut db);
        let n: f32 = da.iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-4);
        for i in 0..DIM {
            assert!((da[i] - db[i]).abs() < 0.02, "{i}: {} {}", da[i], db[i]);
        }
    }

    #[test]
    fn flat_or_outside_box_gives_a_zero_descriptor() {
        let img = vec![7u8; 100];
        let mut d = [1.0; DIM];
        describe(GrayRef::new(&img, 10, 10, 10), 2.0, 2.0, 5.0, 5.0, &mut d);
        assert!(d.iter().all(|v| *v == 0.0));
        describe(GrayRef::new(&img, 10, 10, 10), 50.0, 50.0, 5.0, 5.0, &mut d);
        assert!(d.iter().all(|v| *v == 0.0));
    }
}
