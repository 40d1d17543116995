//! `skywatch render RUN_DIR`: what people look at instead of reading files.
//!
//! For every camera of a finished run it writes, into `RUN_DIR/render/`:
//! - `cam<N>.mp4`: the camera's frames with every confirmed track drawn as the
//!   web view draws it (box in the colour of its global id, `G<global> L<local>
//!   <class> <prob>`), encoded by `ffmpeg` (H.264);
//! - `cam<N>_paths.png`: the path of every global track across the camera's
//!   view over the whole run, on a dimmed frame of the camera.
//!
//! Frames come back from where the run took them: a synthetic camera is
//! rendered again from the run's scene (it is deterministic), a video file is
//! decoded again. Live sources (streams, devices) cannot be replayed: their
//! camera gets the paths picture on a black background only. Boxes come from
//! the run's result files (`mot/`, `mot_global/`) and classes from
//! `classes.jsonl`.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{bail, Context, Result};
use skywatch_config::{PipelineConfig, SourceKind};
use skywatch_draw::{annotate, id_color, Canvas, Overlay, WHITE};
use skywatch_eval::read_mot;
use skywatch_media::video::GrayVideo;
use skywatch_sim::{CameraRenderer, Scene};

/// Options of `render`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// A run folder (`runs/<id>`, `runs/latest`).
    pub run: PathBuf,
    /// Width of the videos, pixels (the height keeps the aspect; never wider
    /// than the camera).
    #[arg(long, default_value_t = 960)]
    pub width: u32,
    /// Render at most this many seconds from the start.
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Output folder (default RUN/render).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Paths pictures only, no videos.
    #[arg(long)]
    pub no_video: bool,
}

/// One drawn box of one frame.
#[derive(Debug, Clone, Copy)]
struct Drawn {
    local_id: u64,
    global_id: Option<u64>,
    x: f32,
    y: f32,
    w: f32,
    h: f32,
}

/// The boxes of one camera by frame number (1-based, as in the result files).
fn boxes_of(run: &Path, camera: u32) -> Result<BTreeMap<u64, Vec<Drawn>>> {
    let local = run.join("mot").join(format!("cam{camera}.txt"));
    let rows = read_mot(&local, false).with_context(|| format!("reading {}", local.display()))?;
    // Global ids by (frame, box): the monitor writes both files from the same track.
    let global_path = run.join("mot_global").join(format!("cam{camera}.txt"));
    let mut global: HashMap<(u64, i64, i64), u64> = HashMap::new();
    if global_path.exists() {
        for r in read_mot(&global_path, false)
            .with_context(|| format!("reading {}", global_path.display()))?
        {
            global.insert((r.frame, (r.x * 100.0) as i64, (r.y * 100.0) as i64), r.id);
        }
    }
    let mut out: BTreeMap<u64, Vec<Drawn>> = BTreeMap::new();
    for r in rows {
        let g = global
            .get(&(r.frame, (r.x * 100.0) as i64, (r.y * 100.0) as i64))
            .copied();
        out.entry(r.frame).or_default().push(Drawn {
            local_id: r.id,
            global_id: g,
            x: r.x as f32,
            y: r.y as f32,
            w: r.w as f32,
            h: r.h as f32,
        });
    }
    Ok(out)
}

/// Final class of every local track: (camera, local id) → (class, prob).
fn classes_of(run: &Path) -> HashMap<(u32, u64), (&'static str, f32)> {
    let mut out = HashMap::new();
    let Ok(text) = std::fs::read_to_string(run.join("classes.jsonl")) else {
        return out;
    };
    for v in text
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
    {
        let (Some(c), Some(l), Some(name), Some(p)) = (
            v["camera"].as_u64(),
            v["local_id"].as_u64(),
            v["class"].as_str(),
            v["prob"].as_f64(),
        ) else {
            continue;
        };
        let Some(class) = skywatch_contract::ObjectClass::ALL
            .into_iter()
            .find(|k| k.name() == name)
        else {
            continue;
        };
        out.insert((c as u32, l), (class.name(), p as f32));
    }
    out
}

/// Where a camera's frames come from again.
enum Frames {
    Sim(Box<CameraRenderer>),
    Video(GrayVideo),
}

impl Frames {
    fn size(&self) -> (usize, usize) {
        match self {
            Frames::Sim(r) => (r.width(), r.height()),
            Frames::Video(v) => (v.width, v.height),
        }
    }

    /// Frame `sequence` (0-based) into `out`; `false` when there is none. A
    /// video yields its next frame: ask in order from 0.
    fn frame(&mut self, sequence: u64, out: &mut [u8]) -> Result<bool> {
        match self {
            Frames::Sim(r) => {
                let w = r.width();
                Ok(r.render(sequence, out, w))
            }
            Frames::Video(v) => v.next_frame(out),
        }
    }
}

/// `ffmpeg` reading RGB frames on stdin and writing an H.264 mp4.
fn encoder(ffmpeg: &str, w: u32, h: u32, fps: f64, out: &Path) -> Result<std::process::Child> {
    Command::new(ffmpeg)
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
        ])
        .arg("-s")
        .arg(format!("{w}x{h}"))
        .arg("-r")
        .arg(format!("{fps}"))
        .args([
            "-i", "-", "-c:v", "libx264", "-preset", "veryfast", "-pix_fmt", "yuv420p",
        ])
        .arg(out)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| format!("starting {ffmpeg} to write {}", out.display()))
}

/// What was written for one camera.
#[derive(Debug, serde::Serialize)]
pub struct Rendered {
    pub camera: u32,
    pub video: Option<PathBuf>,
    pub frames: u64,
    pub paths: PathBuf,
    pub tracks: usize,
}

#[expect(
    clippy::too_many_lines,
    reason = "one pass over a run's frames draws every overlay of a camera"
)]
pub fn render(a: &RenderArgs) -> Result<Vec<Rendered>> {
    let run = a
        .run
        .canonicalize()
        .with_context(|| format!("run folder {}", a.run.display()))?;
    let cfg = PipelineConfig::load(&run.join("config.toml"))
        .with_context(|| format!("{} is not a finished run", run.display()))?;
    let out_dir = a.out.clone().unwrap_or_else(|| run.join("render"));
    std::fs::create_dir_all(&out_dir).with_context(|| format!("creating {}", out_dir.display()))?;
    let classes = classes_of(&run);
    let mut done = Vec::new();
    let scene = Scene::new(&cfg.scene).ok();
    for cam in cfg.cameras() {
        let boxes = boxes_of(&run, cam.id)?;
        let last_frame = boxes.keys().next_back().copied().unwrap_or(0);
        let fps = if cam.source == SourceKind::Sim {
            cfg.scene.fps
        } else {
            cam.fps
        };
        let limit = a
            .seconds
            .map(|s| (s * fps).round() as u64)
            .unwrap_or(u64::MAX)
            .min(last_frame.max(1));
        let mut frames = match cam.source {
            SourceKind::Sim => scene
                .as_ref()
                .and_then(|s| CameraRenderer::new(s, cam.id as usize))
                .map(|r| Frames::Sim(Box::new(r))),
            SourceKind::Video => match cam.path.as_deref() {
                Some(p) if Path::new(p).is_file() => Some(Frames::Video(GrayVideo::open(
                    &cfg.capture.ffmpeg,
                    &cfg.capture.ffprobe,
                    p,
                )?)),
                _ => None,
            },
            SourceKind::Images => None,
        };
        let (fw, fh) = match &frames {
            Some(f) => f.size(),
            None => (cfg.scene.width as usize, cfg.scene.height as usize),
        };
        let out_w = a.width.min(fw as u32).max(16) & !1;
        let out_h = (((fh as u64 * out_w as u64) / fw as u64) as u32).max(2) & !1;
        let scale = out_w as f32 / fw as f32;
        let mut gray = vec![0u8; fw * fh];
        let mut canvas = Canvas::new(out_w, out_h);
        let mut background: Option<Canvas> = None;
        let mut label = String::new();
        let mut overlays = Vec::new();
        let mut video = None;
        let mut written = 0u64;
        if let (Some(src), false) = (frames.as_mut(), a.no_video) {
            let path = out_dir.join(format!("cam{}.mp4", cam.id));
            let mut enc = encoder(&cfg.capture.ffmpeg, out_w, out_h, fps, &path)?;
            let mut stdin = enc.stdin.take().context("ffmpeg stdin")?;
            let bar = crate::progress::bar(
                limit as usize,
                &format!(
                    "camera {} {{bar:40}} {{pos}}/{{len}} frames {{eta}}",
                    cam.id
                ),
                false,
            );
            for frame in 1..=limit {
                if !src.frame(frame - 1, &mut gray)? {
                    break;
                }
                canvas.fill_gray(&gray, fw as u32, fh as u32, fw as u32, out_w, out_h)?;
                if background.is_none() && frame > limit / 2 {
                    background = Some(canvas.clone());
                }
                overlays.clear();
                for d in boxes.get(&frame).map(|v| v.as_slice()).unwrap_or(&[]) {
                    overlays.push(Overlay {
                        x: d.x,
                        y: d.y,
                        w: d.w,
                        h: d.h,
                        local_id: d.local_id,
                        global_id: d.global_id,
                        class: classes.get(&(cam.id, d.local_id)).copied(),
                    });
                }
                annotate(&mut canvas, scale, &overlays, &mut label);
                canvas.text(
                    6,
                    (out_h - 14) as i64,
                    &format!("camera {} frame {frame}", cam.id),
                    WHITE,
                    Some([0, 0, 0]),
                    1,
                );
                if stdin.write_all(canvas.pixels()).is_err() {
                    break;
                }
                written += 1;
                bar.inc(1);
            }
            bar.finish_and_clear();
            drop(stdin);
            let status = enc.wait()?;
            if !status.success() {
                bail!("ffmpeg failed writing {} ({status})", path.display());
            }
            video = Some(path);
        } else if let Some(src) = frames.as_mut() {
            // The paths picture still gets a frame of the camera (the middle one
            // of a synthetic camera, the first of a video).
            let at = if matches!(src, Frames::Sim(_)) {
                limit / 2
            } else {
                0
            };
            if src.frame(at, &mut gray)? {
                canvas.fill_gray(&gray, fw as u32, fh as u32, fw as u32, out_w, out_h)?;
                background = Some(canvas.clone());
            }
        }
        let paths = out_dir.join(format!("cam{}_paths.png", cam.id));
        let tracks = paths_picture(background, out_w, out_h, scale, &boxes, limit, &paths)?;
        done.push(Rendered {
            camera: cam.id,
            video,
            frames: written,
            paths,
            tracks,
        });
    }
    Ok(done)
}

/// The path of every track (by global id when it has one) over the frames up
/// to `limit`, on a dimmed `background`. Returns the number of paths drawn.
fn paths_picture(
    background: Option<Canvas>,
    w: u32,
    h: u32,
    scale: f32,
    boxes: &BTreeMap<u64, Vec<Drawn>>,
    limit: u64,
    out: &Path,
) -> Result<usize> {
    let mut canvas = background.unwrap_or_else(|| Canvas::new(w, h));
    // Dim the frame so that the paths stand out.
    canvas.dim(2, 5);
    // Identity of a path: global id, else the local one (offset apart).
    let mut paths: BTreeMap<(bool, u64), Vec<(f32, f32)>> = BTreeMap::new();
    for (_, ds) in boxes.range(..=limit) {
        for d in ds {
            let key = match d.global_id {
                Some(g) => (true, g),
                None => (false, d.local_id),
            };
            paths
                .entry(key)
                .or_default()
                .push(((d.x + d.w / 2.0) * scale, (d.y + d.h / 2.0) * scale));
        }
    }
    for ((global, id), pts) in &paths {
        let c = if *global {
            id_color(*id)
        } else {
            id_color(id.wrapping_mul(7919))
        };
        for pair in pts.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            // A jump (a track taking over far away) is not a path.
            if (a.0 - b.0).abs() + (a.1 - b.1).abs() < 40.0 {
                canvas.line(a.0, a.1, b.0, b.1, c, 2);
            }
        }
        if let Some(&(x, y)) = pts.last() {
            let name = if *global {
                format!("G{id}")
            } else {
                format!("L{id}")
            };
            canvas.text(x as i64 + 4, y as i64 - 4, &name, [0, 0, 0], Some(c), 1);
        }
    }
    let mut png = Vec::new();
    canvas.encode_png(&mut png)?;
    std::fs::write(out, png).with_context(|| format!("writing {}", out.display()))?;
    Ok(paths.len())
}

/// Annotated videos (mp4 per camera) and track-path pictures of a finished run.
#[derive(Debug, clap::Args)]
pub struct RenderCmd {
    #[command(flatten)]
    pub args: RenderArgs,
    /// Print what was written as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

impl RenderCmd {
    pub fn run(self) -> Result<i32> {
        render_cmd(&self.args, self.json)
    }
}

fn render_cmd(args: &RenderArgs, json: bool) -> Result<i32> {
    let done = render(args)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&done)?);
        return Ok(0);
    }
    println!("camera  frames  tracks  video / paths");
    for r in &done {
        println!(
            "{:>6}  {:>6}  {:>6}  {} / {}",
            r.camera,
            r.frames,
            r.tracks,
            r.video
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_else(|| "-".into()),
            r.paths.display()
        );
    }
    Ok(0)
}
