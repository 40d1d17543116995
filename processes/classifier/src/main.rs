//! `classifier`: one. Blocks in a WaitSet on the snapshot event, drains every
//! pending snapshot (validated against its header), classifies them in batches of
//! at most `classifier.max_batch` with the ONNX model of `classifier.model`, and
//! publishes one [`ClassResult`] per snapshot on `skywatch/<ns>/classes` (the
//! model's probabilities; the trackers calibrate the classes of their tracks).
//! A snapshot whose model output is not finite gets no result (counted as
//! `bad_outputs`).
//!
//! It is never on the frame path: trackers publish snapshots into a buffer that
//! overwrites its oldest entry when this stage is slow or stopped, and they never
//! wait for a class. A model or library that cannot be loaded ends the stage with
//! exit code 3 (not restarted); the rest of the pipeline runs without classes.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use skywatch_classify::onnx::OnnxClassifier;
use skywatch_contract::{
    open_classes, open_event, open_snapshots, validate_snapshot, ClassResult, Ipc, MAX_SNAPSHOT_DIM,
};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, run_waitset, set_niceness, FileWriter, Flow, Handlers,
    IpcContext, LatencyHistogram, RunDir, StageArgs, StatsFile,
};
use skywatch_stage::StageCtx;
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch classifier stage: classifies track snapshots with an ONNX model")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

/// Exit code of a stage that cannot work with what it was given.
const EXIT_UNUSABLE: i32 = 3;

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    if let Err(e) = run(&cli) {
        error!("classifier: {e:#}");
        let unusable = e.downcast_ref::<skywatch_classify::ModelError>().is_some();
        std::process::exit(if unusable { EXIT_UNUSABLE } else { 2 });
    }
}

/// One pending snapshot, copied out of its sample (crops are small; the sample
/// goes back to the tracker at once).
struct Pending {
    result: ClassResult,
    width: u32,
    height: u32,
    pixels: Vec<u8>,
}

type SnapshotSubscriber =
    iceoryx2::port::subscriber::Subscriber<Ipc, [u8], skywatch_contract::SnapshotHeader>;
type ClassPublisher = iceoryx2::port::publisher::Publisher<Ipc, ClassResult, ()>;

/// How often the counters and histograms are written.
const STATS_EVERY: Duration = Duration::from_millis(500);

/// The classifier stage: the model, its ports, batch buffers and counters.
struct Stage {
    cls: OnnxClassifier,
    subscriber: SnapshotSubscriber,
    publisher: ClassPublisher,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    pending: Vec<Pending>,
    probs: Vec<[f32; skywatch_contract::NUM_CLASSES]>,
    st: Counters,
    infer_hist: LatencyHistogram,
    age_hist: LatencyHistogram,
    stats: StatsFile,
    run_dir: RunDir,
    files: FileWriter,
}

impl Handlers for Stage {
    /// Snapshots arrived: classified in batches until none is pending.
    fn on_event(&mut self, _: usize) -> Result<Flow> {
        loop {
            let n = self.fill_batch();
            if n == 0 {
                return Ok(Flow::Continue);
            }
            self.classify_batch(n)?;
        }
    }

    fn on_tick(&mut self, _: usize) -> Result<Flow> {
        self.save();
        Ok(Flow::Continue)
    }
}

impl Stage {
    /// Copies up to one batch of pending snapshots out of their samples; the
    /// number taken.
    fn fill_batch(&mut self) -> usize {
        let mut n = 0;
        while n < self.pending.len() {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    let h = *sample.user_header();
                    match validate_snapshot(&h, sample.payload()) {
                        Ok(px) => {
                            let p = &mut self.pending[n];
                            p.pixels[..px.len()].copy_from_slice(px);
                            p.width = h.width;
                            p.height = h.height;
                            p.result = ClassResult {
                                camera: h.camera,
                                local_id: h.local_id,
                                sequence: h.sequence,
                                capture_mono_ns: h.capture_mono_ns,
                                ..ClassResult::default()
                            };
                            n += 1;
                        }
                        Err(e) => {
                            self.st.bad += 1;
                            warn!("classifier: snapshot rejected: {e}");
                        }
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    warn!("classifier: receive: {e:?}");
                    break;
                }
            }
        }
        n
    }

    /// Classifies the first `n` pending snapshots and publishes their classes.
    fn classify_batch(&mut self, n: usize) -> Result<()> {
        let t0 = mono_ns();
        let batch = &self.pending[..n];
        let crop = |i: usize| {
            let p = &batch[i];
            (
                &p.pixels[..(p.width * p.height) as usize],
                p.width,
                p.height,
            )
        };
        self.cls.classify_each(n, crop, &mut self.probs)?;
        let per = (mono_ns() - t0) / n as u64;
        self.st.batches += 1;
        for (p, pr) in self.pending[..n].iter_mut().zip(&self.probs) {
            self.infer_hist.record_ns(per);
            if pr.iter().sum::<f32>() <= 0.0 {
                self.st.bad_outputs += 1;
                continue;
            }
            p.result.probs = *pr;
            p.result.inference_ns = per;
            match self.publisher.send_copy(p.result) {
                Ok(_) => self.st.classified += 1,
                Err(e) => warn!("classifier: send: {e:?}"),
            }
            self.age_hist
                .record_ns(mono_ns().saturating_sub(p.result.capture_mono_ns));
        }
        let _ = self.notifier.notify();
        Ok(())
    }

    /// Writes the counters and histograms: through the file writer while it
    /// runs, directly once it has finished.
    fn save(&mut self) {
        save(
            &self.st,
            &mut self.stats,
            &self.run_dir,
            &[&self.infer_hist, &self.age_hist],
            Some(&self.files),
        );
    }

    /// Writes the last counters.
    fn finish(mut self) {
        self.files.finish();
        self.save();
        info!(
            "classifier: {} snapshots classified in {} batches, {} rejected, {} without a finite output",
            self.st.classified, self.st.batches, self.st.bad, self.st.bad_outputs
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
    } = StageCtx::init(&cli.stage, "classifier")?;
    let c = &cfg.classifier;
    let (model, lib) = skywatch_stage::model_files(&cfg);
    // Before ONNX Runtime starts its threads: they inherit it.
    if !set_niceness(c.nice) {
        warn!("classifier: cannot set niceness {}", c.nice);
    }
    let t_load = mono_ns();
    let mut cls = OnnxClassifier::load(&lib, &model, c.threads, c.max_batch)?;
    cls.warm_up()?;
    info!(
        "classifier: {} loaded and warmed up in {} ms ({}x{}x{}, {} thread(s), batch {}): {}",
        model.display(),
        (mono_ns() - t_load) / 1_000_000,
        cls.spec().width,
        cls.spec().height,
        cls.spec().channels,
        c.threads,
        cls.max_batch(),
        cls.spec().description
    );
    let subscriber = open_snapshots(&node, &names)?
        .subscriber_builder()
        .create()
        .ipc("classifier: snapshot subscriber")?;
    let listener = open_event(&node, &names.snapshots())?
        .listener_builder()
        .create()
        .ipc("classifier: listener")?;
    let publisher = open_classes(&node, &names)?
        .publisher_builder()
        .create()
        .ipc("classifier: class publisher")?;
    let notifier = open_event(&node, &names.classes())?
        .notifier_builder()
        .create()
        .ipc("classifier: notifier")?;
    let max_batch = cls.max_batch();
    let side = MAX_SNAPSHOT_DIM as usize;
    let pending: Vec<Pending> = (0..max_batch)
        .map(|_| Pending {
            result: ClassResult::default(),
            width: 0,
            height: 0,
            pixels: vec![0u8; side * side],
        })
        .collect();
    let st = Counters::default();
    let infer_hist = LatencyHistogram::new(histogram::CLASSIFIER);
    let age_hist = LatencyHistogram::new(histogram::SNAPSHOT_TO_CLASS);
    // The first stats file tells the launcher the model is loaded and the ports
    // are up.
    save(&st, &mut stats, &run_dir, &[&infer_hist, &age_hist], None);
    let files = FileWriter::spawn("classifier").context("starting the file writer")?;
    let mut stage = Stage {
        cls,
        subscriber,
        publisher,
        notifier,
        pending,
        probs: Vec::with_capacity(max_batch),
        st,
        infer_hist,
        age_hist,
        stats,
        run_dir,
        files,
    };
    let result = run_waitset("classifier", &[&listener], &[STATS_EVERY], &mut stage);
    stage.finish();
    result
}

#[derive(Default)]
struct Counters {
    classified: u64,
    batches: u64,
    bad: u64,
    /// Snapshots whose model output was not finite.
    bad_outputs: u64,
}

/// Writes the counters and histograms: through `files` (off the snapshot path)
/// while running, directly when `files` is None or has finished.
fn save(
    st: &Counters,
    stats: &mut StatsFile,
    run_dir: &RunDir,
    hists: &[&LatencyHistogram],
    files: Option<&FileWriter>,
) {
    stats.set(counter::SNAPSHOTS_CLASSIFIED, st.classified);
    stats.set(counter::BATCHES, st.batches);
    stats.set(counter::BAD_SNAPSHOTS, st.bad);
    stats.set(counter::BAD_OUTPUTS, st.bad_outputs);
    skywatch_runtime::stats::save_stage(stats, hists, run_dir, "classifier", files);
}
