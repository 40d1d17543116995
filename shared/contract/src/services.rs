//! Service names and quality of service, defined once.
//!
//! Every stream is a publish-subscribe service paired with an event service of the
//! same name: the publisher notifies after each send, consumers block in a WaitSet
//! on the event service and then drain the subscriber with
//! `while let Some(s) = sub.receive()?`.
//!
//! The creator of a service fixes its QoS; openers state minimums. All stages call
//! the `open_*` functions below, so the settings cannot disagree.

use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::{Alert, ClassResult, FrameHeader, GlobalTrackBatch, SnapshotHeader, TrackBatch};

/// The iceoryx2 service flavour every stage uses (inter-process).
pub type Ipc = ipc::Service;
/// Port factory of the frame service of one camera.
pub type FrameService = publish_subscribe::PortFactory<Ipc, [u8], FrameHeader>;
/// Port factory of the track service of one camera.
pub type TrackService = publish_subscribe::PortFactory<Ipc, TrackBatch, ()>;
/// Port factory of the snapshot service.
pub type SnapshotService = publish_subscribe::PortFactory<Ipc, [u8], SnapshotHeader>;
/// Port factory of the class-result service.
pub type ClassService = publish_subscribe::PortFactory<Ipc, ClassResult, ()>;
/// Port factory of the global-track service.
pub type GlobalService = publish_subscribe::PortFactory<Ipc, GlobalTrackBatch, ()>;
/// Port factory of the alert service.
pub type AlertService = publish_subscribe::PortFactory<Ipc, Alert, ()>;
/// Port factory of the event service paired with a stream.
pub type EventService = event::PortFactory<Ipc>;

/// How a stream treats a consumer that is too slow.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Live pipelines: the newest sample wins, the producer never blocks.
    Live,
    /// Evaluation runs: the producer waits until the consumer has room; nothing
    /// is dropped.
    Lossless,
}

/// Quality of service of one publish-subscribe service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Overwrite the oldest sample in a full subscriber buffer instead of waiting.
    pub safe_overflow: bool,
    /// Samples a subscriber buffers.
    pub subscriber_buffer: usize,
    /// Samples a subscriber may hold at once.
    pub subscriber_borrowed: usize,
    /// Samples a late subscriber receives on connect.
    pub history: usize,
    /// Subscribers the service admits.
    pub max_subscribers: usize,
    /// Publishers the service admits.
    pub max_publishers: usize,
    /// Processes that may open the service.
    pub max_nodes: usize,
}

/// Frames: small buffer, no history; the tracker holds the previous frame as a
/// borrowed sample, so two may be borrowed. Subscribers: tracker, live view, one
/// spare for tools.
pub fn frames_qos(delivery: Delivery) -> Qos {
    Qos {
        safe_overflow: delivery == Delivery::Live,
        subscriber_buffer: 2,
        subscriber_borrowed: 2,
        history: 0,
        max_subscribers: 3,
        max_publishers: 2,
        max_nodes: 8,
    }
}

/// Track batches: larger buffer (they are small); consumers: matcher, monitor,
/// classifier side paths, live view.
pub fn tracks_qos(delivery: Delivery) -> Qos {
    Qos {
        safe_overflow: delivery == Delivery::Live,
        subscriber_buffer: 64,
        subscriber_borrowed: 2,
        history: 0,
        max_subscribers: 6,
        max_publishers: 2,
        max_nodes: 12,
    }
}

/// Snapshots: a few in flight; the classifier drops the oldest when it falls behind.
pub fn snapshots_qos() -> Qos {
    Qos {
        safe_overflow: true,
        subscriber_buffer: 16,
        subscriber_borrowed: 4,
        history: 0,
        max_subscribers: 3,
        max_publishers: crate::MAX_CAMERAS * 2,
        max_nodes: crate::MAX_CAMERAS * 2 + 8,
    }
}

/// Class results and global tracks: small fixed-size messages.
pub fn results_qos() -> Qos {
    Qos {
        safe_overflow: true,
        subscriber_buffer: 64,
        subscriber_borrowed: 2,
        history: 0,
        max_subscribers: crate::MAX_CAMERAS + 6,
        max_publishers: 4,
        max_nodes: crate::MAX_CAMERAS + 12,
    }
}

/// Alerts: like results, plus a short history for consumers that start late.
pub fn alerts_qos() -> Qos {
    Qos {
        history: 8,
        subscriber_buffer: 64,
        ..results_qos()
    }
}

/// Error opening or creating a service, naming it.
#[derive(Debug, thiserror::Error)]
#[error("service {service}: {reason}")]
pub struct ServiceError {
    /// The service (or namespace) concerned.
    pub service: String,
    /// What went wrong.
    pub reason: String,
}

fn err(service: &str, e: impl core::fmt::Debug) -> ServiceError {
    ServiceError {
        service: service.to_string(),
        reason: format!("{e:?}"),
    }
}

/// Names of the services of one pipeline. `namespace` separates pipelines that run
/// side by side on one machine (tests, two deployments).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Names {
    namespace: String,
}

impl Names {
    /// `namespace`: 1–32 characters of `[A-Za-z0-9_-]`.
    pub fn new(namespace: &str) -> Result<Self, ServiceError> {
        let ok = !namespace.is_empty()
            && namespace.len() <= 32
            && namespace
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !ok {
            return Err(ServiceError {
                service: namespace.to_string(),
                reason: "namespace must be 1-32 characters of [A-Za-z0-9_-]".into(),
            });
        }
        Ok(Self {
            namespace: namespace.to_string(),
        })
    }
    /// The pipeline's namespace.
    pub fn namespace(&self) -> &str {
        &self.namespace
    }
    /// Service name: frames of camera `camera`.
    pub fn frames(&self, camera: u32) -> String {
        format!("skywatch/{}/cam/{camera}/frames", self.namespace)
    }
    /// Service name: track batches of camera `camera`.
    pub fn tracks(&self, camera: u32) -> String {
        format!("skywatch/{}/cam/{camera}/tracks", self.namespace)
    }
    /// Service name: snapshots for the classifier.
    pub fn snapshots(&self) -> String {
        format!("skywatch/{}/snapshots", self.namespace)
    }
    /// Service name: the classifier's results.
    pub fn classes(&self) -> String {
        format!("skywatch/{}/classes", self.namespace)
    }
    /// Service name: the matcher's global tracks.
    pub fn global(&self) -> String {
        format!("skywatch/{}/global", self.namespace)
    }
    /// Service name: the monitor's alerts.
    pub fn alerts(&self) -> String {
        format!("skywatch/{}/alerts", self.namespace)
    }
}

fn service_name(name: &str) -> Result<ServiceName, ServiceError> {
    ServiceName::new(name).map_err(|e| err(name, e))
}

macro_rules! apply_qos {
    ($builder:expr, $qos:expr) => {
        $builder
            .enable_safe_overflow($qos.safe_overflow)
            .subscriber_max_buffer_size($qos.subscriber_buffer)
            .subscriber_max_borrowed_samples($qos.subscriber_borrowed)
            .history_size($qos.history)
            .max_subscribers($qos.max_subscribers)
            .max_publishers($qos.max_publishers)
            .max_nodes($qos.max_nodes)
    };
}

/// Opens (or creates) the frame service of `camera`.
pub fn open_frames(
    node: &Node<Ipc>,
    names: &Names,
    camera: u32,
    delivery: Delivery,
) -> Result<FrameService, ServiceError> {
    let name = names.frames(camera);
    let qos = frames_qos(delivery);
    apply_qos!(
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<FrameHeader>(),
        qos
    )
    .open_or_create()
    .map_err(|e| err(&name, e))
}

/// Opens (or creates) the track service of `camera`.
pub fn open_tracks(
    node: &Node<Ipc>,
    names: &Names,
    camera: u32,
    delivery: Delivery,
) -> Result<TrackService, ServiceError> {
    let name = names.tracks(camera);
    let qos = tracks_qos(delivery);
    apply_qos!(
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<TrackBatch>(),
        qos
    )
    .open_or_create()
    .map_err(|e| err(&name, e))
}

/// Opens (or creates) the snapshot service.
pub fn open_snapshots(node: &Node<Ipc>, names: &Names) -> Result<SnapshotService, ServiceError> {
    let name = names.snapshots();
    let qos = snapshots_qos();
    apply_qos!(
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<[u8]>()
            .user_header::<SnapshotHeader>(),
        qos
    )
    .open_or_create()
    .map_err(|e| err(&name, e))
}

/// Opens (or creates) the class-result service.
pub fn open_classes(node: &Node<Ipc>, names: &Names) -> Result<ClassService, ServiceError> {
    let name = names.classes();
    let qos = results_qos();
    apply_qos!(
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<ClassResult>(),
        qos
    )
    .open_or_create()
    .map_err(|e| err(&name, e))
}

/// Opens (or creates) the global-track service.
pub fn open_global(node: &Node<Ipc>, names: &Names) -> Result<GlobalService, ServiceError> {
    let name = names.global();
    let qos = results_qos();
    apply_qos!(
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<GlobalTrackBatch>(),
        qos
    )
    .open_or_create()
    .map_err(|e| err(&name, e))
}

/// Opens (or creates) the alert service. Alerts are rare and each one matters
/// to its consumers (web view, MQTT, bridge): a late subscriber gets the last
/// few on connect.
pub fn open_alerts(node: &Node<Ipc>, names: &Names) -> Result<AlertService, ServiceError> {
    let name = names.alerts();
    let qos = alerts_qos();
    apply_qos!(
        node.service_builder(&service_name(&name)?)
            .publish_subscribe::<Alert>(),
        qos
    )
    .open_or_create()
    .map_err(|e| err(&name, e))
}

/// Opens (or creates) the event service paired with the stream named `stream`.
pub fn open_event(node: &Node<Ipc>, stream: &str) -> Result<EventService, ServiceError> {
    node.service_builder(&service_name(stream)?)
        .event()
        .max_notifiers(crate::MAX_CAMERAS * 2)
        .max_listeners(16)
        .max_nodes(crate::MAX_CAMERAS * 2 + 12)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .disable_notifier_dead_event()
        .open_or_create()
        .map_err(|e| err(stream, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn namespace_with_a_slash_or_empty_is_refused() {
        assert!(Names::new("a/b").is_err());
        assert!(Names::new("").is_err());
        let n = Names::new("run-1").unwrap();
        assert_eq!(n.frames(3), "skywatch/run-1/cam/3/frames");
        assert_eq!(n.tracks(0), "skywatch/run-1/cam/0/tracks");
    }

    #[test]
    fn live_frames_overwrite_and_lossless_frames_wait() {
        assert!(frames_qos(Delivery::Live).safe_overflow);
        assert!(!frames_qos(Delivery::Lossless).safe_overflow);
        assert!(frames_qos(Delivery::Live).subscriber_borrowed >= 2);
    }
}
