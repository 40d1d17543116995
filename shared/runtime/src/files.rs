//! Files written off a stage's frame path.
//!
//! A stage rewrites its counters and histograms in the run folder every half
//! second. On a busy disk (another process writing, a slow SD card) creating and
//! renaming a file can block for hundreds of milliseconds, long enough for a
//! capture to skip a dozen frames. [`FileWriter`] hands the bytes to a thread of
//! its own instead. The queue is short and never waited on: when the disk has
//! not kept up, a new snapshot is dropped (the next one supersedes it) and
//! counted.

use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use crossbeam::channel::{bounded, Sender, TrySendError};
use tracing::warn;

use crate::write_atomic;

/// Files of this process that could not be written (a full disk, a missing
/// folder) since it started; a stage's counters carry it as
/// `file_writes_failed`.
static WRITES_FAILED: AtomicU64 = AtomicU64::new(0);
/// Set while writes fail, so a full disk is logged once when it starts and once
/// when it ends, not on every attempt.
static FAILING: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Files of this process that could not be written so far.
pub fn writes_failed() -> u64 {
    WRITES_FAILED.load(Ordering::Relaxed)
}

/// Takes note of one file write of this process: the first failure after a
/// success is logged with the file and the reason, later ones are only counted,
/// and the first success after failures logs that writing resumed. Returns
/// `result` unchanged.
pub fn track_write<T>(path: &std::path::Path, result: std::io::Result<T>) -> std::io::Result<T> {
    match &result {
        Ok(_) => {
            if FAILING.swap(false, Ordering::Relaxed) {
                tracing::info!(
                    "files can be written again ({}); {} writes failed so far",
                    path.display(),
                    writes_failed()
                );
            }
        }
        Err(e) => {
            WRITES_FAILED.fetch_add(1, Ordering::Relaxed);
            if !FAILING.swap(true, Ordering::Relaxed) {
                warn!(
                    "cannot write {}: {e}; further failed writes are counted (file_writes_failed), not logged",
                    path.display()
                );
            }
        }
    }
    result
}

/// Snapshots queued at most (a stage writes a handful per period).
const QUEUE: usize = 32;

/// One file for the writer thread: path, bytes, and whether it is a heartbeat
/// (see [`touch`]).
type Job = (PathBuf, Vec<u8>, bool);

/// Sets the modification time of `path` to now, creating it empty if it is not
/// there: what a stage's counters file must show when it cannot be written
/// (a full disk), since the launcher's watchdog reads that time as the
/// stage's heartbeat. Needs no free blocks.
pub fn touch(path: &std::path::Path) -> std::io::Result<()> {
    std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)?
        .set_modified(std::time::SystemTime::now())
}

/// Where a counters or histogram file goes while the run folder cannot take
/// it (a full disk): the same name under `$SKYWATCH_SPILL_DIR` (default
/// `/dev/shm`, memory) in `skywatch-spill/<hash of the folder>/`. The readers
/// ([`listing`]) take a spilled file over the one in the run folder, so the
/// metrics endpoint and the summary stay current.
pub fn spill_path(path: &std::path::Path) -> Option<PathBuf> {
    Some(spill_dir(path.parent()?).join(path.file_name()?))
}

/// The spill folder of the run folder sub-folder `dir` (see [`spill_path`]).
fn spill_dir(dir: &std::path::Path) -> PathBuf {
    let root = std::env::var_os("SKYWATCH_SPILL_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/dev/shm"));
    root.join("skywatch-spill")
        .join(format!("{:016x}", folder_hash(dir)))
}

/// This process has spilled a file (so a later successful write has a spilled
/// copy to remove).
static SPILLED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// A 64-bit hash of the folder `dir` (its canonical form when it exists), to
/// name places outside it that belong to it.
pub fn folder_hash(dir: &std::path::Path) -> u64 {
    let dir = std::fs::canonicalize(dir).unwrap_or_else(|_| dir.to_path_buf());
    dir.as_os_str()
        .as_encoded_bytes()
        .iter()
        .fold(0xCBF2_9CE4_8422_2325u64, |h, &b| {
            (h ^ b as u64).wrapping_mul(0x100_0000_01B3)
        })
}

/// At the end of a run: moves what was spilled for the run folder sub-folder
/// `dir` back into it where the disk takes it now, and frees the spill
/// folder either way. Returns the files moved back.
pub fn unspill(dir: &std::path::Path) -> usize {
    let d = spill_dir(dir);
    let mut moved = 0;
    for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
        if let Ok(bytes) = std::fs::read(e.path()) {
            if write_atomic(&dir.join(e.file_name()), &bytes).is_ok() {
                moved += 1;
            }
        }
    }
    let _ = std::fs::remove_dir_all(d);
    moved
}

/// The files of `dir`, with the spilled copy ([`spill_path`]) in place of a
/// file of the same name, sorted.
pub fn listing(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut by_name: std::collections::BTreeMap<std::ffi::OsString, PathBuf> =
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| (e.file_name(), e.path()))
            .collect();
    for e in std::fs::read_dir(spill_dir(dir))
        .into_iter()
        .flatten()
        .flatten()
    {
        by_name.insert(e.file_name(), e.path());
    }
    by_name.into_values().collect()
}

/// Writes a stage's counters or histogram file atomically. When the run folder
/// cannot take it (a full disk), the file goes to its spill place instead and
/// the old file's time is renewed, since the launcher's watchdog reads that
/// time as the stage's heartbeat; once the run folder takes it again, the
/// spilled copy is removed.
pub fn write_heartbeat(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    let r = track_write(path, write_atomic(path, bytes));
    if r.is_err() {
        let _ = touch(path);
        if let Some(s) = spill_path(path) {
            if let Some(d) = s.parent() {
                let _ = std::fs::create_dir_all(d);
            }
            if write_atomic(&s, bytes).is_ok() {
                SPILLED.store(true, Ordering::Relaxed);
            }
        }
    } else if SPILLED.load(Ordering::Relaxed) {
        if let Some(s) = spill_path(path) {
            let _ = std::fs::remove_file(s);
        }
    }
    r
}

/// A thread that writes whole files atomically ([`write_atomic`]), in the order
/// they were submitted.
#[derive(Debug)]
pub struct FileWriter {
    tx: Option<Sender<Job>>,
    thread: Option<JoinHandle<()>>,
    skipped: Arc<AtomicU64>,
}

impl FileWriter {
    /// Starts the writer thread (named `<stage>-files`).
    pub fn spawn(stage: &str) -> std::io::Result<Self> {
        let (tx, rx) = bounded::<Job>(QUEUE);
        let name = format!("{stage}-files");
        let thread = std::thread::Builder::new().name(name).spawn(move || {
            for (path, bytes, heartbeat) in rx {
                if heartbeat {
                    let _ = write_heartbeat(&path, &bytes);
                } else {
                    let _ = track_write(&path, write_atomic(&path, &bytes));
                }
            }
        })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            skipped: Arc::new(AtomicU64::new(0)),
        })
    }

    /// Queues `bytes` for `path` without waiting; returns false (and counts it)
    /// when the queue is full or the writer has finished.
    pub fn submit(&self, path: PathBuf, bytes: Vec<u8>) -> bool {
        self.queue((path, bytes, false))
    }

    /// [`FileWriter::submit`] for a heartbeat file ([`write_heartbeat`]).
    pub fn submit_heartbeat(&self, path: PathBuf, bytes: Vec<u8>) -> bool {
        self.queue((path, bytes, true))
    }

    fn queue(&self, job: Job) -> bool {
        let Some(tx) = &self.tx else {
            self.skipped.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        match tx.try_send(job) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.skipped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// Snapshots dropped (queue full, or submitted after [`FileWriter::finish`]).
    pub fn skipped(&self) -> u64 {
        self.skipped.load(Ordering::Relaxed)
    }

    /// Has [`FileWriter::finish`] been called?
    pub fn finished(&self) -> bool {
        self.tx.is_none()
    }

    /// Writes everything queued and stops the thread. A stage calls it before its
    /// last, synchronous save, so no older snapshot can overwrite that one.
    pub fn finish(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FileWriter {
    fn drop(&mut self) {
        self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queued_files_are_all_written_by_the_time_the_writer_finishes() {
        let dir = std::env::temp_dir().join(format!("skywatch-files-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut w = FileWriter::spawn("test").unwrap();
        for i in 0..10u8 {
            // The same file rewritten: the last submission wins.
            assert!(w.submit(dir.join("a.json"), vec![i; 4]));
            assert!(w.submit(dir.join(format!("b{i}.bin")), vec![i]));
        }
        w.finish();
        assert_eq!(std::fs::read(dir.join("a.json")).unwrap(), vec![9u8; 4]);
        for i in 0..10u8 {
            assert_eq!(
                std::fs::read(dir.join(format!("b{i}.bin"))).unwrap(),
                vec![i]
            );
        }
        assert_eq!(w.skipped(), 0);
        // After finishing, nothing more is taken.
        assert!(!w.submit(dir.join("c.json"), vec![1]));
        assert_eq!(w.skipped(), 1);
        assert!(!dir.join("c.json").exists());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_writer_stuck_on_the_disk_never_holds_up_the_caller() {
        use std::io::Read;
        let dir = std::env::temp_dir().join(format!("skywatch-files-stuck-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        // The temporary file of `x.json` is a FIFO nobody reads: opening it for
        // writing blocks the writer thread until the test opens the other end.
        let fifo = dir.join("x.json.tmp");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let mut w = FileWriter::spawn("test").unwrap();
        let n = QUEUE + 10;
        let taken: Vec<usize> = (0..n)
            .filter(|&i| w.submit(dir.join("x.json"), vec![i as u8]))
            .collect();
        // Every call returned although nothing could be written; what did not fit
        // the queue was dropped and counted.
        assert!(taken.len() <= QUEUE + 1, "{} taken", taken.len());
        assert_eq!(w.skipped() as usize, n - taken.len());
        let mut first = Vec::new();
        std::fs::File::open(&fifo)
            .unwrap()
            .read_to_end(&mut first)
            .unwrap();
        assert_eq!(first, vec![0u8]);
        w.finish();
        // The newest snapshot that was taken is the one left.
        assert_eq!(
            std::fs::read(dir.join("x.json")).unwrap(),
            vec![taken[taken.len() - 1] as u8]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_that_cannot_be_written_is_logged_and_the_next_ones_still_are() {
        let dir = std::env::temp_dir().join(format!("skywatch-files-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut w = FileWriter::spawn("test").unwrap();
        assert!(w.submit(dir.join("no-such-folder").join("x.json"), vec![1]));
        assert!(w.submit(dir.join("y.json"), vec![2]));
        w.finish();
        assert_eq!(std::fs::read(dir.join("y.json")).unwrap(), vec![2]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
