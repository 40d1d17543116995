//! `capture`: one per camera. Reads the camera's source and writes each frame
//! straight into a loaned iceoryx2 sample of `skywatch/<ns>/cam/<id>/frames`, then
//! notifies the paired event service.
//!
//! Live pipelines never wait for a slow consumer (the newest frame wins); evaluation
//! runs (`pipeline.lossless`) wait instead of dropping. Clock-driven sources (the
//! synthetic scene) derive the frame number from the run's start time, so a
//! restarted capture continues the same time line. A stream that ends is reopened
//! with capped exponential back-off when `reopen` is set; a file ends the stage
//! cleanly (exit code 0). A stream that does not answer when the stage starts is
//! waited for with the same back-off; a file, folder or credential that is not
//! there stops the camera at once (exit code 3) with a message naming it.

mod sources;

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use skywatch_config::{CameraConfig, PipelineConfig, SourceKind};
use skywatch_contract::{open_event, open_frames, Delivery, FrameHeader};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, wall_ns, FileWriter, IpcContext, LatencyHistogram,
    RunDir, StageArgs, StatsFile,
};
use skywatch_stage::StageCtx;
use sources::{FrameSource, ImagesSource, Pull, SimSource, VideoSource};
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch capture stage: one camera's frames into shared memory")]
struct Cli {
    /// Camera id (from the pipeline configuration).
    #[arg(long)]
    camera: u32,
    #[command(flatten)]
    stage: StageArgs,
}

/// Exit code of a capture whose source cannot be opened (not restarted).
const EXIT_SOURCE_FAILED: i32 = 3;

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    match run(&cli) {
        Ok(()) => {}
        Err(e) => {
            error!("capture-{}: {e:#}", cli.camera);
            std::process::exit(2);
        }
    }
}

fn open_source(
    cfg: &PipelineConfig,
    cam: &CameraConfig,
    run_dir: &RunDir,
) -> Result<Box<dyn FrameSource>> {
    Ok(match cam.source {
        SourceKind::Sim => Box::new(SimSource::new(cfg, cam.id, &run_dir.cache_dir())?),
        SourceKind::Video => Box::new(VideoSource::open(cfg, cam)?),
        SourceKind::Images => Box::new(ImagesSource::open(cam)?),
    })
}

/// Is this camera a stream or device to be reopened (`reopen = true`), which
/// may come up later, rather than a file or folder that is there or not?
fn is_live(cam: &CameraConfig) -> bool {
    cam.reopen
        && cam.source == SourceKind::Video
        && cam
            .path
            .as_deref()
            .is_some_and(skywatch_media::video::is_stream)
}

/// Opens the camera's source. A file, a folder or a missing credential that
/// fails now fails on every restart too: the stage exits with
/// `EXIT_SOURCE_FAILED` and the launcher runs on without the camera. A stream
/// or device with `reopen = true` that does not answer (a camera still booting,
/// a switch port down) is retried with the reopen back-off
/// (`capture.reopen_backoff_ms` doubling to `reopen_backoff_max_ms`) for as long
/// as the stage runs; the heartbeat goes
/// on, with the reason in `stats` (`waiting_for_source`).
fn open_or_wait(
    cfg: &PipelineConfig,
    cam: &CameraConfig,
    run_dir: &RunDir,
    stage: &str,
    stats: &mut StatsFile,
) -> Box<dyn FrameSource> {
    let mut pause = Duration::from_millis(cfg.capture.reopen_backoff_ms);
    let max = Duration::from_millis(cfg.capture.reopen_backoff_max_ms);
    let mut attempts = 0u64;
    loop {
        // Opening a live stream can take seconds (ffprobe reads until it knows
        // the format): the heartbeat goes on meanwhile.
        let _ = stats.save(&run_dir.stats_dir());
        let beat = stats.path(&run_dir.stats_dir());
        let opening = std::sync::atomic::AtomicBool::new(true);
        let opened = std::thread::scope(|s| {
            s.spawn(|| {
                while opening.load(std::sync::atomic::Ordering::Relaxed) {
                    let _ = skywatch_runtime::files::touch(&beat);
                    std::thread::sleep(Duration::from_millis(200));
                }
            });
            let r = open_source(cfg, cam, run_dir);
            opening.store(false, std::sync::atomic::Ordering::Relaxed);
            r
        });
        match opened {
            Ok(s) => {
                if attempts > 0 {
                    info!("{stage}: source answered after {attempts} failed attempts");
                    stats.note("waiting_for_source", String::new());
                }
                return s;
            }
            Err(e) => {
                let permanent = !is_live(cam)
                    || e.downcast_ref::<skywatch_config::secrets::SecretError>()
                        .is_some();
                if permanent {
                    error!("{stage}: {e:#}");
                    stats.note("failed", format!("{e:#}"));
                    let _ = stats.save(&run_dir.stats_dir());
                    std::process::exit(EXIT_SOURCE_FAILED);
                }
                attempts += 1;
                warn!("{stage}: {e:#}; trying again in {pause:?} (attempt {attempts})");
                stats.note("waiting_for_source", format!("{e:#}"));
                stats.set(counter::SOURCE_OPEN_FAILURES, attempts);
                let until = Instant::now() + pause;
                while Instant::now() < until {
                    let _ = stats.save(&run_dir.stats_dir());
                    std::thread::sleep(
                        until
                            .saturating_duration_since(Instant::now())
                            .min(Duration::from_millis(250)),
                    );
                }
                pause = (pause * 2).min(max);
            }
        }
    }
}

#[expect(
    clippy::too_many_lines,
    reason = "the stage's ports, state and WaitSet loop in one place; the common set-up is StageCtx"
)]
fn run(cli: &Cli) -> Result<()> {
    let StageCtx {
        name: stage,
        cfg,
        run_dir,
        names,
        node,
        mut stats,
    } = StageCtx::init(&cli.stage, &format!("capture-{}", cli.camera))?;
    let cam = cfg
        .cameras()
        .into_iter()
        .find(|c| c.id == cli.camera)
        .with_context(|| {
            format!(
                "camera {} is not in {}",
                cli.camera,
                cli.stage.config.display()
            )
        })?;
    let delivery = cfg.delivery();

    let mut source = open_or_wait(&cfg, &cam, &run_dir, &stage, &mut stats);
    let (mut w, mut h) = (source.width(), source.height());
    let fps = source.fps();
    info!("{stage} ({}): {}", cam.display_name(), source.describe());
    stats.note("source", source.describe());
    stats.note("camera_name", cam.display_name());

    let service = open_frames(&node, &names, cam.id, delivery)?;
    let publisher = service
        .publisher_builder()
        .initial_max_slice_len(w * h)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .backpressure_strategy(match delivery {
            Delivery::Live => BackpressureStrategy::DiscardData,
            Delivery::Lossless => BackpressureStrategy::RetryUntilDelivered,
        })
        .create()
        .ipc(format_args!("{stage}: frame publisher"))?;
    let event = open_event(&node, &names.frames(cam.id))?;
    let notifier = event
        .notifier_builder()
        .create()
        .ipc(format_args!("{stage}: notifier"))?;

    if delivery == Delivery::Lossless {
        // Nothing may be lost: wait until the consumer is connected.
        let t0 = mono_ns();
        while service.dynamic_config().number_of_subscribers() == 0 {
            if node.wait(Duration::from_millis(5)).is_err() {
                return Ok(());
            }
            if mono_ns() - t0 > 30_000_000_000 {
                anyhow::bail!("{stage}: no subscriber connected within 30 s");
            }
        }
        // Give the subscriber time to connect to this new publisher.
        if node.wait(Duration::from_millis(200)).is_err() {
            return Ok(());
        }
    }
    let touched = skywatch_runtime::prefault_shared_memory();
    stats.set(counter::PREFAULTED_BYTES, touched);
    let period_ns = (1e9 / fps) as u64;
    let start = cli.stage.start_ns();
    let max_frames = cfg.pipeline.max_frames;
    let mut render_hist = LatencyHistogram::new(histogram::CAPTURE_WRITE);
    // Counters and histogram files are written on a thread of their own: a busy
    // disk must not hold up the frame clock.
    let mut files = FileWriter::spawn(&stage).context("starting the file writer")?;
    let mut published = 0u64;
    let mut dropped = 0u64;
    let mut skipped = 0u64;
    let mut copied = 0u64;
    let mut reopens = 0u64;
    let mut format_changes = 0u64;
    let mut backoff_ms = cfg.capture.reopen_backoff_ms;
    let mut discontinuity = cli.stage.generation > 0;
    // Clock-driven sources start at the frame the run clock is at now.
    let mut next_seq = if source.self_paced() && cam.source == SourceKind::Sim {
        mono_ns().saturating_sub(start) / period_ns
    } else {
        0
    };
    let mut last_flush = mono_ns();
    let mut ended = None;

    'outer: loop {
        if source.self_paced() {
            let deadline = start + next_seq * period_ns;
            let now = mono_ns();
            if deadline > now {
                if node.wait(Duration::from_nanos(deadline - now)).is_err() {
                    break;
                }
            } else if now - deadline > period_ns && cam.source == SourceKind::Sim {
                // Fell behind by more than a frame: skip to the current one.
                let cur = (now - start) / period_ns;
                dropped += cur - next_seq;
                next_seq = cur;
            }
        } else if node.wait(Duration::ZERO).is_err() {
            break;
        }
        if max_frames > 0 && published >= max_frames {
            ended = Some("max_frames reached".to_string());
            break;
        }
        let t0 = mono_ns();
        let sample = match publisher.loan_slice_uninit(w * h) {
            Ok(s) => s,
            Err(e) => {
                dropped += 1;
                next_seq += 1;
                warn!("{stage}: no sample to loan ({e:?}); frame dropped");
                continue;
            }
        };
        // SAFETY: the sample lives in shared memory that iceoryx2 mapped and
        // initialised; every byte is a valid u8 whatever it holds. The source
        // overwrites the whole frame before it is sent.
        let mut sample = unsafe { sample.assume_init() };
        let pulled = source.pull(next_seq, sample.payload_mut());
        match pulled {
            Pull::Frame {
                sequence,
                copied: c,
            } => {
                let header = sample.user_header_mut();
                *header = FrameHeader::gray8(cam.id, w as u32, h as u32, sequence, t0, wall_ns());
                if discontinuity {
                    header.flags |= FrameHeader::FLAG_DISCONTINUITY;
                    discontinuity = false;
                }
                if let Err(e) = sample.send() {
                    dropped += 1;
                    warn!("{stage}: send failed: {e:?}");
                } else {
                    published += 1;
                    copied += c;
                    let _ = notifier.notify();
                }
                render_hist.record_ns(mono_ns() - t0);
                next_seq = sequence + 1;
                backoff_ms = cfg.capture.reopen_backoff_ms;
            }
            Pull::Skip { reason } => {
                skipped += 1;
                warn!("{stage}: frame skipped: {reason}");
                next_seq += 1;
            }
            Pull::FormatChanged { reason } => {
                // Frames of the new size from the next loan on (the publisher's
                // pool grows as needed); the tracker resets on the new size and
                // the discontinuity.
                drop(sample);
                (w, h) = (source.width(), source.height());
                format_changes += 1;
                discontinuity = true;
                warn!("{stage}: {reason}; frames are now {w}x{h}");
                stats.note("source", source.describe());
                stats.set(counter::FORMAT_CHANGES, format_changes);
            }
            Pull::End { reason } => {
                drop(sample);
                if !cam.reopen {
                    info!("{stage}: source ended: {reason}");
                    ended = Some(reason);
                    break;
                }
                warn!("{stage}: source ended: {reason}; reopening in {backoff_ms} ms");
                loop {
                    // Wait in short steps that keep the heartbeat going.
                    let until = mono_ns() + backoff_ms * 1_000_000;
                    while mono_ns() < until {
                        let step = (until - mono_ns()).min(250_000_000);
                        if node.wait(Duration::from_nanos(step)).is_err() {
                            break 'outer;
                        }
                        flush(
                            &mut stats,
                            &run_dir,
                            &stage,
                            &render_hist,
                            Some(&files),
                            [published, dropped, skipped, copied, reopens],
                        );
                    }
                    backoff_ms = (backoff_ms * 2).min(cfg.capture.reopen_backoff_max_ms);
                    match source.reopen() {
                        Ok(()) => {
                            reopens += 1;
                            discontinuity = true;
                            info!("{stage}: reopened {}", source.describe());
                            break;
                        }
                        Err(e) => {
                            warn!("{stage}: reopen failed: {e:#}; next try in {backoff_ms} ms")
                        }
                    }
                }
            }
        }
        if mono_ns() - last_flush > 500_000_000 {
            last_flush = mono_ns();
            flush(
                &mut stats,
                &run_dir,
                &stage,
                &render_hist,
                Some(&files),
                [published, dropped, skipped, copied, reopens],
            );
        }
    }
    // After the writer finishes, the last save is written directly.
    files.finish();
    flush(
        &mut stats,
        &run_dir,
        &stage,
        &render_hist,
        Some(&files),
        [published, dropped, skipped, copied, reopens],
    );
    if let Some(reason) = ended {
        stats.note("ended", reason);
        let _ = stats.save(&run_dir.stats_dir());
    }
    info!("{stage}: published {published}, dropped {dropped}, skipped {skipped}");
    Ok(())
}

/// Writes the counters and the histogram: through `files` (off the frame loop)
/// while running, directly once `files` has finished.
fn flush(
    stats: &mut StatsFile,
    run_dir: &RunDir,
    stage: &str,
    hist: &LatencyHistogram,
    files: Option<&FileWriter>,
    [published, dropped, skipped, copied, reopens]: [u64; 5],
) {
    stats.set(counter::FRAMES_PUBLISHED, published);
    stats.set(counter::FRAMES_DROPPED, dropped);
    stats.set(counter::FRAMES_SKIPPED, skipped);
    stats.set(counter::FRAME_BYTES_COPIED, copied);
    stats.set(counter::REOPENS, reopens);
    skywatch_runtime::stats::save_stage(stats, &[hist], run_dir, stage, files);
}
