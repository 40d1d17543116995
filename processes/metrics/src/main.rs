//! `metrics`: one, opt-in (`[metrics] enabled`). Serves the pipeline's counters
//! and latency percentiles over HTTP on `metrics.listen` (loopback by default):
//! `/metrics` in the Prometheus text format, `/metrics.json` the same as JSON.
//!
//! It reads what every stage already writes into the run folder (counters in
//! `stats/<stage>.<pid>.json` every 0.5 s, latency histograms in `hist/`), so it
//! adds nothing to any frame path and sees every process instance: a restarted
//! stage is one more instance (`restarts = instances − 1`). One request at a time,
//! a bounded request size and read timeouts: a slow or hostile client cannot
//! block it for long or make it allocate without bound.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use serde_json::json;
use skywatch_runtime::http::{self, Response};
use skywatch_runtime::stats::{collect_run, RunSnapshot};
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
    let cfg = cli.stage.load_config()?;
    let run_dir = RunDir::new(&cli.stage.run_dir);
    let (listener, addr) = http::bind(&cfg.metrics.listen)?;
    info!("metrics: serving http://{addr}/metrics and /metrics.json");
    let mut stats = StatsFile::new("metrics", cli.stage.generation);
    stats.note("listen", addr.to_string());
    let handler = |r: &http::Request| match r.path {
        "/metrics" => Response::ok(
            "text/plain; version=0.0.4; charset=utf-8",
            prometheus(&collect_run(&run_dir)).into_bytes(),
        ),
        "/metrics.json" => Response::ok(
            "application/json",
            serde_json::to_vec_pretty(&as_json(&collect_run(&run_dir))).unwrap_or_default(),
        ),
        _ => Response::not_found("try /metrics or /metrics.json"),
    };
    let tick = |c: &http::ServeCounters| {
        stats.set("requests", c.requests);
        stats.set("bad_requests", c.bad_requests);
        if let Err(e) = stats.save(&run_dir.stats_dir()) {
            warn!("metrics: cannot write stats: {e}");
        }
    };
    let served = http::serve(&listener, stop, Duration::from_millis(500), handler, tick);
    info!("metrics: {} requests served", served.requests);
    Ok(())
}

/// A Prometheus metric name part: `[a-z0-9_]`.
fn metric_name(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

/// A label value with `\`, `"` and newlines escaped.
fn label(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

fn prometheus(s: &RunSnapshot) -> String {
    use std::fmt::Write as _;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "# HELP skywatch_stage_instances Process instances of a stage in this run."
    );
    let _ = writeln!(out, "# TYPE skywatch_stage_instances gauge");
    for (stage, (n, _)) in &s.stages {
        let _ = writeln!(
            out,
            "skywatch_stage_instances{{stage=\"{}\"}} {n}",
            label(stage)
        );
    }
    let _ = writeln!(
        out,
        "# HELP skywatch_stage_restarts_total Restarts of a stage (instances - 1)."
    );
    let _ = writeln!(out, "# TYPE skywatch_stage_restarts_total counter");
    for (stage, (n, _)) in &s.stages {
        let _ = writeln!(
            out,
            "skywatch_stage_restarts_total{{stage=\"{}\"}} {}",
            label(stage),
            n.saturating_sub(1)
        );
    }
    // Every counter the stages keep, one family per counter name.
    let mut families: BTreeMap<String, Vec<(&str, u64)>> = BTreeMap::new();
    for (stage, (_, counters)) in &s.stages {
        for (k, v) in counters {
            families
                .entry(metric_name(k))
                .or_default()
                .push((stage, *v));
        }
    }
    for (name, rows) in families {
        let _ = writeln!(
            out,
            "# HELP skywatch_{name}_total Counter '{name}' of the stages, all instances summed."
        );
        let _ = writeln!(out, "# TYPE skywatch_{name}_total counter");
        for (stage, v) in rows {
            let _ = writeln!(
                out,
                "skywatch_{name}_total{{stage=\"{}\"}} {v}",
                label(stage)
            );
        }
    }
    let _ = writeln!(
        out,
        "# HELP skywatch_latency_ms Latency percentiles of a stage metric, milliseconds."
    );
    let _ = writeln!(out, "# TYPE skywatch_latency_ms summary");
    for ((stage, metric), p) in &s.latency {
        let l = format!("stage=\"{}\",metric=\"{}\"", label(stage), label(metric));
        for (q, v) in [
            ("0.5", p.p50),
            ("0.9", p.p90),
            ("0.99", p.p99),
            ("0.999", p.p999),
        ] {
            let _ = writeln!(out, "skywatch_latency_ms{{{l},quantile=\"{q}\"}} {v}");
        }
        let _ = writeln!(out, "skywatch_latency_ms_count{{{l}}} {}", p.count);
    }
    let _ = writeln!(
        out,
        "# HELP skywatch_latency_max_ms Largest latency seen of a stage metric, milliseconds."
    );
    let _ = writeln!(out, "# TYPE skywatch_latency_max_ms gauge");
    for ((stage, metric), p) in &s.latency {
        let _ = writeln!(
            out,
            "skywatch_latency_max_ms{{stage=\"{}\",metric=\"{}\"}} {}",
            label(stage),
            label(metric),
            p.max
        );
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
    use skywatch_runtime::stats::Percentiles;

    #[test]
    fn the_prometheus_text_escapes_labels_and_names_every_family() {
        let mut s = RunSnapshot::default();
        let mut c = BTreeMap::new();
        c.insert("frames-published".to_string(), 7u64);
        s.stages.insert("cap\"0".into(), (2, c));
        s.latency.insert(
            ("tracker-0".into(), "capture_to_tracks".into()),
            Percentiles {
                p50: 1.0,
                p90: 2.0,
                p99: 3.0,
                p999: 4.0,
                max: 5.0,
                count: 9,
            },
        );
        let text = prometheus(&s);
        assert!(
            text.contains("skywatch_frames_published_total{stage=\"cap\\\"0\"} 7"),
            "{text}"
        );
        assert!(text.contains("skywatch_stage_restarts_total{stage=\"cap\\\"0\"} 1"));
        assert!(text.contains(
            "skywatch_latency_ms{stage=\"tracker-0\",metric=\"capture_to_tracks\",quantile=\"0.99\"} 3"
        ));
        assert!(text.contains(
            "skywatch_latency_ms_count{stage=\"tracker-0\",metric=\"capture_to_tracks\"} 9"
        ));
        for line in text.lines().filter(|l| !l.starts_with('#')) {
            assert_eq!(line.split(' ').count(), 2, "malformed sample line: {line}");
        }
    }
}
