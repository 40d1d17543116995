//! `monitor`: one. Subscribes to the track batches of every camera (one WaitSet),
//! validates them and writes the run's outputs: per-camera MOTChallenge result
//! files (`mot/cam<N>.txt`, confirmed tracks matched in the frame) and the
//! JSON-lines event log (`events.jsonl`). It records the age of each batch at
//! arrival (capture → monitor).
//!
//! It also raises alerts: when a global track (or, in a one-camera pipeline, a
//! local track) becomes a confident member of the `[alerts]` class, one `alert`
//! line goes into the event log and one [`Alert`] onto `skywatch/<ns>/alerts`.
//! The fused class of every track is kept in `classes.json` (the live tracks, rewritten every second); a track that has not
//! been seen for `TRACK_GONE_NS` is appended to `classes.jsonl` and forgotten, so
//! the monitor's memory stays bounded however long it runs.
//!
//! Files are opened in append mode and written every half second and at exit,
//! whole lines only ([`LineFile`]), so a restarted monitor continues them and a
//! crash loses at most half a second. A full disk costs lines (held, then
//! dropped and counted as `file_lines_lost`), never the stage; they are written
//! again as soon as there is space. Past `retention.rotate_mb` a file is
//! rotated.

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use skywatch_classify::{AlertRule, ClassBelief};
use skywatch_contract::{
    open_alerts, open_event, validate_global, validate_tracks, Alert, Ipc, TrackLifecycle,
};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, release_free_heap, run_waitset, subscribe_all_tracks,
    subscribe_global, wall_ns, EventListener, Flow, GlobalSubscriber, Handlers, IpcContext,
    LatencyHistogram, LineFile, RunDir, StageArgs, StatsFile, TrackSubscriber,
};
use skywatch_stage::StageCtx;
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch monitor stage: writes MOT results and the event log")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    if let Err(e) = run(&cli) {
        error!("monitor: {e:#}");
        std::process::exit(2);
    }
}

/// One file per camera of every published track of every batch (the matcher's
/// input, replayed by `skywatch eval matcher`).
fn open_track_records(dir: &std::path::Path, cameras: &[u32], rotate: u64) -> Vec<LineFile> {
    let _ = std::fs::create_dir_all(dir);
    cameras
        .iter()
        .map(|&c| {
            LineFile::open(dir.join(format!("cam{c}.csv")))
                .rotate_at(rotate)
                .with_header(skywatch_contract::TRACK_RECORD_HEADER)
        })
        .collect()
}

type AlertPublisher = iceoryx2::port::publisher::Publisher<Ipc, Alert, ()>;

/// How often the outputs are flushed and the counters written.
const CHECKPOINT_EVERY: Duration = Duration::from_millis(500);
/// Freed heap is handed back to the system every this many checkpoints (10 s).
const RELEASE_HEAP_EVERY_TICKS: u64 = 20;

/// The monitor stage: its ports and its outputs.
struct Stage {
    out: Outputs,
    cameras: Vec<u32>,
    subs: Vec<TrackSubscriber>,
    global_sub: GlobalSubscriber,
    alert_pub: AlertPublisher,
    alert_notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    stats: StatsFile,
    run_dir: RunDir,
    ticks: u64,
}

impl Handlers for Stage {
    /// Listener `k` is camera slot `k`'s tracks, the one after the last camera
    /// the global tracks.
    fn on_event(&mut self, k: usize) -> Result<Flow> {
        match self.subs.get(k) {
            Some(sub) => self.out.drain(k, self.cameras[k], sub),
            None => self.out.drain_global(&self.global_sub),
        }
        self.publish_alerts();
        Ok(Flow::Continue)
    }

    fn on_tick(&mut self, _: usize) -> Result<Flow> {
        self.out.checkpoint(&mut self.stats, &self.run_dir);
        self.publish_alerts();
        self.ticks += 1;
        if self.ticks.is_multiple_of(RELEASE_HEAP_EVERY_TICKS) {
            release_free_heap();
        }
        Ok(Flow::Continue)
    }
}

impl Stage {
    /// Sends the alerts raised since the last call.
    fn publish_alerts(&mut self) {
        if self.out.raised.is_empty() {
            return;
        }
        for a in self.out.raised.drain(..) {
            if let Err(e) = self.alert_pub.send_copy(a) {
                warn!("monitor: alert send: {e:?}");
            }
        }
        let _ = self.alert_notifier.notify();
    }

    /// Drains what arrived before the stop, then flushes everything; every
    /// track's final class goes to `classes.jsonl`.
    fn finish(mut self) {
        let out = &mut self.out;
        out.drain_global(&self.global_sub);
        for (k, sub) in self.subs.iter().enumerate() {
            out.drain(k, self.cameras[k], sub);
        }
        out.events.push_fmt(format_args!(
            "{{\"wall_ns\":{},\"event\":\"monitor_stopped\"}}",
            wall_ns()
        ));
        out.save_classes(true);
        out.checkpoint(&mut self.stats, &self.run_dir);
        info!(
            "monitor: {} result lines, {} rejected batches",
            out.lines, out.bad
        );
    }
}

fn run(cli: &Cli) -> Result<()> {
    let StageCtx {
        cfg,
        run_dir,
        names,
        node,
        stats,
        ..
    } = StageCtx::init(&cli.stage, "monitor")?;
    let delivery = cfg.delivery();
    let cameras: Vec<u32> = cfg.cameras().iter().map(|c| c.id).collect();
    let (subs, listeners) = subscribe_all_tracks(&node, &names, &cameras, delivery, "monitor")?;
    let (global_sub, global_listener) = subscribe_global(&node, &names, "monitor")?;
    let alert_pub = open_alerts(&node, &names)?
        .publisher_builder()
        .create()
        .ipc("monitor: alert publisher")?;
    let alert_notifier = open_event(&node, &names.alerts())?
        .notifier_builder()
        .create()
        .ipc("monitor: alert notifier")?;
    let _ = std::fs::create_dir_all(run_dir.root.join("mot_global"));
    let rotate = cfg.retention.rotate_bytes();
    let open = |p: std::path::PathBuf| LineFile::open(p).rotate_at(rotate);
    let out = Outputs {
        line: String::with_capacity(256),
        unknown_below: cfg.classifier.unknown_below,
        mot_global: cameras
            .iter()
            .map(|&c| open(run_dir.root.join("mot_global").join(format!("cam{c}.txt"))))
            .collect(),
        gid: HashMap::new(),
        gids_seen: HashSet::new(),
        mot: cameras.iter().map(|&c| open(run_dir.mot(c))).collect(),
        events: open(run_dir.events()),
        age: LatencyHistogram::new(histogram::CAPTURE_TO_MONITOR),
        seen: HashMap::new(),
        batches: HashMap::new(),
        sizes: HashMap::new(),
        lines: 0,
        bad: 0,
        period_ns: (1e9 / cfg.scene.fps) as u64,
        rule: cfg.alerts.clone(),
        alert_on_local: cameras.len() < 2,
        alerted_global: HashSet::new(),
        alerted_local: HashSet::new(),
        alerts: 0,
        raised: Vec::new(),
        local_class: HashMap::new(),
        global_class: HashMap::new(),
        classes_path: run_dir.root.join("classes.json"),
        ended: open(run_dir.root.join("classes.jsonl")),
        record: match cfg.pipeline.record_tracks {
            false => None,
            true => Some(open_track_records(
                &run_dir.root.join("tracks"),
                &cameras,
                rotate,
            )),
        },
    };
    let mut stage = Stage {
        out,
        cameras,
        subs,
        global_sub,
        alert_pub,
        alert_notifier,
        stats,
        run_dir,
        ticks: 0,
    };
    stage.out.events.push_fmt(format_args!(
        "{{\"wall_ns\":{},\"event\":\"monitor_started\",\"generation\":{}}}",
        wall_ns(),
        cli.stage.generation
    ));
    // The first stats file tells the launcher this stage is connected.
    stage.out.checkpoint(&mut stage.stats, &stage.run_dir);
    let mut all: Vec<&EventListener> = listeners.iter().collect();
    all.push(&global_listener);
    let result = run_waitset("monitor", &all, &[CHECKPOINT_EVERY], &mut stage);
    stage.finish();
    result
}

/// The alert message of a fired belief; `fill` names the object.
fn alert_of(b: &ClassBelief, capture_mono_ns: u64, fill: impl FnOnce(&mut Alert)) -> Alert {
    let (class, prob) = b.best().map(|(c, p)| (c as u32, p)).unwrap_or((0, 0.0));
    let mut a = Alert {
        class,
        prob: prob.clamp(0.0, 1.0),
        votes: b.votes,
        wall_ns: wall_ns(),
        capture_mono_ns,
        ..Alert::default()
    };
    fill(&mut a);
    a
}

/// One row of `classes.json`: the class is `unknown` before any snapshot and
/// while the best class's probability is below `unknown_below`.
fn class_row(b: &ClassBelief, unknown_below: f32) -> serde_json::Value {
    let prob = b.best().map_or(0.0, |(_, p)| p);
    let class = b
        .reported(unknown_below)
        .map_or("unknown", |(c, _)| c.name());
    serde_json::json!({
        "class": class,
        "prob": (prob * 1000.0).round() / 1000.0,
        "votes": b.votes,
        "probs": b.probs.iter().map(|p| (p * 1000.0).round() / 1000.0).collect::<Vec<_>>(),
    })
}

/// Row of a local track (camera, local id).
fn local_row(camera: u32, local_id: u64, b: &ClassBelief, unknown_below: f32) -> serde_json::Value {
    let mut v = class_row(b, unknown_below);
    v["camera"] = camera.into();
    v["local_id"] = local_id.into();
    v
}

/// Row of a global track (global id, number of cameras).
fn global_row(
    global_id: u64,
    cameras: u32,
    b: &ClassBelief,
    unknown_below: f32,
) -> serde_json::Value {
    let mut v = class_row(b, unknown_below);
    v["global_id"] = global_id.into();
    v["cameras"] = cameras.into();
    v
}

impl Outputs {
    /// Moves ended tracks to `classes.jsonl`, forgets them, and writes the live
    /// ones to `classes.json` (atomically).
    fn save_classes(&mut self, all_ended: bool) {
        let now = mono_ns();
        let gone = |t: u64| all_ended || now.saturating_sub(t) > TRACK_GONE_NS;
        let unknown_below = self.unknown_below;
        let mut lines: Vec<serde_json::Value> = Vec::new();
        self.local_class.retain(|(c, id), (b, t)| {
            if !gone(*t) {
                return true;
            }
            lines.push(local_row(*c, *id, b, unknown_below));
            false
        });
        self.global_class.retain(|g, (b, n, t)| {
            if !gone(*t) {
                return true;
            }
            lines.push(global_row(*g, *n, b, unknown_below));
            false
        });
        for v in &lines {
            self.ended.push_fmt(format_args!("{v}"));
        }
        self.ended.flush();
        let before = self.seen.len();
        self.seen.retain(|_, t| !gone(*t));
        if self.seen.len() != before {
            let seen = &self.seen;
            self.gid.retain(|k, _| seen.contains_key(k));
            self.alerted_local.retain(|k| seen.contains_key(k));
            let live: HashSet<u64> = self.gid.values().copied().collect();
            self.alerted_global.retain(|g| live.contains(g));
            self.gids_seen.retain(|g| live.contains(g));
        }
        let mut local: Vec<serde_json::Value> = self
            .local_class
            .iter()
            .map(|((c, id), (b, _))| local_row(*c, *id, b, self.unknown_below))
            .collect();
        local.sort_by_key(|v| (v["camera"].as_u64(), v["local_id"].as_u64()));
        let mut global: Vec<serde_json::Value> = self
            .global_class
            .iter()
            .map(|(g, (b, n, _))| global_row(*g, *n, b, self.unknown_below))
            .collect();
        global.sort_by_key(|v| v["global_id"].as_u64());
        let doc = serde_json::json!({
            "alert_rule": { "class": self.rule.class, "min_prob": self.rule.min_prob, "min_votes": self.rule.min_votes },
            "alerts": self.alerts,
            "global": global,
            "local": local,
        });
        let text = serde_json::to_string_pretty(&doc).unwrap_or_default();
        // A failed write is logged once (files::track_write); the next tick
        // writes the file whole again.
        let _ = skywatch_runtime::files::track_write(
            &self.classes_path,
            skywatch_runtime::write_atomic(&self.classes_path, text.as_bytes()),
        );
    }
}

struct Outputs {
    /// Reused line buffer.
    line: String,
    mot: Vec<LineFile>,
    /// Results with global ids (multi-camera evaluation).
    mot_global: Vec<LineFile>,
    /// Latest global id of each local track.
    gid: HashMap<(u32, u64), u64>,
    gids_seen: HashSet<u64>,
    events: LineFile,
    age: LatencyHistogram,
    /// Capture time each confirmed local track was last written at.
    seen: HashMap<(u32, u64), u64>,
    batches: HashMap<u32, u64>,
    /// Frame size each camera's batches last reported.
    sizes: HashMap<u32, (u32, u32)>,
    lines: u64,
    bad: u64,
    period_ns: u64,
    rule: AlertRule,
    /// `classifier.unknown_below`.
    unknown_below: f32,
    /// One camera: no matcher, local tracks alert.
    alert_on_local: bool,
    alerted_global: HashSet<u64>,
    alerted_local: HashSet<(u32, u64)>,
    alerts: u64,
    /// Alerts raised and not yet published.
    raised: Vec<Alert>,
    /// Newest fused class of each local track with snapshots (camera, id) and the
    /// capture time it was seen at.
    local_class: HashMap<(u32, u64), (ClassBelief, u64)>,
    /// Newest fused class and number of cameras of each global track.
    global_class: HashMap<u64, (ClassBelief, u32, u64)>,
    classes_path: std::path::PathBuf,
    /// Final classes of tracks that ended (JSON lines).
    ended: LineFile,
    /// Every track batch per camera slot (`pipeline.record_tracks`).
    record: Option<Vec<LineFile>>,
}

/// A track not seen for this long has ended: its class goes to `classes.jsonl`
/// and the monitor forgets it (ids, class, alert state).
const TRACK_GONE_NS: u64 = 10_000_000_000;

impl Outputs {
    /// Writes every pending batch of camera slot `k`.
    #[expect(
        clippy::too_many_lines,
        reason = "one batch: every output file of a camera written from it"
    )]
    fn drain(&mut self, k: usize, camera: u32, sub: &TrackSubscriber) {
        loop {
            let sample = match sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    warn!("monitor: receive cam {camera}: {e:?}");
                    break;
                }
            };
            let batch = sample.payload();
            let tracks = match validate_tracks(batch) {
                Ok(t) => t,
                Err(e) => {
                    self.bad += 1;
                    warn!("monitor: track batch of camera {camera} rejected: {e}");
                    continue;
                }
            };
            if batch.camera != camera {
                self.bad += 1;
                warn!(
                    "monitor: batch on camera {camera}'s service claims camera {}",
                    batch.camera
                );
                continue;
            }
            *self.batches.entry(camera).or_default() += 1;
            let size = (batch.frame_width, batch.frame_height);
            if let Some(old) = self.sizes.insert(camera, size) {
                if old != size {
                    self.events.push_fmt(format_args!(
                        "{{\"wall_ns\":{},\"event\":\"camera_format_changed\",\"camera\":{camera},\"frame\":{},\"from\":[{},{}],\"to\":[{},{}]}}",
                        batch.wall_ns,
                        batch.sequence + 1,
                        old.0,
                        old.1,
                        size.0,
                        size.1
                    ));
                }
            }
            self.age.record_ns_corrected(
                mono_ns().saturating_sub(batch.capture_mono_ns),
                self.period_ns,
            );
            if let Some(rec) = self.record.as_mut() {
                for t in tracks {
                    self.line.clear();
                    skywatch_contract::write_track_record(&mut self.line, batch, t);
                    rec[k].push(self.line.trim_end_matches('\n'));
                }
            }
            for t in tracks {
                if t.class_votes > 0 {
                    let b = ClassBelief::new(t.class_probs, t.class_votes);
                    self.local_class
                        .insert((camera, t.local_id), (b, batch.capture_mono_ns));
                    if self.alert_on_local
                        && self.rule.fires(&b)
                        && self.alerted_local.insert((camera, t.local_id))
                    {
                        self.alerts += 1;
                        self.raised.push(alert_of(&b, batch.capture_mono_ns, |a| {
                            a.camera = camera;
                            a.local_id = t.local_id;
                        }));
                        self.events.push_fmt(format_args!("{{\"wall_ns\":{},\"event\":\"alert\",\"class\":\"{}\",\"prob\":{:.3},\"votes\":{},\"camera\":{},\"local_id\":{}}}",
                            wall_ns(),
                            self.rule.class,
                            b.best().map(|(_, p)| p).unwrap_or(0.0),
                            b.votes,
                            camera,
                            t.local_id
                        ));
                    }
                }
                if t.state != TrackLifecycle::Confirmed as u32 || t.missed != 0 {
                    continue;
                }
                self.mot[k].push_fmt(format_args!(
                    "{},{},{:.2},{:.2},{:.2},{:.2},{:.3},-1,-1,-1",
                    batch.sequence + 1,
                    t.local_id,
                    t.x,
                    t.y,
                    t.w,
                    t.h,
                    t.score
                ));
                self.lines += 1;
                if let Some(g) = self.gid.get(&(camera, t.local_id)) {
                    self.mot_global[k].push_fmt(format_args!(
                        "{},{},{:.2},{:.2},{:.2},{:.2},{:.3},-1,-1,-1",
                        batch.sequence + 1,
                        g,
                        t.x,
                        t.y,
                        t.w,
                        t.h,
                        t.score
                    ));
                }
                if self
                    .seen
                    .insert((camera, t.local_id), batch.capture_mono_ns)
                    .is_none()
                {
                    self.events.push_fmt(format_args!("{{\"wall_ns\":{},\"event\":\"track_confirmed\",\"camera\":{},\"local_id\":{},\"frame\":{},\"x\":{:.1},\"y\":{:.1}}}",
                        batch.wall_ns,
                        camera,
                        t.local_id,
                        batch.sequence + 1,
                        t.x + t.w / 2.0,
                        t.y + t.h / 2.0
                    ));
                }
            }
        }
    }

    /// Takes in the newest global tracks.
    fn drain_global(&mut self, sub: &GlobalSubscriber) {
        loop {
            let sample = match sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    warn!("monitor: receive global: {e:?}");
                    break;
                }
            };
            let globals = match validate_global(sample.payload()) {
                Ok(g) => g,
                Err(e) => {
                    self.bad += 1;
                    warn!("monitor: global batch rejected: {e}");
                    continue;
                }
            };
            let capture_ns = sample.payload().capture_mono_ns;
            for g in globals {
                for m in &g.members[..g.member_count as usize] {
                    self.gid.insert((m.camera, m.local_id), g.global_id);
                }
                let b = ClassBelief::new(g.class_probs, g.class_votes);
                if b.votes > 0 {
                    self.global_class
                        .insert(g.global_id, (b, g.member_count, capture_ns));
                }
                if self.rule.fires(&b) && self.alerted_global.insert(g.global_id) {
                    self.alerts += 1;
                    self.raised.push(alert_of(&b, capture_ns, |a| {
                        a.global_id = g.global_id;
                        a.member_count = g.member_count;
                        a.members = g.members;
                    }));
                    let members: Vec<String> = g.members[..g.member_count as usize]
                        .iter()
                        .map(|m| format!("[{},{}]", m.camera, m.local_id))
                        .collect();
                    self.events.push_fmt(format_args!("{{\"wall_ns\":{},\"event\":\"alert\",\"class\":\"{}\",\"prob\":{:.3},\"votes\":{},\"global_id\":{},\"members\":[{}]}}",
                        wall_ns(),
                        self.rule.class,
                        b.best().map(|(_, p)| p).unwrap_or(0.0),
                        b.votes,
                        g.global_id,
                        members.join(",")
                    ));
                }
                if g.member_count >= 2 && self.gids_seen.insert(g.global_id) {
                    let members: Vec<String> = g.members[..g.member_count as usize]
                        .iter()
                        .map(|m| format!("[{},{}]", m.camera, m.local_id))
                        .collect();
                    self.events.push_fmt(format_args!("{{\"wall_ns\":{},\"event\":\"global_track\",\"global_id\":{},\"members\":[{}]}}",
                        wall_ns(),
                        g.global_id,
                        members.join(",")
                    ));
                }
            }
        }
    }

    /// Flushes the files and writes counters and the histogram.
    fn checkpoint(&mut self, stats: &mut StatsFile, run_dir: &RunDir) {
        let records = self.record.iter_mut().flatten();
        for m in self
            .mot
            .iter_mut()
            .chain(self.mot_global.iter_mut())
            .chain(records)
            .chain(std::iter::once(&mut self.events))
        {
            m.flush();
        }
        self.save_classes(false);
        stats.set(counter::ALERTS, self.alerts);
        stats.set(counter::RESULT_LINES, self.lines);
        stats.set(counter::BAD_BATCHES, self.bad);
        for (c, n) in &self.batches {
            stats.set(&format!("batches_cam{c}"), *n);
        }
        // A failed write is logged once (files::track_write) and tried again
        // on the next tick.
        let _ = stats.save(&run_dir.stats_dir());
        let _ = self.age.save(&run_dir.hist_dir(), "monitor");
    }
}
