#![warn(missing_docs)]
//! # skywatch-contract
//!
//! The one thing every skywatch stage shares: the message types that cross process
//! boundaries, the names of the iceoryx2 services that carry them, the quality of
//! service of each service, and the validation every consumer runs on what it
//! receives. It depends on no other skywatch crate, so any stage can be replaced by a
//! program (Rust, C++ or Python) that speaks this contract.
//!
//! ```text
//! capture-<cam> --frames--> tracker-<cam> --tracks----> matcher --global--> monitor
//!                                |  \--snapshots--> classifier --classes--^   ^
//!                                \------------------------ tracks -----------/
//! ```
//!
//! Every message carries the CLOCK_MONOTONIC capture time of the frame it derives
//! from, so every stage can measure its age at output.
//!
//! ```
//! use skywatch_contract::{FrameHeader, PixelFormat, validate_frame};
//! let header = FrameHeader::gray8(0, 4, 2, 7, 1_000, 2_000);
//! let payload = [0u8; 8];
//! let frame = validate_frame(&header, &payload).unwrap();
//! assert_eq!(frame.row(1).len(), 4);
//! assert!(validate_frame(&header, &payload[..7]).is_err());
//! ```

pub mod records;
pub mod services;

use iceoryx2::prelude::ZeroCopySend;

pub use records::{parse_track_record, write_track_record, TrackRecord, TRACK_RECORD_HEADER};
pub use services::*;

/// Largest frame dimension a consumer accepts (pixels).
pub const MAX_FRAME_DIM: u32 = 8192;
/// Number of cameras a pipeline may have.
pub const MAX_CAMERAS: usize = 16;
/// Track states carried in one [`TrackBatch`].
pub const MAX_TRACKS: usize = 64;
/// Global tracks carried in one [`GlobalTrackBatch`].
pub const MAX_GLOBAL_TRACKS: usize = 64;
/// Length of the per-track appearance vector ([`TrackState::appearance`]).
pub const APPEARANCE_DIM: usize = 16;
/// Number of object classes ([`ObjectClass`]).
pub const NUM_CLASSES: usize = 4;
/// Largest snapshot crop side (pixels).
pub const MAX_SNAPSHOT_DIM: u32 = 512;

/// Errors found when a received message does not agree with itself.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ContractError {
    /// The header's pixel format is not one this contract defines.
    #[error("unknown pixel format {0}")]
    UnknownPixelFormat(u32),
    /// The frame's size is zero or beyond [`MAX_FRAME_DIM`].
    #[error("frame size {width}x{height} outside 1..={max}")]
    BadFrameSize {
        /// Width the header gives, px.
        width: u32,
        /// Height the header gives, px.
        height: u32,
        /// The largest side allowed, px.
        max: u32,
    },
    /// A row's stride is shorter than the row.
    #[error("stride {stride} smaller than width {width}")]
    BadStride {
        /// Stride the header gives, bytes.
        stride: u32,
        /// Width the header gives, px.
        width: u32,
    },
    /// The payload holds fewer bytes than the header describes.
    #[error("payload of {got} bytes is smaller than the {need} bytes the header describes")]
    PayloadTooSmall {
        /// Bytes the header describes.
        need: usize,
        /// Bytes the payload holds.
        got: usize,
    },
    /// A batch claims more entries than its array holds.
    #[error("count {count} above capacity {capacity}")]
    CountAboveCapacity {
        /// Entries the batch claims.
        count: u32,
        /// Entries its array holds.
        capacity: usize,
    },
    /// A track's box is not finite or has a negative size.
    #[error("track {index} has a non-finite or negative box")]
    BadBox {
        /// The track's index in its batch.
        index: usize,
    },
    /// A track's class probabilities are not finite, outside 0..=1 or sum above 1.
    #[error("track {index} has invalid class probabilities")]
    BadProbabilities {
        /// The track's index in its batch.
        index: usize,
    },
    /// A camera id at or beyond [`MAX_CAMERAS`].
    #[error("camera id {0} outside 0..{MAX_CAMERAS}")]
    BadCamera(u32),
}

/// Pixel layout of a frame payload.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// 8-bit luminance, one byte per pixel.
    Gray8 = 1,
}

impl PixelFormat {
    /// The format with this wire value, or an error naming the value.
    pub fn from_u32(v: u32) -> Result<Self, ContractError> {
        match v {
            1 => Ok(PixelFormat::Gray8),
            other => Err(ContractError::UnknownPixelFormat(other)),
        }
    }
    /// Bytes one pixel takes.
    pub fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Gray8 => 1,
        }
    }
}

/// User header of a frame sample; the payload is `[u8]` of at least
/// `stride * (height - 1) + width * bytes_per_pixel` bytes.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::FrameHeader")]
pub struct FrameHeader {
    /// Camera id, `0..MAX_CAMERAS`.
    pub camera: u32,
    /// [`PixelFormat`] as `u32`.
    pub pixel_format: u32,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Bytes from the start of one row to the start of the next.
    pub stride: u32,
    /// Bit flags ([`FrameHeader::FLAG_DISCONTINUITY`]).
    pub flags: u32,
    /// Frame number of this camera's source, 0-based, increasing; a gap means
    /// frames were dropped.
    pub sequence: u64,
    /// CLOCK_MONOTONIC time at which the frame was captured, ns.
    pub capture_mono_ns: u64,
    /// Wall-clock (UNIX) time at capture, ns.
    pub wall_ns: u64,
}

impl FrameHeader {
    /// The source was reopened (or restarted) before this frame: do not difference
    /// it against the previous one.
    pub const FLAG_DISCONTINUITY: u32 = 1;

    /// The header of a packed 8-bit gray frame (stride = width) of camera `camera`.
    pub fn gray8(
        camera: u32,
        width: u32,
        height: u32,
        sequence: u64,
        capture_mono_ns: u64,
        wall_ns: u64,
    ) -> Self {
        Self {
            camera,
            pixel_format: PixelFormat::Gray8 as u32,
            width,
            height,
            stride: width,
            flags: 0,
            sequence,
            capture_mono_ns,
            wall_ns,
        }
    }

    /// Bytes the payload must hold at least.
    pub fn required_len(&self) -> Result<usize, ContractError> {
        let fmt = PixelFormat::from_u32(self.pixel_format)?;
        if self.width == 0
            || self.height == 0
            || self.width > MAX_FRAME_DIM
            || self.height > MAX_FRAME_DIM
        {
            return Err(ContractError::BadFrameSize {
                width: self.width,
                height: self.height,
                max: MAX_FRAME_DIM,
            });
        }
        let row = self.width as usize * fmt.bytes_per_pixel();
        if (self.stride as usize) < row {
            return Err(ContractError::BadStride {
                stride: self.stride,
                width: self.width,
            });
        }
        Ok(self.stride as usize * (self.height as usize - 1) + row)
    }
}

/// A frame whose header was checked against its payload.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    /// The checked header.
    pub header: &'a FrameHeader,
    /// The payload, at least `stride * (height - 1) + width` bytes.
    pub data: &'a [u8],
}

impl<'a> FrameView<'a> {
    /// Width, px.
    pub fn width(&self) -> usize {
        self.header.width as usize
    }
    /// Height, px.
    pub fn height(&self) -> usize {
        self.header.height as usize
    }
    /// Bytes from one row to the next.
    pub fn stride(&self) -> usize {
        self.header.stride as usize
    }
    /// Row `y` (`y < height`), `width` bytes.
    pub fn row(&self, y: usize) -> &'a [u8] {
        let s = y * self.stride();
        &self.data[s..s + self.width()]
    }
}

/// Checks a frame header against its payload.
pub fn validate_frame<'a>(
    header: &'a FrameHeader,
    payload: &'a [u8],
) -> Result<FrameView<'a>, ContractError> {
    if header.camera as usize >= MAX_CAMERAS {
        return Err(ContractError::BadCamera(header.camera));
    }
    let need = header.required_len()?;
    if payload.len() < need {
        return Err(ContractError::PayloadTooSmall {
            need,
            got: payload.len(),
        });
    }
    Ok(FrameView {
        header,
        data: &payload[..need],
    })
}

/// Object classes, in the order of every probability array.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectClass {
    /// Fixed-wing aircraft and helicopters.
    Aircraft = 0,
    /// Drones (multicopters and small fixed-wing UAVs).
    Drone = 1,
    /// Birds.
    Bird = 2,
    /// Clouds, contrails and other clutter of the sky: not a target.
    Cloud = 3,
}

impl ObjectClass {
    /// Every class, in probability-array order.
    pub const ALL: [ObjectClass; NUM_CLASSES] = [
        ObjectClass::Aircraft,
        ObjectClass::Drone,
        ObjectClass::Bird,
        ObjectClass::Cloud,
    ];
    /// Lower-case name (`aircraft`, `drone`, `bird`, `cloud`).
    pub fn name(self) -> &'static str {
        match self {
            ObjectClass::Aircraft => "aircraft",
            ObjectClass::Drone => "drone",
            ObjectClass::Bird => "bird",
            ObjectClass::Cloud => "cloud",
        }
    }
    /// The class at index `i` of a probability array.
    pub fn from_index(i: usize) -> Option<Self> {
        Self::ALL.get(i).copied()
    }
    /// Name of the class at index `i`; `unknown` out of range.
    pub fn name_of(i: usize) -> &'static str {
        Self::from_index(i).map(|c| c.name()).unwrap_or("unknown")
    }
}

/// The most likely class (index) and its probability of fused class
/// probabilities; `None` when no snapshot was fused (`votes == 0`).
pub fn best_class(probs: &[f32; NUM_CLASSES], votes: u32) -> Option<(usize, f32)> {
    if votes == 0 {
        return None;
    }
    probs
        .iter()
        .copied()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(&b.1))
}

/// Lifecycle state of a local track.
#[repr(u32)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackLifecycle {
    /// Seen, not yet confirmed (fewer hits than the confirmation threshold).
    Tentative = 0,
    /// Confirmed and matched to a detection in this frame.
    Confirmed = 1,
    /// Confirmed, but not matched in this frame (coasting on its prediction).
    Lost = 2,
}

/// One local track in one camera at one frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::TrackState")]
pub struct TrackState {
    /// Local track id, unique within the camera for the whole run (restarts of the
    /// tracker continue in a fresh id range).
    pub local_id: u64,
    /// [`TrackLifecycle`] as `u32`.
    pub state: u32,
    /// Consecutive frames without a matched detection.
    pub missed: u32,
    /// Box left, top, width, height in pixels of the frame.
    pub x: f32,
    /// Top edge, px.
    pub y: f32,
    /// Width, px.
    pub w: f32,
    /// Height, px.
    pub h: f32,
    /// Filtered velocity of the box centre, pixels per frame.
    pub vx: f32,
    /// Vertical velocity of the box centre, pixels per frame (`vx`: horizontal).
    pub vy: f32,
    /// Frames since the track was created.
    pub age: u32,
    /// Frames with a matched detection.
    pub hits: u32,
    /// Detection score in 0..=1 (share of difference pixels in the box).
    pub score: f32,
    /// Number of snapshots whose class probabilities are fused in `class_probs`.
    pub class_votes: u32,
    /// Fused class probabilities in [`ObjectClass`] order; all zero when unknown.
    pub class_probs: [f32; NUM_CLASSES],
    /// Short appearance descriptor of the object (contrast-normalised 4x4 grid of
    /// the box, unit length); compared by Euclidean distance across cameras.
    pub appearance: [f32; APPEARANCE_DIM],
}

/// All tracks of one camera after one frame.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("skywatch::TrackBatch")]
pub struct TrackBatch {
    /// Camera id.
    pub camera: u32,
    /// Number of valid entries in `tracks`.
    pub count: u32,
    /// Sequence of the frame these tracks were updated with.
    pub sequence: u64,
    /// Capture time (CLOCK_MONOTONIC ns) of that frame.
    pub capture_mono_ns: u64,
    /// Wall time of that frame, ns.
    pub wall_ns: u64,
    /// Frame size the boxes refer to.
    pub frame_width: u32,
    /// Frame height the boxes refer to (`frame_width`: width).
    pub frame_height: u32,
    /// Detections found in the frame (before association).
    pub detections: u32,
    /// Frames this tracker saw missing in the sequence since its start.
    pub frames_missed: u32,
    /// Track states, `count` valid.
    pub tracks: [TrackState; MAX_TRACKS],
}

impl Default for TrackBatch {
    fn default() -> Self {
        Self {
            camera: 0,
            count: 0,
            sequence: 0,
            capture_mono_ns: 0,
            wall_ns: 0,
            frame_width: 0,
            frame_height: 0,
            detections: 0,
            frames_missed: 0,
            tracks: [TrackState::default(); MAX_TRACKS],
        }
    }
}

fn check_probs(p: &[f32; NUM_CLASSES], index: usize) -> Result<(), ContractError> {
    let sum: f32 = p.iter().sum();
    if p.iter().any(|v| !v.is_finite() || *v < 0.0 || *v > 1.0001) || sum > 1.001 {
        return Err(ContractError::BadProbabilities { index });
    }
    Ok(())
}

/// Checks a track batch: count within capacity, finite non-negative boxes, valid
/// probabilities. Returns the valid tracks.
pub fn validate_tracks(batch: &TrackBatch) -> Result<&[TrackState], ContractError> {
    if batch.camera as usize >= MAX_CAMERAS {
        return Err(ContractError::BadCamera(batch.camera));
    }
    if batch.count as usize > MAX_TRACKS {
        return Err(ContractError::CountAboveCapacity {
            count: batch.count,
            capacity: MAX_TRACKS,
        });
    }
    let tracks = &batch.tracks[..batch.count as usize];
    for (i, t) in tracks.iter().enumerate() {
        let vals = [t.x, t.y, t.w, t.h, t.vx, t.vy, t.score];
        if vals.iter().any(|v| !v.is_finite()) || t.w < 0.0 || t.h < 0.0 {
            return Err(ContractError::BadBox { index: i });
        }
        if t.appearance.iter().any(|v| !v.is_finite()) {
            return Err(ContractError::BadBox { index: i });
        }
        check_probs(&t.class_probs, i)?;
    }
    Ok(tracks)
}

/// User header of a snapshot sample; the payload is a gray crop of
/// `width * height` bytes (stride = width).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::SnapshotHeader")]
pub struct SnapshotHeader {
    /// Camera the crop comes from.
    pub camera: u32,
    /// Crop size in pixels.
    pub width: u32,
    /// Crop height, px (`width`: its width).
    pub height: u32,
    /// Padding; zero.
    pub _reserved: u32,
    /// Local track id the crop shows.
    pub local_id: u64,
    /// Frame sequence and capture time the crop was taken from.
    pub sequence: u64,
    /// Capture time (CLOCK_MONOTONIC ns) of that frame.
    pub capture_mono_ns: u64,
    /// Crop rectangle in the frame (left, top, width, height), pixels.
    pub crop_x: f32,
    /// Crop top, px.
    pub crop_y: f32,
    /// Crop width, px.
    pub crop_w: f32,
    /// Crop height, px.
    pub crop_h: f32,
    /// Object box in the frame, pixels.
    pub box_x: f32,
    /// Object box top, px.
    pub box_y: f32,
    /// Object box width, px.
    pub box_w: f32,
    /// Object box height, px.
    pub box_h: f32,
}

/// Checks a snapshot header against its payload.
pub fn validate_snapshot<'a>(
    header: &SnapshotHeader,
    payload: &'a [u8],
) -> Result<&'a [u8], ContractError> {
    if header.camera as usize >= MAX_CAMERAS {
        return Err(ContractError::BadCamera(header.camera));
    }
    if header.width == 0
        || header.height == 0
        || header.width > MAX_SNAPSHOT_DIM
        || header.height > MAX_SNAPSHOT_DIM
    {
        return Err(ContractError::BadFrameSize {
            width: header.width,
            height: header.height,
            max: MAX_SNAPSHOT_DIM,
        });
    }
    let need = header.width as usize * header.height as usize;
    if payload.len() < need {
        return Err(ContractError::PayloadTooSmall {
            need,
            got: payload.len(),
        });
    }
    Ok(&payload[..need])
}

/// Class probabilities of one snapshot.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::ClassResult")]
pub struct ClassResult {
    /// Camera of the snapshot.
    pub camera: u32,
    /// Padding; zero.
    pub _reserved: u32,
    /// Local track id of the snapshot.
    pub local_id: u64,
    /// Sequence and capture time of the frame the snapshot came from.
    pub sequence: u64,
    /// Capture time (CLOCK_MONOTONIC ns) of that frame.
    pub capture_mono_ns: u64,
    /// Probabilities in [`ObjectClass`] order, summing to 1.
    pub probs: [f32; NUM_CLASSES],
    /// Inference time of this snapshot, ns.
    pub inference_ns: u64,
}

/// Checks a class result.
pub fn validate_class(result: &ClassResult) -> Result<(), ContractError> {
    if result.camera as usize >= MAX_CAMERAS {
        return Err(ContractError::BadCamera(result.camera));
    }
    check_probs(&result.probs, 0)
}

/// One member of a global track: a local track of one camera.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::LocalRef")]
pub struct LocalRef {
    /// The camera.
    pub camera: u32,
    /// Padding; zero.
    pub _reserved: u32,
    /// The track's id in that camera.
    pub local_id: u64,
}

/// One object with one identity across cameras.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::GlobalTrack")]
pub struct GlobalTrack {
    /// The object's id across cameras (unique within a run).
    pub global_id: u64,
    /// Number of valid entries in `members`.
    pub member_count: u32,
    /// Number of snapshots fused into `class_probs` over all cameras.
    pub class_votes: u32,
    /// Fused class probabilities in [`ObjectClass`] order.
    pub class_probs: [f32; NUM_CLASSES],
    /// Its local tracks, at most one per camera; `member_count` are valid.
    pub members: [LocalRef; MAX_CAMERAS],
}

/// The global tracks after the newest frame set the matcher used.
#[repr(C)]
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("skywatch::GlobalTrackBatch")]
pub struct GlobalTrackBatch {
    /// Number of valid entries in `tracks`.
    pub count: u32,
    /// Padding; zero.
    pub _reserved: u32,
    /// Capture time (CLOCK_MONOTONIC ns) of the newest frame used.
    pub capture_mono_ns: u64,
    /// The global tracks; `count` are valid.
    pub tracks: [GlobalTrack; MAX_GLOBAL_TRACKS],
}

impl Default for GlobalTrackBatch {
    fn default() -> Self {
        Self {
            count: 0,
            _reserved: 0,
            capture_mono_ns: 0,
            tracks: [GlobalTrack::default(); MAX_GLOBAL_TRACKS],
        }
    }
}

/// Checks a global track batch.
pub fn validate_global(batch: &GlobalTrackBatch) -> Result<&[GlobalTrack], ContractError> {
    if batch.count as usize > MAX_GLOBAL_TRACKS {
        return Err(ContractError::CountAboveCapacity {
            count: batch.count,
            capacity: MAX_GLOBAL_TRACKS,
        });
    }
    let tracks = &batch.tracks[..batch.count as usize];
    for (i, g) in tracks.iter().enumerate() {
        if g.member_count as usize > MAX_CAMERAS {
            return Err(ContractError::CountAboveCapacity {
                count: g.member_count,
                capacity: MAX_CAMERAS,
            });
        }
        check_probs(&g.class_probs, i)?;
    }
    Ok(tracks)
}

/// An alert: an object became a confident member of the alerting class
/// (`[alerts]` of the pipeline). Raised once per object by the monitor: per
/// global track in a multi-camera pipeline, per local track with one camera.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("skywatch::Alert")]
pub struct Alert {
    /// Global id of the object; 0 in a one-camera pipeline (then `camera` and
    /// `local_id` name it).
    pub global_id: u64,
    /// Camera of the local track that raised it (one-camera pipelines).
    pub camera: u32,
    /// [`ObjectClass`] as `u32`.
    pub class: u32,
    /// Local id of that track (one-camera pipelines).
    pub local_id: u64,
    /// Wall-clock (UNIX) time the alert was raised, ns.
    pub wall_ns: u64,
    /// Capture time (CLOCK_MONOTONIC ns) of the newest frame behind it.
    pub capture_mono_ns: u64,
    /// Fused probability of the class and the snapshots it rests on.
    pub prob: f32,
    /// Snapshots the probability rests on.
    pub votes: u32,
    /// Number of valid entries in `members` (0 in a one-camera pipeline).
    pub member_count: u32,
    /// Padding; zero.
    pub _reserved: u32,
    /// The object's local tracks; `member_count` are valid.
    pub members: [LocalRef; MAX_CAMERAS],
}

/// Checks an alert.
pub fn validate_alert(a: &Alert) -> Result<&[LocalRef], ContractError> {
    if a.member_count as usize > MAX_CAMERAS {
        return Err(ContractError::CountAboveCapacity {
            count: a.member_count,
            capacity: MAX_CAMERAS,
        });
    }
    if a.camera as usize >= MAX_CAMERAS {
        return Err(ContractError::BadCamera(a.camera));
    }
    if ObjectClass::from_index(a.class as usize).is_none() || !(0.0..=1.0).contains(&a.prob) {
        return Err(ContractError::BadProbabilities { index: 0 });
    }
    Ok(&a.members[..a.member_count as usize])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_with_payload_shorter_than_header_is_rejected() {
        let h = FrameHeader::gray8(1, 640, 480, 0, 0, 0);
        let buf = vec![0u8; 640 * 480 - 1];
        assert_eq!(
            validate_frame(&h, &buf).unwrap_err(),
            ContractError::PayloadTooSmall {
                need: 640 * 480,
                got: 640 * 480 - 1
            }
        );
    }

    #[test]
    fn frame_with_stride_below_width_or_zero_size_is_rejected() {
        let mut h = FrameHeader::gray8(0, 64, 8, 0, 0, 0);
        h.stride = 63;
        assert!(matches!(
            validate_frame(&h, &[0; 4096]),
            Err(ContractError::BadStride { .. })
        ));
        let h = FrameHeader::gray8(0, 0, 8, 0, 0, 0);
        assert!(matches!(
            validate_frame(&h, &[0; 4096]),
            Err(ContractError::BadFrameSize { .. })
        ));
        let mut h = FrameHeader::gray8(0, 8, 8, 0, 0, 0);
        h.pixel_format = 77;
        assert_eq!(
            validate_frame(&h, &[0; 64]).unwrap_err(),
            ContractError::UnknownPixelFormat(77)
        );
    }

    #[test]
    fn padded_stride_frame_exposes_rows_without_padding() {
        let mut h = FrameHeader::gray8(0, 3, 2, 0, 0, 0);
        h.stride = 4;
        let buf = [1, 2, 3, 99, 4, 5, 6];
        let f = validate_frame(&h, &buf).unwrap();
        assert_eq!(f.row(0), &[1, 2, 3]);
        assert_eq!(f.row(1), &[4, 5, 6]);
    }

    #[test]
    fn track_batch_with_count_above_capacity_or_nan_box_is_rejected() {
        let mut b = TrackBatch {
            count: MAX_TRACKS as u32 + 1,
            ..Default::default()
        };
        assert!(matches!(
            validate_tracks(&b),
            Err(ContractError::CountAboveCapacity { .. })
        ));
        b.count = 2;
        b.tracks[1].w = f32::NAN;
        assert_eq!(
            validate_tracks(&b).unwrap_err(),
            ContractError::BadBox { index: 1 }
        );
        b.tracks[1].w = 3.0;
        b.tracks[0].class_probs = [0.9, 0.9, 0.0, 0.0];
        assert_eq!(
            validate_tracks(&b).unwrap_err(),
            ContractError::BadProbabilities { index: 0 }
        );
    }

    #[test]
    fn alert_with_unknown_class_or_too_many_members_is_rejected() {
        let mut a = Alert {
            class: 1,
            prob: 0.9,
            member_count: 2,
            ..Default::default()
        };
        assert_eq!(validate_alert(&a).unwrap().len(), 2);
        a.class = 9;
        assert!(validate_alert(&a).is_err());
        a.class = 1;
        a.member_count = MAX_CAMERAS as u32 + 1;
        assert!(matches!(
            validate_alert(&a),
            Err(ContractError::CountAboveCapacity { .. })
        ));
    }

    #[test]
    fn snapshot_larger_than_payload_is_rejected() {
        let h = SnapshotHeader {
            width: 10,
            height: 10,
            ..Default::default()
        };
        assert!(validate_snapshot(&h, &[0; 99]).is_err());
        assert_eq!(validate_snapshot(&h, &[0; 128]).unwrap().len(), 100);
    }
}
