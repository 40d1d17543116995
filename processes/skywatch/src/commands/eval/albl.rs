//! `eval albl`: the ALBL cameras' labels replayed through the tracker and the
//! association, with copies of the flight; geometry and identity scores.
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

use anyhow::{bail, Result};
use nalgebra::{Matrix3, Point2};
use serde::Serialize;
use skywatch_config::PipelineConfig;
use skywatch_contract::{TrackLifecycle, TrackState};
use skywatch_eval::{mot_metrics, pack_frame, MotRow};
use skywatch_geometry::{sampson_error, transfer_error};
use skywatch_matching::{MatcherParams, Mode, SyncMatcher, TrackKey};
use skywatch_vision::{Measurement, Phase, Tracker};

use crate::datasets::albl::{load, Camera, BOX};

#[derive(Debug, Serialize)]
pub struct PairReport {
    pub camera: u32,
    pub model: String,
    /// Alpha against camera 0 the held-out correspondences are timed with.
    pub pairing_alpha: f64,
    pub geometry_learned: bool,
    pub held_out_points: usize,
    pub sampson_median_px: Option<f64>,
    pub sampson_p90_px: Option<f64>,
    pub consistent: bool,
    pub estimated_offset_ms: Option<f64>,
    /// Whether the matcher follows a drifting time offset for the pair, the
    /// slope of the line through its learned offsets (ms per s of the run) and
    /// the standard error of that slope.
    pub clock_drifts: bool,
    pub clock_drift_ms_per_s: Option<f64>,
    pub clock_drift_sigma_ms_per_s: Option<f64>,
    /// Reference: a fundamental matrix fitted by RANSAC to the ground-truth
    /// correspondences of the first half, on the same held-out frames.
    pub oracle_median_px: Option<f64>,
    pub oracle_p90_px: Option<f64>,
    /// A homography fitted by RANSAC to the same correspondences: median and p90
    /// transfer error on the held-out frames, px.
    pub oracle_h_median_px: Option<f64>,
    pub oracle_h_p90_px: Option<f64>,
}

#[derive(Debug, Serialize)]
pub struct AlblReport {
    pub data: String,
    pub copies: usize,
    pub shift_s: f64,
    pub mode: String,
    pub mct_idf1: f64,
    pub mct_idp: f64,
    pub mct_idr: f64,
    pub mct_idsw: u64,
    /// Multi-camera IDF1 over the consistent cameras only.
    pub mct_idf1_consistent: f64,
    pub sct_idf1: BTreeMap<u32, f64>,
    pub pairs: Vec<PairReport>,
}

/// Runs the evaluation.
#[expect(
    clippy::too_many_lines,
    reason = "one evaluation: copies, replay, scoring and the report share the loaded dataset"
)]
pub fn run(
    data: &Path,
    copies: usize,
    shift_s: f64,
    config: Option<&Path>,
    mode: Mode,
    quiet: bool,
) -> Result<AlblReport> {
    if copies == 0 || copies > 20 {
        bail!("--copies must be 1..=20");
    }
    let cfg = match config {
        Some(p) => PipelineConfig::load(p)?,
        None => PipelineConfig::default(),
    };
    let cams = load(data)?;
    let fps0 = cams[0].fps;
    // Time (s, camera-0 time line) of frame j of a camera.
    let time_of = |c: &Camera, j: i64| (j as f64 - c.beta) / c.alpha / fps0;
    let mut params: MatcherParams = cfg.matcher;
    params.mode = mode;
    params.reference_camera = cams[0].id;
    params.learn_geometry = true;
    let frame_ns = (1e9 / 30.0) as u64;

    // Per camera, per frame: detections of every copy (box around the label).
    struct Frame {
        t_ns: u64,
        cam: usize,
        frame: i64,
        dets: Vec<(usize, f64, f64)>, // copy, x, y
    }
    let mut frames = Vec::new();
    let mut gt: Vec<MotRow> = Vec::new();
    let mut t_end: f64 = 0.0;
    for (ci, c) in cams.iter().enumerate() {
        let (Some(&j0), Some(&j1)) = (c.labels.keys().next(), c.labels.keys().next_back()) else {
            continue;
        };
        let frames_per_s = c.alpha * fps0;
        let shift_frames = (shift_s * frames_per_s).round() as i64;
        for j in j0..=j1 + shift_frames * (copies as i64 - 1) {
            let t = time_of(c, j);
            if t < 0.0 {
                continue;
            }
            let mut dets = Vec::new();
            for copy in 0..copies {
                if let Some(&(x, y)) = c.labels.get(&(j - shift_frames * copy as i64)) {
                    dets.push((copy, x, y));
                    gt.push(MotRow {
                        frame: pack_frame(c.id, j as u64 + 1),
                        id: copy as u64 + 1,
                        x: x - BOX / 2.0,
                        y: y - BOX / 2.0,
                        w: BOX,
                        h: BOX,
                        conf: 1.0,
                        class: 3,
                    });
                }
            }
            t_end = t_end.max(t);
            frames.push(Frame {
                t_ns: (t * 1e9) as u64,
                cam: ci,
                frame: j,
                dets,
            });
        }
    }
    frames.sort_by_key(|f| (f.t_ns, f.cam));
    let learn_until_ns = (t_end * 0.5 * 1e9) as u64;

    let mut trackers: Vec<Tracker> = cams.iter().map(|_| Tracker::new(cfg.tracker, 1)).collect();
    let mut sm = SyncMatcher::new(params, frame_ns);
    let mut excluded: HashSet<u32> = HashSet::new();
    let mut results: Vec<MotRow> = Vec::new();
    let mut local: BTreeMap<u32, Vec<MotRow>> = BTreeMap::new();
    let mut next_round = 0u64;
    let round_ns = params.every_frames as u64 * frame_ns;
    let mut frozen = false;
    let mut meas = Vec::new();
    let mut states = Vec::new();
    let bar = crate::progress::bar(
        frames.len(),
        "{bar:40} {pos}/{len} camera frames  {elapsed} (eta {eta})",
        quiet,
    );
    for (n, f) in frames.iter().enumerate() {
        if n % 1000 == 0 {
            bar.set_position(n as u64);
        }
        let cam = &cams[f.cam];
        meas.clear();
        for &(_, x, y) in &f.dets {
            meas.push(Measurement {
                x: (x - BOX / 2.0) as f32,
                y: (y - BOX / 2.0) as f32,
                w: BOX as f32,
                h: BOX as f32,
                score: 1.0,
                clutter: false,
                verified: false,
                head: false,
            });
        }
        let tr = &mut trackers[f.cam];
        tr.step(f.frame.max(0) as u64, &meas);
        states.clear();
        for t in tr.tracks() {
            if t.phase != Phase::Confirmed {
                continue;
            }
            let (x, y, w, h) = t.bbox();
            states.push(TrackState {
                local_id: t.id,
                state: TrackLifecycle::Confirmed as u32,
                x,
                y,
                w,
                h,
                missed: t.missed,
                ..TrackState::default()
            });
            local.entry(cam.id).or_default().push(MotRow {
                frame: pack_frame(cam.id, f.frame as u64 + 1),
                id: t.id,
                x: x as f64,
                y: y as f64,
                w: w as f64,
                h: h as f64,
                conf: 1.0,
                class: -1,
            });
        }
        if !excluded.contains(&cam.id) {
            sm.store.add_batch(cam.id, f.t_ns, &states);
        }
        if f.t_ns >= next_round {
            next_round = f.t_ns + round_ns;
            if !frozen && f.t_ns > learn_until_ns {
                frozen = true;
                sm.params.learn_geometry = false;
                // Cameras whose learned geometry does not explain its own
                // correspondences are left out from here on (the h mode learns
                // nothing).
                if mode == Mode::F {
                    for c in cams.iter().skip(1) {
                        let err = sm.geometry.learned_error.get(&(cams[0].id, c.id)).copied();
                        if err.is_none_or(|e| e > 3.0 * sm.params.f_threshold_px) {
                            excluded.insert(c.id);
                        }
                    }
                }
                sm.store.tracks.retain(|k, _| !excluded.contains(&k.camera));
            }
            sm.round(f.t_ns);
        }
        // As in the matcher process, lone tracks get their ids on every batch, not
        // only in rounds.
        sm.assign_lonely(f.t_ns);
        for s in &states {
            let key = TrackKey {
                camera: cam.id,
                local_id: s.local_id,
            };
            if let Some(g) = sm.book.gid(&key) {
                results.push(MotRow {
                    frame: pack_frame(cam.id, f.frame as u64 + 1),
                    id: g,
                    x: s.x as f64,
                    y: s.y as f64,
                    w: s.w as f64,
                    h: s.h as f64,
                    conf: 1.0,
                    class: -1,
                });
            }
        }
    }
    bar.finish_and_clear();
    let m = mot_metrics(&gt, &results, 0.5);
    let consistent_gt: Vec<MotRow> = gt
        .iter()
        .filter(|r| !excluded.contains(&((r.frame >> 32) as u32)))
        .copied()
        .collect();
    let consistent_res: Vec<MotRow> = results
        .iter()
        .filter(|r| !excluded.contains(&((r.frame >> 32) as u32)))
        .copied()
        .collect();
    let mc = mot_metrics(&consistent_gt, &consistent_res, 0.5);
    if let Ok(dir) = std::env::var("SKYWATCH_ALBL_DUMP") {
        let _ = std::fs::create_dir_all(&dir);
        let dump = |name: &str, rows: &[MotRow]| {
            let mut text = String::new();
            for r in rows {
                text.push_str(&format!(
                    "{},{},{:.2},{:.2},{:.2},{:.2},1,-1,-1,-1\n",
                    r.frame & 0xFFFF_FFFF,
                    r.id,
                    r.x,
                    r.y,
                    r.w,
                    r.h
                ));
            }
            let _ = std::fs::write(Path::new(&dir).join(name), text);
        };
        for c in &cams {
            let g: Vec<MotRow> = gt
                .iter()
                .filter(|r| (r.frame >> 32) as u32 == c.id)
                .copied()
                .collect();
            dump(&format!("gt{}.txt", c.id), &g);
            dump(
                &format!("local{}.txt", c.id),
                local.get(&c.id).map(Vec::as_slice).unwrap_or(&[]),
            );
            let r: Vec<MotRow> = results
                .iter()
                .filter(|r| (r.frame >> 32) as u32 == c.id)
                .copied()
                .collect();
            dump(&format!("global{}.txt", c.id), &r);
        }
    }
    let mut sct = BTreeMap::new();
    for c in &cams {
        let g: Vec<MotRow> = gt
            .iter()
            .filter(|r| (r.frame >> 32) as u32 == c.id)
            .copied()
            .collect();
        let r = local.get(&c.id).cloned().unwrap_or_default();
        sct.insert(c.id, mot_metrics(&g, &r, 0.5).idf1);
    }
    // Held-out Sampson errors: ground-truth correspondences of the second half.
    let ref_cam = &cams[0];
    let mut pairs = Vec::new();
    for c in cams.iter().skip(1) {
        let f = sm.geometry.fundamental.get(&(ref_cam.id, c.id));
        let clock = sm.geometry.clock.get(&(ref_cam.id, c.id));
        // Ground-truth correspondences, split into the learning half and the
        // held-out half.
        let (mut fit_a, mut fit_b, mut held) = (Vec::new(), Vec::new(), Vec::new());
        for (&j, &(x, y)) in &c.labels {
            let t = time_of(c, j);
            let i = (j as f64 - c.beta) / c.pairing_alpha;
            let ir = i.round();
            if (i - ir).abs() > 0.25 {
                continue;
            }
            if let Some(&(xr, yr)) = ref_cam.labels.get(&(ir as i64)) {
                let (pa, pb) = (Point2::new(xr, yr), Point2::new(x, y));
                if t * 1e9 <= learn_until_ns as f64 {
                    fit_a.push(pa);
                    fit_b.push(pb);
                } else {
                    held.push((pa, pb));
                }
            }
        }
        // Errors of a model on the held-out correspondences, sorted.
        let held_out =
            |model: Option<&Matrix3<f64>>,
             err: fn(&Matrix3<f64>, &Point2<f64>, &Point2<f64>) -> f64| {
                let mut v: Vec<f64> = model.map_or_else(Vec::new, |m| {
                    held.iter().map(|(a, b)| err(m, a, b)).collect()
                });
                v.sort_by(|a, b| a.total_cmp(b));
                v
            };
        let errs = held_out(f, sampson_error);
        let fitted_f = skywatch_geometry::fit_fundamental(&fit_a, &fit_b, 2.0, 1000, 3).ok();
        let oracle = held_out(fitted_f.as_ref().map(|fit| &fit.model), sampson_error);
        // The same for a homography: targets flying in 3D lie on no plane, so
        // its transfer error shows how little a homography explains.
        let fitted_h = skywatch_geometry::fit_homography(&fit_a, &fit_b, 4.0, 1000, 3).ok();
        let oracle_h = held_out(fitted_h.as_ref().map(|fit| &fit.model), transfer_error);
        let pick_of =
            |v: &[f64], q: f64| (!v.is_empty()).then(|| v[((v.len() - 1) as f64 * q) as usize]);
        let pick = |q: f64| pick_of(&errs, q);
        pairs.push(PairReport {
            camera: c.id,
            model: c.model.clone(),
            pairing_alpha: c.pairing_alpha,
            geometry_learned: f.is_some(),
            held_out_points: errs.len(),
            sampson_median_px: pick(0.5),
            sampson_p90_px: pick(0.9),
            consistent: !excluded.contains(&c.id),
            estimated_offset_ms: sm
                .geometry
                .offset_ns
                .get(&(ref_cam.id, c.id))
                .map(|o| *o as f64 / 1e6),
            clock_drifts: clock.is_some_and(|c| c.drifting()),
            clock_drift_ms_per_s: clock.map(|c| c.fitted_drift * 1e3),
            clock_drift_sigma_ms_per_s: clock.map(|c| c.drift_sigma * 1e3),
            oracle_median_px: pick_of(&oracle, 0.5),
            oracle_p90_px: pick_of(&oracle, 0.9),
            oracle_h_median_px: pick_of(&oracle_h, 0.5),
            oracle_h_p90_px: pick_of(&oracle_h, 0.9),
        });
    }
    Ok(AlblReport {
        data: data.display().to_string(),
        copies,
        shift_s,
        mode: match mode {
            Mode::H => "h (per track pair)".into(),
            _ => "f (learned)".into(),
        },
        mct_idf1: m.idf1,
        mct_idp: m.idp,
        mct_idr: m.idr,
        mct_idsw: m.idsw,
        mct_idf1_consistent: mc.idf1,
        sct_idf1: sct,
        pairs,
    })
}

/// Prints the report as a table.
pub fn print(r: &AlblReport) {
    println!(
        "{} with {} copies shifted by {:.0} s, association mode {}",
        r.data, r.copies, r.shift_s, r.mode
    );
    println!(
        "multi-camera IDF1 {:.3} (IDP {:.3}, IDR {:.3}, IDSW {}); over consistent cameras {:.3}",
        r.mct_idf1, r.mct_idp, r.mct_idr, r.mct_idsw, r.mct_idf1_consistent
    );
    println!(
        "pair    model               alpha     learned  held-out  Sampson median     p90  offset ms  drift ms/s (±)  consistent  GT-fitted median    p90  GT-fitted H median     p90"
    );
    for p in &r.pairs {
        let f = |v: Option<f64>| v.map(|x| format!("{x:.2}")).unwrap_or_else(|| "-".into());
        println!(
            "0-{:<4}  {:<18}  {:<8.6}  {:<7}  {:>8}  {:>14}  {:>6}  {:>9}  {:>14}  {:<10}  {:>16}  {:>6}  {:>18}  {:>6}",
            p.camera,
            p.model,
            p.pairing_alpha,
            p.geometry_learned,
            p.held_out_points,
            f(p.sampson_median_px),
            f(p.sampson_p90_px),
            f(p.estimated_offset_ms),
            match (p.clock_drift_ms_per_s, p.clock_drift_sigma_ms_per_s) {
                (Some(d), Some(s)) =>
                    format!("{d:.2} ({s:.2}){}", if p.clock_drifts { "*" } else { "" }),
                _ => "-".into(),
            },
            p.consistent,
            f(p.oracle_median_px),
            f(p.oracle_p90_px),
            f(p.oracle_h_median_px),
            f(p.oracle_h_p90_px)
        );
    }
    let sct: Vec<String> = r
        .sct_idf1
        .iter()
        .map(|(c, v)| format!("cam{c} {v:.3}"))
        .collect();
    println!("single-camera IDF1: {}", sct.join(", "));
}
