#![warn(missing_docs)]
//! What a skywatch pipeline tells other systems, as JSON: the lifecycle of every
//! object it follows (`new`, `update`, `end`) and its alerts. The MQTT stage and
//! the Zenoh bridge publish exactly these payloads, so a consumer reads the same
//! messages from either.
//!
//! An object is a global track in a multi-camera pipeline and a confirmed local
//! track with one camera. [`Objects`] turns the stream of track batches into
//! events; [`Feed`] subscribes to the right streams of a running pipeline.
//!
//! Payloads (one JSON object each):
//!
//! ```text
//! event: {"type":"new"|"update"|"end","site":"demo","id":"demo-g12","global_id":12,
//!         "camera":null,"local_id":null,"class":"drone"|null,"prob":0.93,"votes":5,
//!         "cameras":[0,1],"camera_names":["east fence","cam1"],"members":[[0,3],[1,5]],
//!         "label":"drone"|"unknown","score":0.93|null,"start_time":1766230000.125,
//!         "end_time":null|1766230012.5,"first_wall_ns":…,"wall_ns":…}
//! alert: {"type":"alert","site":"demo","id":"demo-g12","global_id":12,"camera":null,
//!         "local_id":null,"class":"drone","prob":0.91,"votes":4,"members":[[0,3]],
//!         "cameras":[0],"camera_names":["east fence"],"label":"drone","score":0.91,
//!         "wall_ns":…}
//! ```
//!
//! `label`, `score`, `start_time` and `end_time` (Unix seconds; `end_time` set
//! on `end` only) carry what Frigate's events call so; `camera_names` are the
//! configured camera names in the order of `cameras`.

use std::collections::HashMap;

use serde_json::{json, Value};
use skywatch_config::PipelineConfig;
use skywatch_contract::{
    best_class, validate_alert, validate_global, validate_tracks, Alert, GlobalTrack, Names,
    ObjectClass, TrackLifecycle, TrackState, NUM_CLASSES,
};
use skywatch_runtime::{
    subscribe_alerts, subscribe_all_tracks, subscribe_global, AlertSubscriber, EventListener,
    GlobalSubscriber, TrackSubscriber,
};
use tracing::warn;

/// An object not in the batches for this long has ended.
pub const GONE_NS: u64 = 1_000_000_000;

/// Which object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ObjectKey {
    /// A global track of a multi-camera pipeline, by its global id.
    Global(u64),
    /// A local track of a one-camera pipeline.
    Local {
        /// The camera.
        camera: u32,
        /// The track's id in that camera.
        local_id: u64,
    },
}

/// Lifecycle step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// The object was first seen.
    New,
    /// The object is still seen; its figures changed.
    Update,
    /// The object is gone.
    End,
}

impl Step {
    /// `new`, `update` or `end`, as the events name it.
    pub fn name(self) -> &'static str {
        match self {
            Step::New => "new",
            Step::Update => "update",
            Step::End => "end",
        }
    }
}

/// One lifecycle event with its payload.
#[derive(Debug, Clone, PartialEq)]
pub struct Event {
    /// Which step of the object's life.
    pub step: Step,
    /// Which object.
    pub key: ObjectKey,
    /// The event's JSON fields.
    pub payload: Value,
}

#[derive(Debug, Clone)]
struct Object {
    class: Option<(usize, f32)>,
    votes: u32,
    members: Vec<(u32, u64)>,
    first_wall_ns: u64,
    last_seen_ns: u64,
    last_sent_ns: u64,
    sent_class: Option<usize>,
    sent_members: Vec<(u32, u64)>,
}

/// A probability rounded to 3 decimals, as payloads carry it.
pub fn round3(v: f32) -> f64 {
    (v as f64 * 1000.0).round() / 1000.0
}

/// The id of an object in payloads and topics: `<site>-g<global>` or
/// `<site>-c<camera>-l<local>`.
pub fn object_id(site: &str, key: ObjectKey) -> String {
    match key {
        ObjectKey::Global(g) => format!("{site}-g{g}"),
        ObjectKey::Local { camera, local_id } => format!("{site}-c{camera}-l{local_id}"),
    }
}

fn key_fields(key: ObjectKey) -> (Value, Value, Value) {
    match key {
        ObjectKey::Global(g) => (json!(g), Value::Null, Value::Null),
        ObjectKey::Local { camera, local_id } => (Value::Null, json!(camera), json!(local_id)),
    }
}

/// Unix seconds of a wall-clock time in ns, to the millisecond.
fn unix_s(wall_ns: u64) -> f64 {
    (wall_ns / 1_000_000) as f64 / 1000.0
}

/// The names of a pipeline's cameras ([`skywatch_config::CameraConfig::display_name`]).
#[derive(Debug, Clone, Default)]
pub struct CameraNames(std::collections::BTreeMap<u32, String>);

impl CameraNames {
    /// The name of every camera of `cfg`.
    pub fn of(cfg: &PipelineConfig) -> Self {
        Self(
            cfg.cameras()
                .iter()
                .map(|c| (c.id, c.display_name()))
                .collect(),
        )
    }

    /// The name of camera `id` (`cam<id>` for one not configured).
    pub fn name(&self, id: u32) -> String {
        self.0
            .get(&id)
            .cloned()
            .unwrap_or_else(|| format!("cam{id}"))
    }

    /// (id, name) of every camera, by id.
    pub fn iter(&self) -> impl Iterator<Item = (u32, &str)> {
        self.0.iter().map(|(k, v)| (*k, v.as_str()))
    }

    fn names(&self, ids: &[u32]) -> Vec<String> {
        ids.iter().map(|&c| self.name(c)).collect()
    }
}

/// The objects of a pipeline and the events they give.
#[derive(Debug)]
pub struct Objects {
    site: String,
    update_every_ns: u64,
    /// A best class below this probability is reported as no class (`unknown`).
    unknown_below: f32,
    live: HashMap<ObjectKey, Object>,
    cameras: CameraNames,
}

impl Objects {
    /// `update_every_s`: least seconds between two `update` events of an object
    /// whose class and members did not change (0: only on change).
    pub fn new(site: &str, update_every_s: f64) -> Self {
        Self {
            site: site.to_string(),
            update_every_ns: (update_every_s.max(0.0) * 1e9) as u64,
            unknown_below: 0.0,
            live: HashMap::new(),
            cameras: CameraNames::default(),
        }
    }

    /// The camera names the payloads carry.
    pub fn with_camera_names(mut self, cameras: CameraNames) -> Self {
        self.cameras = cameras;
        self
    }

    /// Objects whose best class has a (fused, calibrated) probability below
    /// `p` are reported without a class: `label` `unknown`, `class` null
    /// (`classifier.unknown_below`).
    pub fn with_unknown_below(mut self, p: f32) -> Self {
        self.unknown_below = if p.is_finite() { p } else { 0.0 };
        self
    }

    /// The class reported for these fused probabilities: none before any
    /// snapshot or below [`Objects::with_unknown_below`].
    fn reported(&self, probs: &[f32; NUM_CLASSES], votes: u32) -> Option<(usize, f32)> {
        best_class(probs, votes).filter(|(_, p)| *p >= self.unknown_below)
    }

    /// The cameras' names.
    pub fn camera_names(&self) -> &CameraNames {
        &self.cameras
    }

    /// The site name the events carry.
    pub fn site(&self) -> &str {
        &self.site
    }

    /// Objects alive now.
    pub fn len(&self) -> usize {
        self.live.len()
    }

    /// No object alive now?
    pub fn is_empty(&self) -> bool {
        self.live.is_empty()
    }

    /// Live objects per class (in [`ObjectClass`] order) and without a class.
    pub fn counts(&self) -> ([u32; NUM_CLASSES], u32) {
        let mut c = [0u32; NUM_CLASSES];
        let mut unknown = 0;
        for o in self.live.values() {
            match o.class {
                Some((k, _)) if k < NUM_CLASSES => c[k] += 1,
                _ => unknown += 1,
            }
        }
        (c, unknown)
    }

    /// Like [`Objects::counts`], of the objects camera `camera` sees now.
    pub fn camera_counts(&self, camera: u32) -> ([u32; NUM_CLASSES], u32) {
        let mut c = [0u32; NUM_CLASSES];
        let mut unknown = 0;
        for o in self
            .live
            .values()
            .filter(|o| o.members.iter().any(|m| m.0 == camera))
        {
            match o.class {
                Some((k, _)) if k < NUM_CLASSES => c[k] += 1,
                _ => unknown += 1,
            }
        }
        (c, unknown)
    }

    fn payload(&self, step: Step, key: ObjectKey, o: &Object, wall_ns: u64) -> Value {
        let (global_id, camera, local_id) = key_fields(key);
        let mut cameras: Vec<u32> = o.members.iter().map(|m| m.0).collect();
        cameras.sort_unstable();
        cameras.dedup();
        json!({
            "type": step.name(),
            "site": self.site,
            "id": object_id(&self.site, key),
            "global_id": global_id,
            "camera": camera,
            "local_id": local_id,
            "class": o.class.map(|(k, _)| ObjectClass::name_of(k)),
            "prob": o.class.map(|(_, p)| round3(p)),
            "votes": o.votes,
            "camera_names": self.cameras.names(&cameras),
            "cameras": cameras,
            "members": o.members.iter().map(|m| [m.0 as u64, m.1]).collect::<Vec<_>>(),
            "label": o.class.map_or("unknown", |(k, _)| ObjectClass::name_of(k)),
            "score": o.class.map(|(_, p)| round3(p)),
            "start_time": unix_s(o.first_wall_ns),
            "end_time": (step == Step::End).then(|| unix_s(wall_ns)),
            "first_wall_ns": o.first_wall_ns,
            "wall_ns": wall_ns,
        })
    }

    /// Takes in one sighting of an object (`class` and `votes`, its members)
    /// at `(monotonic, wall)` time; pushes its `new` or `update` event.
    fn see(
        &mut self,
        key: ObjectKey,
        (class, votes): (Option<(usize, f32)>, u32),
        members: &[(u32, u64)],
        (now_ns, wall_ns): (u64, u64),
        out: &mut Vec<Event>,
    ) {
        let every = self.update_every_ns;
        let step = match self.live.get_mut(&key) {
            None => {
                self.live.insert(
                    key,
                    Object {
                        class,
                        votes,
                        members: members.to_vec(),
                        first_wall_ns: wall_ns,
                        last_seen_ns: now_ns,
                        last_sent_ns: now_ns,
                        sent_class: class.map(|c| c.0),
                        sent_members: members.to_vec(),
                    },
                );
                Step::New
            }
            Some(o) => {
                o.class = class;
                o.votes = votes;
                o.members.clear();
                o.members.extend_from_slice(members);
                o.last_seen_ns = now_ns;
                let changed = o.sent_class != class.map(|c| c.0) || o.sent_members != o.members;
                let due = every > 0 && now_ns.saturating_sub(o.last_sent_ns) >= every;
                if !(changed || due) {
                    return;
                }
                o.last_sent_ns = now_ns;
                o.sent_class = class.map(|c| c.0);
                o.sent_members.clone_from(&o.members);
                Step::Update
            }
        };
        let o = &self.live[&key];
        let payload = self.payload(step, key, o, wall_ns);
        out.push(Event { step, key, payload });
    }

    /// Takes in one batch of global tracks.
    pub fn on_global(
        &mut self,
        tracks: &[GlobalTrack],
        now_ns: u64,
        wall_ns: u64,
        out: &mut Vec<Event>,
    ) {
        let mut members = Vec::with_capacity(skywatch_contract::MAX_CAMERAS);
        for g in tracks {
            members.clear();
            members.extend(
                g.members[..(g.member_count as usize).min(skywatch_contract::MAX_CAMERAS)]
                    .iter()
                    .map(|m| (m.camera, m.local_id)),
            );
            self.see(
                ObjectKey::Global(g.global_id),
                (self.reported(&g.class_probs, g.class_votes), g.class_votes),
                &members,
                (now_ns, wall_ns),
                out,
            );
        }
    }

    /// Takes in one camera's track batch (one-camera pipelines): confirmed
    /// tracks are the objects.
    pub fn on_local(
        &mut self,
        camera: u32,
        tracks: &[TrackState],
        now_ns: u64,
        wall_ns: u64,
        out: &mut Vec<Event>,
    ) {
        for t in tracks {
            if t.state == TrackLifecycle::Tentative as u32 {
                continue;
            }
            let key = ObjectKey::Local {
                camera,
                local_id: t.local_id,
            };
            self.see(
                key,
                (self.reported(&t.class_probs, t.class_votes), t.class_votes),
                &[(camera, t.local_id)],
                (now_ns, wall_ns),
                out,
            );
        }
    }

    /// The current state of every live object (payloads of type `state`), for a
    /// consumer that joins late.
    pub fn snapshot(&self, wall_ns: u64) -> Vec<Value> {
        let mut v: Vec<(ObjectKey, Value)> = self
            .live
            .iter()
            .map(|(k, o)| {
                let mut p = self.payload(Step::Update, *k, o, wall_ns);
                p["type"] = "state".into();
                (*k, p)
            })
            .collect();
        v.sort_by_key(|(k, _)| match k {
            ObjectKey::Global(g) => (0, *g, 0),
            ObjectKey::Local { camera, local_id } => (1, *local_id, *camera),
        });
        v.into_iter().map(|(_, p)| p).collect()
    }

    /// Ends the objects not seen for [`GONE_NS`].
    pub fn expire(&mut self, now_ns: u64, wall_ns: u64, out: &mut Vec<Event>) {
        let gone: Vec<ObjectKey> = self
            .live
            .iter()
            .filter(|(_, o)| now_ns.saturating_sub(o.last_seen_ns) >= GONE_NS)
            .map(|(k, _)| *k)
            .collect();
        for key in gone {
            if let Some(o) = self.live.remove(&key) {
                let payload = self.payload(Step::End, key, &o, wall_ns);
                out.push(Event {
                    step: Step::End,
                    key,
                    payload,
                });
            }
        }
    }

    /// Ends every live object (the stage stops).
    pub fn end_all(&mut self, wall_ns: u64, out: &mut Vec<Event>) {
        self.expire(u64::MAX, wall_ns, out);
    }
}

/// The payload of an alert.
pub fn alert_payload(site: &str, a: &Alert, names: &CameraNames) -> Value {
    let key = if a.global_id != 0 {
        ObjectKey::Global(a.global_id)
    } else {
        ObjectKey::Local {
            camera: a.camera,
            local_id: a.local_id,
        }
    };
    let (global_id, camera, local_id) = key_fields(key);
    let members: Vec<[u64; 2]> = a.members[..(a.member_count as usize).min(a.members.len())]
        .iter()
        .map(|m| [m.camera as u64, m.local_id])
        .collect();
    let mut cameras: Vec<u32> = members.iter().map(|m| m[0] as u32).collect();
    cameras.sort_unstable();
    cameras.dedup();
    let class = ObjectClass::name_of(a.class as usize);
    json!({
        "type": "alert",
        "site": site,
        "id": object_id(site, key),
        "global_id": global_id,
        "camera": camera,
        "local_id": local_id,
        "class": class,
        "prob": round3(a.prob),
        "votes": a.votes,
        "members": members,
        "camera_names": names.names(&cameras),
        "cameras": cameras,
        "label": class,
        "score": round3(a.prob),
        "wall_ns": a.wall_ns,
    })
}

/// The streams of a running pipeline that events come from: the global tracks
/// (several cameras) or every camera's tracks (one camera), and the alerts.
pub struct Feed {
    global: Option<(GlobalSubscriber, EventListener)>,
    local: Vec<(u32, TrackSubscriber, EventListener)>,
    alerts: (AlertSubscriber, EventListener),
    rejected: std::cell::Cell<u64>,
}

impl Feed {
    /// Subscribes on `node` for the stage named `stage`.
    pub fn open(
        node: &iceoryx2::node::Node<skywatch_contract::Ipc>,
        names: &Names,
        cfg: &PipelineConfig,
        stage: &str,
    ) -> anyhow::Result<Self> {
        let cameras: Vec<u32> = cfg.cameras().iter().map(|c| c.id).collect();
        let (global, local) = if cameras.len() >= 2 {
            (Some(subscribe_global(node, names, stage)?), Vec::new())
        } else {
            let (subs, listeners) =
                subscribe_all_tracks(node, names, &cameras, cfg.delivery(), stage)?;
            let local = cameras
                .iter()
                .zip(subs)
                .zip(listeners)
                .map(|((c, s), l)| (*c, s, l))
                .collect();
            (None, local)
        };
        Ok(Self {
            global,
            local,
            alerts: subscribe_alerts(node, names, stage)?,
            rejected: std::cell::Cell::new(0),
        })
    }

    /// Messages that failed validation so far.
    pub fn rejected(&self) -> u64 {
        self.rejected.get()
    }

    fn reject(&self) {
        self.rejected.set(self.rejected.get() + 1);
    }

    /// Waits on the feed's streams and on a `tick` interval until `stop` is
    /// set (or a termination signal): `on(from_tick)` runs when a stream has
    /// news (`false`) or the interval elapsed (`true`); it drains with
    /// [`Feed::take`].
    pub fn wait_loop(
        &self,
        tick: std::time::Duration,
        stop: &std::sync::atomic::AtomicBool,
        on: impl FnMut(bool),
    ) -> anyhow::Result<()> {
        /// Calls `on` until `stop` is set.
        struct Until<'a, F> {
            stop: &'a std::sync::atomic::AtomicBool,
            on: F,
        }
        impl<F: FnMut(bool)> Until<'_, F> {
            fn call(&mut self, from_tick: bool) -> skywatch_runtime::Flow {
                if self.stop.load(std::sync::atomic::Ordering::SeqCst) {
                    return skywatch_runtime::Flow::Stop;
                }
                (self.on)(from_tick);
                skywatch_runtime::Flow::Continue
            }
        }
        impl<F: FnMut(bool)> skywatch_runtime::Handlers for Until<'_, F> {
            fn on_event(&mut self, _: usize) -> anyhow::Result<skywatch_runtime::Flow> {
                Ok(self.call(false))
            }
            fn on_tick(&mut self, _: usize) -> anyhow::Result<skywatch_runtime::Flow> {
                Ok(self.call(true))
            }
        }
        skywatch_runtime::run_waitset("feed", &self.listeners(), &[tick], &mut Until { stop, on })
    }

    /// The listeners to wait on.
    pub fn listeners(&self) -> Vec<&EventListener> {
        let mut v: Vec<&EventListener> = Vec::new();
        if let Some((_, l)) = &self.global {
            v.push(l);
        }
        v.extend(self.local.iter().map(|(_, _, l)| l));
        v.push(&self.alerts.1);
        v
    }

    /// Takes in everything pending now (and, when `expire`, ends the objects
    /// gone): lifecycle events into `events`, alert payloads into `alerts`.
    pub fn take(
        &self,
        objects: &mut Objects,
        expire: bool,
        events: &mut Vec<Event>,
        alerts: &mut Vec<Value>,
    ) {
        let (now, wall) = (skywatch_runtime::mono_ns(), skywatch_runtime::wall_ns());
        self.drain(objects, now, wall, events, alerts);
        if expire {
            objects.expire(now, wall, events);
        }
    }

    /// Takes in everything pending at `(now_ns, wall_ns)`.
    fn drain(
        &self,
        objects: &mut Objects,
        now_ns: u64,
        wall_ns: u64,
        events: &mut Vec<Event>,
        alerts: &mut Vec<Value>,
    ) {
        if let Some((sub, l)) = &self.global {
            let _ = l.try_wait(|_| {});
            loop {
                match sub.receive() {
                    Ok(Some(s)) => match validate_global(s.payload()) {
                        Ok(g) => objects.on_global(g, now_ns, wall_ns, events),
                        Err(e) => {
                            self.reject();
                            warn!("global batch rejected: {e}");
                        }
                    },
                    Ok(None) => break,
                    Err(e) => {
                        warn!("receive global: {e:?}");
                        break;
                    }
                }
            }
        }
        for (camera, sub, l) in &self.local {
            let _ = l.try_wait(|_| {});
            loop {
                match sub.receive() {
                    Ok(Some(s)) => {
                        let b = s.payload();
                        match validate_tracks(b) {
                            Ok(t) if b.camera == *camera => {
                                objects.on_local(*camera, t, now_ns, wall_ns, events)
                            }
                            Ok(_) => self.reject(),
                            Err(e) => {
                                self.reject();
                                warn!("track batch of camera {camera} rejected: {e}");
                            }
                        }
                    }
                    Ok(None) => break,
                    Err(e) => {
                        warn!("receive tracks: {e:?}");
                        break;
                    }
                }
            }
        }
        let (sub, l) = &self.alerts;
        let _ = l.try_wait(|_| {});
        loop {
            match sub.receive() {
                Ok(Some(s)) => match validate_alert(s.payload()) {
                    Ok(_) => {
                        alerts.push(alert_payload(objects.site(), s.payload(), &objects.cameras))
                    }
                    Err(e) => {
                        self.reject();
                        warn!("alert rejected: {e}");
                    }
                },
                Ok(None) => break,
                Err(e) => {
                    warn!("receive alert: {e:?}");
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use skywatch_contract::LocalRef;

    fn global(id: u64, members: &[(u32, u64)], probs: [f32; 4], votes: u32) -> GlobalTrack {
        let mut g = GlobalTrack {
            global_id: id,
            member_count: members.len() as u32,
            class_votes: votes,
            class_probs: probs,
            ..GlobalTrack::default()
        };
        for (i, m) in members.iter().enumerate() {
            g.members[i] = LocalRef {
                camera: m.0,
                _reserved: 0,
                local_id: m.1,
            };
        }
        g
    }

    #[test]
    fn an_object_is_new_once_updated_on_change_and_ended_when_it_stops_appearing() {
        let mut o = Objects::new("site", 0.0);
        let mut ev = Vec::new();
        let g = global(7, &[(0, 3)], [0.0; 4], 0);
        o.on_global(&[g], 0, 10, &mut ev);
        o.on_global(&[g], 100, 11, &mut ev);
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].step, Step::New);
        assert_eq!(ev[0].payload["id"], "site-g7");
        assert_eq!(ev[0].payload["class"], Value::Null);
        // A second camera joins and the class becomes known: one update each.
        let g2 = global(7, &[(0, 3), (1, 5)], [0.0; 4], 0);
        o.on_global(&[g2], 200, 12, &mut ev);
        let g3 = global(7, &[(0, 3), (1, 5)], [0.1, 0.8, 0.1, 0.0], 3);
        o.on_global(&[g3], 300, 13, &mut ev);
        o.on_global(&[g3], 400, 14, &mut ev);
        assert_eq!(ev.len(), 3);
        assert_eq!(ev[1].payload["cameras"], json!([0, 1]));
        assert_eq!(ev[2].payload["class"], "drone");
        assert_eq!(ev[2].payload["prob"], 0.8);
        assert_eq!(o.counts(), ([0, 1, 0, 0], 0));
        let snap = o.snapshot(20);
        assert_eq!(snap.len(), 1);
        assert_eq!(snap[0]["type"], "state");
        assert_eq!(snap[0]["class"], "drone");
        o.expire(400 + GONE_NS - 1, 15, &mut ev);
        assert_eq!(ev.len(), 3, "not gone yet");
        o.expire(400 + GONE_NS, 16, &mut ev);
        assert_eq!(ev.len(), 4);
        assert_eq!(ev[3].step, Step::End);
        assert_eq!(ev[3].payload["type"], "end");
        assert_eq!(ev[3].payload["first_wall_ns"], 10);
        assert!(o.is_empty());
    }

    #[test]
    fn payloads_carry_camera_names_frigate_style_fields_and_per_camera_counts() {
        let names = CameraNames(
            [(0, "east fence".to_string()), (1, "gate".to_string())]
                .into_iter()
                .collect(),
        );
        let mut o = Objects::new("site", 0.0).with_camera_names(names);
        let mut ev = Vec::new();
        let t0 = 1_766_230_000_125_000_000u64;
        let g = global(4, &[(1, 2)], [0.05, 0.9, 0.05, 0.0], 3);
        let h = global(5, &[(0, 8), (1, 9)], [0.0; 4], 0);
        o.on_global(&[g, h], 0, t0, &mut ev);
        let p = &ev[0].payload;
        assert_eq!(p["camera_names"], json!(["gate"]));
        assert_eq!(
            (p["label"].clone(), p["score"].clone()),
            (json!("drone"), json!(0.9))
        );
        assert_eq!(p["start_time"], 1_766_230_000.125);
        assert_eq!(p["end_time"], Value::Null);
        assert_eq!(ev[1].payload["camera_names"], json!(["east fence", "gate"]));
        assert_eq!(ev[1].payload["label"], "unknown");
        assert_eq!(o.camera_counts(0), ([0, 0, 0, 0], 1));
        assert_eq!(o.camera_counts(1), ([0, 1, 0, 0], 1));
        assert_eq!(o.camera_counts(7), ([0; 4], 0));
        o.end_all(t0 + 12_500_000_000, &mut ev);
        let end = ev.iter().find(|e| e.step == Step::End).unwrap();
        assert_eq!(end.payload["end_time"], 1_766_230_012.625);
    }

    #[test]
    fn an_object_whose_best_class_is_not_confident_enough_is_reported_unknown() {
        let mut o = Objects::new("s", 0.0).with_unknown_below(0.5);
        let mut ev = Vec::new();
        let unsure = global(1, &[(0, 1)], [0.4, 0.35, 0.25, 0.0], 6);
        let sure = global(2, &[(0, 2)], [0.1, 0.6, 0.3, 0.0], 6);
        o.on_global(&[unsure, sure], 0, 0, &mut ev);
        assert_eq!(ev[0].payload["label"], "unknown");
        assert_eq!(ev[0].payload["class"], Value::Null);
        assert_eq!(ev[1].payload["label"], "drone");
        assert_eq!(o.counts(), ([0, 1, 0, 0], 1));
        // Without the rule the same fused class is reported as it is.
        let mut plain = Objects::new("s", 0.0);
        plain.on_global(&[unsure], 0, 0, &mut ev);
        assert_eq!(ev[2].payload["label"], "aircraft");
    }

    #[test]
    fn an_unchanged_object_is_updated_at_the_configured_rate() {
        let mut o = Objects::new("s", 1.0);
        let mut ev = Vec::new();
        let g = global(1, &[(0, 1)], [0.0; 4], 0);
        for k in 0..31u64 {
            o.on_global(&[g], k * 100_000_000, k, &mut ev);
        }
        // New at 0 s, updates at 1, 2 and 3 s.
        let steps: Vec<Step> = ev.iter().map(|e| e.step).collect();
        assert_eq!(steps, [Step::New, Step::Update, Step::Update, Step::Update]);
    }

    #[test]
    fn with_one_camera_confirmed_local_tracks_are_the_objects() {
        let mut o = Objects::new("s", 0.0);
        let mut ev = Vec::new();
        let tentative = TrackState {
            local_id: 1,
            state: TrackLifecycle::Tentative as u32,
            ..TrackState::default()
        };
        let confirmed = TrackState {
            local_id: 2,
            state: TrackLifecycle::Confirmed as u32,
            ..TrackState::default()
        };
        o.on_local(4, &[tentative, confirmed], 0, 0, &mut ev);
        assert_eq!(ev.len(), 1);
        assert_eq!(ev[0].payload["id"], "s-c4-l2");
        assert_eq!(ev[0].payload["camera"], 4);
        assert_eq!(ev[0].payload["global_id"], Value::Null);
    }

    #[test]
    fn an_alert_payload_names_the_object_and_its_class() {
        let mut a = Alert {
            global_id: 12,
            class: 1,
            prob: 0.91,
            votes: 4,
            member_count: 1,
            wall_ns: 5,
            ..Alert::default()
        };
        a.members[0].local_id = 3;
        let names = CameraNames(std::iter::once((0, "east fence".to_string())).collect());
        let p = alert_payload("demo", &a, &names);
        assert_eq!(p["camera_names"], json!(["east fence"]));
        assert_eq!(p["label"], "drone");
        assert_eq!(p["id"], "demo-g12");
        assert_eq!(p["class"], "drone");
        assert_eq!(p["members"], json!([[0, 3]]));
        a.global_id = 0;
        a.camera = 2;
        a.local_id = 9;
        assert_eq!(alert_payload("demo", &a, &names)["id"], "demo-c2-l9");
    }
}
