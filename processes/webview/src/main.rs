//! `webview`: one, opt-in (`[webview] enabled`). A live page for people watching
//! the pipeline, on `webview.listen` (loopback by default):
//!
//! - `/` the page: every camera's current picture with the track boxes, local
//!   and global ids and classes drawn on it, the global tracks, the alerts and
//!   the latency percentiles of every stage, refreshed live (pause button);
//! - `/frame/<camera>.jpg` one camera's newest picture, annotated (the
//!   `X-Skywatch-Sequence` header names its frame);
//! - `/state.json` the same content as data.
//!
//! It subscribes to the frames and tracks of every camera, the global tracks and
//! the alerts like any other consumer, copies at most `webview.fps` frames per
//! camera and second, and draws and encodes a picture only when a browser asks
//! for one. The boxes drawn on a picture are those the tracker published for that
//! very frame. It runs at a low priority and is never on the frame path: its
//! frame subscriptions overwrite their oldest sample when it is slow.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::Result;
use clap::Parser;
use iceoryx2::prelude::*;
use serde_json::json;
use skywatch_contract::{
    best_class, open_event, open_frames, validate_alert, validate_frame, validate_global,
    validate_tracks, Ipc, ObjectClass, TrackLifecycle,
};
use skywatch_draw::{annotate, Canvas, Overlay};
use skywatch_events::{alert_payload, round3, CameraNames};
use skywatch_http as http;
use skywatch_http::{Request, Response};
use skywatch_runtime::stats::collect_run;
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, run_waitset, set_niceness, subscribe_alerts,
    subscribe_all_tracks, subscribe_global, EventListener, Flow, Handlers, IpcContext, RunDir,
    StageArgs,
};
use skywatch_stage::StageCtx;
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch web view stage: live annotated camera pictures, tracks and alerts")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

/// Track batches kept per camera to find the one of the shown frame.
const BATCHES_KEPT: usize = 32;
/// Alerts listed on the page.
const ALERTS_KEPT: usize = 20;

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    let stop = skywatch_runtime::stop_on_signals();
    if let Err(e) = run(&cli, stop) {
        error!("webview: {e:#}");
        std::process::exit(http::exit_code(&e));
    }
}

/// One track as drawn: box, ids, class.
#[derive(Debug, Clone, Copy)]
struct Item {
    local_id: u64,
    x: f32,
    y: f32,
    w: f32,
    h: f32,
    class: Option<(usize, f32)>,
}

/// The drawable tracks of one frame.
#[derive(Debug, Default)]
struct Batch {
    sequence: u64,
    items: Vec<Item>,
}

/// What the page shows of one camera.
#[derive(Debug, Default)]
struct CamView {
    camera: u32,
    /// Copy of the newest kept frame, rows without padding.
    frame: Vec<u8>,
    width: u32,
    height: u32,
    sequence: u64,
    has_frame: bool,
    /// Earliest capture time of the next frame to keep.
    next_keep_ns: u64,
    frames_seen: u64,
    batches: VecDeque<Batch>,
    /// Encoded picture of `sequence` (reused when asked again).
    jpeg: Vec<u8>,
    jpeg_sequence: Option<u64>,
}

/// A global track as listed.
#[derive(Debug, Clone)]
struct GlobalRow {
    global_id: u64,
    class: Option<(usize, f32)>,
    votes: u32,
    members: Vec<(u32, u64)>,
}

#[derive(Debug, Default)]
struct View {
    cams: Vec<CamView>,
    /// (camera, local id) → global id.
    gid: HashMap<(u32, u64), u64>,
    globals: Vec<GlobalRow>,
    /// Newest alerts first, as `skywatch-events` payloads of `site`.
    alerts: VecDeque<serde_json::Value>,
    site: String,
    names: CameraNames,
    bad_messages: u64,
}

/// The stage's listeners in [`run_waitset`]'s order: the frames of every camera,
/// then the tracks of every camera, then the global tracks, then the alerts.
struct Listeners {
    frames: Vec<EventListener>,
    tracks: Vec<EventListener>,
    global: EventListener,
    alerts: EventListener,
}

impl Listeners {
    fn all(&self) -> Vec<&EventListener> {
        let mut v: Vec<&EventListener> = self.frames.iter().chain(&self.tracks).collect();
        v.push(&self.global);
        v.push(&self.alerts);
        v
    }
}

/// The web view stage: its subscriptions, the view the server thread reads, and
/// the server thread itself.
struct Stage {
    view: Arc<Mutex<View>>,
    frame_subs: Vec<FrameSubscriber>,
    track_subs: Vec<skywatch_runtime::TrackSubscriber>,
    global_sub: skywatch_runtime::GlobalSubscriber,
    alert_sub: skywatch_runtime::AlertSubscriber,
    keep_every_ns: u64,
    stop: &'static AtomicBool,
    /// None once the stage has stopped it.
    server: Option<JoinHandle<()>>,
    counters: Arc<http::Counters>,
    stats: skywatch_runtime::StatsFile,
    run_dir: RunDir,
}

/// The WaitSet's intervals: the stop check and the counters.
const STOP_TICK: Duration = Duration::from_millis(200);
const STATS_EVERY: Duration = Duration::from_millis(500);

impl Handlers for Stage {
    fn on_event(&mut self, k: usize) -> Result<Flow> {
        if self.stopping() {
            return Ok(Flow::Stop);
        }
        let Ok(mut v) = self.view.lock() else {
            return Ok(Flow::Stop);
        };
        let n = self.frame_subs.len();
        match k {
            k if k < n => take_frames(&mut v, k, &self.frame_subs[k], self.keep_every_ns),
            k if k < 2 * n => take_tracks(&mut v, k - n, &self.track_subs[k - n]),
            k if k == 2 * n => take_globals(&mut v, &self.global_sub),
            _ => take_alerts(&mut v, &self.alert_sub),
        }
        Ok(Flow::Continue)
    }

    fn on_tick(&mut self, tick: usize) -> Result<Flow> {
        if self.stopping() {
            return Ok(Flow::Stop);
        }
        if tick == 1 {
            self.save();
        }
        Ok(Flow::Continue)
    }
}

impl Stage {
    /// A stop was requested or the server thread ended.
    fn stopping(&self) -> bool {
        self.stop.load(Ordering::SeqCst) || self.server.as_ref().is_none_or(|s| s.is_finished())
    }

    fn save(&mut self) {
        self.counters.get().record(&mut self.stats);
        if let Err(e) = self.stats.save(&self.run_dir.stats_dir()) {
            warn!("webview: cannot write stats: {e}");
        }
    }

    /// Stops the server thread and writes the last counters.
    fn finish(mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(server) = self.server.take() {
            if server.join().is_err() {
                warn!("webview: the server thread panicked");
            }
        }
        self.save();
        info!("webview: {} requests served", self.counters.get().requests);
    }
}

/// Starts the thread that serves the page, `/state.json` and the pictures of
/// `view` on `listener` until `stop`; its counters are readable while it runs.
fn spawn_server(
    listener: std::net::TcpListener,
    auth: http::Auth,
    page: String,
    view: Arc<Mutex<View>>,
    run_dir: RunDir,
    w: &skywatch_config::WebviewSection,
    stop: &'static AtomicBool,
) -> Result<(JoinHandle<()>, Arc<http::Counters>)> {
    let (width, quality) = (w.width, w.jpeg_quality);
    let counters = Arc::new(http::Counters::default());
    let served = counters.clone();
    let server = std::thread::Builder::new()
        .name("webview-http".into())
        .spawn(move || {
            let mut canvas = Canvas::default();
            let mut label = String::new();
            let mut overlays = Vec::with_capacity(skywatch_contract::MAX_TRACKS);
            let mut latency = (Instant::now() - Duration::from_secs(10), json!([]));
            let handler = |r: &Request| match r.path {
                "/" | "/index.html" => {
                    Response::ok("text/html; charset=utf-8", page.clone().into_bytes())
                }
                "/state.json" => {
                    if latency.0.elapsed() >= Duration::from_secs(1) {
                        latency = (Instant::now(), latency_rows(&run_dir));
                    }
                    let v = view.lock().map(|v| state(&v, &latency.1));
                    match v {
                        Ok(v) => Response::ok(
                            "application/json",
                            serde_json::to_vec(&v).unwrap_or_default(),
                        ),
                        Err(_) => Response::status("500 Internal Server Error", "state lost"),
                    }
                }
                p => match p
                    .strip_prefix("/frame/")
                    .and_then(|s| s.strip_suffix(".jpg"))
                    .and_then(|s| s.parse::<u32>().ok())
                {
                    Some(cam) => frame_response(
                        &view,
                        cam,
                        width,
                        quality,
                        &mut canvas,
                        &mut overlays,
                        &mut label,
                    ),
                    None => Response::not_found("try /, /state.json or /frame/<camera>.jpg"),
                },
            };
            http::serve(&listener, stop, &served, &auth, handler)
        })?;
    Ok((server, counters))
}

/// The frame subscriber and listener of every camera in `cameras`.
fn subscribe_frames(
    node: &Node<Ipc>,
    names: &skywatch_contract::Names,
    cameras: &[u32],
    delivery: skywatch_contract::Delivery,
) -> Result<(Vec<FrameSubscriber>, Vec<EventListener>)> {
    let mut subs = Vec::new();
    let mut listeners = Vec::new();
    for &c in cameras {
        subs.push(
            open_frames(node, names, c, delivery)?
                .subscriber_builder()
                .create()
                .ipc(format_args!("webview: frame subscriber of camera {c}"))?,
        );
        listeners.push(
            open_event(node, &names.frames(c))?
                .listener_builder()
                .create()
                .ipc(format_args!("webview: frame listener of camera {c}"))?,
        );
    }
    Ok((subs, listeners))
}

fn run(cli: &Cli, stop: &'static AtomicBool) -> Result<()> {
    let StageCtx {
        cfg,
        run_dir,
        names,
        node,
        mut stats,
        ..
    } = StageCtx::init(&cli.stage, "webview")?;
    let w = cfg.webview.clone();
    if !set_niceness(w.nice) {
        warn!("webview: cannot set niceness {}", w.nice);
    }
    let cameras: Vec<u32> = cfg.cameras().iter().map(|c| c.id).collect();
    let delivery = cfg.delivery();
    let (frame_subs, frames) = subscribe_frames(&node, &names, &cameras, delivery)?;
    let (track_subs, tracks) = subscribe_all_tracks(&node, &names, &cameras, delivery, "webview")?;
    let (global_sub, global) = subscribe_global(&node, &names, "webview")?;
    let (alert_sub, alerts) = subscribe_alerts(&node, &names, "webview")?;
    let listeners = Listeners {
        frames,
        tracks,
        global,
        alerts,
    };

    let auth = http::Auth::of(&w.listener())?;
    let (listener, addr) = http::bind(&w.listen)?;
    info!(
        "webview: serving http://{addr}/ ({} cameras){}",
        cameras.len(),
        if auth.is_open() {
            ""
        } else {
            "; clients not on loopback must authenticate"
        }
    );
    let camera_names = CameraNames::of(&cfg);
    let page = page(&cfg.pipeline.name, &cameras, &camera_names, w.fps);
    let view = Arc::new(Mutex::new(View {
        cams: cameras
            .iter()
            .map(|&c| CamView {
                camera: c,
                ..CamView::default()
            })
            .collect(),
        site: cfg.pipeline.name.clone(),
        names: camera_names,
        ..View::default()
    }));
    // The page and pictures are served on their own thread; the heartbeat is
    // written by the loop below, which never waits on a client.
    stats.note("listen", addr.to_string());
    let (server, counters) = spawn_server(
        listener,
        auth,
        page,
        view.clone(),
        run_dir.clone(),
        &w,
        stop,
    )?;
    let mut stage = Stage {
        view,
        frame_subs,
        track_subs,
        global_sub,
        alert_sub,
        keep_every_ns: (1e9 / w.fps) as u64,
        stop,
        server: Some(server),
        counters,
        stats,
        run_dir,
    };
    stage.save();
    let result = run_waitset(
        "webview",
        &listeners.all(),
        &[STOP_TICK, STATS_EVERY],
        &mut stage,
    );
    stage.finish();
    result
}

type FrameSubscriber =
    iceoryx2::port::subscriber::Subscriber<Ipc, [u8], skywatch_contract::FrameHeader>;

/// Drains the frames of camera slot `k`, keeping a copy of the newest one when
/// the last copy is older than the picture period.
fn take_frames(v: &mut View, k: usize, sub: &FrameSubscriber, keep_every_ns: u64) {
    loop {
        let sample = match sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                warn!("webview: receive frame: {e:?}");
                break;
            }
        };
        let header = *sample.user_header();
        let cam = &mut v.cams[k];
        cam.frames_seen += 1;
        if header.capture_mono_ns < cam.next_keep_ns && cam.has_frame {
            continue;
        }
        let frame = match validate_frame(&header, sample.payload()) {
            Ok(f) if header.camera == cam.camera => f,
            Ok(_) | Err(_) => {
                v.bad_messages += 1;
                continue;
            }
        };
        if header.pixel_format != skywatch_contract::PixelFormat::Gray8 as u32 {
            continue;
        }
        let (w, h) = (header.width as usize, header.height as usize);
        cam.frame.resize(w * h, 0);
        for y in 0..h {
            cam.frame[y * w..(y + 1) * w].copy_from_slice(frame.row(y));
        }
        cam.width = header.width;
        cam.height = header.height;
        cam.sequence = header.sequence;
        cam.has_frame = true;
        cam.next_keep_ns = header.capture_mono_ns + keep_every_ns - keep_every_ns / 4;
    }
}

/// Drains the track batches of camera slot `k`.
fn take_tracks(v: &mut View, k: usize, sub: &skywatch_runtime::TrackSubscriber) {
    loop {
        let sample = match sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                warn!("webview: receive tracks: {e:?}");
                break;
            }
        };
        let batch = sample.payload();
        let cam = &mut v.cams[k];
        let tracks = match validate_tracks(batch) {
            Ok(t) if batch.camera == cam.camera => t,
            _ => {
                v.bad_messages += 1;
                continue;
            }
        };
        // Reuse the oldest batch's buffer.
        let mut b = if cam.batches.len() >= BATCHES_KEPT {
            cam.batches.pop_front().unwrap_or_default()
        } else {
            Batch::default()
        };
        b.sequence = batch.sequence;
        b.items.clear();
        for t in tracks {
            let drawn = t.state == TrackLifecycle::Confirmed as u32
                || (t.state == TrackLifecycle::Lost as u32 && t.missed <= 2);
            if drawn {
                b.items.push(Item {
                    local_id: t.local_id,
                    x: t.x,
                    y: t.y,
                    w: t.w,
                    h: t.h,
                    class: best_class(&t.class_probs, t.class_votes),
                });
            }
        }
        cam.batches.push_back(b);
    }
}

fn take_globals(v: &mut View, sub: &skywatch_runtime::GlobalSubscriber) {
    loop {
        let sample = match sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                warn!("webview: receive global: {e:?}");
                break;
            }
        };
        let globals = match validate_global(sample.payload()) {
            Ok(g) => g,
            Err(_) => {
                v.bad_messages += 1;
                continue;
            }
        };
        v.gid.clear();
        v.globals.clear();
        for g in globals {
            let members: Vec<(u32, u64)> = g.members[..g.member_count as usize]
                .iter()
                .map(|m| (m.camera, m.local_id))
                .collect();
            for &m in &members {
                v.gid.insert(m, g.global_id);
            }
            v.globals.push(GlobalRow {
                global_id: g.global_id,
                class: best_class(&g.class_probs, g.class_votes),
                votes: g.class_votes,
                members,
            });
        }
    }
}

fn take_alerts(v: &mut View, sub: &skywatch_runtime::AlertSubscriber) {
    loop {
        let sample = match sub.receive() {
            Ok(Some(s)) => s,
            Ok(None) => break,
            Err(e) => {
                warn!("webview: receive alert: {e:?}");
                break;
            }
        };
        let a = sample.payload();
        if validate_alert(a).is_err() {
            v.bad_messages += 1;
            continue;
        }
        if v.alerts.len() >= ALERTS_KEPT {
            v.alerts.pop_back();
        }
        let payload = alert_payload(&v.site, a, &v.names);
        v.alerts.push_front(payload);
    }
}

/// The annotated picture of one camera.
fn frame_response(
    view: &Mutex<View>,
    camera: u32,
    width: u32,
    quality: u8,
    canvas: &mut Canvas,
    overlays: &mut Vec<Overlay>,
    label: &mut String,
) -> Response {
    let Ok(mut v) = view.lock() else {
        return Response::status("500 Internal Server Error", "state lost");
    };
    let View { cams, gid, .. } = &mut *v;
    let Some(cam) = cams.iter_mut().find(|c| c.camera == camera) else {
        return Response::not_found("no such camera");
    };
    if !cam.has_frame {
        return Response::status("503 Service Unavailable", "no frame yet");
    }
    if cam.jpeg_sequence != Some(cam.sequence) {
        let out_w = width.min(cam.width.max(16));
        let out_h = ((cam.height as u64 * out_w as u64) / cam.width as u64).max(1) as u32;
        if let Err(e) = canvas.fill_gray(&cam.frame, cam.width, cam.height, cam.width, out_w, out_h)
        {
            return Response::status("500 Internal Server Error", &e.to_string());
        }
        // The tracks of this very frame; else the newest older batch.
        let batch = cam
            .batches
            .iter()
            .rev()
            .find(|b| b.sequence <= cam.sequence);
        overlays.clear();
        if let Some(b) = batch {
            for it in &b.items {
                overlays.push(Overlay {
                    x: it.x,
                    y: it.y,
                    w: it.w,
                    h: it.h,
                    local_id: it.local_id,
                    global_id: gid.get(&(camera, it.local_id)).copied(),
                    class: it.class.map(|(c, p)| (ObjectClass::name_of(c), p)),
                });
            }
        }
        let scale = out_w as f32 / cam.width as f32;
        annotate(canvas, scale, overlays, label);
        if let Err(e) = canvas.encode_jpeg(quality, &mut cam.jpeg) {
            return Response::status("500 Internal Server Error", &e.to_string());
        }
        cam.jpeg_sequence = Some(cam.sequence);
    }
    let mut r = Response::ok("image/jpeg", cam.jpeg.clone());
    r.headers
        .push(("X-Skywatch-Sequence", cam.sequence.to_string()));
    r.headers.push((
        "X-Skywatch-Frame-Size",
        format!("{}x{}", cam.width, cam.height),
    ));
    r
}

fn latency_rows(run_dir: &RunDir) -> serde_json::Value {
    let snap = collect_run(run_dir);
    let rows: Vec<serde_json::Value> = snap
        .latency
        .iter()
        .map(|((stage, metric), p)| {
            json!({"stage": stage, "metric": metric, "p50": p.p50, "p99": p.p99, "max": p.max, "count": p.count})
        })
        .collect();
    json!({
        "latency": rows,
        "stages": snap.stages.iter().map(|(s, (n, _))| json!({"stage": s, "instances": n, "restarts": n.saturating_sub(1)})).collect::<Vec<_>>(),
    })
}

fn state(v: &View, latency: &serde_json::Value) -> serde_json::Value {
    let cams: Vec<serde_json::Value> = v
        .cams
        .iter()
        .map(|c| {
            let tracks: Vec<serde_json::Value> = c
                .batches
                .back()
                .map(|b| {
                    b.items
                        .iter()
                        .map(|it| {
                            json!({
                                "local_id": it.local_id,
                                "global_id": v.gid.get(&(c.camera, it.local_id)),
                                "class": it.class.map(|(k, _)| ObjectClass::name_of(k)),
                                "prob": it.class.map(|(_, p)| round3(p)),
                                "box": [it.x, it.y, it.w, it.h],
                            })
                        })
                        .collect()
                })
                .unwrap_or_default();
            json!({
                "camera": c.camera,
                "name": v.names.name(c.camera),
                "sequence": c.sequence,
                "width": c.width,
                "height": c.height,
                "frames_seen": c.frames_seen,
                "tracks": tracks,
            })
        })
        .collect();
    let globals: Vec<serde_json::Value> = v
        .globals
        .iter()
        .map(|g| {
            json!({
                "global_id": g.global_id,
                "class": g.class.map(|(k, _)| ObjectClass::name_of(k)),
                "prob": g.class.map(|(_, p)| round3(p)),
                "votes": g.votes,
                "members": g.members.iter().map(|m| [m.0 as u64, m.1]).collect::<Vec<_>>(),
            })
        })
        .collect();
    json!({
        "mono_ns": mono_ns(),
        "cameras": cams,
        "global": globals,
        "alerts": v.alerts,
        "latency": latency["latency"],
        "stages": latency["stages"],
        "bad_messages": v.bad_messages,
    })
}

/// The page: static HTML, its script polls the pictures and the state.
fn page(name: &str, cameras: &[u32], names: &CameraNames, fps: f64) -> String {
    // Camera names are letters, digits, spaces and -_. (checked with the config).
    let tiles: String = cameras
        .iter()
        .map(|c| {
            let n = names.name(*c);
            format!(
                "<figure class=\"cam\" data-camera=\"{c}\"><img id=\"cam{c}\" alt=\"camera {n}\" data-seq=\"\"><figcaption>{n} <span id=\"cap{c}\"></span></figcaption></figure>"
            )
        })
        .collect();
    let name = name.replace(['<', '>', '&', '"'], "");
    PAGE.replace("{NAME}", &name)
        .replace("{TILES}", &tiles)
        .replace(
            "{CAMERAS}",
            &serde_json::to_string(cameras).unwrap_or_default(),
        )
        .replace("{PERIOD_MS}", &((1000.0 / fps).round() as u64).to_string())
}

const PAGE: &str = r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>skywatch {NAME}</title>
<style>
body{font-family:sans-serif;background:#111;color:#ddd;margin:12px}
h1{font-size:18px;margin:0 0 8px 0}
#cams{display:flex;flex-wrap:wrap;gap:8px}
figure.cam{margin:0;background:#000;padding:4px}
figure.cam img{display:block;width:480px;min-height:100px;background:#222}
figcaption{font-size:12px;padding-top:2px}
#side{display:flex;gap:24px;flex-wrap:wrap;margin-top:10px}
table{border-collapse:collapse;font-size:12px}
td,th{padding:1px 8px;text-align:left;border-bottom:1px solid #333}
button{margin-left:12px}
.alert{color:#ff6}
</style></head>
<body>
<h1>skywatch {NAME} <button id="pause">pause</button> <span id="status"></span></h1>
<div id="cams">{TILES}</div>
<div id="side">
<div><h2>global tracks</h2><table id="global"><thead><tr><th>id</th><th>class</th><th>prob</th><th>members (camera:local)</th></tr></thead><tbody></tbody></table></div>
<div><h2>alerts</h2><ul id="alerts"></ul></div>
<div><h2>latency (ms)</h2><table id="latency"><thead><tr><th>stage</th><th>metric</th><th>p50</th><th>p99</th><th>max</th></tr></thead><tbody></tbody></table></div>
</div>
<script>
const CAMERAS = {CAMERAS};
const PERIOD_MS = {PERIOD_MS};
let paused = false;
document.getElementById('pause').onclick = () => {
  paused = !paused;
  document.getElementById('pause').textContent = paused ? 'resume' : 'pause';
  document.body.dataset.paused = paused ? '1' : '';
};
async function frame(cam) {
  if (!paused) {
    try {
      const r = await fetch('/frame/' + cam + '.jpg', {cache: 'no-store'});
      if (r.ok) {
        const seq = r.headers.get('X-Skywatch-Sequence');
        const size = r.headers.get('X-Skywatch-Frame-Size');
        const url = URL.createObjectURL(await r.blob());
        const img = document.getElementById('cam' + cam);
        await new Promise(done => {
          img.onload = done; img.onerror = done;
          const old = img.src; img.src = url;
          if (old.startsWith('blob:')) URL.revokeObjectURL(old);
        });
        if (!paused) {
          img.dataset.seq = seq; img.dataset.frameSize = size;
          document.getElementById('cap' + cam).textContent = 'frame ' + seq;
        }
      }
    } catch (e) {}
  }
  setTimeout(() => frame(cam), PERIOD_MS);
}
function cell(row, text) { const td = document.createElement('td'); td.textContent = text; row.appendChild(td); }
async function state() {
  if (!paused) {
    try {
      const s = await (await fetch('/state.json', {cache: 'no-store'})).json();
      const g = document.querySelector('#global tbody'); g.innerHTML = '';
      for (const t of s.global) {
        const r = document.createElement('tr');
        cell(r, 'G' + t.global_id); cell(r, t.class || '-'); cell(r, t.prob == null ? '-' : t.prob.toFixed(2));
        cell(r, t.members.map(m => m[0] + ':' + m[1]).join(' ')); g.appendChild(r);
      }
      const a = document.getElementById('alerts'); a.innerHTML = '';
      for (const x of s.alerts) {
        const li = document.createElement('li'); li.className = 'alert';
        li.textContent = new Date(x.wall_ns / 1e6).toLocaleTimeString() + ' ' + x.class + ' ' + x.prob.toFixed(2) +
          (x.global_id ? ' G' + x.global_id : ' ' + x.camera_names.join(' ') + ' L' + x.local_id);
        a.appendChild(li);
      }
      const l = document.querySelector('#latency tbody'); l.innerHTML = '';
      for (const x of s.latency) {
        const r = document.createElement('tr');
        cell(r, x.stage); cell(r, x.metric); cell(r, x.p50.toFixed(2)); cell(r, x.p99.toFixed(2)); cell(r, x.max.toFixed(2));
        l.appendChild(r);
      }
      const restarts = s.stages.reduce((n, x) => n + x.restarts, 0);
      document.getElementById('status').textContent = s.global.length + ' global tracks, ' + restarts + ' restarts';
    } catch (e) {}
  }
  setTimeout(state, 1000);
}
for (const c of CAMERAS) frame(c);
state();
</script>
</body></html>
"#;
