//! `eval scene`: every camera of the synthetic scene rendered in this process
//! and tracked by the tracker stage's per-frame code, scored against the
//! scene's truth, for one or more scene seeds. The same tracks a demo run's
//! trackers make from the same frames, without processes, shared memory or
//! real time: a 60-s, 4-camera scene takes seconds.
use anyhow::{bail, Context, Result};
use serde::Serialize;
use skywatch_config::PipelineConfig;
use skywatch_eval::MotRow;
use skywatch_sim::{CameraRenderer, Scene};
use skywatch_vision::{CameraTracker, GrayRef};

use super::halmstad::{parallel_map, push_seen_tracks};
use super::{figures, print_figures_header, print_figures_row, Figures};

/// How `eval scene` runs.
pub struct SceneRun<'a> {
    /// Scene seeds (`scene.seed` of each run).
    pub seeds: &'a [u64],
    /// Seconds of each scene (default: `pipeline.seconds`).
    pub seconds: Option<f64>,
    /// `KEY=VALUE` settings applied over the configuration.
    pub sets: &'a [String],
    /// Where each camera's truth and tracks are written, if anywhere.
    pub write: Option<&'a std::path::Path>,
    pub json: bool,
}

/// `dir/seed<S>/gt/cam<N>.txt` and `dir/seed<S>/mot/cam<N>.txt`.
fn write_camera(
    dir: &std::path::Path,
    seed: u64,
    cam: usize,
    gt: &[MotRow],
    res: &[MotRow],
) -> Result<()> {
    use std::io::Write;
    for (sub, rows, line) in [
        (
            "gt",
            gt,
            skywatch_eval::mot::write_gt_line as fn(&mut _, &MotRow) -> _,
        ),
        ("mot", res, skywatch_eval::mot::write_result_line),
    ] {
        let folder = dir.join(format!("seed{seed}/{sub}"));
        std::fs::create_dir_all(&folder)
            .with_context(|| format!("creating {}", folder.display()))?;
        let path = folder.join(format!("cam{cam}.txt"));
        let mut out = std::io::BufWriter::new(
            std::fs::File::create(&path).with_context(|| format!("writing {}", path.display()))?,
        );
        for r in rows {
            line(&mut out, r).with_context(|| format!("writing {}", path.display()))?;
        }
        out.flush()
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

#[derive(Debug, Serialize)]
struct CameraResult {
    seed: u64,
    camera: usize,
    frames: u64,
    #[serde(flatten)]
    figures: Figures,
}

#[derive(Debug, Serialize)]
struct SceneReport {
    seeds: Vec<u64>,
    cameras: Vec<CameraResult>,
    /// Mean of the cameras' IDF1 (what the demo's summary calls mean IDF1).
    mean_idf1: f64,
    /// Mean of the cameras' MOTA.
    mean_mota: f64,
    /// Mean over seeds of each seed's mean IDF1, and the worst seed.
    worst_seed: u64,
    worst_seed_mean_idf1: f64,
    /// Every camera of every seed scored as one sequence.
    pooled: Figures,
}

/// Parses `7`, `1-6` or `1,3,5-8` into seeds.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |s: &str| {
            s.trim()
                .parse::<u64>()
                .with_context(|| format!("--seeds {text}: '{s}' is not a seed number"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if b < a || b - a > 10_000 {
                    bail!("--seeds {text}: '{part}' is not a range low-high");
                }
                out.extend(a..=b);
            }
            None => out.push(num(part)?),
        }
    }
    if out.is_empty() {
        bail!("--seeds {text}: no seed given");
    }
    Ok(out)
}

fn gray(data: &[u8], width: usize, height: usize) -> GrayRef<'_> {
    GrayRef {
        data,
        width,
        height,
        stride: width,
    }
}

/// One camera of one scene: its truth and the confirmed tracks of each frame.
fn replay_camera(
    cfg: &PipelineConfig,
    scene: &Scene,
    cam: usize,
    frames: u64,
) -> Result<(u64, Vec<MotRow>, Vec<MotRow>)> {
    let renderer = CameraRenderer::new(scene, cam)
        .with_context(|| format!("camera {cam} is not in the scene"))?;
    let (w, h) = (renderer.width(), renderer.height());
    let mut tracker = CameraTracker::new(cfg.camera_params(), 1);
    if let Some((v, view)) = skywatch_stage::sky_verifier(cfg)? {
        tracker.set_verifier(v, view);
    }
    let mut bufs = [vec![0u8; w * h], vec![0u8; w * h]];
    let mut gt = Vec::new();
    let mut rows = Vec::new();
    for seq in 0..frames {
        let now = (seq % 2) as usize;
        renderer.render(seq, &mut bufs[now], w);
        let prev = (seq > 0).then(|| gray(&bufs[1 - now], w, h));
        tracker
            .step(prev, gray(&bufs[now], w, h), seq)
            .with_context(|| {
                format!("scene seed {} camera {cam}: frame {seq}", scene.config.seed)
            })?;
        push_seen_tracks(&tracker, seq, &mut rows);
        gt.extend(
            scene
                .truth(cam, seq)
                .iter()
                .map(|b| crate::summary::truth_row(seq, b)),
        );
    }
    Ok((frames, gt, rows))
}

/// `eval scene`: prints one row per camera and seed, the mean IDF1 (the
/// demo's figure) and the pooled figures; 0 when every camera ran.
pub fn scene(config: Option<&std::path::Path>, run: SceneRun<'_>) -> Result<i32> {
    let mut base = match config {
        Some(p) => PipelineConfig::load(p)?,
        None => PipelineConfig::default(),
    };
    for s in run.sets {
        let (key, value) = s
            .split_once('=')
            .with_context(|| format!("--set {s}: expected KEY=VALUE"))?;
        base = base.with_value(key.trim(), value.trim(), &format!("--set {s}"))?;
    }
    let seconds = run.seconds.unwrap_or(base.pipeline.seconds);
    if !(seconds > 0.0 && seconds <= 3600.0) {
        bail!("--seconds {seconds}: give 0 < seconds <= 3600");
    }
    let mut scenes = Vec::new();
    for &seed in run.seeds {
        let mut cfg = base.clone();
        cfg.scene.seed = seed;
        cfg.validate("eval scene")?;
        let scene = Scene::new(&cfg.scene).with_context(|| format!("scene seed {seed}"))?;
        scenes.push((cfg, scene));
    }
    let jobs: Vec<(usize, usize)> = scenes
        .iter()
        .enumerate()
        .flat_map(|(i, (_, s))| (0..s.cameras.len()).map(move |c| (i, c)))
        .collect();
    let bar = crate::progress::bar(jobs.len(), "{bar:40} {pos}/{len} cameras", run.json);
    let out = parallel_map(&jobs, &bar, |&(i, cam)| {
        let (cfg, scene) = &scenes[i];
        let frames = (seconds * cfg.scene.fps).round() as u64;
        replay_camera(cfg, scene, cam, frames)
    })?;
    bar.finish_and_clear();
    let mut cameras = Vec::new();
    let (mut all_gt, mut all_res) = (Vec::new(), Vec::new());
    for (r, &(i, cam)) in out.into_iter().zip(&jobs) {
        let seed = scenes[i].0.scene.seed;
        let (frames, gt, res) = match r {
            Some(r) => r?,
            None => bail!("interrupted before scene seed {seed} camera {cam}"),
        };
        if let Some(dir) = run.write {
            write_camera(dir, seed, cam, &gt, &res)?;
        }
        let f = figures(&gt, &res, 0.5);
        // One sequence per camera of each scene.
        let key = (i * 64 + cam) as u32;
        let pack = |r: &MotRow| MotRow {
            frame: skywatch_eval::pack_frame(key, r.frame),
            id: skywatch_eval::pack_id(key, r.id),
            ..*r
        };
        all_gt.extend(gt.iter().map(pack));
        all_res.extend(res.iter().map(pack));
        cameras.push(CameraResult {
            seed,
            camera: cam,
            frames,
            figures: f,
        });
    }
    let mean = |f: &dyn Fn(&CameraResult) -> f64| {
        cameras.iter().map(f).sum::<f64>() / cameras.len().max(1) as f64
    };
    let mut worst = (0u64, f64::INFINITY);
    for &seed in run.seeds {
        let of: Vec<f64> = cameras
            .iter()
            .filter(|c| c.seed == seed)
            .map(|c| c.figures.mot.idf1)
            .collect();
        let m = of.iter().sum::<f64>() / of.len().max(1) as f64;
        if m < worst.1 {
            worst = (seed, m);
        }
    }
    let report = SceneReport {
        seeds: run.seeds.to_vec(),
        mean_idf1: mean(&|c| c.figures.mot.idf1),
        mean_mota: mean(&|c| c.figures.mot.mota),
        worst_seed: worst.0,
        worst_seed_mean_idf1: worst.1,
        pooled: figures(&all_gt, &all_res, 0.5),
        cameras,
    };
    if run.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(0);
    }
    print_figures_header();
    for c in &report.cameras {
        print_figures_row(&format!("seed {} cam {}", c.seed, c.camera), &c.figures);
    }
    print_figures_row("pooled", &report.pooled);
    println!(
        "mean IDF1 {:.3}   mean MOTA {:.3}   worst seed {} (mean IDF1 {:.3})   {} s per scene",
        report.mean_idf1, report.mean_mota, report.worst_seed, report.worst_seed_mean_idf1, seconds
    );
    Ok(0)
}
