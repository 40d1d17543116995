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
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Result;
use clap::Parser;
use serde_json::json;
use skywatch_runtime::stats::{load_histogram, new_histogram, Percentiles};
use skywatch_runtime::{die_with_parent, init_logging, RunDir, StageArgs, StatsFile};
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch metrics stage: Prometheus and JSON endpoints of the pipeline")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    STOP.store(true, Ordering::SeqCst);
}

/// The listen address cannot be bound (in use, not local, no permission).
#[derive(Debug)]
struct BindError {
    addr: String,
    source: std::io::Error,
}

impl std::fmt::Display for BindError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "cannot listen on {}: {}", self.addr, self.source)
    }
}

impl std::error::Error for BindError {}

/// Largest request head read, bytes.
const MAX_REQUEST: usize = 8 * 1024;

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    // SAFETY: the handler only stores into an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    if let Err(e) = run(&cli) {
        error!("metrics: {e:#}");
        // A port that cannot be bound will not free itself by restarting.
        let code = if e.downcast_ref::<BindError>().is_some() {
            3
        } else {
            2
        };
        std::process::exit(code);
    }
}

fn run(cli: &Cli) -> Result<()> {
    let cfg = cli.stage.load_config()?;
    let run_dir = RunDir::new(&cli.stage.run_dir);
    let listener = TcpListener::bind(&cfg.metrics.listen).map_err(|e| BindError {
        addr: cfg.metrics.listen.clone(),
        source: e,
    })?;
    listener.set_nonblocking(true)?;
    let addr = listener.local_addr()?;
    info!("metrics: serving http://{addr}/metrics and /metrics.json");
    let mut stats = StatsFile::new("metrics", cli.stage.generation);
    stats.note("listen", addr.to_string());
    let mut requests = 0u64;
    let mut bad_requests = 0u64;
    let mut last_save = Instant::now() - Duration::from_secs(1);
    while !STOP.load(Ordering::SeqCst) {
        if last_save.elapsed() >= Duration::from_millis(500) {
            last_save = Instant::now();
            stats.set("requests", requests);
            stats.set("bad_requests", bad_requests);
            if let Err(e) = stats.save(&run_dir.stats_dir()) {
                warn!("metrics: cannot write stats: {e}");
            }
        }
        match listener.accept() {
            Ok((stream, _)) => match serve(stream, &run_dir) {
                Ok(()) => requests += 1,
                Err(e) => {
                    bad_requests += 1;
                    warn!("metrics: request failed: {e}");
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => warn!("metrics: accept: {e}"),
        }
    }
    stats.set("requests", requests);
    stats.set("bad_requests", bad_requests);
    stats.save(&run_dir.stats_dir())?;
    info!("metrics: {requests} requests served");
    Ok(())
}

/// Reads one request head and answers it.
fn serve(mut stream: TcpStream, run_dir: &RunDir) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(Duration::from_secs(2)))?;
    stream.set_write_timeout(Some(Duration::from_secs(2)))?;
    let mut head = Vec::with_capacity(512);
    let mut buf = [0u8; 1024];
    while !head.windows(4).any(|w| w == b"\r\n\r\n") {
        let n = stream.read(&mut buf)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
        if head.len() > MAX_REQUEST {
            return respond(
                &mut stream,
                "431 Request Header Fields Too Large",
                "text/plain",
                b"request too large\n",
            );
        }
    }
    let line = String::from_utf8_lossy(&head);
    let mut parts = line.lines().next().unwrap_or("").split_whitespace();
    let (method, path) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    if method != "GET" {
        return respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"GET only\n",
        );
    }
    match path {
        "/metrics" => {
            let body = prometheus(&collect(run_dir));
            respond(
                &mut stream,
                "200 OK",
                "text/plain; version=0.0.4; charset=utf-8",
                body.as_bytes(),
            )
        }
        "/metrics.json" => {
            let body = serde_json::to_vec_pretty(&as_json(&collect(run_dir)))
                .map_err(std::io::Error::other)?;
            respond(&mut stream, "200 OK", "application/json", &body)
        }
        _ => respond(
            &mut stream,
            "404 Not Found",
            "text/plain",
            b"try /metrics or /metrics.json\n",
        ),
    }
}

fn respond(stream: &mut TcpStream, status: &str, kind: &str, body: &[u8]) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    stream.write_all(body)?;
    stream.flush()
}

/// Counters and latencies of every stage of the run.
#[derive(Debug, Default)]
struct Snapshot {
    /// Stage → (instances, summed counters).
    stages: BTreeMap<String, (u64, BTreeMap<String, u64>)>,
    /// (stage, metric) → percentiles over every instance.
    latency: BTreeMap<(String, String), Percentiles>,
}

/// `<stage>.<pid>.json` / `<stage>.<pid>.<metric>.hdr` → stage (and metric).
fn split_name(name: &str) -> Option<(&str, &str)> {
    let (stage, rest) = name.split_once('.')?;
    let (_pid, rest) = rest.split_once('.')?;
    Some((stage, rest))
}

fn collect(run_dir: &RunDir) -> Snapshot {
    let mut snap = Snapshot::default();
    for path in files(&run_dir.stats_dir()) {
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some((stage, "json")) = split_name(name) else {
            continue;
        };
        let Ok(text) = std::fs::read_to_string(&path) else {
            continue;
        };
        let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) else {
            continue;
        };
        let entry = snap.stages.entry(stage.to_string()).or_default();
        entry.0 += 1;
        if let Some(c) = v["counters"].as_object() {
            for (k, n) in c {
                *entry.1.entry(k.clone()).or_default() += n.as_u64().unwrap_or(0);
            }
        }
    }
    let mut merged: BTreeMap<(String, String), hdrhistogram::Histogram<u64>> = BTreeMap::new();
    for path in files(&run_dir.hist_dir()) {
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some((stage, rest)) = split_name(name) else {
            continue;
        };
        let Some(metric) = rest.strip_suffix(".hdr") else {
            continue;
        };
        let Ok(h) = load_histogram(&path) else {
            continue;
        };
        let m = merged
            .entry((stage.to_string(), metric.to_string()))
            .or_insert_with(new_histogram);
        let _ = m.add(&h);
    }
    for (k, h) in merged {
        snap.latency.insert(k, Percentiles::of(&h));
    }
    snap
}

fn files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    v.sort();
    v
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

fn prometheus(s: &Snapshot) -> String {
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

fn as_json(s: &Snapshot) -> serde_json::Value {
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

    #[test]
    fn the_prometheus_text_escapes_labels_and_names_every_family() {
        let mut s = Snapshot::default();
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

    #[test]
    fn file_names_split_into_stage_and_rest() {
        assert_eq!(
            split_name("tracker-10.123.json"),
            Some(("tracker-10", "json"))
        );
        assert_eq!(
            split_name("tracker-1.9.capture_to_tracks.hdr"),
            Some(("tracker-1", "capture_to_tracks.hdr"))
        );
        assert_eq!(split_name("junk"), None);
    }
}
