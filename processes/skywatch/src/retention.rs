//! The runs folder over weeks: which runs are live, recovery of runs that were
//! cut off (a power cut, a kill of the whole pipeline), run numbers that give
//! every run its own range of global ids, and retention (`[retention]`).
//!
//! A running launcher holds an exclusive `flock` on `<run>/.lock`; the kernel
//! releases it however the process ends, so a run folder whose lock can be
//! taken is finished. Retention and recovery never touch a live run.

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use skywatch_config::RetentionSection;
use skywatch_runtime::lines::{repair, rotation_number};
use tracing::{info, warn};

/// Name of the lock file in a run folder.
const LOCK: &str = ".lock";
/// Written into a cut-off run once it has been repaired.
const RECOVERED: &str = "recovered.json";
/// The run counter of a runs folder.
const COUNTER: &str = ".run-counter";
/// 2024-01-01: wall times before it come from a clock that was not set.
const SANE_EPOCH_S: u64 = 1_704_067_200;
/// Global ids of run n start at n × this (the matcher adds its generation × 10⁶).
pub const IDS_PER_RUN: u64 = 1_000_000_000;

/// The exclusive lock of a live run; released on drop (or by the kernel).
#[derive(Debug)]
pub struct RunLock {
    _file: File,
}

fn flock(f: &File, op: libc::c_int) -> bool {
    // SAFETY: flock on a descriptor we own.
    unsafe { libc::flock(f.as_raw_fd(), op) == 0 }
}

/// Takes the lock of `run_dir` (which must exist).
pub fn lock_run(run_dir: &Path) -> std::io::Result<RunLock> {
    let path = run_dir.join(LOCK);
    let f = OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)?;
    if !flock(&f, libc::LOCK_EX | libc::LOCK_NB) {
        return Err(std::io::Error::other(format!(
            "{} is held by another launcher",
            path.display()
        )));
    }
    Ok(RunLock { _file: f })
}

/// Is a launcher running in `dir` (or in a run folder one level below it, as
/// the evaluation commands nest them)?
fn is_live(dir: &Path) -> bool {
    let held = |lock: &Path| {
        OpenOptions::new()
            .write(true)
            .open(lock)
            .map(|f| !flock(&f, libc::LOCK_SH | libc::LOCK_NB))
            .unwrap_or(false)
    };
    if held(&dir.join(LOCK)) {
        return true;
    }
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .any(|e| e.path().is_dir() && held(&e.path().join(LOCK)))
}

/// The next run number of `runs_dir` (0 for its first run), counted in
/// `runs_dir/.run-counter` under a lock and synced to disk before it is
/// used, so no two runs of one folder — a power cut between them included —
/// get the same number.
pub fn next_run_number(runs_dir: &Path) -> std::io::Result<u64> {
    let path = runs_dir.join(COUNTER);
    let mut f = OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(&path)?;
    if !flock(&f, libc::LOCK_EX) {
        return Err(std::io::Error::last_os_error());
    }
    let mut text = String::new();
    f.read_to_string(&mut text)?;
    let n: u64 = text.trim().parse().unwrap_or(0);
    f.set_len(0)?;
    f.rewind()?;
    writeln!(f, "{}", n + 1)?;
    f.sync_all()?;
    Ok(n)
}

/// What [`recover`] repaired.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Recovered {
    pub runs: Vec<String>,
    /// Files that ended inside a line and were cut back to their last whole one.
    pub files_cut: u64,
    pub bytes_cut: u64,
    /// Temporary files of writes that never completed.
    pub tmp_removed: u64,
}

/// Repairs every run of `runs_dir` that was cut off: finished (not live), with
/// no `summary.json` and not repaired before. Its line files (`.txt`, `.csv`,
/// `.jsonl`) are cut back to their last whole line and temporary files of
/// interrupted writes are removed, so every file of the run parses; the run
/// gets a `recovered.json` saying what was done.
pub fn recover(runs_dir: &Path, current: &Path) -> Recovered {
    let mut out = Recovered::default();
    for run in run_folders(runs_dir) {
        if run == current
            || run.join("summary.json").exists()
            || run.join(RECOVERED).exists()
            || is_live(&run)
        {
            continue;
        }
        if !run.join("config.toml").is_file() {
            // An evaluation's folder: its runs are repaired by the launcher
            // that writes into it.
            continue;
        }
        let (mut cut, mut bytes, mut tmp) = (0u64, 0u64, 0u64);
        walk(&run, &mut |p, _| {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
            if ext == "tmp"
                || ext.starts_with("tmp") && ext[3..].bytes().all(|b| b.is_ascii_digit())
            {
                if std::fs::remove_file(p).is_ok() {
                    tmp += 1;
                }
            } else if matches!(ext, "txt" | "csv" | "jsonl") && !name.starts_with('.') {
                if let Ok(n) = repair(p) {
                    if n > 0 {
                        cut += 1;
                        bytes += n;
                    }
                }
            }
        });
        let name = run
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let doc = serde_json::json!({
            "recovered_at_wall_ns": skywatch_runtime::wall_ns(),
            "files_cut": cut,
            "bytes_cut": bytes,
            "tmp_removed": tmp,
        });
        let _ = skywatch_runtime::write_atomic(&run.join(RECOVERED), doc.to_string().as_bytes());
        info!("recovered cut-off run {name}: {cut} files cut back to whole lines ({bytes} bytes), {tmp} temporary files removed");
        out.runs.push(name);
        out.files_cut += cut;
        out.bytes_cut += bytes;
        out.tmp_removed += tmp;
    }
    out
}

/// Folders of `runs_dir` that hold a run (a `config.toml`), or runs nested one
/// level down (evaluations).
fn run_folders(runs_dir: &Path) -> Vec<PathBuf> {
    let is_run = |p: &Path| p.join("config.toml").is_file();
    let mut out: Vec<PathBuf> = std::fs::read_dir(runs_dir)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| !p.is_symlink() && p.is_dir())
        .filter(|p| {
            // Anything else a user keeps in the runs folder is left alone.
            is_run(p)
                || std::fs::read_dir(p)
                    .into_iter()
                    .flatten()
                    .flatten()
                    .any(|e| e.path().is_dir() && is_run(&e.path()))
        })
        .collect();
    out.sort();
    out
}

/// Calls `f(path, metadata)` for every file under `dir` (symbolic links are not
/// followed).
fn walk(dir: &Path, f: &mut dyn FnMut(&Path, &std::fs::Metadata)) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let Ok(m) = std::fs::symlink_metadata(&p) else {
            continue;
        };
        if m.is_dir() {
            walk(&p, f);
        } else if m.is_file() {
            f(&p, &m);
        }
    }
}

/// One thing retention may remove: a finished run or a rotated file.
#[derive(Debug, Clone)]
struct Unit {
    path: PathBuf,
    bytes: u64,
    newest: SystemTime,
    alerts: bool,
}

/// What one sweep did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Swept {
    pub runs_removed: u64,
    pub files_removed: u64,
    pub bytes_removed: u64,
    /// Bytes under the runs folder after the sweep.
    pub total_bytes: u64,
}

/// Retention of one runs folder; keeps what it learned about finished runs
/// (they do not change) between sweeps.
#[derive(Debug)]
pub struct Retention {
    policy: RetentionSection,
    runs_dir: PathBuf,
    current: PathBuf,
    /// Size, newest file and alerts of finished runs and rotated files.
    known: HashMap<PathBuf, Unit>,
    /// The cap could not be held with what may be removed (logged once).
    warned_cap: bool,
    pub totals: Swept,
}

/// Is `p` an event log (`events.jsonl` or a rotated `events.<n>.jsonl`) with an
/// alert in it?
fn has_alerts(p: &Path) -> bool {
    let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
    name.starts_with("events")
        && name.ends_with(".jsonl")
        && std::fs::read_to_string(p)
            .map(|t| t.contains("\"event\":\"alert\""))
            .unwrap_or(false)
}

impl Retention {
    pub fn new(policy: &RetentionSection, runs_dir: &Path, current: &Path) -> Self {
        Self {
            policy: policy.clone(),
            runs_dir: runs_dir.to_path_buf(),
            current: current.to_path_buf(),
            known: HashMap::new(),
            warned_cap: false,
            totals: Swept::default(),
        }
    }

    /// Removes what the policy says must go; returns what this sweep removed.
    #[expect(
        clippy::too_many_lines,
        reason = "one sweep applies the age, size and rotation rules in order; each rule's order matters for what is kept"
    )]
    pub fn sweep(&mut self, now: SystemTime) -> Swept {
        let mut total = 0u64;
        let mut units: Vec<Unit> = Vec::new();
        for run in run_folders(&self.runs_dir) {
            if run == self.current {
                // Its rotated files are units; the files it writes are not.
                walk(&run, &mut |p, m| {
                    total += m.len();
                    if is_rotated(p) {
                        let u = self.known.entry(p.to_path_buf()).or_insert_with(|| Unit {
                            path: p.to_path_buf(),
                            bytes: m.len(),
                            newest: m.modified().unwrap_or(now),
                            alerts: has_alerts(p),
                        });
                        units.push(u.clone());
                    }
                });
                continue;
            }
            if is_live(&run) {
                self.known.remove(&run);
                walk(&run, &mut |_, m| total += m.len());
                continue;
            }
            let u = self.known.entry(run.clone()).or_insert_with(|| {
                let (mut bytes, mut newest, mut alerts) = (0u64, SystemTime::UNIX_EPOCH, false);
                walk(&run, &mut |p, m| {
                    bytes += m.len();
                    newest = newest.max(m.modified().unwrap_or(SystemTime::UNIX_EPOCH));
                    alerts = alerts || has_alerts(p);
                });
                Unit {
                    path: run.clone(),
                    bytes,
                    newest,
                    alerts,
                }
            });
            total += u.bytes;
            units.push(u.clone());
        }
        // Files beside the runs (the counter, the `latest` link).
        for e in std::fs::read_dir(&self.runs_dir)
            .into_iter()
            .flatten()
            .flatten()
        {
            if let Ok(m) = std::fs::symlink_metadata(e.path()) {
                if m.is_file() {
                    total += m.len();
                }
            }
        }
        let day = 86_400.0;
        let age = |u: &Unit| {
            now.duration_since(u.newest)
                .unwrap_or(Duration::ZERO)
                .as_secs_f64()
        };
        let mut swept = Swept::default();
        let mut gone: Vec<Unit> = Vec::new();
        // A clock that was never set (a box without a real-time clock after a
        // power cut reads 1970) or files written while it was wrong say nothing
        // about age: age removes nothing then, the size cap still holds.
        let sane = |t: SystemTime| t >= SystemTime::UNIX_EPOCH + Duration::from_secs(SANE_EPOCH_S);
        let clock_ok = sane(now);
        units.retain(|u| {
            if !clock_ok || !sane(u.newest) {
                return true;
            }
            let max = if u.alerts {
                self.policy.alerts_max_age_days
            } else {
                self.policy.max_age_days
            };
            let old = max > 0.0 && age(u) > max * day;
            if old {
                gone.push(u.clone());
            }
            !old
        });
        // Oldest first; runs and files with alerts after all others.
        units.sort_by_key(|u| (u.alerts, u.newest));
        let cap = (self.policy.max_mb * 1e6) as u64;
        let mut left = total - gone.iter().map(|u| u.bytes).sum::<u64>().min(total);
        let mut queue = units.into_iter();
        while cap > 0 && left > cap {
            let Some(u) = queue.next() else {
                if !self.warned_cap {
                    self.warned_cap = true;
                    warn!(
                        "retention: {} holds {:.1} MB, over retention.max_mb = {}, and nothing more may be removed (the current run's own files)",
                        self.runs_dir.display(),
                        left as f64 / 1e6,
                        self.policy.max_mb
                    );
                }
                break;
            };
            left -= u.bytes.min(left);
            gone.push(u);
        }
        for u in gone {
            // A unit directly in the runs folder is a run (or an evaluation's
            // folder of runs); anything deeper is a rotated file of this run.
            let is_run = u.path.parent() == Some(self.runs_dir.as_path());
            let removed = if is_run {
                std::fs::remove_dir_all(&u.path)
            } else {
                std::fs::remove_file(&u.path)
            };
            self.known.remove(&u.path);
            match removed {
                Ok(()) => {
                    info!(
                        "retention: removed {} ({:.1} MB{})",
                        u.path.display(),
                        u.bytes as f64 / 1e6,
                        if u.alerts { ", with alerts" } else { "" }
                    );
                    if is_run {
                        swept.runs_removed += 1;
                    } else {
                        swept.files_removed += 1;
                    }
                    swept.bytes_removed += u.bytes;
                }
                Err(e) => warn!("retention: cannot remove {}: {e}", u.path.display()),
            }
        }
        swept.total_bytes = total.saturating_sub(swept.bytes_removed);
        self.totals.runs_removed += swept.runs_removed;
        self.totals.files_removed += swept.files_removed;
        self.totals.bytes_removed += swept.bytes_removed;
        self.totals.total_bytes = swept.total_bytes;
        swept
    }
}

/// Is `p` a rotated file `<stem>.<n>.<ext>`?
fn is_rotated(p: &Path) -> bool {
    let Some(name) = p.file_name().and_then(|n| n.to_str()) else {
        return false;
    };
    let mut parts = name.rsplitn(3, '.');
    let (Some(ext), Some(_), Some(stem)) = (parts.next(), parts.next(), parts.next()) else {
        return false;
    };
    rotation_number(p, stem, Some(ext)).is_some()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("skywatch-ret-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Sets the modification time of `p`.
    fn backdate(p: &Path, t: SystemTime) {
        File::options()
            .write(true)
            .open(p)
            .unwrap()
            .set_modified(t)
            .unwrap();
    }

    fn run(root: &Path, name: &str, bytes: usize, alerts: bool, age_days: f64) -> PathBuf {
        let r = root.join(name);
        std::fs::create_dir_all(r.join("mot")).unwrap();
        std::fs::write(r.join("config.toml"), "").unwrap();
        std::fs::write(r.join("mot").join("cam0.txt"), vec![b'x'; bytes]).unwrap();
        let ev = if alerts {
            "{\"event\":\"alert\"}\n"
        } else {
            "{\"event\":\"run_started\"}\n"
        };
        std::fs::write(r.join("events.jsonl"), ev).unwrap();
        let t = SystemTime::now() - Duration::from_secs_f64(age_days * 86_400.0);
        for p in [
            r.join("config.toml"),
            r.join("events.jsonl"),
            r.join("mot/cam0.txt"),
        ] {
            backdate(&p, t);
        }
        r
    }

    #[test]
    fn runs_past_their_age_go_and_runs_with_alerts_are_kept_longer() {
        let d = dir("age");
        let cur = run(&d, "cur", 10, false, 0.0);
        let old = run(&d, "old", 10, false, 20.0);
        let old_alert = run(&d, "old-alert", 10, true, 20.0);
        let ancient_alert = run(&d, "ancient-alert", 10, true, 40.0);
        let policy = RetentionSection::default();
        let mut r = Retention::new(&policy, &d, &cur);
        let s = r.sweep(SystemTime::now());
        assert_eq!(s.runs_removed, 2);
        assert!(!old.exists() && !ancient_alert.exists());
        assert!(old_alert.exists() && cur.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn over_the_cap_the_oldest_runs_without_alerts_go_first_and_the_live_run_stays() {
        let d = dir("cap");
        let a = run(&d, "a", 400_000, false, 3.0);
        let b = run(&d, "b", 400_000, true, 4.0);
        let c = run(&d, "c", 400_000, false, 2.0);
        let cur = run(&d, "cur", 400_000, false, 0.0);
        let policy = RetentionSection {
            max_mb: 1.0,
            rotate_mb: 0.1,
            ..RetentionSection::default()
        };
        let mut r = Retention::new(&policy, &d, &cur);
        let s = r.sweep(SystemTime::now());
        // 1.6 MB: a (oldest without alerts) and c go; b has alerts and is kept.
        assert_eq!(s.runs_removed, 2, "{s:?}");
        assert!(!a.exists() && !c.exists() && b.exists() && cur.exists());
        assert!(s.total_bytes <= 1_000_000, "{s:?}");
        // Still over: the run with alerts goes last.
        std::fs::write(cur.join("mot").join("cam1.txt"), vec![b'y'; 300_000]).unwrap();
        let s = r.sweep(SystemTime::now());
        assert_eq!(s.runs_removed, 1);
        assert!(!b.exists() && cur.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn rotated_files_of_the_current_run_go_oldest_first_and_its_live_files_never() {
        let d = dir("rot");
        let cur = run(&d, "cur", 10, false, 0.0);
        for n in 1..=5u64 {
            let p = cur.join("mot").join(format!("cam0.{n}.txt"));
            std::fs::write(&p, vec![b'z'; 300_000]).unwrap();
            let t = SystemTime::now() - Duration::from_secs(100 - n);
            backdate(&p, t);
        }
        let policy = RetentionSection {
            max_mb: 1.0,
            rotate_mb: 0.25,
            ..RetentionSection::default()
        };
        let mut r = Retention::new(&policy, &d, &cur);
        let s = r.sweep(SystemTime::now());
        assert_eq!(s.files_removed, 2, "{s:?}");
        assert!(!cur.join("mot/cam0.1.txt").exists());
        assert!(!cur.join("mot/cam0.2.txt").exists());
        assert!(cur.join("mot/cam0.3.txt").exists());
        assert!(cur.join("mot/cam0.txt").exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_live_run_is_neither_recovered_nor_removed_and_a_cut_off_one_is_repaired() {
        let d = dir("live");
        let cur = run(&d, "cur", 10, false, 0.0);
        let live = run(&d, "live", 10, false, 30.0);
        let cut = run(&d, "cut", 10, false, 0.0);
        std::fs::write(live.join("events.jsonl"), "{\"a\":1}\n{\"a\"").unwrap();
        std::fs::write(cut.join("events.jsonl"), "{\"a\":1}\n{\"a\"").unwrap();
        std::fs::write(cut.join("stats.json.tmp"), "").unwrap();
        let _lock = lock_run(&live).unwrap();
        assert!(lock_run(&live).is_err());
        let rec = recover(&d, &cur);
        assert_eq!(rec.runs, vec!["cut".to_string()]);
        assert_eq!(rec.tmp_removed, 1);
        assert!(rec.files_cut >= 1);
        assert_eq!(
            std::fs::read_to_string(cut.join("events.jsonl")).unwrap(),
            "{\"a\":1}\n"
        );
        assert_eq!(
            std::fs::read_to_string(live.join("events.jsonl")).unwrap(),
            "{\"a\":1}\n{\"a\""
        );
        // Recovered once only.
        assert!(recover(&d, &cur).runs.is_empty());
        let mut r = Retention::new(&RetentionSection::default(), &d, &cur);
        r.sweep(SystemTime::now());
        assert!(live.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_wall_clock_that_was_never_set_removes_nothing_by_age() {
        let d = dir("clock");
        let cur = run(&d, "cur", 10, false, 0.0);
        let old = run(&d, "old", 10, false, 20.0);
        let mut r = Retention::new(&RetentionSection::default(), &d, &cur);
        // 1970 plus a day: every file looks like it is from the future.
        let s = r.sweep(SystemTime::UNIX_EPOCH + Duration::from_secs(86_400));
        assert_eq!(s.runs_removed, 0);
        // A run written while the clock read 1970, seen once it is set.
        let t = SystemTime::UNIX_EPOCH + Duration::from_secs(3_600);
        for p in [
            old.join("config.toml"),
            old.join("events.jsonl"),
            old.join("mot/cam0.txt"),
        ] {
            backdate(&p, t);
        }
        let mut r = Retention::new(&RetentionSection::default(), &d, &cur);
        assert_eq!(r.sweep(SystemTime::now()).runs_removed, 0);
        assert!(old.exists());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn folders_that_hold_no_run_are_neither_repaired_nor_removed() {
        let d = dir("other");
        let cur = run(&d, "cur", 10, false, 0.0);
        let notes = d.join("notes");
        std::fs::create_dir_all(&notes).unwrap();
        std::fs::write(notes.join("todo.txt"), "no newline at the end").unwrap();
        let t = SystemTime::now() - Duration::from_secs(100 * 86_400);
        backdate(&notes.join("todo.txt"), t);
        assert!(recover(&d, &cur).runs.is_empty());
        let mut r = Retention::new(&RetentionSection::default(), &d, &cur);
        assert_eq!(r.sweep(SystemTime::now()).runs_removed, 0);
        assert_eq!(
            std::fs::read_to_string(notes.join("todo.txt")).unwrap(),
            "no newline at the end"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn run_numbers_of_one_folder_count_up_from_zero() {
        let d = dir("counter");
        assert_eq!(next_run_number(&d).unwrap(), 0);
        assert_eq!(next_run_number(&d).unwrap(), 1);
        assert_eq!(next_run_number(&d).unwrap(), 2);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
