//! `bench camera`: one camera's per-frame chain on a real video, variant by
//! variant.
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Result};
use serde::Serialize;
use skywatch_runtime::stats::Percentiles;
use skywatch_runtime::LatencyHistogram;
use skywatch_vision::GrayRef;

#[derive(Debug, Serialize)]
struct ChainTiming {
    name: String,
    mean_ms: f64,
    #[serde(flatten)]
    percentiles: Percentiles,
}

fn chain_timing(name: &str, h: &LatencyHistogram) -> ChainTiming {
    ChainTiming {
        name: name.to_string(),
        mean_ms: h.histogram().mean() / 1000.0,
        percentiles: Percentiles::of(h.histogram()),
    }
}

/// `skywatch bench camera VIDEO`: the tracker stage's per-frame chain
/// ([`skywatch_vision::CameraTracker`]) over the decoded frames of a video, timed
/// per frame on this thread: with the configured sky search (and its search frames
/// alone) when it is on, with zoom-and-roll compensation, with translation-only
/// motion compensation, with the configured slow-target difference left out and
/// on a camera taken as still (when it is on), without any, and the two motion
/// estimates alone.
#[expect(
    clippy::too_many_lines,
    reason = "one benchmark: each stage of the moving-camera chain timed over the same frames, then the report"
)]
pub fn camera(video: &Path, config: Option<&Path>, passes: usize, json: bool) -> Result<i32> {
    use skywatch_media::video::GrayVideo;
    use skywatch_vision::motion::MotionEstimator;
    use skywatch_vision::CameraTracker;
    let cfg = crate::datasets::halmstad::halmstad_config(config)?;
    let path = video.display().to_string();
    let mut v = GrayVideo::open(&cfg.capture.ffmpeg, &cfg.capture.ffprobe, &path)?;
    let (w, h) = (v.width, v.height);
    let mut frames = Vec::new();
    loop {
        let mut f = vec![0u8; w * h];
        if !v.next_frame(&mut f)? {
            break;
        }
        frames.push(f);
    }
    if frames.len() < 2 {
        bail!("{path}: fewer than two frames");
    }
    let passes = passes.max(1);
    let mut with = cfg.camera_params();
    with.chain.motion_compensation = true;
    // The chain without compensation leaves out the slow-target difference too
    // (it would run on every frame, as for a camera known to be still: its own
    // variant below).
    let without = skywatch_vision::CameraParams {
        chain: skywatch_vision::ChainParams {
            motion_compensation: false,
            still_baseline_frames: 0,
            ..with.chain
        },
        ..with
    };
    fn gray(f: &[u8], w: usize, h: usize) -> GrayRef<'_> {
        GrayRef::new(f, w, h, w)
    }
    let mut results = Vec::new();
    // The configured sky search (every N-th frame, candidates checked by the
    // classifier's model) on top of motion compensation, its search frames
    // alone, then the chain without it.
    let every = cfg.tracker_stage.chain.sky_search.every_frames as u64;
    let sky = every > 0;
    let mut checks = 0;
    let translation = skywatch_vision::CameraParams {
        chain: skywatch_vision::ChainParams {
            zoom_roll_compensation: false,
            ..with.chain
        },
        ..with
    };
    let zoom_roll = skywatch_vision::CameraParams {
        chain: skywatch_vision::ChainParams {
            zoom_roll_compensation: true,
            ..with.chain
        },
        ..with
    };
    let mut variants = vec![
        ("with zoom and roll compensation", zoom_roll, false),
        ("with motion compensation (translation)", translation, false),
    ];
    if sky {
        variants.insert(0, ("with sky search", with, true));
    }
    if with.chain.still_baseline_frames > 0 {
        variants.push((
            "with zoom and roll, without the slow-target difference",
            skywatch_vision::CameraParams {
                chain: skywatch_vision::ChainParams {
                    still_baseline_frames: 0,
                    ..zoom_roll.chain
                },
                ..zoom_roll
            },
            false,
        ));
        variants.push((
            "still camera: no compensation, slow-target difference on every frame",
            skywatch_vision::CameraParams {
                chain: skywatch_vision::ChainParams {
                    still_baseline_frames: with.chain.still_baseline_frames,
                    ..without.chain
                },
                ..without
            },
            false,
        ));
    }
    variants.push(("without", without, false));
    for (name, params, verified) in variants {
        let mut hist = LatencyHistogram::new(name);
        let mut search_hist = LatencyHistogram::new("sky search frames");
        let mut checked = 0;
        for _ in 0..passes {
            let mut cam = CameraTracker::new(params, 1);
            if verified {
                if let Some((v, view)) = skywatch_stage::sky_verifier(&cfg)? {
                    cam.set_verifier(v, view);
                }
            }
            for (i, pair) in frames.windows(2).enumerate() {
                let seq = i as u64 + 1;
                let t = Instant::now();
                cam.step(Some(gray(&pair[0], w, h)), gray(&pair[1], w, h), seq)?;
                let ns = t.elapsed().as_nanos() as u64;
                hist.record_ns(ns);
                if verified && seq.is_multiple_of(every) {
                    search_hist.record_ns(ns);
                }
            }
            checked += cam.sky_checked;
        }
        results.push(chain_timing(name, &hist));
        if verified {
            results.push(chain_timing(
                &format!("  search frames (1/{every})"),
                &search_hist,
            ));
            checks = checked;
        }
    }
    let mut est = MotionEstimator::default();
    let max_shift = i32::try_from(with.chain.max_shift_px).unwrap_or(i32::MAX);
    // The two motion estimates alone, over every consecutive pair.
    for (name, similarity) in [
        ("motion estimate alone", false),
        ("zoom and roll estimate alone", true),
    ] {
        let mut hist = LatencyHistogram::new(name);
        for _ in 0..passes {
            for pair in frames.windows(2) {
                let (p, c) = (gray(&pair[0], w, h), gray(&pair[1], w, h));
                let t = Instant::now();
                if similarity {
                    std::hint::black_box(est.estimate_similarity(p, c, max_shift));
                } else {
                    std::hint::black_box(est.estimate(p, c, max_shift));
                }
                hist.record_ns(t.elapsed().as_nanos() as u64);
            }
        }
        results.push(chain_timing(name, &hist));
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "video": path, "width": w, "height": h, "frames": frames.len(),
                "passes": passes, "timings": results, "sky_search_checks": checks,
            }))?
        );
        return Ok(0);
    }
    println!(
        "{path}: {w}x{h}, {} frames x {passes} passes, one thread",
        frames.len()
    );
    // The label column as wide as the longest label.
    let label = results
        .iter()
        .map(|r| r.name.chars().count())
        .max()
        .unwrap_or(0)
        .max("per frame (ms)".len());
    println!(
        "{:<label$} {:>8} {:>8} {:>8} {:>8}",
        "per frame (ms)", "mean", "p50", "p99", "max"
    );
    for r in &results {
        println!(
            "{:<label$} {:>8.3} {:>8.3} {:>8.3} {:>8.3}",
            r.name, r.mean_ms, r.percentiles.p50, r.percentiles.p99, r.percentiles.max
        );
    }
    if sky {
        println!("sky search: {checks} model checks (candidates and tentative tracks) over {passes} passes");
    }
    let mean_of = |name: &str| {
        results
            .iter()
            .find(|r| r.name == name)
            .map_or(f64::NAN, |r| r.mean_ms)
    };
    let without = mean_of("without").max(1e-9);
    println!(
        "motion compensation costs {:.2}x the chain without it (translation), {:.2}x with zoom and roll",
        mean_of("with motion compensation (translation)") / without,
        mean_of("with zoom and roll compensation") / without
    );
    Ok(0)
}
