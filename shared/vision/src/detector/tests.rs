//! Unit tests of the detector module.
use super::*;

struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 33) as u32
    }
}

fn random_pair(rng: &mut Lcg, w: usize, h: usize, density: u32) -> (Vec<u8>, Vec<u8>) {
    let prev: Vec<u8> = (0..w * h).map(|_| 100 + (rng.next() % 8) as u8).collect();
    let mut curr = prev.clone();
    for v in curr.iter_mut() {
        if rng.next() % 1000 < density {
            *v = (rng.next() % 256) as u8;
        }
    }
    (prev, curr)
}

fn sorted(mut v: Vec<Detection>) -> Vec<(PixelBox, PixelBox, u32)> {
    let mut k: Vec<_> = v.drain(..).map(|d| (d.blob, d.tight, d.pixels)).collect();
    k.sort();
    k
}

#[test]
fn detector_equals_brute_force_reference_on_random_frames() {
    let mut rng = Lcg(42);
    for case in 0..40 {
        let w = 8 + (rng.next() % 60) as usize;
        let h = 6 + (rng.next() % 40) as usize;
        let params = DetectorParams {
            thresh_min: 20 + (rng.next() % 40) as u8,
            thresh_max: 200 + (rng.next() % 56) as u8,
            dilate_iterations: rng.next() % 6,
            min_area: 1 + rng.next() % 3,
            max_detections: 10_000,
            refine_boxes: false,
            refine_fraction: 0.5,
        };
        let density = 5 + rng.next() % 30;
        let (prev, curr) = random_pair(&mut rng, w, h, density);
        let p = GrayRef::new(&prev, w, h, w);
        let c = GrayRef::new(&curr, w, h, w);
        let mut det = Detector::new(params, w, h).unwrap();
        let mut out = Vec::new();
        det.detect(p, c, &mut out).unwrap();
        let want = reference_detect(&params, p, c);
        assert_eq!(sorted(out), sorted(want), "case {case}: {w}x{h} {params:?}");
    }
}

#[test]
fn detector_reused_across_frames_gives_the_same_answer_as_a_fresh_one() {
    let mut rng = Lcg(7);
    let (w, h) = (50, 30);
    let params = DetectorParams {
        dilate_iterations: 3,
        refine_boxes: false,
        ..DetectorParams::plain()
    };
    let mut det = Detector::new(params, w, h).unwrap();
    let mut out = Vec::new();
    for _ in 0..5 {
        let (prev, curr) = random_pair(&mut rng, w, h, 20);
        let p = GrayRef::new(&prev, w, h, w);
        let c = GrayRef::new(&curr, w, h, w);
        det.detect(p, c, &mut out).unwrap();
        assert_eq!(sorted(out.clone()), sorted(reference_detect(&params, p, c)));
    }
}

#[test]
fn single_changed_pixel_gives_a_dilated_blob_and_a_one_pixel_tight_box() {
    let (w, h) = (20, 20);
    let prev = vec![50u8; w * h];
    let mut curr = prev.clone();
    curr[10 * w + 5] = 200;
    let params = DetectorParams {
        dilate_iterations: 2,
        refine_boxes: false,
        ..DetectorParams::plain()
    };
    let mut det = Detector::new(params, w, h).unwrap();
    let mut out = Vec::new();
    det.detect(
        GrayRef::new(&prev, w, h, w),
        GrayRef::new(&curr, w, h, w),
        &mut out,
    )
    .unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!(
        out[0].blob,
        PixelBox {
            x0: 3,
            y0: 8,
            x1: 8,
            y1: 13
        }
    );
    assert_eq!(
        out[0].tight,
        PixelBox {
            x0: 5,
            y0: 10,
            x1: 6,
            y1: 11
        }
    );
    assert_eq!((out[0].cx, out[0].cy), (5.5, 10.5));
}

#[test]
fn two_objects_closer_than_twice_the_dilation_merge_into_one() {
    let (w, h) = (40, 10);
    let prev = vec![0u8; w * h];
    let mut curr = prev.clone();
    curr[5 * w + 10] = 255;
    curr[5 * w + 14] = 255;
    curr[5 * w + 30] = 255;
    let params = DetectorParams {
        dilate_iterations: 2,
        refine_boxes: false,
        ..DetectorParams::plain()
    };
    let mut det = Detector::new(params, w, h).unwrap();
    let mut out = Vec::new();
    det.detect(
        GrayRef::new(&prev, w, h, w),
        GrayRef::new(&curr, w, h, w),
        &mut out,
    )
    .unwrap();
    assert_eq!(out.len(), 2);
    let merged = out.iter().find(|d| d.pixels == 2).unwrap();
    assert_eq!((merged.tight.x0, merged.tight.x1), (10, 15));
}

#[test]
fn refined_box_is_the_object_now_not_its_old_and_new_positions() {
    // A dark 4x3 object on a flat sky moves 3 px to the right.
    let (w, h) = (40, 20);
    let sky = 150u8;
    let mut prev = vec![sky; w * h];
    let mut curr = vec![sky; w * h];
    for y in 8..11 {
        for x in 10..14 {
            prev[y * w + x] = 40;
            curr[y * w + x + 3] = 40;
        }
    }
    let mut det = Detector::new(DetectorParams::plain(), w, h).unwrap();
    let mut out = Vec::new();
    det.detect(
        GrayRef::new(&prev, w, h, w),
        GrayRef::new(&curr, w, h, w),
        &mut out,
    )
    .unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!(
        out[0].tight,
        PixelBox {
            x0: 13,
            y0: 8,
            x1: 17,
            y1: 11
        }
    );
}

#[test]
fn object_that_stopped_moving_is_found_near_its_expected_box() {
    let (w, h) = (40, 30);
    let mut img = vec![150u8; w * h];
    for y in 12..15 {
        for x in 20..24 {
            img[y * w + x] = 60;
        }
    }
    let g = GrayRef::new(&img, w, h, w);
    let expected = PixelBox {
        x0: 19,
        y0: 11,
        x1: 23,
        y1: 14,
    };
    assert_eq!(
        find_object_near(g, expected, 4, 30),
        Some(PixelBox {
            x0: 20,
            y0: 12,
            x1: 24,
            y1: 15
        })
    );
    // Flat sky: nothing there.
    let flat = vec![150u8; w * h];
    assert_eq!(
        find_object_near(GrayRef::new(&flat, w, h, w), expected, 4, 30),
        None
    );
    // An edge (bright above, dark below) runs through the region: not an object.
    let mut edge = vec![150u8; w * h];
    for v in edge.iter_mut().skip(13 * w) {
        *v = 60;
    }
    assert_eq!(
        find_object_near(GrayRef::new(&edge, w, h, w), expected, 4, 30),
        None
    );
}

#[test]
fn shifted_detection_of_a_panning_view_finds_only_the_moving_object() {
    // Textured background panning by (6, -2) px; a dark square moves on it.
    let (w, h) = (120, 80);
    let bg =
        |x: i32, y: i32| (100.0 + 60.0 * ((x as f64) * 0.3).sin() * ((y as f64) * 0.2).cos()) as u8;
    let mut prev = vec![0u8; w * h];
    let mut curr = vec![0u8; w * h];
    for y in 0..h as i32 {
        for x in 0..w as i32 {
            prev[y as usize * w + x as usize] = bg(x, y);
            curr[y as usize * w + x as usize] = bg(x - 6, y + 2);
        }
    }
    for y in 40..44 {
        for x in 60..64 {
            curr[y * w + x] = 0;
        }
    }
    let params = DetectorParams {
        dilate_iterations: 1,
        ..DetectorParams::plain()
    };
    let mut det = Detector::new(params, w, h).unwrap();
    let mut out = Vec::new();
    let (p, c) = (GrayRef::new(&prev, w, h, w), GrayRef::new(&curr, w, h, w));
    det.detect(p, c, &mut out).unwrap();
    assert!(
        out.len() > 3,
        "the uncompensated difference fires everywhere"
    );
    det.detect_shifted(p, c, (6, -2), &mut out).unwrap();
    assert_eq!(out.len(), 1, "{out:?}");
    assert_eq!((out[0].tight.x0, out[0].tight.y0), (60, 40));
}

#[test]
fn the_background_of_an_object_on_plain_sky_is_smooth_and_on_a_field_is_textured() {
    let (w, h) = (120usize, 80usize);
    let mut img = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            img[y * w + x] = if y < 40 {
                (150 + y / 10) as u8
            } else {
                (60 + (x * 37 + y * 91) % 40) as u8
            };
        }
    }
    let object = |x0: u32, y0: u32| PixelBox {
        x0,
        y0,
        x1: x0 + 6,
        y1: y0 + 6,
    };
    for b in [object(30, 12), object(80, 55)] {
        for y in b.y0..b.y1 {
            for x in b.x0..b.x1 {
                img[y as usize * w + x as usize] = 20;
            }
        }
    }
    let g = GrayRef::new(&img, w, h, w);
    let sky = surround_texture(g, &object(30, 12), 8);
    let field = surround_texture(g, &object(80, 55), 8);
    assert!(sky < 1.0, "sky {sky}");
    assert!(field > 5.0, "field {field}");
    // An object filling the frame has no background.
    let all = PixelBox {
        x0: 0,
        y0: 0,
        x1: w as u32,
        y1: h as u32,
    };
    assert_eq!(surround_texture(g, &all, 8), 0.0);
}

#[test]
fn the_slow_difference_finds_an_object_where_it_is_now_not_where_it_was() {
    let (w, h) = (80, 40);
    let frame = |x0: usize| {
        let mut f = vec![150u8; w * h];
        for y in 20..24 {
            f[y * w + x0..y * w + x0 + 4].fill(40);
        }
        f
    };
    let (older, old, curr) = (frame(10), frame(30), frame(50));
    let params = DetectorParams {
        dilate_iterations: 1,
        ..DetectorParams::plain()
    };
    let mut det = Detector::new(params, w, h).unwrap();
    fn g(f: &[u8]) -> GrayRef<'_> {
        GrayRef::new(f, 80, 40, 80)
    }
    let mut out = Vec::new();
    det.detect_still(g(&older), g(&old), g(&curr), &mut out)
        .unwrap();
    assert_eq!(out.len(), 1, "{out:?}");
    let b = out[0].tight;
    assert_eq!((b.x0, b.y0, b.x1, b.y1), (50, 20, 54, 24));
    // The consecutive difference shows the old place too.
    det.detect(g(&old), g(&curr), &mut out).unwrap();
    assert_eq!(out.len(), 2, "{out:?}");
    // Frames of another size are an error.
    let small = vec![150u8; 40 * 40];
    assert!(det
        .detect_still(
            GrayRef::new(&small, 40, 40, 40),
            g(&old),
            g(&curr),
            &mut out
        )
        .is_err());
}

#[test]
fn frame_of_the_wrong_size_is_an_error_not_a_panic() {
    let mut det = Detector::new(DetectorParams::plain(), 16, 16).unwrap();
    let a = vec![0u8; 16 * 16];
    let b = vec![0u8; 15 * 16];
    let mut out = Vec::new();
    assert!(matches!(
        det.detect(
            GrayRef::new(&a, 16, 16, 16),
            GrayRef::new(&b, 15, 16, 15),
            &mut out
        ),
        Err(DetectError::SizeMismatch { .. })
    ));
    assert!(matches!(
        det.detect(
            GrayRef::new(&a, 16, 16, 16),
            GrayRef::new(&b, 16, 16, 16),
            &mut out
        ),
        Err(DetectError::BufferTooSmall { .. })
    ));
}
