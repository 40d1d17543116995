//! Criterion benchmarks of the hot kernels: the detection chain and its steps at
//! 720p and 1080p for D_I = 15, 30, 40; JV for n = 10, 50, 200, 1000; the Kalman
//! step; the single-frame sky search at 640x512 and 720p; the motion estimate
//! and the zoom warp at 640x512 (the run-based warp against its per-pixel
//! reference, with their ratio); homography and
//! fundamental-matrix RANSAC; rendering of one synthetic frame. The iceoryx2
//! frame hop is in `benches/benches/frame_hop.rs`.
//!
//! `cargo bench -p skywatch-benches`

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use skywatch_assign::Assignment;
use skywatch_benches::frame_pair;
use skywatch_sim::{CameraRenderer, Scene, SceneConfig};
use skywatch_vision::kalman::Kalman;
use skywatch_vision::{Detector, DetectorParams, GrayRef, SkySearch, SkySearchParams};

fn detection(c: &mut Criterion) {
    let mut g = c.benchmark_group("detect");
    for (w, h) in [(1280usize, 720usize), (1920, 1080)] {
        let (a, b) = frame_pair(w as u32, h as u32);
        for di in [15u32, 30, 40] {
            let params = DetectorParams {
                dilate_iterations: di,
                ..Default::default()
            };
            let mut det = Detector::new(params, w, h).unwrap();
            let mut out = Vec::new();
            g.bench_with_input(BenchmarkId::new(format!("{w}x{h}"), di), &di, |bch, _| {
                bch.iter(|| {
                    det.detect(
                        GrayRef::new(&a, w, h, w),
                        GrayRef::new(&b, w, h, w),
                        &mut out,
                    )
                    .unwrap();
                    black_box(out.len())
                })
            });
            // Per-step split of the same chain, printed once.
            det.measure_steps = true;
            let mut sums = [0u64; 3];
            let n = 200;
            for _ in 0..n {
                det.detect(
                    GrayRef::new(&a, w, h, w),
                    GrayRef::new(&b, w, h, w),
                    &mut out,
                )
                .unwrap();
                for (s, v) in sums.iter_mut().zip(det.last_step_ns) {
                    *s += v;
                }
            }
            println!(
                "detect {w}x{h} D_I={di}: threshold {:.1} us, row dilation {:.1} us, column dilation + labelling {:.1} us, {} detections",
                sums[0] as f64 / n as f64 / 1e3,
                sums[1] as f64 / n as f64 / 1e3,
                sums[2] as f64 / n as f64 / 1e3,
                out.len()
            );
            det.measure_steps = false;
        }
    }
    g.finish();
}

fn sky_search(c: &mut Criterion) {
    let mut g = c.benchmark_group("sky_search");
    for (w, h) in [(640usize, 512usize), (1280, 720)] {
        let (_, b) = frame_pair(w as u32, h as u32);
        let mut sky = SkySearch::new(SkySearchParams::default());
        g.bench_function(format!("{w}x{h}"), |bch| {
            bch.iter(|| black_box(sky.candidates(GrayRef::new(&b, w, h, w)).unwrap().len()))
        });
    }
    g.finish();
}

fn motion(c: &mut Criterion) {
    use skywatch_vision::motion::{reference_warp_into, warp_into, MotionEstimator, Similarity};
    use std::time::Instant;
    let mut g = c.benchmark_group("motion_640x512");
    let (w, h) = (640usize, 512usize);
    let (a, b) = frame_pair(w as u32, h as u32);
    let (pa, pb) = (GrayRef::new(&a, w, h, w), GrayRef::new(&b, w, h, w));
    let mut est = MotionEstimator::default();
    g.bench_function("translation", |bch| {
        bch.iter(|| black_box(est.estimate(pa, pb, 48)))
    });
    g.bench_function("similarity", |bch| {
        bch.iter(|| black_box(est.estimate_similarity(pa, pb, 48).1))
    });
    // A 1.5 % zoom with a 0.4° roll about the centre, shifted by (6.5, -3.25).
    let m = Similarity::about_centre(w, h, 1.015, 0.4, (6.5, -3.25));
    let mut out = Vec::with_capacity(w * h);
    g.bench_function("warp", |bch| {
        bch.iter(|| {
            warp_into(pa, pb, &m, &mut out);
            black_box(out[w * h / 2])
        })
    });
    g.bench_function("warp_per_pixel", |bch| {
        bch.iter(|| {
            reference_warp_into(pa, pb, &m, &mut out);
            black_box(out[w * h / 2])
        })
    });
    g.finish();
    // The two warps timed back to back here, and how far apart their pixels are.
    let n = 200;
    let time = |f: &dyn Fn(&mut Vec<u8>), out: &mut Vec<u8>| {
        let t0 = Instant::now();
        for _ in 0..n {
            f(out);
        }
        t0.elapsed().as_secs_f64() / n as f64 * 1e3
    };
    let (mut runs, mut exact) = (Vec::new(), Vec::new());
    let t_runs = time(&|o| warp_into(pa, pb, &m, o), &mut runs);
    let t_exact = time(&|o| reference_warp_into(pa, pb, &m, o), &mut exact);
    let diff: Vec<u8> = runs
        .iter()
        .zip(&exact)
        .map(|(x, y)| x.abs_diff(*y))
        .collect();
    let worst = diff.iter().copied().max().unwrap_or(0);
    let mean = diff.iter().map(|&d| d as f64).sum::<f64>() / diff.len().max(1) as f64;
    let over2 = diff.iter().filter(|&&d| d > 2).count();
    println!(
        "warp 640x512: runs of 8 px {t_runs:.3} ms, per pixel {t_exact:.3} ms ({:.1}x); pixel difference mean {mean:.3}, largest {worst}, {over2} of {} pixels above 2",
        t_exact / t_runs,
        diff.len()
    );
}

fn assignment(c: &mut Criterion) {
    let mut g = c.benchmark_group("jv");
    g.sample_size(10);
    for n in [10usize, 50, 200, 1000] {
        let mut s = 1u64;
        let cost: Vec<f64> = (0..n * n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 33) % 10_000) as f64
            })
            .collect();
        let mut lap = Assignment::default();
        g.bench_with_input(BenchmarkId::from_parameter(n), &n, |b, &n| {
            b.iter(|| black_box(lap.solve(&cost, n, n).unwrap()))
        });
    }
    g.finish();
}

fn kalman(c: &mut Criterion) {
    let mut k = Kalman::new(100.0, 100.0, 10.0, 0.001, 1.0, 100.0);
    let mut t = 0.0;
    c.bench_function("kalman predict+update", |b| {
        b.iter(|| {
            t += 1.0;
            k.predict();
            k.update(100.0 + 2.0 * t, 100.0 - t);
            black_box(k.position())
        })
    });
}

fn render(c: &mut Criterion) {
    let scene = Scene::new(&SceneConfig {
        cameras: 1,
        ..Default::default()
    })
    .unwrap();
    let r = CameraRenderer::new(&scene, 0).unwrap();
    let mut buf = vec![0u8; 1280 * 720];
    let mut f = 0;
    c.bench_function("sim render 1280x720", |b| {
        b.iter(|| {
            f += 1;
            r.render(f, &mut buf, 1280);
            black_box(buf[0])
        })
    });
}

fn ransac(c: &mut Criterion) {
    use nalgebra::Point2;
    // Correspondences of 3D points seen by two cameras, a quarter of them wrong.
    let mut s = 7u64;
    let mut unit = || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (s >> 11) as f64 / (1u64 << 53) as f64
    };
    let (mut a, mut b) = (Vec::new(), Vec::new());
    for i in 0..200 {
        let (x, y, z) = (
            unit() * 100.0 - 50.0,
            unit() * 60.0 - 30.0,
            200.0 + unit() * 80.0,
        );
        a.push(Point2::new(1000.0 * x / z + 640.0, 1000.0 * y / z + 360.0));
        let (c, sn) = (0.4f64.cos(), 0.4f64.sin());
        let (x2, z2) = (c * (x - 60.0) - sn * z, sn * (x - 60.0) + c * z);
        let p = Point2::new(1000.0 * x2 / z2 + 640.0, 1000.0 * y / z2 + 360.0);
        b.push(if i % 4 == 0 {
            Point2::new(unit() * 1280.0, unit() * 720.0)
        } else {
            p
        });
    }
    let mut g = c.benchmark_group("ransac");
    g.bench_function("homography 200 pts x 120 iterations", |bch| {
        bch.iter(|| black_box(skywatch_geometry::fit_homography(&a, &b, 3.0, 120, 1).ok()))
    });
    g.bench_function("fundamental 200 pts x 120 iterations", |bch| {
        bch.iter(|| black_box(skywatch_geometry::fit_fundamental(&a, &b, 1.5, 120, 1).ok()))
    });
    g.finish();
}

criterion_group!(benches, detection, sky_search, motion, assignment, kalman, render, ransac);
criterion_main!(benches);
