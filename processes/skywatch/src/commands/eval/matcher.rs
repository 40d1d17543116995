//! `skywatch eval matcher --run RUN_DIR`: replays the track batches a run recorded
//! (`pipeline.record_tracks`, `tracks/cam<N>.csv`) through the cross-camera
//! association in capture-time order, the way the matcher process sees them, and
//! scores the global ids against the run's ground truth (multi-camera IDF1). The
//! same local tracks under every association mode give the Table-1 comparison of
//! seed 000 without the timing noise of live runs; the upper bound is what a
//! perfect association of these local tracks would score (each local track given
//! the identity of the object it covers most).
use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::BufRead;
use std::path::Path;

use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_config::PipelineConfig;
use skywatch_contract::{parse_track_record, TrackLifecycle, TrackState};
use skywatch_eval::{mot_metrics, pack_frame, read_mot, MotRow};
use skywatch_matching::{MatcherParams, Mode, PairGeometry, SyncMatcher, TrackKey};
use skywatch_runtime::RunDir;

/// One recorded batch: camera, sequence, capture time, its tracks.
struct Batch {
    camera: u32,
    sequence: u64,
    capture_ns: u64,
    tracks: Vec<TrackState>,
}

#[derive(Debug, Serialize)]
pub struct ModeResult {
    pub mode: String,
    pub idf1: f64,
    pub idp: f64,
    pub idr: f64,
    pub idsw: u64,
    pub global_ids: usize,
    /// Association time per round, ms (p50, p99, max).
    pub round_ms_p50: f64,
    pub round_ms_p99: f64,
    pub round_ms_max: f64,
    /// Synthetic runs, f modes: the learned geometry against the scene's truth.
    pub geometry: Vec<GeometryCheck>,
}

#[derive(Debug, Serialize)]
pub struct MatcherReport {
    pub run: String,
    pub cameras: usize,
    pub batches: usize,
    /// Local track ids as global ids (no association at all).
    pub no_association_idf1: f64,
    /// Every local track given the identity of the object it covers most.
    pub upper_bound_idf1: f64,
    pub modes: Vec<ModeResult>,
}

fn read_batches(path: &Path) -> Result<Vec<Batch>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut out: Vec<Batch> = Vec::new();
    for (n, line) in std::io::BufReader::new(file).lines().enumerate() {
        let line = line.with_context(|| format!("reading {}", path.display()))?;
        if n == 0 || line.trim().is_empty() {
            continue;
        }
        let r = parse_track_record(&line)
            .map_err(|e| anyhow::anyhow!("{} line {}: {e}", path.display(), n + 1))?;
        match out.last_mut() {
            Some(b)
                if b.camera == r.camera
                    && b.sequence == r.sequence
                    && b.capture_ns == r.capture_mono_ns =>
            {
                b.tracks.push(r.track)
            }
            _ => out.push(Batch {
                camera: r.camera,
                sequence: r.sequence,
                capture_ns: r.capture_mono_ns,
                tracks: vec![r.track],
            }),
        }
    }
    Ok(out)
}

/// Result rows of one camera as the monitor writes them: confirmed, matched this
/// frame, with the id `id_of` gives.
fn rows(
    batches: &[Batch],
    id_of: &mut dyn FnMut(&Batch, &TrackState) -> Option<u64>,
) -> Vec<MotRow> {
    let mut out = Vec::new();
    for b in batches {
        for t in &b.tracks {
            if t.state != TrackLifecycle::Confirmed as u32 || t.missed != 0 {
                continue;
            }
            if let Some(id) = id_of(b, t) {
                out.push(MotRow {
                    frame: pack_frame(b.camera, b.sequence + 1),
                    id,
                    x: t.x as f64,
                    y: t.y as f64,
                    w: t.w as f64,
                    h: t.h as f64,
                    conf: 1.0,
                    class: -1,
                });
            }
        }
    }
    out
}

/// Replays every batch (in capture-time order) through the association with
/// `params`; returns the result rows with global ids and the round times.
fn replay(
    batches: &[&Batch],
    params: &MatcherParams,
    fps: f64,
) -> (Vec<MotRow>, Vec<f64>, PairGeometry) {
    let frame_ns = (1e9 / fps) as u64;
    let round_ns = params.every_frames.max(1) as u64 * frame_ns;
    let mut m = SyncMatcher::new(*params, frame_ns);
    let mut newest = 0u64;
    let mut next_round = 0u64;
    let mut round_ms = Vec::new();
    let mut out = Vec::new();
    for b in batches {
        m.store.add_batch(b.camera, b.capture_ns, &b.tracks);
        newest = newest.max(b.capture_ns);
        if next_round == 0 {
            next_round = newest + round_ns;
        }
        if newest >= next_round {
            next_round = newest + round_ns;
            round_ms.push(m.round(newest) as f64 / 1e6);
        }
        // The matcher process gives lone tracks their ids on every batch.
        m.assign_lonely(newest);
        out.extend(rows(std::slice::from_ref(*b), &mut |b, t| {
            m.book.gid(&TrackKey {
                camera: b.camera,
                local_id: t.local_id,
            })
        }));
    }
    (out, round_ms, m.geometry)
}

/// The learned geometry of one camera pair checked against the synthetic scene.
#[derive(Debug, Serialize)]
pub struct GeometryCheck {
    pub camera: u32,
    pub offset_ms: Option<f64>,
    /// The offset that puts equal scene times together (from the scene's camera
    /// offsets and the recorded capture times).
    pub true_offset_ms: Option<f64>,
    /// Sampson error of the targets' true simultaneous positions, px.
    pub sampson_median_px: Option<f64>,
    pub sampson_p90_px: Option<f64>,
}

/// Sampson errors of the true positions of every target (sampled every 0.1 s over
/// `seconds`) under the learned fundamental matrix of each pair.
fn check_geometry(
    scene: &skywatch_sim::Scene,
    reference: u32,
    geometry: &PairGeometry,
    seconds: f64,
    base_ns: &HashMap<u32, f64>,
) -> Vec<GeometryCheck> {
    let mut out = Vec::new();
    let Some(cam_ref) = scene.cameras.get(reference as usize) else {
        return out;
    };
    fn inside(
        c: &skywatch_sim::CameraModel,
        p: &nalgebra::Vector3<f64>,
    ) -> Option<(f64, f64, f64)> {
        c.project(p)
            .filter(|&(u, v, _)| u >= 0.0 && v >= 0.0 && u < c.width as f64 && v < c.height as f64)
    }
    for (ci, cam) in scene.cameras.iter().enumerate() {
        if ci as u32 == reference {
            continue;
        }
        let mut errs = Vec::new();
        if let Some(f) = geometry.fundamental.get(&(reference, ci as u32)) {
            for k in 0..(seconds * 10.0) as usize {
                for tg in &scene.targets {
                    let Some((p, _)) = tg.state(k as f64 / 10.0) else {
                        continue;
                    };
                    if let (Some(a), Some(b)) = (inside(cam_ref, &p), inside(cam, &p)) {
                        errs.push(skywatch_geometry::sampson_error(
                            f,
                            &nalgebra::Point2::new(a.0, a.1),
                            &nalgebra::Point2::new(b.0, b.1),
                        ));
                    }
                }
            }
        }
        errs.sort_by(|a, b| a.total_cmp(b));
        let q = |q: f64| (!errs.is_empty()).then(|| errs[((errs.len() - 1) as f64 * q) as usize]);
        out.push(GeometryCheck {
            camera: ci as u32,
            offset_ms: geometry
                .offset_ns
                .get(&(reference, ci as u32))
                .map(|o| *o as f64 / 1e6),
            true_offset_ms: match (base_ns.get(&reference), base_ns.get(&(ci as u32))) {
                (Some(b0), Some(bc)) => Some(
                    (b0 - bc
                        + (cam.offset_frames - cam_ref.offset_frames) as f64 * 1e9
                            / scene.config.fps)
                        / 1e6,
                ),
                _ => None,
            },
            sampson_median_px: q(0.5),
            sampson_p90_px: q(0.9),
        });
    }
    out
}

#[expect(
    clippy::too_many_lines,
    reason = "one replay per affinity mode, then the report"
)]
pub fn run(
    run_dir: &Path,
    modes: &[Mode],
    all_pairs: Option<bool>,
    write: Option<&Path>,
    quiet: bool,
) -> Result<MatcherReport> {
    let rd = RunDir::new(run_dir);
    let cfg = PipelineConfig::load(&rd.config())
        .with_context(|| format!("{}: not a run folder", run_dir.display()))?;
    let tracks_dir = run_dir.join("tracks");
    if !tracks_dir.is_dir() {
        bail!(
            "{} has no recorded tracks (run with pipeline.record_tracks = true; the demo does)",
            run_dir.display()
        );
    }
    let mut per_camera: BTreeMap<u32, Vec<Batch>> = BTreeMap::new();
    let mut gt: Vec<MotRow> = Vec::new();
    for cam in cfg.cameras() {
        let path = tracks_dir.join(format!("cam{}.csv", cam.id));
        if !path.exists() {
            continue;
        }
        let gt_path = rd.gt(cam.id);
        let g = read_mot(&gt_path, true)
            .with_context(|| format!("ground truth of camera {}", cam.id))?;
        gt.extend(g.into_iter().map(|r| MotRow {
            frame: pack_frame(cam.id, r.frame),
            ..r
        }));
        per_camera.insert(cam.id, read_batches(&path)?);
    }
    if per_camera.len() < 2 {
        bail!(
            "{}: recorded tracks of {} camera(s); the association needs two or more",
            run_dir.display(),
            per_camera.len()
        );
    }
    // Capture time of sequence 0 per camera (median over the batches).
    let frame_ns = 1e9 / cfg.scene.fps;
    let base_ns: HashMap<u32, f64> = per_camera
        .iter()
        .map(|(c, bs)| {
            let mut v: Vec<f64> = bs
                .iter()
                .map(|b| b.capture_ns as f64 - b.sequence as f64 * frame_ns)
                .collect();
            v.sort_by(|a, b| a.total_cmp(b));
            (*c, v.get(v.len() / 2).copied().unwrap_or(0.0))
        })
        .collect();
    let mut all: Vec<&Batch> = per_camera.values().flatten().collect();
    all.sort_by_key(|b| (b.capture_ns, b.camera));

    // Local ids as global ids: distinct per camera, never shared.
    let mut local_rows = Vec::new();
    for bs in per_camera.values() {
        local_rows.extend(rows(bs, &mut |b, t| {
            Some(((b.camera as u64) << 40) | t.local_id)
        }));
    }
    let none = mot_metrics(&gt, &local_rows, 0.5);
    let truth = crate::summary::majority_truth(&gt, &local_rows);
    let mut fresh: HashMap<u64, u64> = HashMap::new();
    let mut next_fresh = 1u64 << 60;
    let oracle_rows: Vec<MotRow> = local_rows
        .iter()
        .map(|r| {
            let id = match truth.get(&r.id) {
                Some(g) => *g,
                None => *fresh.entry(r.id).or_insert_with(|| {
                    next_fresh += 1;
                    next_fresh
                }),
            };
            MotRow { id, ..*r }
        })
        .collect();
    let upper = mot_metrics(&gt, &oracle_rows, 0.5);

    let mut results = Vec::new();
    let bar = crate::progress::bar(
        modes.len(),
        "{bar:40} {pos}/{len} modes  {elapsed}  {msg}",
        quiet,
    );
    for &mode in modes {
        bar.set_message(mode.name());
        let params = MatcherParams {
            mode,
            all_pairs: all_pairs.unwrap_or(cfg.matcher.all_pairs),
            ..cfg.matcher
        };
        let (res, mut ms, geometry) = replay(&all, &params, cfg.scene.fps);
        let sim = cfg
            .cameras()
            .iter()
            .all(|c| c.source == skywatch_config::SourceKind::Sim);
        let geometry_check = match (sim, matches!(mode, Mode::F | Mode::AppF)) {
            (true, true) => skywatch_sim::Scene::new(&cfg.scene)
                .map(|scene| {
                    check_geometry(
                        &scene,
                        params.reference_camera,
                        &geometry,
                        cfg.pipeline.seconds,
                        &base_ns,
                    )
                })
                .unwrap_or_default(),
            _ => Vec::new(),
        };
        let m = mot_metrics(&gt, &res, 0.5);
        if let Some(dir) = write {
            write_results(&dir.join(mode.name()), per_camera.keys().copied(), &res)?;
        }
        ms.sort_by(|a, b| a.total_cmp(b));
        let ids: HashSet<u64> = res.iter().map(|r| r.id).collect();
        results.push(ModeResult {
            mode: mode.name().to_string(),
            idf1: m.idf1,
            idp: m.idp,
            idr: m.idr,
            idsw: m.idsw,
            global_ids: ids.len(),
            round_ms_p50: ms.get(ms.len() / 2).copied().unwrap_or(0.0),
            round_ms_p99: ms.get(ms.len() * 99 / 100).copied().unwrap_or(0.0),
            round_ms_max: ms.last().copied().unwrap_or(0.0),
            geometry: geometry_check,
        });
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(MatcherReport {
        run: run_dir.display().to_string(),
        cameras: per_camera.len(),
        batches: all.len(),
        no_association_idf1: none.idf1,
        upper_bound_idf1: upper.idf1,
        modes: results,
    })
}

/// Writes packed result rows as one MOTChallenge file per camera.
fn write_results(dir: &Path, cameras: impl Iterator<Item = u32>, rows: &[MotRow]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for cam in cameras {
        let mut text = Vec::new();
        for r in rows.iter().filter(|r| (r.frame >> 32) as u32 == cam) {
            let row = MotRow {
                frame: r.frame & 0xFFFF_FFFF,
                ..*r
            };
            skywatch_eval::mot::write_result_line(&mut text, &row)?;
        }
        let path = dir.join(format!("cam{cam}.txt"));
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

pub fn print(r: &MatcherReport) {
    println!(
        "{} ({} cameras, {} track batches replayed)",
        r.run, r.cameras, r.batches
    );
    println!(
        "{:<24} {:>6} {:>6} {:>6} {:>5} {:>7} {:>9} {:>9} {:>9}",
        "association", "IDF1", "IDP", "IDR", "IDSW", "ids", "round p50", "round p99", "round max"
    );
    for m in &r.modes {
        println!(
            "{:<24} {:>6.3} {:>6.3} {:>6.3} {:>5} {:>7} {:>7.2}ms {:>7.2}ms {:>7.2}ms",
            m.mode,
            m.idf1,
            m.idp,
            m.idr,
            m.idsw,
            m.global_ids,
            m.round_ms_p50,
            m.round_ms_p99,
            m.round_ms_max
        );
    }
    for m in &r.modes {
        for g in &m.geometry {
            let px = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
            println!(
                "  {} geometry ref→cam{}: offset {} ms (true {} ms), Sampson error of true positions median {} px, p90 {} px",
                m.mode,
                g.camera,
                g.offset_ms.map_or("-".to_string(), |o| format!("{o:.1}")),
                g.true_offset_ms.map_or("-".to_string(), |o| format!("{o:.1}")),
                px(g.sampson_median_px),
                px(g.sampson_p90_px)
            );
        }
    }
    println!("{:<24} {:>6.3}", "none (local ids)", r.no_association_idf1);
    println!("{:<24} {:>6.3}", "upper bound", r.upper_bound_idf1);
}
