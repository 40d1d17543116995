//! `tracker`: one per camera. Blocks in a WaitSet on the camera's frame event,
//! drains the frame subscriber, validates each header against its payload, runs the
//! seed-001 detector between the previous and the current frame, updates the
//! multi-object tracker and publishes one track batch per frame (with the frame's
//! capture time) on `skywatch/<ns>/cam/<id>/tracks`.
//!
//! Suspicious tracks (the `[snapshots]` policy) get a snapshot: the current frame
//! cropped around the box with a margin, published on `skywatch/<ns>/snapshots`
//! at most once per track per interval while its class is uncertain. Class results
//! coming back from the classifier are fused per track and carried in the batch.
//! Neither waits for the classifier: it is off the frame path.
//!
//! The previous frame is kept as a held iceoryx2 sample (the subscriber may borrow
//! two), never copied. A gap in the sequence longer than
//! `tracker_stage.reset_gap_frames`, a discontinuity flag or a change of frame size
//! resets the tracks, so no track jumps across it.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use skywatch_classify::motion::MotionCues;
use skywatch_classify::{copy_crop, crop_rect, Calibration, ClassBelief, SnapshotScheduler};
use skywatch_config::PipelineConfig;
use skywatch_contract::{
    open_classes, open_event, open_frames, open_snapshots, open_tracks, validate_class,
    validate_frame, ClassResult, Delivery, FrameHeader, Ipc, SnapshotHeader, TrackBatch,
    TrackLifecycle, TrackState, MAX_TRACKS,
};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, run_waitset, FileWriter, Flow, Handlers, IpcContext,
    LatencyHistogram, RunDir, StageArgs, StatsFile,
};
use skywatch_stage::StageCtx;
use skywatch_vision::appearance::describe;
use skywatch_vision::tracker::TrackEvent;
use skywatch_vision::{CameraTracker, GrayRef, Phase, Tracker};
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch tracker stage: detection and multi-object tracking of one camera")]
struct Cli {
    /// Camera id.
    #[arg(long)]
    camera: u32,
    #[command(flatten)]
    stage: StageArgs,
}

/// Ids of one tracker instance start at `generation * ID_RANGE + 1`.
const ID_RANGE: u64 = 1_000_000;

type FrameSample = Sample<Ipc, [u8], FrameHeader>;
type SnapshotPublisher = iceoryx2::port::publisher::Publisher<Ipc, [u8], SnapshotHeader>;
type ClassSubscriber = iceoryx2::port::subscriber::Subscriber<Ipc, ClassResult, ()>;

/// The snapshot side of the tracker: publisher, per-track schedule and classes.
struct Snapshots {
    publisher: SnapshotPublisher,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    classes: ClassSubscriber,
    schedule: SnapshotScheduler,
    /// Per live track: its snapshots fused as the model gives them (what the
    /// snapshot policy reads), and fused after the snapshot temperature.
    beliefs: Vec<(u64, ClassBelief, ClassBelief)>,
    /// How the tempered belief becomes the class the track is published with
    /// (the model's calibration file).
    calibration: Calibration,
    /// How each live track moves (read only when the calibration fuses motion).
    cues: Vec<(u64, MotionCues)>,
    sent: u64,
    results: u64,
    bad_results: u64,
}

impl Snapshots {
    /// The snapshots of track `id` fused as the model gives them (no snapshot
    /// yet: the empty belief).
    fn belief(&self, id: u64) -> ClassBelief {
        self.beliefs
            .iter()
            .find(|(i, _, _)| *i == id)
            .map(|(_, b, _)| *b)
            .unwrap_or_default()
    }

    /// The class of track `id` as published: its tempered belief through the
    /// calibration, with its motion.
    fn told(&self, id: u64) -> ClassBelief {
        let b = self
            .beliefs
            .iter()
            .find(|(i, _, _)| *i == id)
            .map(|(_, _, b)| *b)
            .unwrap_or_default();
        let cues = self.cues.iter().find(|(i, _)| *i == id).map(|(_, c)| c);
        self.calibration.track_belief(&b, cues)
    }

    /// Takes in where each matched track is in frame `sequence`; forgets the
    /// motion of tracks that ended.
    fn follow_motion(&mut self, tracker: &Tracker, sequence: u64) {
        if self.calibration.motion.is_none() {
            return;
        }
        self.cues
            .retain(|(id, _)| tracker.tracks().iter().any(|t| t.id == *id));
        for t in tracker.tracks().iter().filter(|t| t.missed == 0) {
            let room = self.cues.len() < self.cues.capacity();
            match self.cues.iter_mut().find(|(i, _)| *i == t.id) {
                Some((_, c)) => c.update(sequence, t.bbox()),
                None if room => {
                    let mut c = MotionCues::default();
                    c.update(sequence, t.bbox());
                    self.cues.push((t.id, c));
                }
                None => {}
            }
        }
    }

    fn clear(&mut self) {
        self.schedule.clear();
        self.beliefs.clear();
        self.cues.clear();
    }
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    if let Err(e) = run(&cli) {
        error!("tracker-{}: {e:#}", cli.camera);
        std::process::exit(2);
    }
}

struct State {
    cfg: PipelineConfig,
    camera: u32,
    cam: CameraTracker,
    prev: Option<FrameSample>,
    age_hist: LatencyHistogram,
    proc_hist: LatencyHistogram,
    detect_hist: LatencyHistogram,
    frames: u64,
    missed: u64,
    /// Most frames missed in one gap: a stall shows here, scattered losses do not.
    longest_miss: u64,
    bad_frames: u64,
    resets: u64,
    first_seq: Option<u64>,
    last_seq: u64,
    confirmed: u64,
    period_ns: u64,
    last_bad_log: u64,
    snaps: Option<Snapshots>,
}

type TrackPublisher = iceoryx2::port::publisher::Publisher<Ipc, TrackBatch, ()>;
type FrameSubscriber = iceoryx2::port::subscriber::Subscriber<Ipc, [u8], FrameHeader>;

/// The tracker stage: its ports, its files and the state of its camera.
struct Stage {
    name: String,
    st: State,
    subscriber: FrameSubscriber,
    publisher: TrackPublisher,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    stats: StatsFile,
    run_dir: RunDir,
    files: FileWriter,
}

/// How often the counters and histograms are written.
const STATS_EVERY: Duration = Duration::from_millis(500);

impl Handlers for Stage {
    /// Frames arrived: each is processed in order.
    fn on_event(&mut self, _: usize) -> Result<Flow> {
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => process(&mut self.st, sample, &self.publisher, &self.notifier)?,
                Ok(None) => return Ok(Flow::Continue),
                Err(e) => {
                    warn!("{}: receive: {e:?}", self.name);
                    return Ok(Flow::Continue);
                }
            }
        }
    }

    fn on_tick(&mut self, _: usize) -> Result<Flow> {
        self.save();
        Ok(Flow::Continue)
    }
}

impl Stage {
    /// Writes the counters and histograms: through the file writer (off the
    /// frame path) while it runs, directly once it has finished.
    fn save(&mut self) {
        save(
            &mut self.st,
            &mut self.stats,
            &self.run_dir,
            &self.name,
            Some(&self.files),
        );
    }

    /// Processes the frames that arrived before the stop (lossless runs depend
    /// on it) and writes the last counters.
    fn finish(mut self) -> Result<()> {
        let drained = loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    if let Err(e) = process(&mut self.st, sample, &self.publisher, &self.notifier) {
                        break Err(e);
                    }
                }
                _ => break Ok(()),
            }
        };
        self.files.finish();
        self.save();
        drained?;
        let st = &self.st;
        info!(
            "{}: {} frames, {} missed, {} bad, {} confirmed tracks",
            self.name, st.frames, st.missed, st.bad_frames, st.confirmed
        );
        Ok(())
    }
}

/// The snapshot publisher and the class subscriber, when the classifier and
/// snapshots are on.
fn open_snapshot_ports(
    node: &Node<Ipc>,
    names: &skywatch_contract::Names,
    cfg: &PipelineConfig,
    stage: &str,
) -> Result<Option<Snapshots>> {
    if !(cfg.classifier.enabled && cfg.snapshots.enabled) {
        return Ok(None);
    }
    let side = cfg.snapshots.max_side as usize;
    let svc = open_snapshots(node, names)?;
    let publisher = svc
        .publisher_builder()
        .initial_max_slice_len(side * side)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(2)
        .create()
        .ipc(format_args!("{stage}: snapshot publisher"))?;
    let notifier = open_event(node, &names.snapshots())?
        .notifier_builder()
        .create()
        .ipc(format_args!("{stage}: snapshot notifier"))?;
    let classes = open_classes(node, names)?
        .subscriber_builder()
        .create()
        .ipc(format_args!("{stage}: class subscriber"))?;
    let (model, _) = skywatch_stage::model_files(cfg);
    // A calibration file that cannot be used is named in the log; the tracks
    // go on with the model's classes as they are.
    let calibration = Calibration::load_beside(&model)
        .unwrap_or_else(|e| {
            warn!("{stage}: {e}; track classes uncalibrated");
            None
        })
        .unwrap_or_default();
    Ok(Some(Snapshots {
        calibration,
        cues: Vec::with_capacity(MAX_TRACKS * 2),
        publisher,
        notifier,
        classes,
        schedule: SnapshotScheduler::new(MAX_TRACKS * 2),
        beliefs: Vec::with_capacity(MAX_TRACKS * 2),
        sent: 0,
        results: 0,
        bad_results: 0,
    }))
}

/// The sky search's model check. Without its model the search is off and
/// tracking goes on on the frame difference alone, as the classifier stage
/// goes on without classes; the log says why, naming the model.
fn set_sky_verifier(tracker: &mut CameraTracker, cfg: &PipelineConfig, stage: &str) {
    match skywatch_stage::sky_verifier(cfg) {
        Ok(Some((v, view))) => {
            info!(
                "{stage}: sky search every {} frames",
                cfg.tracker_stage.chain.sky_search.every_frames
            );
            tracker.set_verifier(v, view);
        }
        Ok(None) => {}
        Err(e) => error!("{stage}: sky search off, tracking on the frame difference alone: {e:#}"),
    }
}

fn run(cli: &Cli) -> Result<()> {
    let StageCtx {
        name: stage,
        cfg,
        run_dir,
        names,
        node,
        mut stats,
    } = StageCtx::init(&cli.stage, &format!("tracker-{}", cli.camera))?;
    let cam = cfg
        .cameras()
        .into_iter()
        .find(|c| c.id == cli.camera)
        .with_context(|| format!("camera {} is not in the configuration", cli.camera))?;
    let delivery = cfg.delivery();
    let frames = open_frames(&node, &names, cam.id, delivery)?;
    let subscriber = frames
        .subscriber_builder()
        .create()
        .ipc(format_args!("{stage}: frame subscriber"))?;
    let listener = open_event(&node, &names.frames(cam.id))?
        .listener_builder()
        .create()
        .ipc(format_args!("{stage}: listener"))?;
    let publisher = open_tracks(&node, &names, cam.id, delivery)?
        .publisher_builder()
        .backpressure_strategy(match delivery {
            Delivery::Live => BackpressureStrategy::DiscardData,
            Delivery::Lossless => BackpressureStrategy::RetryUntilDelivered,
        })
        .create()
        .ipc(format_args!("{stage}: track publisher"))?;
    let notifier = open_event(&node, &names.tracks(cam.id))?
        .notifier_builder()
        .create()
        .ipc(format_args!("{stage}: notifier"))?;
    let snaps = open_snapshot_ports(&node, &names, &cfg, &stage)?;
    let first_id = cli.stage.generation as u64 * ID_RANGE + 1;
    let fps = if cam.source == skywatch_config::SourceKind::Sim {
        cfg.scene.fps
    } else {
        cam.fps
    };
    let mut tracker = CameraTracker::new(cfg.camera_params(), first_id);
    set_sky_verifier(&mut tracker, &cfg, &stage);
    let mut st = State {
        cam: tracker,
        cfg,
        camera: cam.id,
        prev: None,
        age_hist: LatencyHistogram::new(histogram::CAPTURE_TO_TRACKS),
        proc_hist: LatencyHistogram::new(histogram::TRACKER_PROCESSING),
        detect_hist: LatencyHistogram::new(histogram::DETECT),
        frames: 0,
        missed: 0,
        longest_miss: 0,
        bad_frames: 0,
        resets: 0,
        first_seq: None,
        last_seq: 0,
        confirmed: 0,
        period_ns: (1e9 / fps) as u64,
        last_bad_log: 0,
        snaps,
    };
    // The first stats file tells the launcher this stage is connected.
    save(&mut st, &mut stats, &run_dir, &stage, None);
    let files = FileWriter::spawn(&stage).context("starting the file writer")?;
    info!("{stage}: waiting for frames (first id {first_id})");
    if delivery == Delivery::Lossless {
        // A subscriber that has not connected to a new publisher yet is skipped
        // once its buffer is full: connect as soon as the capture's publisher
        // exists, before it starts sending.
        let t0 = mono_ns();
        while frames.dynamic_config().number_of_publishers() == 0 && mono_ns() - t0 < 30_000_000_000
        {
            if node.wait(Duration::from_millis(1)).is_err() {
                return Ok(());
            }
        }
        let _ = subscriber.update_connections();
    }
    let name = stage;
    let mut stage = Stage {
        name: name.clone(),
        st,
        subscriber,
        publisher,
        notifier,
        stats,
        run_dir,
        files,
    };
    let result = run_waitset(&name, &[&listener], &[STATS_EVERY], &mut stage);
    let finished = stage.finish();
    result.and(finished)
}

/// Writes the counters and histograms: through `files` (off the frame path) while
/// running, directly when `files` is None (at the start) or has finished (at the
/// end).
fn save(
    st: &mut State,
    stats: &mut StatsFile,
    run_dir: &RunDir,
    stage: &str,
    files: Option<&FileWriter>,
) {
    stats.set(counter::FRAMES, st.frames);
    stats.set(counter::FRAMES_MISSED, st.missed);
    stats.set(counter::LONGEST_MISS, st.longest_miss);
    stats.set(counter::BAD_FRAMES, st.bad_frames);
    stats.set(counter::RESETS, st.resets);
    stats.set(counter::CONFIRMED_TRACKS, st.confirmed);
    stats.set(counter::FIRST_SEQUENCE, st.first_seq.unwrap_or(0));
    stats.set(counter::LAST_SEQUENCE, st.last_seq);
    stats.set(counter::HAS_FRAMES, st.first_seq.is_some() as u64);
    // The tracker reads frames in place: no frame byte is copied.
    stats.set(counter::FRAME_BYTES_COPIED, 0);
    if let Some(sn) = &st.snaps {
        stats.set(counter::SNAPSHOTS_SENT, sn.sent);
        stats.set(counter::CLASS_RESULTS, sn.results);
        stats.set(counter::BAD_CLASS_RESULTS, sn.bad_results);
    }
    skywatch_runtime::stats::save_stage(
        stats,
        &[&st.age_hist, &st.proc_hist, &st.detect_hist],
        run_dir,
        stage,
        files,
    );
}

#[expect(
    clippy::too_many_lines,
    reason = "the per-frame path in the order it runs: header checks, continuity with the held frame, the camera chain, the track batch, snapshots"
)]
fn process(
    st: &mut State,
    sample: FrameSample,
    publisher: &TrackPublisher,
    notifier: &iceoryx2::port::notifier::Notifier<Ipc>,
) -> Result<()> {
    let t0 = mono_ns();
    let header = *sample.user_header();
    let frame = match validate_frame(sample.user_header(), sample.payload()) {
        Ok(f) => f,
        Err(e) => {
            st.bad_frames += 1;
            if t0 - st.last_bad_log > 1_000_000_000 {
                st.last_bad_log = t0;
                warn!(
                    "tracker-{}: frame {} rejected: {e} ({} rejected so far)",
                    st.camera, header.sequence, st.bad_frames
                );
            }
            return Ok(());
        }
    };
    if header.camera != st.camera {
        st.bad_frames += 1;
        warn!(
            "tracker-{}: frame from camera {} ignored",
            st.camera, header.camera
        );
        return Ok(());
    }
    let (w, h, stride) = (frame.width(), frame.height(), frame.stride());
    // Continuity with the held previous frame.
    let mut reset = header.flags & FrameHeader::FLAG_DISCONTINUITY != 0;
    if let Some(prev) = &st.prev {
        let ph = prev.user_header();
        if ph.width != header.width || ph.height != header.height {
            reset = true;
        }
        if header.sequence <= ph.sequence {
            reset = true;
        } else {
            let gap = header.sequence - ph.sequence - 1;
            st.missed += gap;
            st.longest_miss = st.longest_miss.max(gap);
            if gap > st.cfg.tracker_stage.reset_gap_frames {
                reset = true;
            }
        }
    }
    if reset && st.prev.is_some() {
        st.cam.reset();
        if let Some(sn) = st.snaps.as_mut() {
            sn.clear();
        }
        st.resets += 1;
        st.prev = None;
    }
    st.first_seq.get_or_insert(header.sequence);
    st.last_seq = header.sequence;
    st.frames += 1;
    let curr = GrayRef::new(frame.data, w, h, stride);
    let prev = match &st.prev {
        Some(prev) => {
            let pv = validate_frame(prev.user_header(), prev.payload())?;
            Some(GrayRef::new(pv.data, pv.width(), pv.height(), pv.stride()))
        }
        None => None,
    };
    let td = mono_ns();
    st.cam.step(prev, curr, header.sequence)?;
    if prev.is_some() {
        st.detect_hist.record_ns(mono_ns() - td);
    }
    for ev in st.cam.tracker().events() {
        if matches!(ev, TrackEvent::Confirmed { .. }) {
            st.confirmed += 1;
        }
    }
    if let Some(sn) = st.snaps.as_mut() {
        receive_classes(sn, st.camera, st.cam.tracker());
        sn.follow_motion(st.cam.tracker(), header.sequence);
    }
    // Publish this frame's tracks.
    let mut out = publisher.loan().ipc("track sample")?;
    let batch = out.payload_mut();
    batch.camera = st.camera;
    batch.sequence = header.sequence;
    batch.capture_mono_ns = header.capture_mono_ns;
    batch.wall_ns = header.wall_ns;
    batch.frame_width = header.width;
    batch.frame_height = header.height;
    batch.detections = st.cam.detections().len() as u32;
    batch.frames_missed = st.missed.min(u32::MAX as u64) as u32;
    let publish_tentative = st.cfg.tracker_stage.publish_tentative;
    let mut n = 0;
    for t in st.cam.tracker().tracks() {
        if n == MAX_TRACKS {
            break;
        }
        let state = match t.phase {
            Phase::Confirmed => TrackLifecycle::Confirmed,
            Phase::Lost => TrackLifecycle::Lost,
            Phase::Tentative if publish_tentative => TrackLifecycle::Tentative,
            Phase::Tentative => continue,
        };
        let (x, y, bw, bh) = st.cam.report_box(t);
        let (vx, vy) = t.kf.velocity();
        let ts = &mut batch.tracks[n];
        *ts = TrackState {
            local_id: t.id,
            state: state as u32,
            missed: t.missed,
            x,
            y,
            w: bw,
            h: bh,
            vx: vx as f32,
            vy: vy as f32,
            age: t.age,
            hits: t.hits,
            score: t.score,
            ..TrackState::default()
        };
        if t.phase == Phase::Confirmed {
            let (ox, oy, ow, oh) = t.bbox();
            describe(curr, ox, oy, ow, oh, &mut ts.appearance);
        }
        if let Some(sn) = &st.snaps {
            let b = sn.told(t.id);
            ts.class_votes = b.votes;
            ts.class_probs = b.probs;
        }
        n += 1;
    }
    batch.count = n as u32;
    out.send().ipc("track send")?;
    let _ = notifier.notify();
    let now = mono_ns();
    st.proc_hist.record_ns(now - t0);
    st.age_hist
        .record_ns_corrected(now.saturating_sub(header.capture_mono_ns), st.period_ns);
    if let Some(sn) = st.snaps.as_mut() {
        take_snapshots(sn, &st.cfg, st.cam.tracker(), &header, frame.data, stride);
    }
    // Once connected to a (new) frame publisher, make its samples resident.
    if st.frames == 1 || header.flags & FrameHeader::FLAG_DISCONTINUITY != 0 {
        skywatch_runtime::prefault_shared_memory();
    }
    // The current frame becomes the held previous one; the old one is released.
    st.prev = Some(sample);
    Ok(())
}

/// Fuses the class results for this camera's live tracks; forgets the beliefs of
/// tracks that ended.
fn receive_classes(sn: &mut Snapshots, camera: u32, tracker: &Tracker) {
    while let Ok(Some(r)) = sn.classes.receive() {
        let r = *r.payload();
        if r.camera != camera {
            continue;
        }
        if validate_class(&r).is_err() {
            sn.bad_results += 1;
            continue;
        }
        sn.results += 1;
        if !tracker.tracks().iter().any(|t| t.id == r.local_id) {
            continue;
        }
        let room = sn.beliefs.len() < sn.beliefs.capacity();
        let tempered = sn.calibration.applied(r.probs);
        match sn.beliefs.iter_mut().find(|(i, _, _)| *i == r.local_id) {
            Some((_, b, c)) => {
                b.add(&r.probs);
                c.add(&tempered);
            }
            None if room => {
                let (mut b, mut c) = (ClassBelief::default(), ClassBelief::default());
                b.add(&r.probs);
                c.add(&tempered);
                sn.beliefs.push((r.local_id, b, c));
            }
            None => {}
        }
    }
    let live = |id: u64| tracker.tracks().iter().any(|t| t.id == id);
    sn.beliefs.retain(|(id, _, _)| live(*id));
    sn.schedule.retain(live);
}

/// Publishes a snapshot of every track the policy says is due.
fn take_snapshots(
    sn: &mut Snapshots,
    cfg: &skywatch_config::PipelineConfig,
    tracker: &Tracker,
    header: &FrameHeader,
    frame: &[u8],
    stride: usize,
) {
    let pol = &cfg.snapshots;
    for t in tracker.tracks() {
        let view = skywatch_stage::track_view(t);
        let (x, y, w, h) = (view.x, view.y, view.w, view.h);
        let belief = sn.belief(t.id);
        if !sn.schedule.due(pol, &view, &belief, header.capture_mono_ns) {
            continue;
        }
        let Some(rect) = crop_rect(
            [x, y, w, h],
            (header.width, header.height),
            pol.margin,
            pol.min_side,
        ) else {
            continue;
        };
        let side = pol.max_side as usize;
        let Ok(sample) = sn.publisher.loan_slice_uninit(side * side) else {
            continue;
        };
        // SAFETY: the sample lives in shared memory iceoryx2 mapped and
        // initialised; any byte is a valid u8. Only the crop's bytes are read by
        // the classifier (`width * height`, written below).
        let mut sample = unsafe { sample.assume_init() };
        let Some((cw, ch)) = copy_crop(
            frame,
            header.width,
            header.height,
            stride,
            rect,
            pol.max_side,
            sample.payload_mut(),
        ) else {
            continue;
        };
        *sample.user_header_mut() = SnapshotHeader {
            camera: header.camera,
            width: cw,
            height: ch,
            _reserved: 0,
            local_id: t.id,
            sequence: header.sequence,
            capture_mono_ns: header.capture_mono_ns,
            crop_x: rect.x as f32,
            crop_y: rect.y as f32,
            crop_w: rect.w as f32,
            crop_h: rect.h as f32,
            box_x: x,
            box_y: y,
            box_w: w,
            box_h: h,
        };
        if sample.send().is_ok() {
            sn.sent += 1;
            let _ = sn.notifier.notify();
        }
    }
}
