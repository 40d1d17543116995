//! Text form of the track messages, for recordings: one line per track state of
//! a batch (`tracks/cam<N>.csv` of a run with `pipeline.record_tracks`). A
//! recording replays the matcher's exact input without the pipeline
//! (`skywatch eval matcher`); any program can write or read it.

use std::fmt::Write;

use crate::{TrackBatch, TrackState, APPEARANCE_DIM};

/// First line of a recording.
pub const TRACK_RECORD_HEADER: &str =
    "camera,sequence,capture_mono_ns,local_id,state,missed,x,y,w,h,hits,appearance(16)";

/// Fields of a record line before the appearance vector.
const FIXED_FIELDS: usize = 11;

/// One recorded track state with the batch it came in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackRecord {
    /// Camera of the batch.
    pub camera: u32,
    /// Frame sequence of the batch.
    pub sequence: u64,
    /// Capture time (CLOCK_MONOTONIC ns) of the frame.
    pub capture_mono_ns: u64,
    /// One track of the batch.
    pub track: TrackState,
}

/// Appends the record line of `t` (of `batch`) to `out`, with its newline.
pub fn write_track_record(out: &mut String, batch: &TrackBatch, t: &TrackState) {
    let _ = write!(
        out,
        "{},{},{},{},{},{},{:.2},{:.2},{:.2},{:.2},{}",
        batch.camera,
        batch.sequence,
        batch.capture_mono_ns,
        t.local_id,
        t.state,
        t.missed,
        t.x,
        t.y,
        t.w,
        t.h,
        t.hits
    );
    for a in &t.appearance {
        let _ = write!(out, ",{a:.4}");
    }
    out.push('\n');
}

/// Parses one record line; the error says which field is wrong.
pub fn parse_track_record(line: &str) -> Result<TrackRecord, String> {
    let f: Vec<&str> = line.trim().split(',').collect();
    if f.len() != FIXED_FIELDS + APPEARANCE_DIM {
        return Err(format!(
            "{} fields, expected {}",
            f.len(),
            FIXED_FIELDS + APPEARANCE_DIM
        ));
    }
    fn int<T: std::str::FromStr>(f: &[&str], i: usize, name: &str) -> Result<T, String> {
        f[i].parse()
            .map_err(|_| format!("field {name} is not an integer: '{}'", f[i]))
    }
    fn real(f: &[&str], i: usize, name: &str) -> Result<f32, String> {
        f[i].parse::<f32>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("field {name} is not a finite number: '{}'", f[i]))
    }
    let mut t = TrackState {
        local_id: int(&f, 3, "local_id")?,
        state: int(&f, 4, "state")?,
        missed: int(&f, 5, "missed")?,
        x: real(&f, 6, "x")?,
        y: real(&f, 7, "y")?,
        w: real(&f, 8, "w")?,
        h: real(&f, 9, "h")?,
        hits: int(&f, 10, "hits")?,
        ..TrackState::default()
    };
    for (k, a) in t.appearance.iter_mut().enumerate() {
        *a = real(&f, FIXED_FIELDS + k, "appearance")?;
    }
    Ok(TrackRecord {
        camera: int(&f, 0, "camera")?,
        sequence: int(&f, 1, "sequence")?,
        capture_mono_ns: int(&f, 2, "capture_mono_ns")?,
        track: t,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_written_record_parses_back_to_the_same_track() {
        let mut batch = TrackBatch {
            camera: 3,
            sequence: 41,
            capture_mono_ns: 123_456_789,
            ..TrackBatch::default()
        };
        let mut t = TrackState {
            local_id: 1_000_007,
            state: 1,
            missed: 2,
            x: 10.5,
            y: 20.25,
            w: 4.0,
            h: 6.0,
            hits: 9,
            ..TrackState::default()
        };
        t.appearance[0] = 0.5;
        t.appearance[15] = -0.25;
        batch.tracks[0] = t;
        batch.count = 1;
        let mut line = String::new();
        write_track_record(&mut line, &batch, &t);
        let r = parse_track_record(&line).unwrap();
        assert_eq!(
            (r.camera, r.sequence, r.capture_mono_ns),
            (3, 41, 123_456_789)
        );
        assert_eq!(r.track, t);
    }

    #[test]
    fn a_record_with_a_bad_field_is_refused_naming_it() {
        let mut line = String::new();
        let b = TrackBatch::default();
        write_track_record(&mut line, &b, &TrackState::default());
        let bad = line.replacen(",0.00,", ",nan,", 1);
        let e = parse_track_record(&bad).unwrap_err();
        assert!(e.contains("field x"), "{e}");
        assert!(parse_track_record("1,2,3").unwrap_err().contains("fields"));
    }
}
