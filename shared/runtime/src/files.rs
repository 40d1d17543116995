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

/// Snapshots queued at most (a stage writes a handful per period).
const QUEUE: usize = 32;

/// A thread that writes whole files atomically ([`write_atomic`]), in the order
/// they were submitted.
#[derive(Debug)]
pub struct FileWriter {
    tx: Option<Sender<(PathBuf, Vec<u8>)>>,
    thread: Option<JoinHandle<()>>,
    skipped: Arc<AtomicU64>,
}

impl FileWriter {
    /// Starts the writer thread (named `<stage>-files`).
    pub fn spawn(stage: &str) -> std::io::Result<Self> {
        let (tx, rx) = bounded::<(PathBuf, Vec<u8>)>(QUEUE);
        let name = format!("{stage}-files");
        let label = stage.to_string();
        let thread = std::thread::Builder::new().name(name).spawn(move || {
            for (path, bytes) in rx {
                if let Err(e) = write_atomic(&path, &bytes) {
                    warn!("{label}: cannot write {}: {e}", path.display());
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
        let Some(tx) = &self.tx else {
            self.skipped.fetch_add(1, Ordering::Relaxed);
            return false;
        };
        match tx.try_send((path, bytes)) {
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
