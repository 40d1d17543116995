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
use skywatch_contract::{open_event, open_frames, Delivery, FrameHeader, Ipc};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, wall_ns, FileWriter, Flow, IpcContext,
    LatencyHistogram, RunDir, StageArgs, StatsFile,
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

/// What the capture has done, as its counters name it.
#[derive(Debug, Default)]
struct Counts {
    published: u64,
    dropped: u64,
    skipped: u64,
    copied: u64,
    reopens: u64,
    format_changes: u64,
}

/// The capture stage: its source, its frame publisher and its frame clock. Its
/// loop is driven by the source (or the run clock for self-paced sources), not
/// by events, so it waits in `node.wait` rather than in a WaitSet.
struct Stage {
    name: String,
    cam: CameraConfig,
    backoff: (u64, u64),
    source: Box<dyn FrameSource>,
    node: Node<Ipc>,
    publisher: FramePublisher,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    /// Frame size the samples are loaned at.
    size: (usize, usize),
    period_ns: u64,
    start: u64,
    max_frames: u64,
    next_seq: u64,
    discontinuity: bool,
    backoff_ms: u64,
    counts: Counts,
    render_hist: LatencyHistogram,
    last_flush: u64,
    ended: Option<String>,
    stats: StatsFile,
    run_dir: RunDir,
    files: FileWriter,
}

type FramePublisher = iceoryx2::port::publisher::Publisher<Ipc, [u8], FrameHeader>;

/// How often the counters and histogram are written.
const FLUSH_EVERY_NS: u64 = 500_000_000;

impl Stage {
    /// Publishes frames until the source ends (without `reopen`), `max_frames`
    /// is reached or the process is asked to terminate.
    fn run(&mut self) {
        while self.wait_turn() {
            if self.max_frames > 0 && self.counts.published >= self.max_frames {
                self.ended = Some("max_frames reached".to_string());
                return;
            }
            if self.step() == Flow::Stop {
                return;
            }
            if mono_ns() - self.last_flush > FLUSH_EVERY_NS {
                self.last_flush = mono_ns();
                self.flush();
            }
        }
    }

    /// Waits for the next frame's time (self-paced sources; a clock-driven one
    /// that fell behind by more than a frame skips to the current one); false
    /// when the process is asked to terminate.
    fn wait_turn(&mut self) -> bool {
        if !self.source.self_paced() {
            return self.node.wait(Duration::ZERO).is_ok();
        }
        let deadline = self.start + self.next_seq * self.period_ns;
        let now = mono_ns();
        if deadline > now {
            return self.node.wait(Duration::from_nanos(deadline - now)).is_ok();
        }
        if now - deadline > self.period_ns && self.cam.source == SourceKind::Sim {
            let cur = (now - self.start) / self.period_ns;
            self.counts.dropped += cur - self.next_seq;
            self.next_seq = cur;
        }
        true
    }

    /// Pulls one frame into a loaned sample and publishes it.
    fn step(&mut self) -> Flow {
        let t0 = mono_ns();
        let (w, h) = self.size;
        let sample = match self.publisher.loan_slice_uninit(w * h) {
            Ok(s) => s,
            Err(e) => {
                self.counts.dropped += 1;
                self.next_seq += 1;
                warn!("{}: no sample to loan ({e:?}); frame dropped", self.name);
                return Flow::Continue;
            }
        };
        // SAFETY: the sample lives in shared memory that iceoryx2 mapped and
        // initialised; every byte is a valid u8 whatever it holds. The source
        // overwrites the whole frame before it is sent.
        let mut sample = unsafe { sample.assume_init() };
        match self.source.pull(self.next_seq, sample.payload_mut()) {
            Pull::Frame {
                sequence,
                copied,
                waited_ns,
            } => {
                // Captured when the frame's last byte is in the sample, not when
                // the read began (a decoder's pipe makes that a frame interval
                // earlier).
                let captured = mono_ns();
                let header = sample.user_header_mut();
                *header = FrameHeader::gray8(
                    self.cam.id,
                    w as u32,
                    h as u32,
                    sequence,
                    captured,
                    wall_ns(),
                );
                if self.discontinuity {
                    header.flags |= FrameHeader::FLAG_DISCONTINUITY;
                    self.discontinuity = false;
                }
                if let Err(e) = sample.send() {
                    self.counts.dropped += 1;
                    warn!("{}: send failed: {e:?}", self.name);
                } else {
                    self.counts.published += 1;
                    self.counts.copied += copied;
                    let _ = self.notifier.notify();
                }
                // The capture's own work: loan, copy and send, not the wait.
                self.render_hist
                    .record_ns((mono_ns() - t0).saturating_sub(waited_ns));
                self.next_seq = sequence + 1;
                self.backoff_ms = self.backoff.0;
            }
            Pull::Skip { reason } => {
                self.counts.skipped += 1;
                warn!("{}: frame skipped: {reason}", self.name);
                self.next_seq += 1;
            }
            Pull::FormatChanged { reason } => {
                // Frames of the new size from the next loan on (the publisher's
                // pool grows as needed); the tracker resets on the new size and
                // the discontinuity.
                drop(sample);
                self.size = (self.source.width(), self.source.height());
                self.counts.format_changes += 1;
                self.discontinuity = true;
                let (w, h) = self.size;
                warn!("{}: {reason}; frames are now {w}x{h}", self.name);
                self.stats.note("source", self.source.describe());
                self.stats
                    .set(counter::FORMAT_CHANGES, self.counts.format_changes);
            }
            Pull::End { reason } => {
                drop(sample);
                if !self.cam.reopen {
                    info!("{}: source ended: {reason}", self.name);
                    self.ended = Some(reason);
                    return Flow::Stop;
                }
                warn!(
                    "{}: source ended: {reason}; reopening in {} ms",
                    self.name, self.backoff_ms
                );
                return self.reopen();
            }
        }
        Flow::Continue
    }

    /// Reopens the source with capped exponential back-off, keeping the
    /// heartbeat going; Stop when the process is asked to terminate meanwhile.
    fn reopen(&mut self) -> Flow {
        loop {
            // Wait in short steps that keep the heartbeat going.
            let until = mono_ns() + self.backoff_ms * 1_000_000;
            while mono_ns() < until {
                let step = (until - mono_ns()).min(250_000_000);
                if self.node.wait(Duration::from_nanos(step)).is_err() {
                    return Flow::Stop;
                }
                self.flush();
            }
            self.backoff_ms = (self.backoff_ms * 2).min(self.backoff.1);
            match self.source.reopen() {
                Ok(()) => {
                    self.counts.reopens += 1;
                    self.discontinuity = true;
                    info!("{}: reopened {}", self.name, self.source.describe());
                    return Flow::Continue;
                }
                Err(e) => warn!(
                    "{}: reopen failed: {e:#}; next try in {} ms",
                    self.name, self.backoff_ms
                ),
            }
        }
    }

    /// Writes the counters and the histogram: through the file writer (off the
    /// frame loop) while it runs, directly once it has finished.
    fn flush(&mut self) {
        let (stats, c) = (&mut self.stats, &self.counts);
        stats.set(counter::FRAMES_PUBLISHED, c.published);
        stats.set(counter::FRAMES_DROPPED, c.dropped);
        stats.set(counter::FRAMES_SKIPPED, c.skipped);
        stats.set(counter::FRAME_BYTES_COPIED, c.copied);
        stats.set(counter::REOPENS, c.reopens);
        skywatch_runtime::stats::save_stage(
            stats,
            &[&self.render_hist],
            &self.run_dir,
            &self.name,
            Some(&self.files),
        );
    }

    /// Writes the last counters (and why the source ended).
    fn finish(mut self) {
        self.files.finish();
        self.flush();
        if let Some(reason) = self.ended.take() {
            self.stats.note("ended", reason);
            let _ = self.stats.save(&self.run_dir.stats_dir());
        }
        let c = &self.counts;
        info!(
            "{}: published {}, dropped {}, skipped {}",
            self.name, c.published, c.dropped, c.skipped
        );
    }
}

/// Waits until the frame service has a subscriber (lossless runs: nothing may
/// be lost) and gives it time to connect to this publisher; false when the
/// process is asked to terminate meanwhile.
fn wait_for_consumer(
    node: &Node<Ipc>,
    service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<
        Ipc,
        [u8],
        FrameHeader,
    >,
    stage: &str,
) -> Result<bool> {
    let t0 = mono_ns();
    while service.dynamic_config().number_of_subscribers() == 0 {
        if node.wait(Duration::from_millis(5)).is_err() {
            return Ok(false);
        }
        if mono_ns() - t0 > 30_000_000_000 {
            anyhow::bail!("{stage}: no subscriber connected within 30 s");
        }
    }
    Ok(node.wait(Duration::from_millis(200)).is_ok())
}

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
    let source = open_or_wait(&cfg, &cam, &run_dir, &stage, &mut stats);
    let (w, h) = (source.width(), source.height());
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
    let notifier = open_event(&node, &names.frames(cam.id))?
        .notifier_builder()
        .create()
        .ipc(format_args!("{stage}: notifier"))?;
    if delivery == Delivery::Lossless && !wait_for_consumer(&node, &service, &stage)? {
        return Ok(());
    }
    stats.set(
        counter::PREFAULTED_BYTES,
        skywatch_runtime::prefault_shared_memory(),
    );
    let period_ns = (1e9 / fps) as u64;
    let start = cli.stage.start_ns();
    // Clock-driven sources start at the frame the run clock is at now.
    let next_seq = if source.self_paced() && cam.source == SourceKind::Sim {
        mono_ns().saturating_sub(start) / period_ns
    } else {
        0
    };
    // Counters and histogram files are written on a thread of their own: a busy
    // disk must not hold up the frame clock.
    let files = FileWriter::spawn(&stage).context("starting the file writer")?;
    let mut stage = Stage {
        name: stage,
        backoff: (
            cfg.capture.reopen_backoff_ms,
            cfg.capture.reopen_backoff_max_ms,
        ),
        cam,
        source,
        node,
        publisher,
        notifier,
        size: (w, h),
        period_ns,
        start,
        max_frames: cfg.pipeline.max_frames,
        next_seq,
        discontinuity: cli.stage.generation > 0,
        backoff_ms: cfg.capture.reopen_backoff_ms,
        counts: Counts::default(),
        render_hist: LatencyHistogram::new(histogram::CAPTURE_WRITE),
        last_flush: mono_ns(),
        ended: None,
        stats,
        run_dir,
        files,
    };
    stage.run();
    stage.finish();
    Ok(())
}
