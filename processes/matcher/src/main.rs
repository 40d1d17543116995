//! `matcher`: one. Subscribes to the track batches of every camera in one WaitSet,
//! keeps a bounded history per local track and publishes global tracks (global id
//! → the local tracks that belong to it, fused class) on `skywatch/<ns>/global`
//! after every batch, with the batch's capture time.
//!
//! The windowed association (seed 000, Alg. 1) runs every `matcher.every_frames`
//! frames on a worker thread over the trailing `matcher.window_frames`: the frame
//! path only appends to histories and publishes, so a heavy association round never
//! delays it. Results come back over a crossbeam channel and are applied to the id
//! book, which carries ids forward.
//!
//! Every 0.5 s the matcher saves the global id and links of every local track it
//! holds (`state/matcher_ids.json`); a restarted matcher takes them over, so the
//! tracks it knew keep their ids, and rebuilds histories and geometry from what it
//! receives. Ids it hands out itself start in a fresh range (the run's base from
//! `state/run.json` + generation × 10⁶ + 1), so they never collide with earlier
//! ones of this run or of an earlier run in the same runs folder.

use std::collections::HashSet;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use std::thread::JoinHandle;

use crossbeam::channel::{bounded, Receiver, Sender, TryRecvError};
use skywatch_classify::ClassBelief;
use skywatch_contract::{
    open_event, open_global, validate_tracks, GlobalTrack, Ipc, LocalRef, MAX_CAMERAS,
    MAX_GLOBAL_TRACKS,
};
use skywatch_matching::{
    associate, IdBook, PairGeometry, PairKey, PairMatch, Reid, SavedId, TrackHistory, TrackKey,
    TrackStore,
};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, release_free_heap, run_waitset, subscribe_all_tracks,
    FileWriter, Flow, Handlers, IpcContext, LatencyHistogram, StageArgs, StatsFile,
};
use skywatch_stage::StageCtx;
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch matcher stage: global identities across cameras")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

/// Global ids of one matcher instance start at `generation * ID_RANGE + 1`.
const ID_RANGE: u64 = 1_000_000;

/// How often the matcher writes its counters and saves its ids.
const STATS_EVERY: Duration = Duration::from_millis(500);
/// Freed heap is handed back to the system every this many stats ticks (10 s).
const RELEASE_HEAP_EVERY_TICKS: u64 = 20;

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    if let Err(e) = run(&cli) {
        error!("matcher: {e:#}");
        std::process::exit(2);
    }
}

struct Round {
    window: Vec<TrackHistory>,
}

/// What an association round sends back.
struct Outcome {
    matches: Vec<PairMatch>,
    seen: HashSet<TrackKey>,
    evaluated: Vec<PairKey>,
    ns: u64,
    /// Camera pairs whose time offset follows a drifting clock.
    drifting: u64,
}

/// Starts the association thread: it runs one round per [`Round`] received and
/// sends back its [`Outcome`]; it ends when the round sender is dropped.
fn spawn_association(
    params: skywatch_matching::MatcherParams,
    frame_ns: u64,
) -> Result<(Sender<Round>, Receiver<Outcome>, JoinHandle<()>)> {
    let (round_tx, round_rx) = bounded::<Round>(1);
    let (result_tx, result_rx) = bounded::<Outcome>(2);
    let worker = std::thread::Builder::new()
        .name("association".into())
        .spawn(move || {
            let mut geometry = PairGeometry::default();
            let mut drifting: HashSet<PairKey> = HashSet::new();
            while let Ok(round) = round_rx.recv() {
                let t0 = mono_ns();
                let m = associate(&round.window, &params, &mut geometry, frame_ns);
                let ns = mono_ns() - t0;
                report_drift(&geometry, &mut drifting);
                let seen: HashSet<TrackKey> = round.window.iter().map(|h| h.key).collect();
                let outcome = Outcome {
                    matches: m,
                    seen,
                    evaluated: geometry.evaluated.clone(),
                    ns,
                    drifting: drifting.len() as u64,
                };
                if result_tx.send(outcome).is_err() {
                    break;
                }
            }
        })
        .context("starting the association thread")?;
    Ok((round_tx, result_rx, worker))
}

/// Logs each camera pair whose clock starts or stops drifting; `drifting` holds
/// the pairs that drift now.
fn report_drift(geometry: &PairGeometry, drifting: &mut HashSet<PairKey>) {
    for (pair, clock) in &geometry.clock {
        if clock.drifting() && drifting.insert(*pair) {
            warn!(
                "matcher: camera {}'s clock drifts against camera {}'s by {:.2} ms/s \
                 (variable frame rate or unsynchronised clocks); its time offset \
                 follows the drift",
                pair.1,
                pair.0,
                clock.drift * 1e3
            );
        } else if !clock.drifting() && drifting.remove(pair) {
            info!(
                "matcher: camera {} and camera {} keep one time offset again",
                pair.0, pair.1
            );
        }
    }
}

/// The id book of this matcher instance: a fresh id range of its own, and the
/// ids its predecessor saved at `state_path` taken over (a damaged file is
/// logged and ignored).
fn open_id_book(
    run_dir: &skywatch_runtime::RunDir,
    generation: u32,
    params: &skywatch_matching::MatcherParams,
    state_path: &std::path::Path,
    stats: &mut StatsFile,
) -> IdBook {
    // Each run of a runs folder has its own range of ids (state/run.json), so
    // ids never repeat across runs, a power cut between them included.
    let mut book = IdBook::new(run_dir.global_id_base() + generation as u64 * ID_RANGE + 1)
        .with_reid(Reid::from_params(params));
    // A restarted matcher takes over the ids its predecessor gave (saved every
    // 0.5 s); ids it hands out itself come from its own range.
    match load_ids(state_path) {
        Ok((ids, links)) if !ids.is_empty() => {
            info!(
                "matcher: took over {} global ids and {} links from {}",
                ids.len(),
                links.len(),
                state_path.display()
            );
            book.restore(&ids, &links);
            stats.set(counter::IDS_TAKEN_OVER, ids.len() as u64);
        }
        Ok(_) => {}
        Err(e) => warn!("matcher: ignoring {}: {e}", state_path.display()),
    }
    if let Some(dir) = state_path.parent() {
        if let Err(e) = std::fs::create_dir_all(dir) {
            warn!("matcher: cannot create {}: {e}", dir.display());
        }
    }
    book
}

/// The matcher stage: its ports, the track store and id book, the association
/// thread's channels, counters and files.
struct Stage {
    cameras: Vec<u32>,
    subs: Vec<skywatch_runtime::TrackSubscriber>,
    publisher: GlobalPublisher,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    /// None once the stage finishes (which ends the association thread).
    round_tx: Option<Sender<Round>>,
    result_rx: Receiver<Outcome>,
    store: TrackStore,
    book: IdBook,
    state_path: std::path::PathBuf,
    frame_ns: u64,
    window_ns: u64,
    timeout_ns: u64,
    delay_ns: u64,
    proc_hist: LatencyHistogram,
    e2e: LatencyHistogram,
    assoc_hist: LatencyHistogram,
    newest_capture: u64,
    batches: u64,
    bad: u64,
    rounds: u64,
    drifting: u64,
    published: u64,
    ticks: u64,
    stats: StatsFile,
    run_dir: skywatch_runtime::RunDir,
    files: FileWriter,
}

/// The WaitSet's intervals, in the order [`Stage::on_tick`] reads them.
const ROUND_TICK: usize = 0;
const STATS_TICK: usize = 1;

impl Handlers for Stage {
    /// Track batches of camera slot `k` arrived.
    fn on_event(&mut self, k: usize) -> Result<Flow> {
        loop {
            let sample = match self.subs[k].receive() {
                Ok(Some(s)) => s,
                Ok(None) => return Ok(Flow::Continue),
                Err(e) => {
                    warn!("matcher: receive cam {}: {e:?}", self.cameras[k]);
                    return Ok(Flow::Continue);
                }
            };
            self.take_batch(k, sample.payload());
        }
    }

    fn on_tick(&mut self, tick: usize) -> Result<Flow> {
        match tick {
            ROUND_TICK => self.start_round(),
            STATS_TICK => self.checkpoint(),
            _ => {}
        }
        Ok(Flow::Continue)
    }
}

impl Stage {
    /// Adds one camera's batch to the histories, applies a finished round,
    /// gives ids to tracks no camera shares and publishes the global tracks.
    fn take_batch(&mut self, k: usize, batch: &skywatch_contract::TrackBatch) {
        let t0 = mono_ns();
        let tracks = match validate_tracks(batch) {
            Ok(t) if batch.camera == self.cameras[k] => t,
            Ok(_) => {
                self.bad += 1;
                warn!(
                    "matcher: batch on camera {}'s service claims camera {}",
                    self.cameras[k], batch.camera
                );
                return;
            }
            Err(e) => {
                self.bad += 1;
                warn!(
                    "matcher: track batch of camera {} rejected: {e}",
                    self.cameras[k]
                );
                return;
            }
        };
        self.batches += 1;
        self.store
            .add_batch(batch.camera, batch.capture_mono_ns, tracks);
        self.newest_capture = self.newest_capture.max(batch.capture_mono_ns);
        let newest = self.newest_capture;
        let settled = newest.saturating_sub(self.delay_ns);
        // Results of a finished round.
        match self.result_rx.try_recv() {
            Ok(o) => {
                self.drifting = o.drifting;
                self.book.apply(
                    &o.matches,
                    &o.seen,
                    &o.evaluated,
                    &self.store.tracks,
                    newest,
                    settled,
                );
                self.assoc_hist.record_ns(o.ns);
                self.rounds += 1;
            }
            Err(TryRecvError::Empty) | Err(TryRecvError::Disconnected) => {}
        }
        self.book.assign_lonely(&self.store.tracks, settled, newest);
        if publish(
            &self.publisher,
            &self.store,
            &self.book,
            batch.capture_mono_ns,
        ) {
            self.published += 1;
            let _ = self.notifier.notify();
        }
        let now = mono_ns();
        self.proc_hist.record_ns(now - t0);
        self.e2e
            .record_ns_corrected(now.saturating_sub(batch.capture_mono_ns), self.frame_ns);
    }

    /// Ages out ended tracks and hands the trailing window to the association
    /// thread (skipped while the previous round still runs).
    fn start_round(&mut self) {
        if self.newest_capture == 0 {
            return;
        }
        let gone = self.store.age_out(self.newest_capture, self.timeout_ns);
        self.book.forget(&gone);
        let window = self
            .store
            .window(self.newest_capture.saturating_sub(self.window_ns));
        if let Some(tx) = &self.round_tx {
            let _ = tx.try_send(Round { window });
        }
    }

    fn set_counters(&mut self) {
        let s = &mut self.stats;
        s.set(counter::BATCHES, self.batches);
        s.set(counter::BAD_BATCHES, self.bad);
        s.set(counter::ROUNDS, self.rounds);
        s.set(counter::PUBLISHED, self.published);
        s.set(counter::RELABELS, self.book.relabels);
        s.set(counter::DRIFTING_CLOCKS, self.drifting);
    }

    /// Saves the ids and writes the counters and histograms, all through the
    /// file writer (a busy disk must not hold up the association).
    fn checkpoint(&mut self) {
        self.ticks += 1;
        if self.ticks.is_multiple_of(RELEASE_HEAP_EVERY_TICKS) {
            release_free_heap();
        }
        let ids = self.book.export(&self.store.tracks);
        let links = self.book.export_links(&self.store.tracks);
        if let Err(e) = save_ids(&self.state_path, &ids, &links, &self.files) {
            warn!("matcher: cannot save ids: {e}");
        }
        self.set_counters();
        skywatch_runtime::stats::save_stage(
            &mut self.stats,
            &[&self.proc_hist, &self.e2e, &self.assoc_hist],
            &self.run_dir,
            "matcher",
            Some(&self.files),
        );
    }

    /// Ends the association thread and writes the last counters directly.
    fn finish(mut self, worker: JoinHandle<()>) {
        self.round_tx = None;
        let _ = worker.join();
        self.files.finish();
        // The last save is direct (its errors end the stage with an error), so it
        // reports what the writer dropped itself.
        self.stats
            .set(counter::STATS_WRITES_SKIPPED, self.files.skipped());
        self.set_counters();
        // A failed write (a full disk) is logged once by the runtime.
        let _ = self.stats.save(&self.run_dir.stats_dir());
        for h in [&self.proc_hist, &self.e2e, &self.assoc_hist] {
            let _ = h.save(&self.run_dir.hist_dir(), "matcher");
        }
        info!(
            "matcher: {} batches, {} association rounds, {} global batches",
            self.batches, self.rounds, self.published
        );
    }
}

fn run(cli: &Cli) -> Result<()> {
    let StageCtx {
        cfg,
        run_dir,
        names,
        node,
        mut stats,
        ..
    } = StageCtx::init(&cli.stage, "matcher")?;
    let params = cfg.matcher;
    let delivery = cfg.delivery();
    let cameras: Vec<u32> = cfg.cameras().iter().map(|c| c.id).collect();
    let (subs, listeners) = subscribe_all_tracks(&node, &names, &cameras, delivery, "matcher")?;
    let publisher = open_global(&node, &names)?
        .publisher_builder()
        .create()
        .ipc("matcher: publisher")?;
    let notifier = open_event(&node, &names.global())?
        .notifier_builder()
        .create()
        .ipc("matcher: notifier")?;
    let frame_ns = (1e9 / cfg.scene.fps) as u64;
    let (round_tx, result_rx, worker) = spawn_association(params, frame_ns)?;
    let state_path = run_dir.root.join("state").join("matcher_ids.json");
    let book = open_id_book(
        &run_dir,
        cli.stage.generation,
        &params,
        &state_path,
        &mut stats,
    );
    let _ = stats.save(&run_dir.stats_dir());
    // Ids, counters and histograms are written on a thread of their own while
    // running: a busy disk must not hold up the association.
    let files = FileWriter::spawn("matcher").context("starting the file writer")?;
    let mut stage = Stage {
        cameras,
        subs,
        publisher,
        notifier,
        round_tx: Some(round_tx),
        result_rx,
        store: TrackStore::new(params.history_len),
        book,
        state_path,
        frame_ns,
        window_ns: params.window_frames as u64 * frame_ns,
        timeout_ns: (params.track_timeout_s * 1e9) as u64,
        delay_ns: (params.assign_delay_s * 1e9) as u64,
        proc_hist: LatencyHistogram::new(histogram::MATCHER_PROCESSING),
        e2e: LatencyHistogram::new(histogram::CAPTURE_TO_GLOBAL),
        assoc_hist: LatencyHistogram::new(histogram::ASSOCIATION),
        newest_capture: 0,
        batches: 0,
        bad: 0,
        rounds: 0,
        drifting: 0,
        published: 0,
        ticks: 0,
        stats,
        run_dir,
        files,
    };
    let round_every = Duration::from_nanos(params.every_frames.max(1) as u64 * frame_ns);
    let listeners: Vec<_> = listeners.iter().collect();
    let result = run_waitset(
        "matcher",
        &listeners,
        &[round_every, STATS_EVERY],
        &mut stage,
    );
    stage.finish(worker);
    result
}

type GlobalPublisher =
    iceoryx2::port::publisher::Publisher<Ipc, skywatch_contract::GlobalTrackBatch, ()>;

/// Global ids and links of the known local tracks:
/// `{"ids": [[camera, local_id, global_id, observations], ...], "links": [[camera,
/// local_id, camera, local_id, evidence], ...]}`, handed to `files` (written off
/// the association's thread).
fn save_ids(
    path: &std::path::Path,
    ids: &[SavedId],
    links: &[(TrackKey, TrackKey, f64)],
    files: &FileWriter,
) -> std::io::Result<()> {
    let ids: Vec<(u32, u64, u64, u32)> = ids
        .iter()
        .map(|s| (s.key.camera, s.key.local_id, s.gid, s.seen))
        .collect();
    let links: Vec<(u32, u64, u32, u64, f64)> = links
        .iter()
        .map(|(a, b, e)| (a.camera, a.local_id, b.camera, b.local_id, *e))
        .collect();
    let text = serde_json::to_vec(&serde_json::json!({"ids": ids, "links": links}))
        .map_err(std::io::Error::other)?;
    files.submit(path.to_path_buf(), text);
    Ok(())
}

type Saved = (Vec<SavedId>, Vec<(TrackKey, TrackKey, f64)>);

/// Reads what [`save_ids`] wrote; no file is nothing saved. A damaged file is an
/// error (the caller goes on without it).
fn load_ids(path: &std::path::Path) -> Result<Saved> {
    #[derive(serde::Deserialize)]
    struct File {
        ids: Vec<(u32, u64, u64, u32)>,
        links: Vec<(u32, u64, u32, u64, f64)>,
    }
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), Vec::new())),
        Err(e) => return Err(e.into()),
    };
    let f: File = serde_json::from_slice(&text).context("not a saved id book")?;
    let key = |camera, local_id| TrackKey { camera, local_id };
    Ok((
        f.ids
            .into_iter()
            .map(|(c, l, gid, seen)| SavedId {
                key: key(c, l),
                gid,
                seen,
            })
            .collect(),
        f.links
            .into_iter()
            .map(|(c1, l1, c2, l2, e)| (key(c1, l1), key(c2, l2), e))
            .collect(),
    ))
}

/// Publishes the current global tracks; false when no sample could be loaned.
fn publish(
    publisher: &GlobalPublisher,
    store: &TrackStore,
    book: &IdBook,
    capture_ns: u64,
) -> bool {
    let Ok(mut sample) = publisher.loan() else {
        return false;
    };
    let live: HashSet<TrackKey> = store
        .tracks
        .values()
        .filter(|h| h.is_live(capture_ns))
        .map(|h| h.key)
        .collect();
    let b = sample.payload_mut();
    b.capture_mono_ns = capture_ns;
    let mut n = 0;
    for (gid, members) in book.groups(&live) {
        if n == MAX_GLOBAL_TRACKS {
            break;
        }
        let mut g = GlobalTrack {
            global_id: gid,
            ..Default::default()
        };
        for (i, k) in members.iter().take(MAX_CAMERAS).enumerate() {
            g.members[i] = LocalRef {
                camera: k.camera,
                _reserved: 0,
                local_id: k.local_id,
            };
            g.member_count += 1;
        }
        let fused = ClassBelief::merge(
            members
                .iter()
                .filter_map(|k| store.tracks.get(k))
                .map(|h| ClassBelief::new(h.class_probs, h.class_votes)),
        );
        g.class_probs = fused.probs;
        g.class_votes = fused.votes;
        b.tracks[n] = g;
        n += 1;
    }
    b.count = n as u32;
    sample.send().is_ok()
}
