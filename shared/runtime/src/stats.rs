//! Latency histograms and counters of a process, written into the run folder.
//!
//! Histograms hold microseconds (1 µs .. 60 s, 3 significant digits) and are stored
//! as HdrHistogram V2 files `hist/<stage>.<pid>.<metric>.hdr`; the launcher merges
//! every instance of a metric. Files are rewritten periodically and at exit, so a
//! killed process loses at most the last period.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;
use serde::Serialize;

use crate::names::counter;
use crate::FileWriter;

/// Percentiles of a latency distribution, milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 90th percentile.
    pub p90: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest value.
    pub max: f64,
    /// Values recorded.
    pub count: u64,
}

impl Percentiles {
    /// The percentiles of a histogram recorded in µs.
    pub fn of(h: &Histogram<u64>) -> Self {
        let ms = |us: u64| us as f64 / 1000.0;
        Self {
            p50: ms(h.value_at_quantile(0.5)),
            p90: ms(h.value_at_quantile(0.9)),
            p99: ms(h.value_at_quantile(0.99)),
            p999: ms(h.value_at_quantile(0.999)),
            max: ms(h.max()),
            count: h.len(),
        }
    }
}

/// New empty histogram of the range every stage uses.
pub fn new_histogram() -> Histogram<u64> {
    // 1 µs .. 60 s at 3 significant digits: a fixed, small footprint; values above
    // are clamped to the top.
    Histogram::new_with_bounds(1, 60_000_000, 3).expect("static histogram bounds are valid")
}

/// One latency metric of one process.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    metric: String,
    hist: Histogram<u64>,
}

impl LatencyHistogram {
    /// An empty histogram of metric `metric` (1 µs to 60 s).
    pub fn new(metric: &str) -> Self {
        Self {
            metric: metric.to_string(),
            hist: new_histogram(),
        }
    }

    /// Records a duration in ns.
    pub fn record_ns(&mut self, ns: u64) {
        let us = (ns / 1000).clamp(1, 60_000_000);
        let _ = self.hist.record(us);
    }

    /// Records a duration in ns and, when it exceeds `expected_interval_ns`, the
    /// values a stalled stage would have shown for the samples it could not take in
    /// the meantime (coordinated-omission correction).
    pub fn record_ns_corrected(&mut self, ns: u64, expected_interval_ns: u64) {
        let us = (ns / 1000).clamp(1, 60_000_000);
        let interval = (expected_interval_ns / 1000).max(1);
        let _ = self.hist.record_correct(us, interval);
    }

    /// The recorded values, µs.
    pub fn histogram(&self) -> &Histogram<u64> {
        &self.hist
    }
    /// Its metric name.
    pub fn metric(&self) -> &str {
        &self.metric
    }

    /// Writes `dir/<stage>.<pid>.<metric>.hdr`.
    pub fn save(&self, dir: &Path, stage: &str) -> std::io::Result<()> {
        let (path, buf) = self.encode(dir, stage)?;
        crate::files::write_heartbeat(&path, &buf)
    }

    /// Hands the file [`LatencyHistogram::save`] writes to `writer` instead.
    pub fn save_via(&self, writer: &FileWriter, dir: &Path, stage: &str) -> std::io::Result<()> {
        let (path, buf) = self.encode(dir, stage)?;
        writer.submit_heartbeat(path, buf);
        Ok(())
    }

    fn encode(&self, dir: &Path, stage: &str) -> std::io::Result<(PathBuf, Vec<u8>)> {
        let mut buf = Vec::new();
        V2Serializer::new()
            .serialize(&self.hist, &mut buf)
            .map_err(|e| std::io::Error::other(format!("{e:?}")))?;
        let path = dir.join(format!(
            "{stage}.{}.{}.hdr",
            std::process::id(),
            self.metric
        ));
        Ok((path, buf))
    }
}

/// Reads one histogram file.
pub fn load_histogram(path: &Path) -> std::io::Result<Histogram<u64>> {
    let bytes = std::fs::read(path)?;
    Deserializer::new()
        .deserialize(&mut bytes.as_slice())
        .map_err(|e| std::io::Error::other(format!("{}: {e:?}", path.display())))
}

/// Merges every `hist/*.<metric>.hdr` whose stage starts with `stage_prefix`.
/// Returns None when there is none; unreadable files are skipped and listed.
pub fn merge_histograms(
    dir: &Path,
    stage_prefix: &str,
    metric: &str,
) -> (Option<Histogram<u64>>, Vec<PathBuf>) {
    let mut merged: Option<Histogram<u64>> = None;
    let mut bad = Vec::new();
    let suffix = format!(".{metric}.hdr");
    for path in crate::files::listing(dir) {
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        if !name.starts_with(stage_prefix) || !name.ends_with(&suffix) {
            continue;
        }
        match load_histogram(&path) {
            Ok(h) => match merged.as_mut() {
                Some(m) => {
                    if m.add(&h).is_err() {
                        bad.push(path);
                    }
                }
                None => {
                    let mut m = new_histogram();
                    if m.add(&h).is_err() {
                        bad.push(path);
                    } else {
                        merged = Some(m);
                    }
                }
            },
            Err(_) => bad.push(path),
        }
    }
    (merged, bad)
}

/// Counters of one process instance, as written to `stats/<stage>.<pid>.json`.
#[derive(Debug, Clone, Serialize)]
pub struct StatsFile {
    /// The stage (`tracker-0`).
    pub stage: String,
    /// Its process id.
    pub pid: u32,
    /// Its instance number within the run (0 = first start).
    pub generation: u32,
    /// CLOCK_MONOTONIC time the process started, ns.
    pub started_mono_ns: u64,
    /// CLOCK_MONOTONIC time of the last save, ns.
    pub updated_mono_ns: u64,
    /// The counters by name ([`crate::names::counter`]).
    pub counters: BTreeMap<String, u64>,
    /// Free-form notes (source description, errors).
    pub notes: BTreeMap<String, String>,
    /// CPU time of the process (user + system), seconds, at the last save.
    pub cpu_s: f64,
    /// Resident memory of the process, bytes, at the last save.
    pub rss_bytes: u64,
}

/// Counter names that hold a current value (a level, a flag, a position), not
/// a running total: exported as gauges and, over a stage's instances, taken
/// from the newest instance instead of summed.
pub const GAUGES: &[&str] = &[
    "connected",
    counter::HAS_FRAMES,
    counter::FIRST_SEQUENCE,
    counter::LAST_SEQUENCE,
    "longest_miss",
    "drifting_clocks",
    "prefaulted_bytes",
    "http_open",
];

/// Is the counter `name` a gauge (see [`GAUGES`])?
pub fn is_gauge(name: &str) -> bool {
    GAUGES.contains(&name)
}

/// CPU seconds (user + system) and resident bytes of this process, from /proc.
pub fn self_usage() -> Option<(f64, u64)> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name (which may hold spaces) start after ')'.
    let f: Vec<&str> = stat.rsplit_once(')')?.1.split_whitespace().collect();
    // utime, stime: fields 14 and 15 of the line; rss (pages): field 24.
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    let pages: u64 = f.get(21)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let (hz, page) = unsafe {
        (
            libc::sysconf(libc::_SC_CLK_TCK).max(1) as f64,
            libc::sysconf(libc::_SC_PAGESIZE).max(1) as u64,
        )
    };
    Some((ticks / hz, pages * page))
}

impl StatsFile {
    /// Empty counters of process instance `generation` of `stage`.
    pub fn new(stage: &str, generation: u32) -> Self {
        Self {
            stage: stage.to_string(),
            pid: std::process::id(),
            generation,
            started_mono_ns: crate::mono_ns(),
            updated_mono_ns: crate::mono_ns(),
            counters: BTreeMap::new(),
            notes: BTreeMap::new(),
            cpu_s: 0.0,
            rss_bytes: 0,
        }
    }
    /// Sets counter `key` to `v`.
    pub fn set(&mut self, key: &str, v: u64) {
        if let Some(c) = self.counters.get_mut(key) {
            *c = v;
        } else {
            self.counters.insert(key.to_string(), v);
        }
    }
    /// Adds `v` to counter `key`.
    pub fn add(&mut self, key: &str, v: u64) {
        if let Some(c) = self.counters.get_mut(key) {
            *c += v;
        } else {
            self.counters.insert(key.to_string(), v);
        }
    }
    /// Counter `key` (0 when never set).
    pub fn get(&self, key: &str) -> u64 {
        self.counters.get(key).copied().unwrap_or(0)
    }
    /// Sets note `key`.
    pub fn note(&mut self, key: &str, v: impl Into<String>) {
        self.notes.insert(key.to_string(), v.into());
    }
    /// Writes the file atomically; when it cannot be written (a full disk),
    /// renews the old file's time, the stage's heartbeat.
    pub fn save(&mut self, dir: &Path) -> std::io::Result<()> {
        let (path, text) = self.encode(dir)?;
        crate::files::write_heartbeat(&path, &text)
    }

    /// Hands the file [`StatsFile::save`] writes to `writer` instead.
    pub fn save_via(&mut self, writer: &FileWriter, dir: &Path) -> std::io::Result<()> {
        let (path, text) = self.encode(dir)?;
        writer.submit_heartbeat(path, text);
        Ok(())
    }

    /// The file [`StatsFile::save`] writes into `dir`.
    pub fn path(&self, dir: &Path) -> PathBuf {
        dir.join(format!("{}.{}.json", self.stage, self.pid))
    }

    fn encode(&mut self, dir: &Path) -> std::io::Result<(PathBuf, Vec<u8>)> {
        self.updated_mono_ns = crate::mono_ns();
        if let Some((cpu, rss)) = self_usage() {
            (self.cpu_s, self.rss_bytes) = (cpu, rss);
        }
        // What this process could not write (a full disk), for the summary.
        for (key, n) in [
            (counter::FILE_WRITES_FAILED, crate::files::writes_failed()),
            (counter::FILE_LINES_LOST, crate::lines::lines_lost()),
            (counter::LOG_BYTES_LOST, crate::log_bytes_lost()),
        ] {
            if n > 0 {
                self.set(key, n);
            }
        }
        let path = self.path(dir);
        let text = serde_json::to_vec_pretty(self).map_err(std::io::Error::other)?;
        Ok((path, text))
    }
}

/// Writes a stage's counters and histograms into the run folder, logging what
/// cannot be written: handed to `files` (off the frame path) while the stage
/// runs, written directly when `files` is None (before the first frame) or has
/// finished (after the last). With a writer, the counters also say how many
/// snapshots it dropped (`stats_writes_skipped`).
pub fn save_stage(
    stats: &mut StatsFile,
    hists: &[&LatencyHistogram],
    run_dir: &crate::RunDir,
    stage: &str,
    files: Option<&FileWriter>,
) {
    let (sd, hd) = (run_dir.stats_dir(), run_dir.hist_dir());
    if let Some(f) = files {
        stats.set(counter::STATS_WRITES_SKIPPED, f.skipped());
    }
    let files = files.filter(|f| !f.finished());
    let saved = match files {
        Some(f) => stats.save_via(f, &sd),
        None => stats.save(&sd),
    };
    // A failed write is logged once by `files::track_write`.
    let _ = saved;
    for h in hists {
        let _ = match files {
            Some(f) => h.save_via(f, &hd, stage),
            None => h.save(&hd, stage),
        };
    }
}

/// Counters of every instance of stages starting with `stage_prefix`, summed.
pub fn sum_counters(dir: &Path, stage_prefix: &str) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    for v in read_stats(dir, stage_prefix) {
        if let Some(c) = v.get("counters").and_then(|c| c.as_object()) {
            for (k, n) in c {
                *out.entry(k.clone()).or_insert(0) += n.as_u64().unwrap_or(0);
            }
        }
    }
    out
}

/// Every stats file of stages starting with `stage_prefix` (every stage when
/// it is empty), parsed.
pub fn read_stats(dir: &Path, stage_prefix: &str) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    for path in crate::files::listing(dir) {
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        // Stage names end before ".<pid>.json"; match the whole stage name.
        let Some(stem) = name.strip_suffix(".json") else {
            continue;
        };
        let Some((stage, _pid)) = stem.rsplit_once('.') else {
            continue;
        };
        if !stage_prefix.is_empty()
            && stage != stage_prefix
            && !stage.starts_with(&format!("{stage_prefix}-"))
        {
            continue;
        }
        if let Ok(text) = std::fs::read_to_string(&path) {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&text) {
                out.push(v);
            }
        }
    }
    out
}

/// Counters and latencies of every stage of the run.
#[derive(Debug, Default)]
pub struct RunSnapshot {
    /// Stage → (instances, counters: running totals summed over the instances,
    /// gauges ([`GAUGES`]) of the newest instance).
    pub stages: BTreeMap<String, (u64, BTreeMap<String, u64>)>,
    /// Stage → (CPU seconds of every instance summed, resident bytes of the
    /// newest instance).
    pub usage: BTreeMap<String, (f64, u64)>,
    /// (stage, metric) → percentiles over every instance.
    pub latency: BTreeMap<(String, String), Percentiles>,
    /// (stage, metric) → the merged histogram (microseconds).
    pub histograms: BTreeMap<(String, String), Histogram<u64>>,
}

/// `<stage>.<pid>.json` / `<stage>.<pid>.<metric>.hdr` → stage (and metric).
pub fn split_name(name: &str) -> Option<(&str, &str)> {
    let (stage, rest) = name.split_once('.')?;
    let (_pid, rest) = rest.split_once('.')?;
    Some((stage, rest))
}

/// Reads the counters (`stats/`) and latency histograms (`hist/`) of every
/// stage instance of a run, summed and merged per stage.
pub fn collect_run(run_dir: &crate::RunDir) -> RunSnapshot {
    let mut snap = RunSnapshot::default();
    let mut newest: BTreeMap<String, u64> = BTreeMap::new();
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
        let updated = v["updated_mono_ns"].as_u64().unwrap_or(0);
        let entry = snap.stages.entry(stage.to_string()).or_default();
        entry.0 += 1;
        let newest = newest.entry(stage.to_string()).or_insert(0);
        let is_newest = updated >= *newest;
        if is_newest {
            *newest = updated;
        }
        if let Some(c) = v["counters"].as_object() {
            for (k, n) in c {
                let n = n.as_u64().unwrap_or(0);
                if is_gauge(k) {
                    if is_newest {
                        entry.1.insert(k.clone(), n);
                    } else {
                        entry.1.entry(k.clone()).or_insert(n);
                    }
                } else {
                    *entry.1.entry(k.clone()).or_default() += n;
                }
            }
        }
        let usage = snap.usage.entry(stage.to_string()).or_default();
        usage.0 += v["cpu_s"].as_f64().unwrap_or(0.0);
        if is_newest {
            usage.1 = v["rss_bytes"].as_u64().unwrap_or(0);
        }
    }
    let mut merged: BTreeMap<(String, String), Histogram<u64>> = BTreeMap::new();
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
        snap.latency.insert(k.clone(), Percentiles::of(&h));
        snap.histograms.insert(k, h);
    }
    snap
}

fn files(dir: &Path) -> Vec<std::path::PathBuf> {
    crate::files::listing(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn histograms_of_two_instances_merge_into_one() {
        let dir = std::env::temp_dir().join(format!("skyw-hist-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut a = LatencyHistogram::new("lat");
        for v in 1..=100 {
            a.record_ns(v * 1_000_000);
        }
        a.save(&dir, "tracker-0").unwrap();
        let mut b = LatencyHistogram::new("lat");
        b.record_ns(500_000_000);
        // Same pid: write under another stage name.
        b.save(&dir, "tracker-1").unwrap();
        let (m, bad) = merge_histograms(&dir, "tracker", "lat");
        let m = m.unwrap();
        assert!(bad.is_empty());
        assert_eq!(m.len(), 101);
        let p = Percentiles::of(&m);
        assert!((p.p50 - 51.0).abs() < 0.1, "{p:?}");
        assert!((p.max - 500.0).abs() < 1.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_stall_shows_up_in_the_corrected_histogram() {
        let mut h = LatencyHistogram::new("x");
        for _ in 0..99 {
            h.record_ns_corrected(1_000_000, 33_000_000);
        }
        // One 1-second stall at 30 fps hides ~30 frames that would each have
        // waited; the corrected record adds them.
        h.record_ns_corrected(1_000_000_000, 33_333_333);
        assert!(h.histogram().len() > 120);
        let p = Percentiles::of(h.histogram());
        assert!(p.p90 > 100.0, "{p:?}");
    }

    #[test]
    fn counters_of_stage_instances_are_summed_by_stage_name() {
        let dir = std::env::temp_dir().join(format!("skyw-stats-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut a = StatsFile::new("capture-1", 0);
        a.set("frames", 10);
        a.save(&dir).unwrap();
        let mut b = StatsFile::new("capture-10", 0);
        b.pid += 1;
        b.set("frames", 5);
        b.save(&dir).unwrap();
        assert_eq!(sum_counters(&dir, "capture-1")["frames"], 10);
        assert_eq!(sum_counters(&dir, "capture")["frames"], 15);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
