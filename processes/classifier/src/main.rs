//! `classifier`: one. Blocks in a WaitSet on the snapshot event, drains every
//! pending snapshot (validated against its header), classifies them in batches of
//! at most `classifier.max_batch` with the ONNX model of `classifier.model`, and
//! publishes one [`ClassResult`] per snapshot on `skywatch/<ns>/classes`.
//!
//! It is never on the frame path: trackers publish snapshots into a buffer that
//! overwrites its oldest entry when this stage is slow or stopped, and they never
//! wait for a class. A model or library that cannot be loaded ends the stage with
//! exit code 3 (not restarted); the rest of the pipeline runs without classes.

use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use iceoryx2::prelude::*;
use skywatch_classify::onnx::OnnxClassifier;
use skywatch_contract::{
    open_classes, open_event, open_snapshots, validate_snapshot, ClassResult, Ipc, MAX_SNAPSHOT_DIM,
};
use skywatch_runtime::names::{counter, histogram};
use skywatch_runtime::{
    die_with_parent, init_logging, mono_ns, set_niceness, FileWriter, IpcContext, LatencyHistogram,
    RunDir, StageArgs, StatsFile,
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
    let snaps = open_snapshots(&node, &names)?;
    let subscriber = snaps
        .subscriber_builder()
        .create()
        .ipc("classifier: snapshot subscriber")?;
    let snap_event = open_event(&node, &names.snapshots())?;
    let listener = snap_event
        .listener_builder()
        .create()
        .ipc("classifier: listener")?;
    let classes = open_classes(&node, &names)?;
    let publisher = classes
        .publisher_builder()
        .create()
        .ipc("classifier: class publisher")?;
    let class_event = open_event(&node, &names.classes())?;
    let notifier = class_event
        .notifier_builder()
        .create()
        .ipc("classifier: notifier")?;

    let max_batch = cls.max_batch();
    let side = MAX_SNAPSHOT_DIM as usize;
    let mut pending: Vec<Pending> = (0..max_batch)
        .map(|_| Pending {
            result: ClassResult::default(),
            width: 0,
            height: 0,
            pixels: vec![0u8; side * side],
        })
        .collect();
    let mut probs = Vec::with_capacity(max_batch);
    let mut st = Counters::default();
    let mut infer_hist = LatencyHistogram::new(histogram::CLASSIFIER);
    let mut age_hist = LatencyHistogram::new(histogram::SNAPSHOT_TO_CLASS);
    // The first stats file tells the launcher the model is loaded and the ports
    // are up.
    save(&st, &mut stats, &run_dir, &[&infer_hist, &age_hist], None);
    let mut files = FileWriter::spawn("classifier").context("starting the file writer")?;

    let waitset = WaitSetBuilder::new()
        .create::<Ipc>()
        .ipc("classifier: waitset")?;
    let guard = waitset
        .attach_notification(&listener)
        .ipc("classifier: attach")?;
    let tick = waitset
        .attach_interval(Duration::from_millis(500))
        .ipc("classifier: interval")?;
    let mut failure: Option<anyhow::Error> = None;
    let on_event = |id: WaitSetAttachmentId<Ipc>| {
        if id.has_event_from(&guard) {
            let _ = listener.try_wait(|_| {});
            loop {
                // Fill one batch from what is pending.
                let mut n = 0;
                while n < max_batch {
                    match subscriber.receive() {
                        Ok(Some(sample)) => {
                            let h = *sample.user_header();
                            match validate_snapshot(&h, sample.payload()) {
                                Ok(px) => {
                                    let p = &mut pending[n];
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
                                    st.bad += 1;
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
                if n == 0 {
                    break;
                }
                let t0 = mono_ns();
                let batch = &pending[..n];
                let crop = |i: usize| {
                    let p = &batch[i];
                    (
                        &p.pixels[..(p.width * p.height) as usize],
                        p.width,
                        p.height,
                    )
                };
                if let Err(e) = cls.classify_each(n, crop, &mut probs) {
                    failure = Some(e.into());
                    return CallbackProgression::Stop;
                }
                let per = (mono_ns() - t0) / n as u64;
                st.batches += 1;
                for (p, pr) in pending[..n].iter_mut().zip(&probs) {
                    p.result.probs = *pr;
                    p.result.inference_ns = per;
                    infer_hist.record_ns(per);
                    match publisher.send_copy(p.result) {
                        Ok(_) => st.classified += 1,
                        Err(e) => warn!("classifier: send: {e:?}"),
                    }
                    age_hist.record_ns(mono_ns().saturating_sub(p.result.capture_mono_ns));
                }
                let _ = notifier.notify();
            }
        }
        if id.has_event_from(&tick) {
            save(
                &st,
                &mut stats,
                &run_dir,
                &[&infer_hist, &age_hist],
                Some(&files),
            );
        }
        CallbackProgression::Continue
    };
    let result = waitset.wait_and_process(on_event);
    // After the writer finishes, the last save is written directly.
    files.finish();
    save(
        &st,
        &mut stats,
        &run_dir,
        &[&infer_hist, &age_hist],
        Some(&files),
    );
    if let Some(e) = failure {
        return Err(e);
    }
    if let Err(e) = result {
        warn!("classifier: waitset ended: {e:?}");
    }
    info!(
        "classifier: {} snapshots classified in {} batches, {} rejected",
        st.classified, st.batches, st.bad
    );
    Ok(())
}

#[derive(Default)]
struct Counters {
    classified: u64,
    batches: u64,
    bad: u64,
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
    skywatch_runtime::stats::save_stage(stats, hists, run_dir, "classifier", files);
}
