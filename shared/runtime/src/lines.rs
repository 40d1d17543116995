//! Append-only files of whole lines that outlive a full disk, a crash and a
//! power cut: the MOT results, the event log, the track records.
//!
//! A [`LineFile`] collects whole lines in a buffer of its own and writes them
//! with one `write` per flush. When the disk is full (or the folder is gone),
//! the lines are held (up to [`HOLD_BYTES`]) and written when space returns;
//! what does not fit is dropped and counted ([`lines_lost`]), never written in
//! part. A write that got only part of the buffer out is cut back to the last
//! whole line, so the file never ends inside a line. Opening a file that does
//! end inside a line (a process killed mid-write, a power cut) cuts that line
//! off first ([`repair`]).
//!
//! With `rotate_bytes` set, a file that has grown past it is renamed to
//! `<stem>.<n>.<ext>` (n = 1, 2, …) and started afresh, so a long run keeps
//! files of bounded size that retention can remove one by one.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Bytes of lines a file holds while it cannot be written; lines beyond are
/// dropped and counted.
pub const HOLD_BYTES: usize = 256 * 1024;
/// A buffer this full is written at once (when the file can be written).
const FLUSH_BYTES: usize = 64 * 1024;

static LINES_LOST: AtomicU64 = AtomicU64::new(0);

/// Lines of every [`LineFile`] of this process that were dropped because they
/// could not be written.
pub fn lines_lost() -> u64 {
    LINES_LOST.load(Ordering::Relaxed)
}

/// One append-only file of whole lines; see the module documentation.
#[derive(Debug)]
pub struct LineFile {
    path: PathBuf,
    file: Option<File>,
    /// Whole lines not written yet.
    pending: Vec<u8>,
    /// Length of the file after its last whole write.
    len: u64,
    /// Rotate when the file would grow past this (0 = never).
    rotate_bytes: u64,
    /// Written at the top of every fresh file (a CSV header).
    header: Option<String>,
    lost: u64,
    failing: bool,
}

impl LineFile {
    /// Opens (or creates) `path` for appending, cutting off a partial last line.
    /// Never fails: a file that cannot be opened now is opened on a later flush,
    /// and its lines are held meanwhile.
    pub fn open(path: impl Into<PathBuf>) -> Self {
        let mut f = Self {
            path: path.into(),
            file: None,
            pending: Vec::with_capacity(FLUSH_BYTES),
            len: 0,
            rotate_bytes: 0,
            header: None,
            lost: 0,
            failing: false,
        };
        f.reopen();
        f
    }

    /// Rotates the file when it would grow past `bytes` (0 = never).
    pub fn rotate_at(mut self, bytes: u64) -> Self {
        self.rotate_bytes = bytes;
        self
    }

    /// Writes `header` as the first line of the file when it is empty, and of
    /// every rotated-in file.
    pub fn with_header(mut self, header: &str) -> Self {
        self.header = Some(header.to_string());
        if self.len == 0 && self.pending.is_empty() {
            self.push(header);
        }
        self
    }

    /// The file written to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Lines of this file dropped so far.
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// Is the file failing to be written?
    pub fn failing(&self) -> bool {
        self.failing
    }

    fn reopen(&mut self) {
        if self.file.is_some() {
            return;
        }
        if let Err(e) = repair(&self.path) {
            if e.kind() != std::io::ErrorKind::NotFound {
                tracing::warn!("{}: cannot check its last line: {e}", self.path.display());
            }
        }
        let opened = OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.path)
            .and_then(|f| f.metadata().map(|m| (f, m.len())));
        match crate::files::track_write(&self.path, opened) {
            Ok((f, len)) => {
                self.file = Some(f);
                self.len = len;
            }
            Err(_) => self.failing = true,
        }
    }

    /// Appends one line (`line` without its newline). Dropped and counted when
    /// the file has held [`HOLD_BYTES`] it could not write.
    pub fn push(&mut self, line: &str) {
        self.push_fmt(format_args!("{line}"));
    }

    /// Appends one formatted line (no allocation but the buffer's).
    pub fn push_fmt(&mut self, args: std::fmt::Arguments<'_>) {
        let start = self.pending.len();
        let _ = self.pending.write_fmt(args);
        self.pending.push(b'\n');
        if self.pending.len() > HOLD_BYTES {
            self.pending.truncate(start);
            self.lost += 1;
            LINES_LOST.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if self.pending.len() >= FLUSH_BYTES && !self.failing {
            self.flush();
        }
    }

    /// Writes what is held. Returns false when it could not (the lines stay
    /// held and are tried again on the next flush).
    pub fn flush(&mut self) -> bool {
        if self.pending.is_empty() {
            return true;
        }
        self.reopen();
        // Another process may append to the same file (the launcher's lines in
        // the event log): the length to cut back to is the file's own.
        if let Some(len) = self
            .file
            .as_ref()
            .and_then(|f| f.metadata().ok())
            .map(|m| m.len())
        {
            self.len = len;
        }
        if self.rotate_bytes > 0
            && self.len > 0
            && self.len + self.pending.len() as u64 > self.rotate_bytes
        {
            self.rotate();
        }
        let Some(file) = self.file.as_mut() else {
            return false;
        };
        let result = write_whole(file, &self.pending, self.len);
        let ok = crate::files::track_write(&self.path, result).is_ok();
        if ok {
            self.len += self.pending.len() as u64;
            self.pending.clear();
            if self.failing {
                self.failing = false;
            }
        } else {
            self.failing = true;
            // A file that was removed or replaced is opened afresh next time.
            if !self.path.exists() {
                self.file = None;
            }
        }
        ok
    }

    /// Renames the file to the next free `<stem>.<n>.<ext>` and starts a new one.
    fn rotate(&mut self) {
        let Some(next) = next_rotation(&self.path) else {
            return;
        };
        if crate::files::track_write(&self.path, std::fs::rename(&self.path, &next)).is_err() {
            return;
        }
        self.file = None;
        self.reopen();
        if let Some(h) = self.header.clone() {
            let mut head = h.into_bytes();
            head.push(b'\n');
            self.pending.splice(0..0, head);
        }
    }
}

impl Drop for LineFile {
    fn drop(&mut self) {
        self.flush();
    }
}

/// Writes all of `buf`; when only part of it got out (the disk filled up
/// mid-write), cuts the file back to `len`, its length before, so it ends
/// with a whole line.
fn write_whole(file: &mut File, buf: &[u8], len: u64) -> std::io::Result<()> {
    match file.write_all(buf) {
        Ok(()) => Ok(()),
        Err(e) => {
            let _ = file.set_len(len);
            Err(e)
        }
    }
}

/// `dir/stem.<n>.ext` for the smallest n ≥ 1 not taken (`stem.<n>` without an
/// extension).
fn next_rotation(path: &Path) -> Option<PathBuf> {
    let stem = path.file_stem()?.to_str()?.to_string();
    let ext = path.extension().and_then(|e| e.to_str());
    let dir = path.parent()?;
    let name = |n: u64| match ext {
        Some(e) => format!("{stem}.{n}.{e}"),
        None => format!("{stem}.{n}"),
    };
    // Start after the highest number present, so the numbers keep the order in
    // which the files were written even after retention removed the first ones.
    let highest = std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .filter_map(|e| rotation_number(&e.path(), &stem, ext))
        .max()
        .unwrap_or(0);
    Some(dir.join(name(highest + 1)))
}

/// n of a rotated file `stem.<n>.ext` of the file `stem.ext`.
pub fn rotation_number(path: &Path, stem: &str, ext: Option<&str>) -> Option<u64> {
    let name = path.file_name()?.to_str()?;
    let rest = name.strip_prefix(stem)?.strip_prefix('.')?;
    let digits = match ext {
        Some(e) => rest.strip_suffix(e)?.strip_suffix('.')?,
        None => rest,
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Cuts `path` back to its last whole line: drops what follows the last
/// newline (half a line of a process killed mid-write) and trailing zero bytes
/// (blocks a power cut allocated but never filled). Returns the bytes removed.
pub fn repair(path: &Path) -> std::io::Result<u64> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = OpenOptions::new().read(true).write(true).open(path)?;
    let len = f.metadata()?.len();
    if len == 0 {
        return Ok(0);
    }
    // Look back through the tail in blocks until a newline is found.
    let mut end = len;
    let mut block = vec![0u8; 64 * 1024];
    let keep = loop {
        let start = end.saturating_sub(block.len() as u64);
        let n = (end - start) as usize;
        f.seek(SeekFrom::Start(start))?;
        f.read_exact(&mut block[..n])?;
        if let Some(i) = block[..n].iter().rposition(|&b| b == b'\n') {
            break start + i as u64 + 1;
        }
        if start == 0 {
            break 0;
        }
        end = start;
    };
    if keep < len {
        f.set_len(keep)?;
    }
    Ok(len - keep)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("skywatch-lines-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_file_killed_in_the_middle_of_a_line_is_cut_back_to_its_last_whole_line() {
        let d = dir("repair");
        let p = d.join("events.jsonl");
        std::fs::write(&p, b"{\"a\":1}\n{\"a\":2}\n{\"a\":").unwrap();
        let mut f = LineFile::open(&p);
        f.push("{\"a\":3}");
        assert!(f.flush());
        drop(f);
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            "{\"a\":1}\n{\"a\":2}\n{\"a\":3}\n"
        );
        // Zero bytes after the last line (a power cut) go too; a file without
        // any newline is emptied.
        std::fs::write(&p, b"x\n\0\0\0\0").unwrap();
        assert_eq!(repair(&p).unwrap(), 4);
        std::fs::write(&p, b"no newline").unwrap();
        assert_eq!(repair(&p).unwrap(), 10);
        assert_eq!(std::fs::read(&p).unwrap(), b"");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn lines_that_cannot_be_written_are_held_then_written_when_the_folder_returns() {
        let d = dir("held");
        let sub = d.join("gone");
        let p = sub.join("cam0.txt");
        let mut f = LineFile::open(&p);
        f.push("1,1");
        f.push("2,1");
        assert!(!f.flush());
        assert!(f.failing());
        std::fs::create_dir_all(&sub).unwrap();
        f.push("3,1");
        assert!(f.flush());
        assert!(!f.failing());
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "1,1\n2,1\n3,1\n");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn lines_beyond_what_a_failing_file_holds_are_dropped_whole_and_counted() {
        let d = dir("lost");
        let p = d.join("gone").join("x.txt");
        let mut f = LineFile::open(&p);
        let line = "y".repeat(99);
        let n = HOLD_BYTES / 100 + 50;
        for _ in 0..n {
            f.push(&line);
        }
        let held = HOLD_BYTES / 100;
        assert_eq!(f.lost(), (n - held) as u64);
        assert!(lines_lost() >= f.lost());
        std::fs::create_dir_all(d.join("gone")).unwrap();
        assert!(f.flush());
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.lines().count(), held);
        assert!(text.lines().all(|l| l == line));
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_file_past_its_rotation_size_moves_aside_and_a_new_one_starts_with_its_header() {
        let d = dir("rotate");
        let p = d.join("cam0.csv");
        let mut f = LineFile::open(&p).rotate_at(100).with_header("t,id");
        for i in 0..40 {
            f.push_fmt(format_args!("{i},{}", i * 7));
            assert!(f.flush());
        }
        drop(f);
        let mut names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert!(names.len() >= 3, "{names:?}");
        assert!(names.contains(&"cam0.1.csv".to_string()), "{names:?}");
        let mut rows = 0;
        for n in &names {
            let text = std::fs::read_to_string(d.join(n)).unwrap();
            assert!(text.len() <= 100 + 10, "{n}: {} bytes", text.len());
            assert!(text.starts_with("t,id\n"), "{n}: {text}");
            rows += text.lines().count() - 1;
        }
        assert_eq!(rows, 40);
        assert_eq!(
            rotation_number(&d.join("cam0.12.csv"), "cam0", Some("csv")),
            Some(12)
        );
        assert_eq!(
            rotation_number(&d.join("cam0.csv"), "cam0", Some("csv")),
            None
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
}
