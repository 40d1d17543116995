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
use crossbeam::channel::{bounded, TryRecvError};
use iceoryx2::prelude::*;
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
    die_with_parent, init_logging, mono_ns, release_free_heap, subscribe_all_tracks, FileWriter,
    IpcContext, LatencyHistogram, StageArgs,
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

#[expect(
    clippy::too_many_lines,
    reason = "the stage's ports, state and WaitSet loop in one place; the common set-up is StageCtx"
)]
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
    let global = open_global(&node, &names)?;
    let publisher = global
        .publisher_builder()
        .create()
        .ipc("matcher: publisher")?;
    let gev = open_event(&node, &names.global())?;
    let notifier = gev.notifier_builder().create().ipc("matcher: notifier")?;

    // Worker thread: association rounds.
    let (round_tx, round_rx) = bounded::<Round>(1);
    let (result_tx, result_rx) = bounded::<Outcome>(2);
    let frame_ns_worker = (1e9 / cfg.scene.fps) as u64;
    let worker = std::thread::Builder::new()
        .name("association".into())
        .spawn(move || {
            let mut geometry = PairGeometry::default();
            let mut drifting: HashSet<PairKey> = HashSet::new();
            while let Ok(round) = round_rx.recv() {
                let t0 = mono_ns();
                let m = associate(&round.window, &params, &mut geometry, frame_ns_worker);
                let ns = mono_ns() - t0;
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

    let fps = cfg.scene.fps;
    let frame_ns = (1e9 / fps) as u64;
    let window_ns = params.window_frames as u64 * frame_ns;
    let timeout_ns = (params.track_timeout_s * 1e9) as u64;
    let delay_ns = (params.assign_delay_s * 1e9) as u64;
    let mut store = TrackStore::new(params.history_len);
    // Each run of a runs folder has its own range of ids (state/run.json), so
    // ids never repeat across runs, a power cut between them included.
    let mut book =
        IdBook::new(run_dir.global_id_base() + cli.stage.generation as u64 * ID_RANGE + 1)
            .with_reid(Reid::from_params(&params));
    // A restarted matcher takes over the ids its predecessor gave (saved every
    // 0.5 s); ids it hands out itself come from its own range.
    let state_path = run_dir.root.join("state").join("matcher_ids.json");
    match load_ids(&state_path) {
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
    let mut proc_hist = LatencyHistogram::new(histogram::MATCHER_PROCESSING);
    let mut e2e = LatencyHistogram::new(histogram::CAPTURE_TO_GLOBAL);
    let mut assoc_hist = LatencyHistogram::new(histogram::ASSOCIATION);
    let mut newest_capture = 0u64;
    let mut batches = 0u64;
    let mut bad = 0u64;
    let mut rounds = 0u64;
    let mut drifting = 0u64;
    let mut published = 0u64;
    let mut ticks = 0u64;
    let _ = stats.save(&run_dir.stats_dir());
    // Ids, counters and histograms are written on a thread of their own while
    // running: a busy disk must not hold up the association.
    let mut files = FileWriter::spawn("matcher").context("starting the file writer")?;

    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .ipc("matcher: waitset")?;
    let guards = listeners
        .iter()
        .map(|l| waitset.attach_notification(l))
        .collect::<Result<Vec<_>, _>>()
        .ipc("matcher: attach")?;
    let round_every = Duration::from_nanos(params.every_frames.max(1) as u64 * frame_ns);
    let round_tick = waitset
        .attach_interval(round_every)
        .ipc("matcher: interval")?;
    let stats_tick = waitset
        .attach_interval(STATS_EVERY)
        .ipc("matcher: interval")?;

    let on_event = |id: WaitSetAttachmentId<Ipc>| {
        for (k, g) in guards.iter().enumerate() {
            if !id.has_event_from(g) {
                continue;
            }
            let _ = listeners[k].try_wait(|_| {});
            loop {
                let sample = match subs[k].receive() {
                    Ok(Some(s)) => s,
                    Ok(None) => break,
                    Err(e) => {
                        warn!("matcher: receive cam {}: {e:?}", cameras[k]);
                        break;
                    }
                };
                let t0 = mono_ns();
                let batch = sample.payload();
                let tracks = match validate_tracks(batch) {
                    Ok(t) if batch.camera == cameras[k] => t,
                    Ok(_) => {
                        bad += 1;
                        warn!(
                            "matcher: batch on camera {}'s service claims camera {}",
                            cameras[k], batch.camera
                        );
                        continue;
                    }
                    Err(e) => {
                        bad += 1;
                        warn!(
                            "matcher: track batch of camera {} rejected: {e}",
                            cameras[k]
                        );
                        continue;
                    }
                };
                batches += 1;
                store.add_batch(batch.camera, batch.capture_mono_ns, tracks);
                newest_capture = newest_capture.max(batch.capture_mono_ns);
                // Results of a finished round.
                match result_rx.try_recv() {
                    Ok(Outcome {
                        matches,
                        seen,
                        evaluated,
                        ns,
                        drifting: d,
                    }) => {
                        drifting = d;
                        book.apply(
                            &matches,
                            &seen,
                            &evaluated,
                            &store.tracks,
                            newest_capture,
                            newest_capture.saturating_sub(delay_ns),
                        );
                        assoc_hist.record_ns(ns);
                        rounds += 1;
                    }
                    Err(TryRecvError::Empty) | Err(TryRecvError::Disconnected) => {}
                }
                book.assign_lonely(
                    &store.tracks,
                    newest_capture.saturating_sub(delay_ns),
                    newest_capture,
                );
                if publish(&publisher, &store, &book, batch.capture_mono_ns) {
                    published += 1;
                    let _ = notifier.notify();
                }
                let now = mono_ns();
                proc_hist.record_ns(now - t0);
                e2e.record_ns_corrected(now.saturating_sub(batch.capture_mono_ns), frame_ns);
            }
        }
        if id.has_event_from(&round_tick) && newest_capture > 0 {
            let gone = store.age_out(newest_capture, timeout_ns);
            book.forget(&gone);
            let window = store.window(newest_capture.saturating_sub(window_ns));
            // Skipped when the previous round is still running.
            let _ = round_tx.try_send(Round { window });
        }
        if id.has_event_from(&stats_tick) {
            ticks += 1;
            if ticks.is_multiple_of(RELEASE_HEAP_EVERY_TICKS) {
                release_free_heap();
            }
            let (ids, links) = (book.export(&store.tracks), book.export_links(&store.tracks));
            if let Err(e) = save_ids(&state_path, &ids, &links, &files) {
                warn!("matcher: cannot save ids: {e}");
            }
            stats.set(counter::BATCHES, batches);
            stats.set(counter::BAD_BATCHES, bad);
            stats.set(counter::ROUNDS, rounds);
            stats.set(counter::PUBLISHED, published);
            stats.set(counter::RELABELS, book.relabels);
            stats.set(counter::DRIFTING_CLOCKS, drifting);
            skywatch_runtime::stats::save_stage(
                &mut stats,
                &[&proc_hist, &e2e, &assoc_hist],
                &run_dir,
                "matcher",
                Some(&files),
            );
        }
        CallbackProgression::Continue
    };
    let result = waitset.wait_and_process(on_event);
    drop(round_tx);
    let _ = worker.join();
    files.finish();
    // The last save is direct (its errors end the stage with an error), so it
    // reports what the writer dropped itself.
    stats.set(counter::STATS_WRITES_SKIPPED, files.skipped());
    stats.set(counter::BATCHES, batches);
    stats.set(counter::BAD_BATCHES, bad);
    stats.set(counter::ROUNDS, rounds);
    stats.set(counter::PUBLISHED, published);
    stats.set(counter::RELABELS, book.relabels);
    stats.set(counter::DRIFTING_CLOCKS, drifting);
    // A failed write (a full disk) is logged once by the runtime.
    let _ = stats.save(&run_dir.stats_dir());
    for h in [&proc_hist, &e2e, &assoc_hist] {
        let _ = h.save(&run_dir.hist_dir(), "matcher");
    }
    if let Err(e) = result {
        warn!("matcher: waitset ended: {e:?}");
    }
    info!("matcher: {batches} batches, {rounds} association rounds, {published} global batches");
    Ok(())
}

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
    publisher: &iceoryx2::port::publisher::Publisher<Ipc, skywatch_contract::GlobalTrackBatch, ()>,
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
