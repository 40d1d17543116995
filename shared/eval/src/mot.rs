//! MOTChallenge text files: `frame,id,x,y,w,h,conf,class,visibility[,...]`, frame
//! 1-based. Ground truth uses `conf` as the "consider" flag (0 = ignore); results
//! carry `-1` in the trailing columns.

use std::io::{BufRead, Write};
use std::path::Path;

/// One box of a MOTChallenge file.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotRow {
    /// Frame number (1-based in files); multi-camera evaluation packs the camera in
    /// the upper 32 bits.
    pub frame: u64,
    /// Track (or object) id.
    pub id: u64,
    /// Box left, px.
    pub x: f64,
    /// Box top, px.
    pub y: f64,
    /// Box width, px.
    pub w: f64,
    /// Box height, px.
    pub h: f64,
    /// Confidence column (1 for ground truth).
    pub conf: f64,
    /// Class column (-1 when absent).
    pub class: i64,
}

impl MotRow {
    /// Centre of the box, px.
    pub fn centre(&self) -> (f64, f64) {
        (self.x + self.w / 2.0, self.y + self.h / 2.0)
    }
}

/// Errors reading a MOTChallenge file, naming the file and line.
#[derive(Debug, thiserror::Error)]
pub enum MotError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A line is not a MOTChallenge row.
    #[error("{path}:{line}: {reason}")]
    Parse {
        /// The file.
        path: String,
        /// The line, 1-based.
        line: usize,
        /// What is wrong with it.
        reason: String,
    },
}

/// Parses MOTChallenge text. `source` names the input in errors. Lines whose
/// `conf` is 0 are dropped when `drop_ignored` (ground-truth convention).
pub fn parse_mot(text: &str, source: &str, drop_ignored: bool) -> Result<Vec<MotRow>, MotError> {
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let perr = |reason: String| MotError::Parse {
            path: source.to_string(),
            line: i + 1,
            reason,
        };
        let cols: Vec<&str> = line.split(',').map(str::trim).collect();
        if cols.len() < 6 {
            return Err(perr(format!(
                "expected at least 6 columns, found {}",
                cols.len()
            )));
        }
        let num = |k: usize, name: &str| -> Result<f64, MotError> {
            let v: f64 = cols[k].parse().map_err(|_| {
                perr(format!(
                    "column {} ({name}) is not a number: {:?}",
                    k + 1,
                    cols[k]
                ))
            })?;
            if !v.is_finite() {
                return Err(perr(format!("column {} ({name}) is not finite", k + 1)));
            }
            Ok(v)
        };
        let frame = num(0, "frame")?;
        let id = num(1, "id")?;
        if frame < 0.0 || frame.fract() != 0.0 || frame > u32::MAX as f64 {
            return Err(perr(format!("frame {frame} is not a non-negative integer")));
        }
        if id.fract() != 0.0 || id.abs() > 1e15 {
            return Err(perr(format!("id {id} is not an integer")));
        }
        let (x, y, w, h) = (num(2, "x")?, num(3, "y")?, num(4, "w")?, num(5, "h")?);
        if w < 0.0 || h < 0.0 {
            return Err(perr("negative box size".into()));
        }
        let conf = if cols.len() > 6 { num(6, "conf")? } else { 1.0 };
        let class = if cols.len() > 7 {
            num(7, "class")? as i64
        } else {
            -1
        };
        if drop_ignored && conf == 0.0 {
            continue;
        }
        rows.push(MotRow {
            frame: frame as u64,
            id: id as i64 as u64,
            x,
            y,
            w,
            h,
            conf,
            class,
        });
    }
    Ok(rows)
}

/// Reads a MOTChallenge file.
pub fn read_mot(path: &Path, drop_ignored: bool) -> Result<Vec<MotRow>, MotError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| MotError::Io {
        path: name.clone(),
        source,
    })?;
    parse_mot(&text, &name, drop_ignored)
}

/// Writes one result line (`frame,id,x,y,w,h,conf,-1,-1,-1`).
pub fn write_result_line<W: Write>(out: &mut W, row: &MotRow) -> std::io::Result<()> {
    writeln!(
        out,
        "{},{},{:.2},{:.2},{:.2},{:.2},{:.3},-1,-1,-1",
        row.frame, row.id, row.x, row.y, row.w, row.h, row.conf
    )
}

/// Writes one ground-truth line (`frame,id,x,y,w,h,1,class,1`).
pub fn write_gt_line<W: Write>(out: &mut W, row: &MotRow) -> std::io::Result<()> {
    writeln!(
        out,
        "{},{},{:.2},{:.2},{:.2},{:.2},1,{},1",
        row.frame, row.id, row.x, row.y, row.w, row.h, row.class
    )
}

/// Counts the lines of a reader (for checks of written files).
pub fn count_lines<R: BufRead>(r: R) -> usize {
    r.lines().count()
}

/// Intersection over union of two boxes (left, top, width, height).
pub fn iou(a: &MotRow, b: &MotRow) -> f64 {
    let ix = (a.x + a.w).min(b.x + b.w) - a.x.max(b.x);
    let iy = (a.y + a.h).min(b.y + b.h) - a.y.max(b.y);
    if ix <= 0.0 || iy <= 0.0 {
        return 0.0;
    }
    let inter = ix * iy;
    let union = a.w * a.h + b.w * b.h - inter;
    if union <= 0.0 {
        0.0
    } else {
        inter / union
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ground_truth_line_with_class_and_ignore_flag_is_read() {
        let rows = parse_mot("1,1,10,20,5,6,1,3,1\n2,1,11,20,5,6,0,3,1\n", "gt", true).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(rows[0].class, 3);
        assert_eq!(rows[0].centre(), (12.5, 23.0));
    }

    #[test]
    fn malformed_line_is_an_error_naming_file_and_line() {
        let e = parse_mot("1,1,1,1,1,1\n2,x,1,1,1,1\n", "res.txt", false).unwrap_err();
        assert_eq!(
            e.to_string(),
            "res.txt:2: column 2 (id) is not a number: \"x\""
        );
        assert!(parse_mot("1,1,1,1\n", "r", false).is_err());
        assert!(parse_mot("1,1,1,1,-3,1\n", "r", false).is_err());
        assert!(parse_mot("1.5,1,1,1,1,1\n", "r", false).is_err());
        assert!(parse_mot("1,1,nan,1,1,1\n", "r", false).is_err());
    }

    #[test]
    fn iou_of_half_overlapping_boxes_is_one_third() {
        let a = MotRow {
            frame: 1,
            id: 1,
            x: 0.0,
            y: 0.0,
            w: 2.0,
            h: 1.0,
            conf: 1.0,
            class: -1,
        };
        let b = MotRow { x: 1.0, ..a };
        assert!((iou(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        let c = MotRow { x: 5.0, ..a };
        assert_eq!(iou(&a, &c), 0.0);
    }
}
