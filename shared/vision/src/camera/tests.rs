//! Unit tests of the camera module.
use super::*;

/// The chain the unit tests start from: no local search, no motion search.
fn plain_chain() -> ChainParams {
    ChainParams {
        rescue_search: false,
        max_shift_px: 0,
        ..ChainParams::plain()
    }
}

/// 30 frames of 160x120 sky (grey 100) with `draw` painting frame `f` dark.
fn run_frames(params: CameraParams, draw: impl Fn(&mut [u8], u64)) -> CameraTracker {
    run_n_frames(params, 30, draw)
}

/// [`run_frames`] for `frames` frames.
fn run_n_frames(params: CameraParams, frames: u64, draw: impl Fn(&mut [u8], u64)) -> CameraTracker {
    let (w, h) = (160, 120);
    let mut cam = CameraTracker::new(params, 1);
    let mut prev: Option<Vec<u8>> = None;
    for f in 0..frames {
        let mut img = vec![100u8; w * h];
        draw(&mut img, f);
        let curr = GrayRef::new(&img, w, h, w);
        cam.step(prev.as_deref().map(|p| GrayRef::new(p, w, h, w)), curr, f)
            .unwrap();
        prev = Some(img);
    }
    cam
}

fn specks(img: &mut [u8], f: u64) {
    for j in 0..7 {
        for i in 0..7 {
            img[(30 + 6 * j) * 160 + 40 + 2 * f as usize + 6 * i] = 20;
        }
    }
}

#[test]
fn scattered_difference_pixels_never_confirm_a_track_under_clutter_min_fill() {
    let mut params = CameraParams {
        chain: ChainParams {
            clutter_min_fill: 0.1,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    params.detector.dilate_iterations = 4;
    params.tracker.confirm_hits = 5;
    // Isolated dots 6 px apart over a 36-px square, drifting 2 px a frame (the
    // specks of a cloud edge): they fill about 5 % of their box.
    let speckle = run_frames(params, specks);
    assert!(speckle.detections().iter().all(|d| d.fill() < 0.1));
    assert!(!speckle.detections().is_empty());
    assert!(speckle.tracker().tracks().iter().all(|t| t.id == 0));
    // A compact 6-px object on the same path is confirmed.
    let compact = run_frames(params, |img, f| {
        for y in 50..56 {
            for x in 40 + 2 * f as usize..46 + 2 * f as usize {
                img[y * 160 + x] = 20;
            }
        }
    });
    assert!(compact.tracker().tracks().iter().any(|t| t.id != 0));
    // Without the condition the specks confirm a track too.
    params.chain.clutter_min_fill = 0.0;
    let speckle = run_frames(params, specks);
    assert!(speckle.tracker().tracks().iter().any(|t| t.id != 0));
}

/// A dark 6x6 object that flies down from plain sky into a textured band
/// (rows 40..80, columns alternating 95 / 105: a tree line) and stops there at
/// frame 22; whether a track was confirmed after frame 15 and the tracks left
/// after frame 59.
fn stops_in_front_of_trees(clutter_texture: f32) -> (bool, Vec<Track>) {
    let mut params = CameraParams {
        chain: ChainParams {
            rescue_search: true,
            clutter_texture,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    params.detector.dilate_iterations = 2;
    let draw = |img: &mut [u8], f: u64| {
        for y in 40..80 {
            for x in 0..160 {
                img[y * 160 + x] = if x % 2 == 0 { 95 } else { 105 };
            }
        }
        let top = 10 + 2 * f.min(22) as usize;
        for y in top..top + 6 {
            img[y * 160 + 60..y * 160 + 66].fill(20);
        }
    };
    let early = run_n_frames(params, 16, draw);
    let confirmed = early.tracker().tracks().iter().any(|t| t.id != 0);
    let late = run_n_frames(params, 60, draw);
    (confirmed, late.tracker().tracks().to_vec())
}

#[test]
fn the_local_search_holds_no_track_against_a_textured_background() {
    // Without the texture rule the search keeps the track where the object
    // stopped, for good (in real footage: on a piece of the tree line).
    let (confirmed, held) = stops_in_front_of_trees(0.0);
    assert!(confirmed);
    assert!(
        held.iter()
            .any(|t| t.id != 0 && t.phase == crate::Phase::Confirmed),
        "{held:?}"
    );
    // With it the track coasts and is removed after max_idle_frames.
    let (confirmed, gone) = stops_in_front_of_trees(1.8);
    assert!(confirmed, "the object was confirmed on the plain sky");
    assert!(gone.iter().all(|t| t.id == 0), "{gone:?}");
}

/// The local search on, a difference threshold of 20 and the sky search
/// every 5 frames with `contrail_head_px`.
fn sky_search_params(contrail_head_px: f32) -> CameraParams {
    let mut params = CameraParams {
        chain: ChainParams {
            rescue_search: true,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    params.chain.sky_search = SkySearchParams {
        every_frames: 5,
        contrail_head_px,
        ..SkySearchParams::off()
    };
    params
}

/// Frames 0..60 of a still dark 8x8 object on a plain sky, through a camera
/// tracker with the sky search every 5 frames and a verifier that answers
/// `p`; returns the tracker and how often the verifier was asked.
fn still_target(p: Option<f32>) -> (CameraTracker, usize) {
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::sync::Arc;
    let params = sky_search_params(0.0);
    let (w, h) = (160, 120);
    let mut cam = CameraTracker::new(params, 1);
    let asked = Arc::new(AtomicUsize::new(0));
    if let Some(p) = p {
        let count = Arc::clone(&asked);
        cam.set_verifier(
            Box::new(move |_, _| {
                count.fetch_add(1, Ordering::Relaxed);
                Some(p)
            }),
            BoxConvention::default(),
        );
    }
    let mut img = vec![150u8; w * h];
    for y in 50..58 {
        img[y * w + 70..y * w + 78].fill(30);
    }
    for f in 0..60u64 {
        let g = GrayRef::new(&img, w, h, w);
        cam.step(Some(g), g, f).unwrap();
    }
    let n = asked.load(Ordering::Relaxed);
    (cam, n)
}

#[test]
fn a_still_target_is_tracked_once_the_verifier_accepts_its_sky_search_candidate() {
    let (cam, asked) = still_target(Some(0.99));
    let tracks: Vec<_> = cam.tracker().tracks().iter().collect();
    assert_eq!(tracks.len(), 1, "{tracks:?}");
    let t = tracks[0];
    assert_eq!((t.id, t.phase), (1, crate::Phase::Confirmed));
    let (x, y, bw, bh) = t.bbox();
    assert!(
        (x - 70.0).abs() < 1.0 && (y - 50.0).abs() < 1.0,
        "{:?}",
        t.bbox()
    );
    assert!(
        (bw - 8.0).abs() < 1.0 && (bh - 8.0).abs() < 1.0,
        "{:?}",
        t.bbox()
    );
    // Checked once: afterwards the confirmed track follows it (local search).
    assert_eq!(asked, 1);
}

#[test]
fn a_candidate_the_verifier_rejects_starts_no_track_and_is_checked_again_only_now_and_then() {
    let (cam, asked) = still_target(Some(0.5));
    assert!(cam.tracker().tracks().is_empty());
    // 12 searches: the first, and every fourth after it, check the place.
    assert_eq!(asked, 3);
    // Without a verifier there is no sky search at all.
    let (cam, asked) = still_target(None);
    assert!(cam.tracker().tracks().is_empty());
    assert_eq!(asked, 0);
}

/// 60 frames of a still 160x120 sky (grey 150) with a 2-px contrail from
/// (14, 96) to (120, 34), 30 grey levels dark at its tail and 50 at its head,
/// and a 5x5 aircraft (grey 90) at the head, through a camera tracker with
/// the sky search every 5 frames, a verifier that accepts every box and
/// `contrail_head_px` as given; returns the tracks left.
fn still_contrail(head_px: f32) -> Vec<Track> {
    let params = sky_search_params(head_px);
    let (w, h) = (160, 120);
    let mut img = vec![150u8; w * h];
    let ((x0, y0), (x1, y1)) = ((14.0f32, 96.0f32), (120.0f32, 34.0f32));
    for i in 0..=400 {
        let s = i as f32 / 400.0;
        let (x, y) = ((x0 + s * (x1 - x0)) as usize, (y0 + s * (y1 - y0)) as usize);
        let v = (150.0 - 30.0 - 20.0 * s) as u8;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
            img[(y + dy) * w + x + dx] = v;
        }
    }
    for y in 32..37 {
        img[y * w + 118..y * w + 123].fill(90);
    }
    let mut cam = CameraTracker::new(params, 1);
    cam.set_verifier(Box::new(|_, _| Some(0.99)), BoxConvention::default());
    for f in 0..60u64 {
        let g = GrayRef::new(&img, w, h, w);
        cam.step(Some(g), g, f).unwrap();
    }
    cam.tracker().tracks().to_vec()
}

#[test]
fn an_aircraft_held_still_at_the_head_of_its_contrail_is_tracked_at_the_head() {
    let tracks = still_contrail(30.0);
    assert_eq!(tracks.len(), 1, "{tracks:?}");
    let t = &tracks[0];
    assert_eq!(t.phase, crate::Phase::Confirmed, "{t:?}");
    assert!(t.head, "{t:?}");
    // The box holds the aircraft and the first stretch of the trail behind it
    // (30 px along it), not the trail's tail 120 px away.
    let (x, y, bw, bh) = t.bbox();
    assert!(
        x <= 118.0 && y <= 32.0 && x + bw >= 123.0 && y + bh >= 37.0,
        "{:?}",
        t.bbox()
    );
    assert!(x >= 85.0 && y + bh <= 60.0, "{:?}", t.bbox());
    // Without the head search the streak is no candidate at all.
    assert!(still_contrail(0.0).is_empty());
}

/// The first of frames 1..`frames` (each drawn by `frame`) after which `cam`
/// has a confirmed track.
fn first_confirmed(
    cam: &mut CameraTracker,
    (w, h): (usize, usize),
    frames: u64,
    frame: impl Fn(u64) -> Vec<u8>,
) -> Option<u64> {
    let mut prev = frame(0);
    for f in 1..frames {
        let img = frame(f);
        cam.step(
            Some(GrayRef::new(&prev, w, h, w)),
            GrayRef::new(&img, w, h, w),
            f,
        )
        .unwrap();
        if cam.tracker().tracks().iter().any(|t| t.id != 0) {
            return Some(f);
        }
        prev = img;
    }
    None
}

/// The frame at which a compact object moving 2 px a frame is confirmed
/// (confirm_hits 10) when the model answers `p` for every box it is shown
/// and a check below `reject_below` rejects the track.
fn confirmed_at(p: f32, reject_below: f32) -> Option<u64> {
    let mut params = CameraParams {
        chain: plain_chain(),
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    params.detector.dilate_iterations = 4;
    params.tracker.confirm_hits = 10;
    // No search frame in this run: only the tentative tracks are checked.
    params.chain.sky_search = SkySearchParams {
        every_frames: 1000,
        reject_below,
        ..SkySearchParams::off()
    };
    let (w, h) = (160, 120);
    let mut cam = CameraTracker::new(params, 1);
    cam.set_verifier(Box::new(move |_, _| Some(p)), BoxConvention::default());
    let frame = |f: u64| {
        let mut img = vec![100u8; w * h];
        for y in 50..56 {
            let x0 = 40 + 2 * f as usize;
            img[y * w + x0..y * w + x0 + 6].fill(20);
        }
        img
    };
    first_confirmed(&mut cam, (w, h), 30, frame)
}

#[test]
fn a_tentative_track_the_model_calls_a_target_is_confirmed_after_check_tentative_hits() {
    // Three hits and the check, against the ten hits of confirm_hits.
    assert_eq!(confirmed_at(0.99, 0.0), Some(3));
    assert_eq!(confirmed_at(0.5, 0.0), Some(10));
}

#[test]
fn a_tentative_track_the_model_rejects_is_never_confirmed_by_clean_hits() {
    // Below reject_below: 29 clean frames confirm nothing.
    assert_eq!(confirmed_at(0.3, 0.6), None);
    // At or above it the ten hits still confirm a track the check doubted.
    assert_eq!(confirmed_at(0.6, 0.6), Some(10));
}

/// The frame at which a dark 6x6 object is confirmed that moves 2 px a frame
/// from x = 20 through a textured band (columns 0..70 of rows 40..80
/// alternating 95 / 105: trees) into plain sky, with `clutter_texture` on,
/// confirm_hits 10, reject_below 0.6 and the model answering `answers[k]` at
/// its k-th look (the last answer after that).
fn confirmed_from_texture(check_clutter_hits: u32, answers: &'static [f32]) -> Option<u64> {
    let mut params = CameraParams {
        chain: ChainParams {
            clutter_texture: 1.8,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    params.detector.dilate_iterations = 2;
    params.tracker.confirm_hits = 10;
    params.chain.sky_search = SkySearchParams {
        every_frames: 1000,
        reject_below: 0.6,
        check_clutter_hits,
        ..SkySearchParams::off()
    };
    let (w, h) = (160, 120);
    let mut cam = CameraTracker::new(params, 1);
    let mut looks = 0;
    cam.set_verifier(
        Box::new(move |_, _| {
            looks += 1;
            answers.get(looks - 1).or(answers.last()).copied()
        }),
        BoxConvention::default(),
    );
    let frame = |f: u64| {
        let mut img = vec![100u8; w * h];
        for y in 40..80 {
            for x in 0..70 {
                img[y * w + x] = if x % 2 == 0 { 95 } else { 105 };
            }
        }
        let x0 = 20 + 2 * f as usize;
        for y in 50..56 {
            img[y * w + x0..y * w + x0 + 6].fill(20);
        }
        img
    };
    first_confirmed(&mut cam, (w, h), 50, frame)
}

#[test]
fn a_target_in_front_of_trees_the_model_accepts_is_confirmed_after_check_clutter_hits() {
    // Hits against texture confirm nothing: only clean hits on the sky do.
    let late = confirmed_from_texture(0, &[0.99]).expect("confirmed on the sky");
    assert!(late > 20, "confirmed at {late}");
    // Looked at after six hits of any kind, still in front of the trees.
    assert_eq!(confirmed_from_texture(6, &[0.99]), Some(6));
}

#[test]
fn a_look_at_a_track_in_front_of_trees_rejects_nothing() {
    // The first look (in the trees) doubts it; the look on its clean hits
    // does not, and its clean hits confirm it as without the first look.
    let without = confirmed_from_texture(0, &[0.7]);
    assert!(without.is_some());
    assert_eq!(confirmed_from_texture(6, &[0.3, 0.7]), without);
    // A doubting look on the clean hits still rejects it.
    assert_eq!(confirmed_from_texture(6, &[0.3]), None);
}

#[test]
fn a_box_convention_grows_the_box_about_its_centre() {
    let c = BoxConvention {
        scale: 1.5,
        pad_px: 4.0,
    };
    let (x, y, w, h) = c.apply((10.0, 20.0, 8.0, 4.0));
    assert_eq!((w, h), (16.0, 10.0));
    assert_eq!((x + w / 2.0, y + h / 2.0), (14.0, 22.0));
    assert_eq!(
        BoxConvention::default().apply((1.0, 2.0, 3.0, 4.0)),
        (1.0, 2.0, 3.0, 4.0)
    );
}

/// Frame `f` of a camera zooming in by 2 % per frame about the centre of a
/// 320x256 view of textured clouds, with a dark 6x6 object flying right.
fn zooming_frame(f: u32) -> Vec<u8> {
    let (w, h) = (320usize, 256usize);
    let zoom = 1.02f64.powi(f as i32);
    let mut img = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            let fx = (x as f64 - 160.0) / zoom + 160.0;
            let fy = (y as f64 - 128.0) / zoom + 128.0;
            let v = 130.0
                + 45.0 * (fx * 0.15).sin() * (fy * 0.12).cos()
                + 30.0 * (fx * 0.04 + fy * 0.05).sin();
            img[y * w + x] = v.round().clamp(0.0, 255.0) as u8;
        }
    }
    let (ox, oy) = (60 + 3 * f as usize, 100);
    for y in oy..oy + 6 {
        img[y * w + ox..y * w + ox + 6].fill(10);
    }
    img
}

#[test]
fn a_zooming_camera_leaves_only_the_moving_object_under_zoom_roll_compensation() {
    let base = CameraParams {
        detector: DetectorParams {
            thresh_min: 12,
            ..DetectorParams::plain()
        },
        chain: ChainParams {
            motion_compensation: true,
            max_shift_px: 16,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    let (w, h) = (320, 256);
    let (prev, curr) = (zooming_frame(4), zooming_frame(5));
    let (p, c) = (GrayRef::new(&prev, w, h, w), GrayRef::new(&curr, w, h, w));
    // Translation only: the zoom leaves the texture all over the difference.
    let mut shift_only = CameraTracker::new(base, 1);
    let dets = shift_only.detect(p, c).unwrap();
    let background: u32 = dets
        .iter()
        .filter(|d| d.tight.x1 < 70 || d.tight.x0 > 90)
        .map(|d| d.pixels)
        .sum();
    assert!(background > 500, "{dets:?}");
    // With zoom and roll: the object alone, where it is.
    let mut zoom_roll = CameraTracker::new(
        CameraParams {
            chain: ChainParams {
                zoom_roll_compensation: true,
                ..base.chain
            },
            ..base
        },
        1,
    );
    let dets = zoom_roll.detect(p, c).unwrap().to_vec();
    let m = zoom_roll.warp().expect("the zoom is compensated");
    assert!((m.scale() - 1.02).abs() < 2e-3, "{m:?}");
    assert_eq!(dets.len(), 1, "{dets:?}");
    let b = dets[0].tight;
    assert!(
        b.x0 >= 70 && b.x1 <= 90 && b.y0 >= 96 && b.y1 <= 110,
        "{b:?}"
    );
}

/// A 4x4 object 30 grey levels darker than a still plain sky that moves one
/// pixel right every sixth frame: whether a track is confirmed within 60
/// frames, and the detections the slow-target difference added.
fn creeping_object(still_baseline_frames: u32) -> (bool, u64) {
    let mut params = CameraParams {
        chain: ChainParams {
            still_baseline_frames,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    params.detector.dilate_iterations = 2;
    params.tracker.confirm_hits = 5;
    params.tracker.tentative_max_missed = 1;
    let cam = run_n_frames(params, 60, |img, f| {
        let x0 = 40 + f as usize / 6;
        for y in 50..54 {
            img[y * 160 + x0..y * 160 + x0 + 4].fill(70);
        }
    });
    let confirmed = cam.tracker().tracks().iter().any(|t| t.id != 0);
    (confirmed, cam.still_added)
}

#[test]
fn an_object_too_slow_for_consecutive_frames_is_confirmed_under_still_baseline_frames() {
    assert_eq!(creeping_object(0), (false, 0));
    let (confirmed, added) = creeping_object(6);
    assert!(confirmed);
    assert!(added > 20, "{added}");
}

#[test]
fn a_panning_camera_gets_no_slow_target_detections() {
    let mut params = CameraParams {
        chain: ChainParams {
            motion_compensation: true,
            max_shift_px: 16,
            still_baseline_frames: 3,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 20;
    let cam = run_n_frames(params, 40, |img, f| {
        for y in 0..120 {
            for x in 0..160 {
                let u = (x + 2 * f as usize) as f64;
                img[y * 160 + x] = (100.0 + 50.0 * (u * 0.2).sin() * (y as f64 * 0.15).cos()) as u8;
            }
        }
    });
    assert_eq!(cam.shift(), (-2, 0));
    assert_eq!(cam.still_added, 0);
}

/// Grey 100 with per-pixel grain of ±3 that changes every frame (a sensor's
/// noise, σ ≈ 2), a dark 6x6 object crossing at rows `top..top + 6`, and
/// rows 60..100 a tree line (columns alternating 80 / 120).
fn grainy_sky(img: &mut [u8], f: u64, top: usize) {
    for (i, p) in img.iter_mut().enumerate() {
        let h = (i as u64 ^ (f << 20)).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 59;
        *p = (97 + (h % 7)) as u8;
    }
    for y in 60..100 {
        for x in 0..160 {
            img[y * 160 + x] = if x % 2 == 0 { 80 } else { 120 };
        }
    }
    let left = 20 + 3 * f as usize;
    for y in top..top + 6 {
        img[y * 160 + left..y * 160 + left + 6].fill(20);
    }
}

#[test]
fn the_clutter_texture_is_counted_beyond_the_cameras_own_grain() {
    let mut params = CameraParams {
        chain: ChainParams {
            clutter_texture: 1.8,
            ..plain_chain()
        },
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 30;
    params.detector.dilate_iterations = 2;
    let confirmed = |cam: &CameraTracker| {
        cam.tracker()
            .tracks()
            .iter()
            .any(|t| t.id != 0 && t.phase == crate::Phase::Confirmed)
    };
    // On the grainy sky the ring's texture (about 2.3) is above 1.8, but it is
    // the grain: the object is confirmed.
    let sky = run_frames(params, |img, f| grainy_sky(img, f, 20));
    assert!(sky.grain() > 1.8, "grain {}", sky.grain());
    assert!(confirmed(&sky));
    // In front of the tree line it is still clutter.
    let trees = run_frames(params, |img, f| grainy_sky(img, f, 75));
    assert!(!confirmed(&trees));
    // Off, both are confirmed: the rule is what holds the second back.
    params.chain.clutter_texture = 0.0;
    assert!(confirmed(&run_frames(params, |img, f| grainy_sky(
        img, f, 75
    ))));
}

#[test]
fn the_difference_threshold_rises_above_a_noisy_sensors_noise_and_stays_on_a_clean_one() {
    let mut params = CameraParams {
        chain: plain_chain(),
        ..CameraParams::plain()
    };
    params.detector.thresh_min = 12;
    params.detector.dilate_iterations = 1;
    // Grain of ±8 grey levels, new every frame (σ ≈ 4.9, a difference σ of
    // 6.9: 12 is 1.7 σ of it), and a dark 6x6 object crossing.
    let noisy = |img: &mut [u8], f: u64| {
        for (i, p) in img.iter_mut().enumerate() {
            let h = (i as u64 ^ (f << 20)).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 59;
            *p = (92 + (h % 17)) as u8;
        }
        let left = 20 + 3 * f as usize;
        for y in 50..56 {
            img[y * 160 + left..y * 160 + left + 6].fill(10);
        }
    };
    let cam = run_frames(params, noisy);
    assert!(cam.thresh() > 30, "threshold {}", cam.thresh());
    // The object is what is found, not the grain.
    let dets = cam.detections();
    assert!(
        !dets.is_empty() && dets.len() <= 2,
        "{} detections",
        dets.len()
    );
    assert!(dets.iter().any(|d| (48..58).contains(&d.tight.y0)));
    // A clean sensor keeps the configured threshold.
    let clean = run_frames(params, |img, f| {
        let left = 20 + 3 * f as usize;
        for y in 50..56 {
            img[y * 160 + left..y * 160 + left + 6].fill(10);
        }
    });
    assert_eq!(clean.thresh(), 12);
}

#[test]
fn the_verifier_sees_the_object_drawn_in_its_own_convention_whatever_boxes_are_reported() {
    use std::sync::{Arc, Mutex};
    let mut params = sky_search_params(0.0);
    params.chain.boxes = BoxConvention {
        scale: 3.0,
        pad_px: 40.0,
    };
    let (w, h) = (160, 120);
    let mut cam = CameraTracker::new(params, 1);
    let seen = Arc::new(Mutex::new(Vec::new()));
    let log = Arc::clone(&seen);
    let view = BoxConvention {
        scale: 1.5,
        pad_px: 4.0,
    };
    cam.set_verifier(
        Box::new(move |_, b| {
            log.lock().unwrap().push(b);
            Some(0.99)
        }),
        view,
    );
    let mut img = vec![150u8; w * h];
    for y in 50..58 {
        img[y * w + 70..y * w + 78].fill(30);
    }
    for f in 0..20u64 {
        let g = GrayRef::new(&img, w, h, w);
        cam.step(Some(g), g, f).unwrap();
    }
    let seen = seen.lock().unwrap();
    assert_eq!(seen.len(), 1, "{seen:?}");
    // The 8x8 object at (70, 50): 1.5 x 8 + 4 = 16 px about its centre, not
    // the reported 3 x 8 + 40 = 64 px.
    let b = seen[0];
    assert!(
        (b[2] - 16.0).abs() < 1.5 && (b[3] - 16.0).abs() < 1.5,
        "{b:?}"
    );
    assert!(
        (b[0] - 66.0).abs() < 1.5 && (b[1] - 46.0).abs() < 1.5,
        "{b:?}"
    );
    let t = &cam.tracker().tracks()[0];
    assert!(
        (cam.report_box(t).2 - 64.0).abs() < 3.0,
        "{:?}",
        cam.report_box(t)
    );
}

#[test]
fn a_camera_measured_still_for_two_seconds_measures_its_motion_on_one_frame_in_four_until_it_moves()
{
    let params = CameraParams {
        chain: ChainParams {
            motion_compensation: true,
            ..ChainParams::plain()
        },
        ..CameraParams::plain()
    };
    let (w, h) = (160, 120);
    // A textured view; from frame 100 on the camera pans 3 px a frame.
    let view = |f: u64| {
        let ox = f.saturating_sub(100) as usize * 3;
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (u, v) = ((x + ox) as u32, y as u32);
                let n =
                    u.wrapping_mul(2_654_435_761) ^ v.wrapping_mul(40_503) ^ (u / 7 * 31 + v / 5);
                img[y * w + x] = 60 + (n % 97) as u8;
            }
        }
        img
    };
    let mut cam = CameraTracker::new(params, 1);
    let mut prev: Option<Vec<u8>> = None;
    let mut seen = Vec::new();
    for f in 0..140 {
        let img = view(f);
        cam.step(
            prev.as_deref().map(|p| GrayRef::new(p, w, h, w)),
            GrayRef::new(&img, w, h, w),
            f,
        )
        .unwrap();
        seen.push((cam.motion_measured(), cam.shift()));
        prev = Some(img);
    }
    // Still: measured on every frame for two seconds, then on one in four.
    assert!(seen[1..=STILL_AFTER_FRAMES as usize]
        .iter()
        .all(|s| s.0 && s.1 == (0, 0)));
    let sparse = &seen[70..100];
    let measured = sparse.iter().filter(|s| s.0).count();
    assert!(
        (7..=8).contains(&measured),
        "{measured} of {} measured",
        sparse.len()
    );
    assert!(sparse.iter().all(|s| s.1 == (0, 0)));
    // The pan is measured within four frames, and from then on every frame.
    let found = (100..104)
        .find(|&f| seen[f].1 != (0, 0))
        .expect("the pan measured within four frames");
    for (f, s) in seen.iter().enumerate().skip(found) {
        assert!(s.0 && s.1 .0.abs() == 3 && s.1 .1 == 0, "frame {f}: {s:?}");
    }
}
