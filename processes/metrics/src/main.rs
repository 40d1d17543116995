//! `metrics`: one, opt-in (`[metrics] enabled`). Serves the pipeline's counters
//! and latency percentiles over HTTP on `metrics.listen` (loopback by default):
//! `/metrics` in the Prometheus text format, `/metrics.json` the same as JSON.
//!
//! It reads what every stage already writes into the run folder (counters in
//! `stats/<stage>.<pid>.json` every 0.5 s, latency histograms in `hist/`), so it
//! adds nothing to any frame path and sees every process instance: a restarted
//! stage is one more instance (`restarts = instances − 1`). The HTTP server has
//! its own thread and gives every connection a deadline and a bounded request
//! size (`runtime::http`): no client can hold the stage's heartbeat, block other
//! clients or make it allocate without bound.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use serde_json::json;
use skywatch_http as http;
use skywatch_http::Response;
use skywatch_runtime::stats::{collect_run, is_gauge, RunSnapshot};
use skywatch_runtime::{die_with_parent, init_logging, RunDir, StageArgs, StatsFile};
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch metrics stage: Prometheus and JSON endpoints of the pipeline")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    let stop = skywatch_runtime::stop_on_signals();
    if let Err(e) = run(&cli, stop) {
        error!("metrics: {e:#}");
        std::process::exit(http::exit_code(&e));
    }
}

fn run(cli: &Cli, stop: &'static AtomicBool) -> Result<()> {
    let cfg = skywatch_config::PipelineConfig::load(&cli.stage.config)?;
    let run_dir = RunDir::new(&cli.stage.run_dir);
    let m = &cfg.metrics;
    let auth = http::Auth::of(&m.listener())?;
    let (listener, addr) = http::bind(&m.listen)?;
    info!(
        "metrics: serving http://{addr}/metrics and /metrics.json{}",
        if auth.is_open() {
            ""
        } else {
            " (clients not on loopback must authenticate)"
        }
    );
    let mut stats = StatsFile::new("metrics", cli.stage.generation);
    stats.note("listen", addr.to_string());
    let cameras: BTreeMap<u32, String> = cfg
        .cameras()
        .iter()
        .map(|c| (c.id, c.display_name()))
        .collect();
    let counters = Arc::new(http::Counters::default());
    // The server has its own thread; the heartbeat below never waits on a client.
    let server = {
        let (counters, run_dir) = (counters.clone(), run_dir.clone());
        std::thread::Builder::new()
            .name("metrics-http".into())
            .spawn(move || {
                let handler = |r: &http::Request| match r.path {
                    "/metrics" => Response::ok(
                        "text/plain; version=0.0.4; charset=utf-8",
                        prometheus(&collect_run(&run_dir), &cameras).into_bytes(),
                    ),
                    "/metrics.json" => Response::ok(
                        "application/json",
                        serde_json::to_vec_pretty(&as_json(&collect_run(&run_dir)))
                            .unwrap_or_default(),
                    ),
                    _ => Response::not_found("try /metrics or /metrics.json"),
                };
                http::serve(&listener, stop, &counters, &auth, handler)
            })?
    };
    while !stop.load(Ordering::SeqCst) && !server.is_finished() {
        counters.get().record(&mut stats);
        if let Err(e) = stats.save(&run_dir.stats_dir()) {
            warn!("metrics: cannot write stats: {e}");
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    stop.store(true, Ordering::SeqCst);
    if server.join().is_err() {
        anyhow::bail!("metrics: the server thread panicked");
    }
    let served = counters.get();
    served.record(&mut stats);
    let _ = stats.save(&run_dir.stats_dir());
    info!("metrics: {} requests served", served.requests);
    Ok(())
}

/// A label value with `\`, `"` and newlines escaped.
fn label(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// Upper bounds of the latency histogram buckets, seconds (fixed, so that
/// Grafana's `histogram_quantile` over `rate(..._bucket[5m])` sees the same
/// buckets in every scrape).
const LATENCY_BUCKETS_S: [f64; 16] = [
    0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5,
    5.0, 10.0,
];

/// The labels of something of `stage` about camera `id`: its configured name in
/// `camera` (the id where it has none), the id in `camera_id`.
fn camera_labels(stage: &str, id: u32, cameras: &BTreeMap<u32, String>) -> String {
    let name = cameras.get(&id).cloned().unwrap_or_else(|| id.to_string());
    format!(
        "stage=\"{}\",camera=\"{}\",camera_id=\"{id}\"",
        label(stage),
        label(&name)
    )
}

/// The labels of a stage instance name: `tracker-3` is stage `tracker` of
/// camera 3 ([`camera_labels`]).
fn stage_labels(stage: &str, cameras: &BTreeMap<u32, String>) -> String {
    match stage.rsplit_once('-') {
        Some((kind, id)) if !id.is_empty() && id.bytes().all(|b| b.is_ascii_digit()) => {
            match id.parse::<u32>() {
                Ok(id) => camera_labels(kind, id, cameras),
                Err(_) => format!("stage=\"{}\"", label(stage)),
            }
        }
        _ => format!("stage=\"{}\"", label(stage)),
    }
}

/// A counter kept per camera under one name, `batches_cam3`: (`batches`, 3).
fn per_camera(counter: &str) -> Option<(&str, u32)> {
    let (base, cam) = counter.rsplit_once("_cam")?;
    Some((base, cam.parse().ok()?))
}

/// One sample of a family: name suffix (`_bucket`, `_sum`, … or none), labels, value.
type Sample = (&'static str, String, String);

/// One metric family: help, type, samples.
struct Family {
    help: String,
    kind: &'static str,
    samples: Vec<Sample>,
}

fn family<'a>(
    families: &'a mut BTreeMap<String, Family>,
    name: &str,
    kind: &'static str,
    help: &str,
) -> &'a mut Vec<Sample> {
    &mut families
        .entry(name.to_string())
        .or_insert_with(|| Family {
            help: help.to_string(),
            kind,
            samples: Vec::new(),
        })
        .samples
}

/// A sample value as the exposition format writes it (finite values to the
/// nanosecond, so 5.663 ms is `0.005663`, not a float's long tail).
fn num(v: f64) -> String {
    if v.is_finite() && v.abs() < 1e9 {
        format!("{}", (v * 1e9).round() / 1e9)
    } else if v.is_finite() {
        format!("{v}")
    } else if v.is_nan() {
        "NaN".into()
    } else if v > 0.0 {
        "+Inf".into()
    } else {
        "-Inf".into()
    }
}

/// The run's counters, gauges, process usage and latency histograms in the
/// Prometheus text exposition format (0.0.4), following its naming guide:
/// running totals end in `_total`, latencies are histograms in seconds.
#[expect(
    clippy::too_many_lines,
    reason = "the Prometheus text written metric by metric"
)]
fn prometheus(s: &RunSnapshot, cameras: &BTreeMap<u32, String>) -> String {
    use std::fmt::Write as _;
    let mut f: BTreeMap<String, Family> = BTreeMap::new();
    family(
        &mut f,
        "skywatch_build_info",
        "gauge",
        "Build of the running skywatch (value 1).",
    )
    .push((
        "",
        format!(
            "version=\"{}\",arch=\"{}\",os=\"{}\"",
            env!("CARGO_PKG_VERSION"),
            std::env::consts::ARCH,
            std::env::consts::OS
        ),
        "1".into(),
    ));
    for (stage, (n, counters)) in &s.stages {
        let l = stage_labels(stage, cameras);
        family(
            &mut f,
            "skywatch_stage_instances",
            "gauge",
            "Process instances of a stage in this run.",
        )
        .push(("", l.clone(), n.to_string()));
        family(
            &mut f,
            "skywatch_stage_restarts_total",
            "counter",
            "Restarts of a stage (instances - 1).",
        )
        .push(("", l.clone(), n.saturating_sub(1).to_string()));
        for (k, v) in counters {
            let (base, labels) = match per_camera(k) {
                Some((base, cam)) => (base, camera_labels(stage, cam, cameras)),
                None => (k.as_str(), l.clone()),
            };
            let base = skywatch_runtime::slug(base);
            if is_gauge(k) {
                let help = format!("Current value '{base}' of a stage (its newest instance).");
                family(&mut f, &format!("skywatch_{base}"), "gauge", &help).push((
                    "",
                    labels,
                    v.to_string(),
                ));
            } else {
                let help = format!("Running total '{base}' of a stage, all instances summed.");
                family(&mut f, &format!("skywatch_{base}_total"), "counter", &help).push((
                    "",
                    labels,
                    v.to_string(),
                ));
            }
        }
    }
    for (stage, (cpu, rss)) in &s.usage {
        let l = stage_labels(stage, cameras);
        family(
            &mut f,
            "process_cpu_seconds_total",
            "counter",
            "User and system CPU time of a stage's processes, seconds, all instances summed.",
        )
        .push(("", l.clone(), num(*cpu)));
        family(
            &mut f,
            "process_resident_memory_bytes",
            "gauge",
            "Resident memory of a stage's newest process, bytes.",
        )
        .push(("", l, rss.to_string()));
    }
    for ((stage, metric), h) in &s.histograms {
        let l = format!(
            "{},metric=\"{}\"",
            stage_labels(stage, cameras),
            label(metric)
        );
        let rows = family(
            &mut f,
            "skywatch_latency_seconds",
            "histogram",
            "Latency of a stage metric, seconds (every instance merged).",
        );
        // Recorded values are microseconds; a value counts in every bucket whose
        // bound it does not exceed.
        let mut counts = [0u64; LATENCY_BUCKETS_S.len()];
        let mut sum_us = 0.0;
        for v in h.iter_recorded() {
            let us = h.highest_equivalent(v.value_iterated_to());
            let n = v.count_at_value();
            sum_us += h.median_equivalent(v.value_iterated_to()) as f64 * n as f64;
            for (c, le) in counts.iter_mut().zip(LATENCY_BUCKETS_S) {
                if us as f64 <= le * 1e6 {
                    *c += n;
                }
            }
        }
        for (c, le) in counts.iter().zip(LATENCY_BUCKETS_S) {
            rows.push(("_bucket", format!("{l},le=\"{le}\""), c.to_string()));
        }
        rows.push(("_bucket", format!("{l},le=\"+Inf\""), h.len().to_string()));
        rows.push(("_sum", l.clone(), num(sum_us / 1e6)));
        rows.push(("_count", l, h.len().to_string()));
    }
    for ((stage, metric), p) in &s.latency {
        family(
            &mut f,
            "skywatch_latency_max_seconds",
            "gauge",
            "Largest latency seen of a stage metric, seconds.",
        )
        .push((
            "",
            format!(
                "{},metric=\"{}\"",
                stage_labels(stage, cameras),
                label(metric)
            ),
            num(p.max / 1000.0),
        ));
    }
    let mut out = String::new();
    for (name, fam) in &f {
        let _ = writeln!(out, "# HELP {name} {}", fam.help);
        let _ = writeln!(out, "# TYPE {name} {}", fam.kind);
        for (suffix, labels, v) in &fam.samples {
            let _ = writeln!(out, "{name}{suffix}{{{labels}}} {v}");
        }
    }
    out
}

fn as_json(s: &RunSnapshot) -> serde_json::Value {
    let stages: serde_json::Map<String, serde_json::Value> = s
        .stages
        .iter()
        .map(|(stage, (n, counters))| {
            (
                stage.clone(),
                json!({"instances": n, "restarts": n.saturating_sub(1), "counters": counters}),
            )
        })
        .collect();
    let latency: Vec<serde_json::Value> = s
        .latency
        .iter()
        .map(|((stage, metric), p)| json!({"stage": stage, "metric": metric, "ms": p}))
        .collect();
    json!({"stages": stages, "latency": latency})
}

#[cfg(test)]
mod tests {
    use super::*;
    use skywatch_runtime::stats::{new_histogram, Percentiles};

    #[test]
    fn the_prometheus_text_follows_the_naming_guide_with_stage_and_camera_labels() {
        let mut s = RunSnapshot::default();
        let mut c = BTreeMap::new();
        c.insert("frames-published".to_string(), 7u64);
        c.insert("connected".to_string(), 1u64);
        s.stages.insert("cap\"0".into(), (2, c));
        let mut m = BTreeMap::new();
        m.insert("batches_cam3".to_string(), 40u64);
        s.stages.insert("monitor".into(), (1, m));
        s.usage.insert("tracker-3".into(), (1.5, 4096));
        let mut h = new_histogram();
        // 1 ms, 3 ms, 300 ms (microseconds).
        for us in [1000u64, 3000, 300_000] {
            h.record(us).unwrap();
        }
        let key = ("tracker-3".to_string(), "capture_to_tracks".to_string());
        s.latency.insert(key.clone(), Percentiles::of(&h));
        s.histograms.insert(key, h);
        let cameras = BTreeMap::from([(3u32, "east fence".to_string())]);
        let text = prometheus(&s, &cameras);
        assert!(
            text.contains("skywatch_frames_published_total{stage=\"cap\\\"0\"} 7"),
            "{text}"
        );
        assert!(text.contains("# TYPE skywatch_connected gauge"), "{text}");
        assert!(text.contains("skywatch_connected{stage=\"cap\\\"0\"} 1"));
        assert!(text.contains("skywatch_stage_restarts_total{stage=\"cap\\\"0\"} 1"));
        assert!(text.contains(
            "skywatch_batches_total{stage=\"monitor\",camera=\"east fence\",camera_id=\"3\"} 40"
        ));
        let l = "stage=\"tracker\",camera=\"east fence\",camera_id=\"3\"";
        assert!(text.contains(&format!("process_cpu_seconds_total{{{l}}} 1.5")));
        assert!(text.contains(&format!("process_resident_memory_bytes{{{l}}} 4096")));
        let b = |le: &str| {
            format!(
                "skywatch_latency_seconds_bucket{{{l},metric=\"capture_to_tracks\",le=\"{le}\"}}"
            )
        };
        assert!(text.contains(&format!("{} 0", b("0.0005"))), "{text}");
        assert!(text.contains(&format!("{} 1", b("0.001"))), "{text}");
        assert!(text.contains(&format!("{} 2", b("0.005"))), "{text}");
        assert!(text.contains(&format!("{} 3", b("0.5"))), "{text}");
        assert!(text.contains(&format!("{} 3", b("+Inf"))), "{text}");
        assert!(text.contains(&format!(
            "skywatch_latency_seconds_count{{{l},metric=\"capture_to_tracks\"}} 3"
        )));
        let sum: f64 = text
            .lines()
            .find_map(|x| x.strip_prefix("skywatch_latency_seconds_sum{"))
            .and_then(|x| x.rsplit(' ').next()?.parse().ok())
            .unwrap();
        assert!((sum - 0.304).abs() < 0.001, "{sum}");
        assert!(text.contains("skywatch_build_info{version="));
        // Every family is declared once, before its samples; samples are `series value`.
        let mut declared = std::collections::BTreeSet::new();
        for line in text.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                assert!(declared.insert(rest.split(' ').next().unwrap().to_string()));
            } else if !line.starts_with('#') {
                assert!(
                    line.rsplit_once(' ')
                        .is_some_and(|(_, v)| v.parse::<f64>().is_ok() || v == "+Inf"),
                    "malformed sample line: {line}"
                );
            }
        }
    }
}
