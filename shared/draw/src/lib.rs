#![warn(missing_docs)]
//! Annotated pictures of skywatch frames, for people: a gray camera frame scaled
//! into an RGB canvas, track boxes in a colour per identity with their ids and
//! classes written beside them, track paths as lines, and the canvas encoded as
//! JPEG or PNG. The live web view and `skywatch render` draw with the same code,
//! so a box looks the same in the browser and in the rendered video.
//!
//! The canvas is owned by the caller and reused from frame to frame: drawing
//! allocates nothing once it has its size.

use font8x8::legacy::BASIC_LEGACY;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// White.
pub const WHITE: Rgb = [255, 255, 255];
/// Black.
pub const BLACK: Rgb = [0, 0, 0];

/// Errors of the canvas.
#[derive(Debug, thiserror::Error)]
pub enum DrawError {
    /// The frame's bytes are fewer than its size and stride need.
    #[error("frame {width}x{height} (stride {stride}) needs {need} bytes, got {got}")]
    ShortFrame {
        /// Frame width, px.
        width: u32,
        /// Frame height, px.
        height: u32,
        /// Bytes from one row to the next.
        stride: u32,
        /// Bytes the size and stride need.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// A canvas of width or height zero (width, height).
    #[error("empty canvas size {0}x{1}")]
    Empty(u32, u32),
    /// The picture could not be encoded.
    #[error("encoding: {0}")]
    Encode(#[from] image::ImageError),
}

/// An RGB picture, 3 bytes per pixel, rows without padding.
#[derive(Debug, Clone, Default)]
pub struct Canvas {
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

impl Canvas {
    /// A black canvas.
    pub fn new(width: u32, height: u32) -> Self {
        let mut c = Self::default();
        c.set_size(width, height);
        c
    }

    /// Gives the canvas a new size (contents undefined), keeping its buffer.
    pub fn set_size(&mut self, width: u32, height: u32) {
        self.width = width;
        self.height = height;
        self.pixels.resize(width as usize * height as usize * 3, 0);
    }

    /// Width, px.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height, px.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// RGB bytes, row by row.
    pub fn pixels(&self) -> &[u8] {
        &self.pixels
    }

    /// The colour at (x, y); `None` outside.
    pub fn get(&self, x: u32, y: u32) -> Option<Rgb> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        Some([self.pixels[i], self.pixels[i + 1], self.pixels[i + 2]])
    }

    /// Fills the canvas with a gray frame scaled to `out_w` x `out_h` (each
    /// output pixel the mean of the source pixels it covers; nearest when
    /// enlarging).
    pub fn fill_gray(
        &mut self,
        src: &[u8],
        width: u32,
        height: u32,
        stride: u32,
        out_w: u32,
        out_h: u32,
    ) -> Result<(), DrawError> {
        if width == 0 || height == 0 || out_w == 0 || out_h == 0 {
            return Err(DrawError::Empty(out_w, out_h));
        }
        let need = stride as usize * (height as usize - 1) + width as usize;
        if stride < width || src.len() < need {
            return Err(DrawError::ShortFrame {
                width,
                height,
                stride,
                need,
                got: src.len(),
            });
        }
        self.set_size(out_w, out_h);
        let (w, h, s) = (width as usize, height as usize, stride as usize);
        let (ow, oh) = (out_w as usize, out_h as usize);
        for oy in 0..oh {
            let y0 = oy * h / oh;
            let y1 = ((oy + 1) * h / oh).max(y0 + 1).min(h);
            for ox in 0..ow {
                let x0 = ox * w / ow;
                let x1 = ((ox + 1) * w / ow).max(x0 + 1).min(w);
                let mut sum = 0u32;
                for y in y0..y1 {
                    let row = &src[y * s..];
                    for &v in &row[x0..x1] {
                        sum += v as u32;
                    }
                }
                let v = (sum / ((y1 - y0) * (x1 - x0)) as u32) as u8;
                let i = (oy * ow + ox) * 3;
                self.pixels[i..i + 3].copy_from_slice(&[v, v, v]);
            }
        }
        Ok(())
    }

    /// Scales every channel by `num / den` (dims the picture for drawing on).
    pub fn dim(&mut self, num: u32, den: u32) {
        let den = den.max(1);
        for v in &mut self.pixels {
            *v = (*v as u32 * num / den).min(255) as u8;
        }
    }

    #[inline]
    fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        self.pixels[i..i + 3].copy_from_slice(&c);
    }

    /// A filled rectangle, clipped.
    pub fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, c: Rgb) {
        let (x0, y0) = (x.max(0), y.max(0));
        let x1 = (x + w).min(self.width as i64);
        let y1 = (y + h).min(self.height as i64);
        for yy in y0..y1 {
            for xx in x0..x1 {
                self.put(xx, yy, c);
            }
        }
    }

    /// A rectangle outline `thickness` pixels wide, inside the given bounds, clipped.
    pub fn rect(&mut self, x: f32, y: f32, w: f32, h: f32, c: Rgb, thickness: u32) {
        if !(x.is_finite() && y.is_finite() && w.is_finite() && h.is_finite()) {
            return;
        }
        let (x0, y0) = (x.round() as i64, y.round() as i64);
        let (x1, y1) = ((x + w).round() as i64, (y + h).round() as i64);
        let t = thickness.max(1) as i64;
        let (bw, bh) = ((x1 - x0).max(1), (y1 - y0).max(1));
        self.fill_rect(x0, y0, bw, t.min(bh), c);
        self.fill_rect(x0, y1 - t, bw, t.min(bh), c);
        self.fill_rect(x0, y0, t.min(bw), bh, c);
        self.fill_rect(x1 - t, y0, t.min(bw), bh, c);
    }

    /// A straight line `thickness` pixels wide, clipped.
    pub fn line(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, c: Rgb, thickness: u32) {
        if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
            return;
        }
        let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as i64;
        // Lines far outside the canvas are cut to a bounded number of steps.
        let limit = 4 * (self.width as i64 + self.height as i64);
        if steps > limit {
            return;
        }
        let t = thickness.max(1) as i64;
        let off = (t - 1) / 2;
        for i in 0..=steps {
            let f = i as f32 / steps as f32;
            let x = (x0 + (x1 - x0) * f).round() as i64 - off;
            let y = (y0 + (y1 - y0) * f).round() as i64 - off;
            self.fill_rect(x, y, t, t, c);
        }
    }

    /// Text in the 8x8 font scaled by `scale`, on a `bg` band when given; ASCII
    /// only (other characters show as `?`). Returns the width drawn, pixels.
    pub fn text(&mut self, x: i64, y: i64, s: &str, fg: Rgb, bg: Option<Rgb>, scale: u32) -> i64 {
        let k = scale.max(1) as i64;
        let n = s.chars().count() as i64;
        if let Some(b) = bg {
            self.fill_rect(x - k, y - k, n * 8 * k + 2 * k, 8 * k + 2 * k, b);
        }
        for (ci, ch) in s.chars().enumerate() {
            let code = if ch.is_ascii() {
                ch as usize
            } else {
                b'?' as usize
            };
            let glyph = BASIC_LEGACY[code];
            let gx = x + ci as i64 * 8 * k;
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.fill_rect(gx + col * k, y + row as i64 * k, k, k, fg);
                    }
                }
            }
        }
        n * 8 * k
    }

    /// JPEG bytes of the canvas into `out` (cleared first).
    pub fn encode_jpeg(&self, quality: u8, out: &mut Vec<u8>) -> Result<(), DrawError> {
        out.clear();
        let mut enc =
            image::codecs::jpeg::JpegEncoder::new_with_quality(out, quality.clamp(1, 100));
        enc.encode(
            &self.pixels,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
        )?;
        Ok(())
    }

    /// PNG bytes of the canvas into `out` (cleared first).
    pub fn encode_png(&self, out: &mut Vec<u8>) -> Result<(), DrawError> {
        use image::ImageEncoder;
        out.clear();
        image::codecs::png::PngEncoder::new(out).write_image(
            &self.pixels,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
        )?;
        Ok(())
    }
}

/// A saturated colour per identity, different for neighbouring ids (golden-ratio
/// hue steps); full saturation, so it never looks like a gray frame pixel.
pub fn id_color(id: u64) -> Rgb {
    let h = (id as f64 * 0.618_033_988_749_895).fract() * 6.0;
    let i = h.floor() as u32 % 6;
    let f = h - h.floor();
    let (up, down) = ((255.0 * f) as u8, (255.0 * (1.0 - f)) as u8);
    match i {
        0 => [255, up, 0],
        1 => [down, 255, 0],
        2 => [0, 255, up],
        3 => [0, down, 255],
        4 => [up, 0, 255],
        _ => [255, 0, down],
    }
}

/// `true` for a colour no gray pixel has (a drawn overlay on a gray frame).
pub fn is_overlay_color(c: Rgb) -> bool {
    let max = c.iter().copied().max().unwrap_or(0) as i32;
    let min = c.iter().copied().min().unwrap_or(0) as i32;
    max - min >= 120
}

/// One track to draw: its box in frame pixels and what is known of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Overlay {
    /// Left edge, frame px.
    pub x: f32,
    /// Top edge, frame px.
    pub y: f32,
    /// Width, frame px.
    pub w: f32,
    /// Height, frame px.
    pub h: f32,
    /// The track's id in its camera.
    pub local_id: u64,
    /// Identity across cameras, when the matcher gave one.
    pub global_id: Option<u64>,
    /// Most likely class and its probability, when classified.
    pub class: Option<(&'static str, f32)>,
}

impl Overlay {
    /// The label written above the box: `G12 L3 drone 93%`.
    pub fn label(&self, out: &mut String) {
        use std::fmt::Write as _;
        out.clear();
        if let Some(g) = self.global_id {
            let _ = write!(out, "G{g} ");
        }
        let _ = write!(out, "L{}", self.local_id);
        if let Some((name, p)) = self.class {
            let _ = write!(out, " {name} {:.0}%", p * 100.0);
        }
    }

    /// The colour of the box: by global id when known, else by local id.
    pub fn color(&self) -> Rgb {
        match self.global_id {
            Some(g) => id_color(g),
            None => id_color(self.local_id.wrapping_mul(7919)),
        }
    }
}

/// Draws every overlay on the canvas; `scale` maps frame pixels to canvas pixels.
/// Boxes are grown by a margin so that a small target stays visible inside.
pub fn annotate(canvas: &mut Canvas, scale: f32, items: &[Overlay], label: &mut String) {
    let text_scale = if canvas.width() >= 900 { 2 } else { 1 };
    for o in items {
        let c = o.color();
        let margin = 3.0;
        let (x, y) = (o.x * scale - margin, o.y * scale - margin);
        let (w, h) = (o.w * scale + 2.0 * margin, o.h * scale + 2.0 * margin);
        canvas.rect(x, y, w, h, c, 2);
        o.label(label);
        let ty = (y as i64 - 10 * text_scale as i64).max(1);
        canvas.text(x as i64, ty, label, BLACK, Some(c), text_scale);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gray_frame_is_scaled_down_by_area_means() {
        // 4x2 frame, stride 5 (one padding byte per row).
        let src = [0, 100, 200, 200, 9, 0, 100, 200, 200, 9];
        let mut c = Canvas::default();
        c.fill_gray(&src, 4, 2, 5, 2, 1).unwrap();
        assert_eq!(c.get(0, 0), Some([50, 50, 50]));
        assert_eq!(c.get(1, 0), Some([200, 200, 200]));
        assert_eq!(c.get(2, 0), None);
    }

    #[test]
    fn a_short_frame_is_refused_and_names_its_size() {
        let mut c = Canvas::default();
        let e = c.fill_gray(&[0u8; 10], 4, 4, 4, 2, 2).unwrap_err();
        assert!(e.to_string().contains("4x4"), "{e}");
    }

    #[test]
    fn a_box_is_drawn_on_its_edges_and_clipped_at_the_border() {
        let mut c = Canvas::new(20, 20);
        c.rect(2.0, 3.0, 10.0, 8.0, [255, 0, 0], 1);
        assert_eq!(c.get(2, 3), Some([255, 0, 0]));
        assert_eq!(c.get(11, 10), Some([255, 0, 0]));
        assert_eq!(c.get(6, 6), Some([0, 0, 0]), "the inside stays");
        c.rect(15.0, 15.0, 30.0, 30.0, [0, 255, 0], 2);
        c.rect(f32::NAN, 0.0, 3.0, 3.0, [0, 255, 0], 2);
        assert_eq!(c.get(15, 19), Some([0, 255, 0]));
    }

    #[test]
    fn identity_colours_are_saturated_and_differ_between_neighbours() {
        for id in 0..200u64 {
            assert!(
                is_overlay_color(id_color(id)),
                "id {id}: {:?}",
                id_color(id)
            );
            assert_ne!(id_color(id), id_color(id + 1));
        }
        assert!(!is_overlay_color([128, 128, 128]));
    }

    #[test]
    fn text_sets_pixels_of_its_glyphs_only() {
        let mut c = Canvas::new(40, 12);
        let w = c.text(1, 1, "L1", WHITE, None, 1);
        assert_eq!(w, 16);
        let lit = (0..40)
            .flat_map(|x| (0..12).map(move |y| (x, y)))
            .filter(|&(x, y)| c.get(x, y) == Some(WHITE))
            .count();
        assert!(lit > 10 && lit < 64, "{lit} pixels lit");
    }

    #[test]
    fn the_label_says_global_and_local_id_and_class() {
        let o = Overlay {
            x: 0.0,
            y: 0.0,
            w: 1.0,
            h: 1.0,
            local_id: 3,
            global_id: Some(12),
            class: Some(("drone", 0.934)),
        };
        let mut s = String::new();
        o.label(&mut s);
        assert_eq!(s, "G12 L3 drone 93%");
    }

    #[test]
    fn an_annotated_canvas_encodes_as_jpeg_and_png_that_decode_to_its_size() {
        let mut c = Canvas::new(64, 48);
        let mut label = String::new();
        annotate(
            &mut c,
            1.0,
            &[Overlay {
                x: 20.0,
                y: 20.0,
                w: 8.0,
                h: 6.0,
                local_id: 1,
                global_id: None,
                class: None,
            }],
            &mut label,
        );
        let mut out = Vec::new();
        c.encode_jpeg(80, &mut out).unwrap();
        let img = image::load_from_memory(&out).unwrap();
        assert_eq!((img.width(), img.height()), (64, 48));
        c.encode_png(&mut out).unwrap();
        let img = image::load_from_memory(&out).unwrap().to_rgb8();
        assert_eq!(img.get_pixel(17, 25).0, c.get(17, 25).unwrap());
        assert!(is_overlay_color(c.get(17, 25).unwrap()));
    }
}
