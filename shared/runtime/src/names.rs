//! The names of the counters and latency histograms the stages write into the
//! run folder (`stats/<stage>.<pid>.json`, `hist/<stage>.<pid>.<name>.hdr`): one
//! definition for the stage that writes a figure and for the summary, the
//! metrics stage and the tests that read it. A stage written in another
//! language writes the same names.

/// Counter names (`stats/<stage>.<pid>.json`, under `counters`).
#[allow(
    missing_docs,
    reason = "each constant is the name it holds; the stage that counts it documents it"
)]
pub mod counter {
    pub const ALERTS: &str = "alerts";
    pub const ALERTS_PUBLISHED: &str = "alerts_published";
    pub const BAD_BATCHES: &str = "bad_batches";
    pub const BAD_CLASS_RESULTS: &str = "bad_class_results";
    pub const BAD_FRAMES: &str = "bad_frames";
    pub const BAD_OUTPUTS: &str = "bad_outputs";
    pub const BAD_REQUESTS: &str = "bad_requests";
    pub const BAD_SNAPSHOTS: &str = "bad_snapshots";
    pub const BATCHES: &str = "batches";
    pub const CLASS_RESULTS: &str = "class_results";
    pub const CONFIRMED_TRACKS: &str = "confirmed_tracks";
    pub const CONNECTED: &str = "connected";
    pub const CONNECTS: &str = "connects";
    pub const DRIFTING_CLOCKS: &str = "drifting_clocks";
    pub const EVENTS_PUBLISHED: &str = "events_published";
    pub const FILE_LINES_LOST: &str = "file_lines_lost";
    pub const FILE_WRITES_FAILED: &str = "file_writes_failed";
    pub const FIRST_SEQUENCE: &str = "first_sequence";
    pub const FORMAT_CHANGES: &str = "format_changes";
    pub const FRAME_BYTES_COPIED: &str = "frame_bytes_copied";
    pub const FRAMES: &str = "frames";
    pub const FRAMES_DROPPED: &str = "frames_dropped";
    pub const FRAMES_MISSED: &str = "frames_missed";
    pub const FRAMES_PUBLISHED: &str = "frames_published";
    pub const FRAMES_SKIPPED: &str = "frames_skipped";
    pub const HAS_FRAMES: &str = "has_frames";
    pub const HTTP_EVICTED: &str = "http_evicted";
    pub const HTTP_OPEN: &str = "http_open";
    pub const HTTP_TIMED_OUT: &str = "http_timed_out";
    pub const HTTP_UNAUTHORIZED: &str = "http_unauthorized";
    pub const IDS_TAKEN_OVER: &str = "ids_taken_over";
    pub const LAST_SEQUENCE: &str = "last_sequence";
    pub const LOG_BYTES_LOST: &str = "log_bytes_lost";
    pub const LONGEST_MISS: &str = "longest_miss";
    pub const MESSAGES_QUEUED: &str = "messages_queued";
    pub const PREFAULTED_BYTES: &str = "prefaulted_bytes";
    pub const PUBLISH_DROPPED: &str = "publish_dropped";
    pub const PUBLISH_ERRORS: &str = "publish_errors";
    pub const PUBLISHED: &str = "published";
    pub const QUERIES_ANSWERED: &str = "queries_answered";
    pub const REJECTED_MESSAGES: &str = "rejected_messages";
    pub const RELABELS: &str = "relabels";
    pub const REOPENS: &str = "reopens";
    pub const REQUESTS: &str = "requests";
    pub const RESETS: &str = "resets";
    pub const RESULT_LINES: &str = "result_lines";
    pub const ROUNDS: &str = "rounds";
    pub const SNAPSHOTS_CLASSIFIED: &str = "snapshots_classified";
    pub const SNAPSHOTS_SENT: &str = "snapshots_sent";
    pub const SOURCE_OPEN_FAILURES: &str = "source_open_failures";
    pub const STATS_WRITES_SKIPPED: &str = "stats_writes_skipped";
}

/// Latency histogram names (`hist/<stage>.<pid>.<name>.hdr`).
#[allow(
    missing_docs,
    reason = "each constant is the name it holds; the stage that records it documents it"
)]
pub mod histogram {
    pub const ASSOCIATION: &str = "association";
    pub const CAPTURE_TO_GLOBAL: &str = "capture_to_global";
    pub const CAPTURE_TO_MONITOR: &str = "capture_to_monitor";
    pub const CAPTURE_TO_TRACKS: &str = "capture_to_tracks";
    pub const CAPTURE_WRITE: &str = "capture_write";
    pub const CLASSIFIER: &str = "classifier";
    pub const DETECT: &str = "detect";
    pub const MATCHER_PROCESSING: &str = "matcher_processing";
    pub const SNAPSHOT_TO_CLASS: &str = "snapshot_to_class";
    pub const TRACKER_PROCESSING: &str = "tracker_processing";
}
