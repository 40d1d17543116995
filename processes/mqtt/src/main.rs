//! `mqtt`: one, opt-in (`[mqtt] enabled`). Publishes what the pipeline sees to
//! an MQTT broker (3.1.1 over TCP, or TLS for `mqtts://` brokers), in the style
//! of Frigate and Home Assistant.
//! With `<base>` = `<mqtt.topic_prefix>/<site>`:
//!
//! | topic | payload | retained |
//! |---|---|---|
//! | `<base>/available` | `online` / `offline` (also the last will) | yes |
//! | `<base>/events` | object lifecycle JSON: `new`, `update`, `end` (`skywatch-events`) | no |
//! | `<base>/alerts` | alert JSON | no |
//! | `<base>/objects/<class>` | live objects of the class (`aircraft`, `drone`, `bird`, `cloud`, `unknown`, `all`) | yes |
//! | `<base>/drone_present` | `ON` while a drone is seen, else `OFF` | yes |
//! | `<base>/cameras/<camera>/objects/<class>`, `…/drone_present` | the same, of the objects one camera sees (`<camera>`: its name, lower case, `_` for other characters) | yes |
//! | `<discovery_prefix>/sensor/skywatch_<site>[_<camera>]_<class>/config` | Home Assistant discovery of those counts | yes |
//! | `<discovery_prefix>/binary_sensor/skywatch_<site>[_<camera>]_drone/config` | Home Assistant discovery of the drone occupancy sensors | yes |
//!
//! The broker may be down when the stage starts or go away later: the client
//! reconnects with back-off and announces itself again; messages published
//! while the broker is away wait in a bounded queue (`publish_dropped` counts
//! what did not fit). The stage never waits on the broker in its own loop.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Parser;
use rumqttc::{Client, Event, LastWill, MqttOptions, Packet, QoS, TlsConfiguration, Transport};
use serde_json::{json, Value};
use skywatch_contract::NUM_CLASSES;
use skywatch_events::{CameraNames, Feed, Objects};
use skywatch_runtime::names::counter;
use skywatch_runtime::{die_with_parent, init_logging, wall_ns, StageArgs, StatsFile};
use skywatch_stage::StageCtx;
use tracing::{error, info, warn};

#[derive(Debug, Parser)]
#[command(about = "skywatch MQTT stage: object events and alerts to an MQTT broker")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

/// Messages queued for the broker at most.
const QUEUE: usize = 256;

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    let stop = skywatch_runtime::stop_on_signals();
    if let Err(e) = run(&cli, stop) {
        error!("mqtt: {e:#}");
        std::process::exit(2);
    }
}

/// Topic names of one site.
struct Topics {
    base: String,
    site: String,
    discovery: Option<String>,
    /// (camera id, topic segment, name) of every camera.
    cameras: Vec<(u32, String, String)>,
}

/// Count topics: every class, objects without a class, all objects.
const COUNTS: [&str; 6] = ["aircraft", "drone", "bird", "cloud", "unknown", "all"];

/// (id, topic segment, name) of every camera; two names that give the same
/// segment are told apart by the camera id.
fn camera_segments(cfg: &skywatch_config::PipelineConfig) -> Vec<(u32, String, String)> {
    let mut used = std::collections::HashSet::new();
    cfg.cameras()
        .iter()
        .map(|c| {
            let name = c.display_name();
            let mut seg = skywatch_runtime::slug(&name);
            if !used.insert(seg.clone()) {
                seg = format!("{seg}_{}", c.id);
                used.insert(seg.clone());
            }
            (c.id, seg, name)
        })
        .collect()
}

/// The retained state topics of a site, in a fixed order, and their values.
fn states(topics: &Topics, objects: &Objects) -> Vec<(String, String)> {
    let mut out = Vec::with_capacity((1 + topics.cameras.len()) * (COUNTS.len() + 1));
    let mut push = |scope: Option<&str>, (per_class, unknown): ([u32; NUM_CLASSES], u32)| {
        let all = per_class.iter().sum::<u32>() + unknown;
        for (what, n) in COUNTS.iter().zip(per_class.iter().chain([&unknown, &all])) {
            out.push((topics.count(scope, what), n.to_string()));
        }
        let drone = per_class[skywatch_contract::ObjectClass::Drone as usize] > 0;
        out.push((
            topics.presence(scope),
            if drone { "ON" } else { "OFF" }.to_string(),
        ));
    };
    push(None, objects.counts());
    for (id, seg, _) in &topics.cameras {
        push(Some(seg), objects.camera_counts(*id));
    }
    out
}

impl Topics {
    fn available(&self) -> String {
        format!("{}/available", self.base)
    }
    fn events(&self) -> String {
        format!("{}/events", self.base)
    }
    fn alerts(&self) -> String {
        format!("{}/alerts", self.base)
    }
    /// `<base>[/cameras/<camera>]`.
    fn scope(&self, camera: Option<&str>) -> String {
        match camera {
            Some(c) => format!("{}/cameras/{c}", self.base),
            None => self.base.clone(),
        }
    }
    fn count(&self, camera: Option<&str>, what: &str) -> String {
        format!("{}/objects/{what}", self.scope(camera))
    }
    fn presence(&self, camera: Option<&str>) -> String {
        format!("{}/drone_present", self.scope(camera))
    }
    /// The Home Assistant device of the site.
    fn device(&self) -> Value {
        json!({
            "identifiers": [format!("skywatch_{}", self.site)],
            "name": format!("skywatch {}", self.site),
            "manufacturer": "skywatch",
            "model": "multi-camera sky tracker",
        })
    }
    /// Home Assistant discovery of every count and drone sensor: (topic, config).
    fn discovery(&self) -> Vec<(String, Value)> {
        let Some(prefix) = self.discovery.as_ref() else {
            return Vec::new();
        };
        let mut out = Vec::new();
        let scopes = std::iter::once((None, String::new())).chain(
            self.cameras
                .iter()
                .map(|(_, seg, name)| (Some(seg.as_str()), format!("{name} "))),
        );
        for (scope, shown) in scopes {
            let id_part = scope.map(|s| format!("_{s}")).unwrap_or_default();
            for what in COUNTS {
                let id = format!("skywatch_{}{id_part}_{what}", self.site);
                out.push((
                    format!("{prefix}/sensor/{id}/config"),
                    json!({
                        "name": format!("{shown}{what} objects"),
                        "unique_id": id,
                        "state_topic": self.count(scope, what),
                        "availability_topic": self.available(),
                        "unit_of_measurement": "objects",
                        "state_class": "measurement",
                        "icon": "mdi:radar",
                        "device": self.device(),
                    }),
                ));
            }
            let id = format!("skywatch_{}{id_part}_drone", self.site);
            out.push((
                format!("{prefix}/binary_sensor/{id}/config"),
                json!({
                    "name": format!("{shown}drone present"),
                    "unique_id": id,
                    "state_topic": self.presence(scope),
                    "availability_topic": self.available(),
                    "payload_on": "ON",
                    "payload_off": "OFF",
                    "device_class": "occupancy",
                    "icon": "mdi:quadcopter",
                    "device": self.device(),
                }),
            ));
        }
        out
    }
}

/// The publishing side: a client whose connection runs on its own thread.
struct Broker {
    client: Client,
    qos: QoS,
    sent: u64,
    dropped: u64,
}

impl Broker {
    fn publish(&mut self, topic: String, retain: bool, payload: Vec<u8>) {
        match self.client.try_publish(topic, self.qos, retain, payload) {
            Ok(()) => self.sent += 1,
            Err(_) => self.dropped += 1,
        }
    }
}

/// What the stage publishes, and how much.
struct Publisher {
    broker: Broker,
    topics: Topics,
    events_published: u64,
    alerts_published: u64,
    /// State values last published ([`states`] order).
    last_states: Option<Vec<(String, String)>>,
    events: Vec<skywatch_events::Event>,
    alerts: Vec<Value>,
}

impl Publisher {
    /// Takes in what is pending on the feed (and ends objects gone when
    /// `expire`), then publishes it.
    fn step(&mut self, feed: &Feed, objects: &mut Objects, announce: &AtomicBool, expire: bool) {
        feed.take(objects, expire, &mut self.events, &mut self.alerts);
        if announce.swap(false, Ordering::SeqCst) {
            // A (re)connected session: the retained state again.
            self.broker
                .publish(self.topics.available(), true, b"online".to_vec());
            for (t, c) in self.topics.discovery() {
                self.broker.publish(t, true, c.to_string().into_bytes());
            }
            self.last_states = None;
        }
        self.flush(objects);
    }

    /// Publishes the pending events and alerts and the counts that changed.
    fn flush(&mut self, objects: &Objects) {
        for e in self.events.drain(..) {
            self.broker.publish(
                self.topics.events(),
                false,
                e.payload.to_string().into_bytes(),
            );
            self.events_published += 1;
        }
        for a in self.alerts.drain(..) {
            self.broker
                .publish(self.topics.alerts(), false, a.to_string().into_bytes());
            self.alerts_published += 1;
        }
        let now = states(&self.topics, objects);
        if self.last_states.as_ref() != Some(&now) {
            for (i, (topic, value)) in now.iter().enumerate() {
                if self.last_states.as_ref().map(|l| &l[i].1) != Some(value) {
                    self.broker
                        .publish(topic.clone(), true, value.clone().into_bytes());
                }
            }
            self.last_states = Some(now);
        }
    }
}

/// The system's certificate authorities (Debian's `ca-certificates`).
const SYSTEM_CA_FILE: &str = "/etc/ssl/certs/ca-certificates.crt";

/// TLS with the certificate authorities of `mqtt.ca_file` (PEM), or the
/// system's, and the client certificate of `mqtt.client_cert` / `client_key`
/// when set. The broker's certificate must name the host of `mqtt.broker`.
fn tls_config(m: &skywatch_config::MqttSection) -> Result<TlsConfiguration> {
    let read_pem = |path: &str, key: &str, marker: &str| -> Result<Vec<u8>> {
        let pem = std::fs::read(path).with_context(|| {
            format!("{key} {path}: cannot be read (needed for an mqtts:// broker)")
        })?;
        if !String::from_utf8_lossy(&pem).contains(marker) {
            anyhow::bail!("{key} {path}: holds no PEM {}", marker.trim_matches('-'));
        }
        Ok(pem)
    };
    let ca = if m.ca_file.is_empty() {
        read_pem(
            SYSTEM_CA_FILE,
            "the system's certificate authorities",
            "-----BEGIN CERTIFICATE-----",
        )?
    } else {
        read_pem(&m.ca_file, "mqtt.ca_file", "-----BEGIN CERTIFICATE-----")?
    };
    let client_auth = if m.client_cert.is_empty() {
        None
    } else {
        Some((
            read_pem(
                &m.client_cert,
                "mqtt.client_cert",
                "-----BEGIN CERTIFICATE-----",
            )?,
            read_pem(&m.client_key, "mqtt.client_key", "PRIVATE KEY-----")?,
        ))
    };
    Ok(TlsConfiguration::Simple {
        ca,
        alpn: None,
        client_auth,
    })
}

/// The state of the broker connection, shared with its thread.
#[derive(Debug, Default)]
struct Link {
    connected: AtomicBool,
    /// Set on each (re)connection: the retained state is published again.
    announce: AtomicBool,
    connects: AtomicU64,
}

/// The client options of `m`: broker, TLS, keep-alive, the last will on the
/// availability topic and the credentials; with the client id and QoS.
fn client_options(
    m: &skywatch_config::MqttSection,
    site: &str,
    topics: &Topics,
) -> Result<(MqttOptions, String, QoS)> {
    let endpoint = skywatch_config::MqttEndpoint::parse(&m.broker)
        .map_err(|e| anyhow::anyhow!("mqtt.broker {e}"))?;
    let client_id = if m.client_id.is_empty() {
        format!("skywatch-{site}")
    } else {
        m.client_id.clone()
    };
    let qos = if m.qos == 0 {
        QoS::AtMostOnce
    } else {
        QoS::AtLeastOnce
    };
    let mut opts = MqttOptions::new(client_id.clone(), endpoint.host.clone(), endpoint.port);
    if endpoint.tls {
        opts.set_transport(Transport::tls_with_config(tls_config(m)?));
    }
    opts.set_keep_alive(Duration::from_secs(m.keep_alive_s))
        .set_clean_session(true)
        .set_last_will(LastWill::new(topics.available(), "offline", qos, true));
    if !m.username.is_empty() {
        // Placeholders ({SKYWATCH_…}) take their value only here.
        let user = skywatch_config::secrets::expand(&m.username, "mqtt.username")?;
        let password = skywatch_config::secrets::expand(&m.password, "mqtt.password")?;
        opts.set_credentials(user, password);
    }
    Ok((opts, client_id, qos))
}

/// Runs the broker connection on its own thread, reconnecting with a backoff
/// (0.25 s doubling to 5 s) until it is told to disconnect or `stop` is set.
fn spawn_connection(
    mut connection: rumqttc::Connection,
    broker: String,
    link: Arc<Link>,
    stop: &'static AtomicBool,
) -> Result<std::thread::JoinHandle<()>> {
    Ok(std::thread::Builder::new()
        .name("mqtt-connection".into())
        .spawn(move || {
            let mut backoff = Duration::from_millis(250);
            for n in connection.iter() {
                match n {
                    Ok(Event::Incoming(Packet::ConnAck(_))) => {
                        info!("mqtt: connected to {broker}");
                        link.connected.store(true, Ordering::SeqCst);
                        link.announce.store(true, Ordering::SeqCst);
                        link.connects.fetch_add(1, Ordering::SeqCst);
                        backoff = Duration::from_millis(250);
                    }
                    Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => break,
                    Ok(_) => {}
                    Err(e) => {
                        if link.connected.swap(false, Ordering::SeqCst) {
                            warn!("mqtt: connection to {broker} lost: {e}");
                        } else {
                            warn!("mqtt: cannot reach {broker}: {e}; retrying in {backoff:?}");
                        }
                        if stop.load(Ordering::SeqCst) {
                            break;
                        }
                        std::thread::sleep(backoff);
                        backoff = (backoff * 2).min(Duration::from_secs(5));
                    }
                }
            }
        })?)
}

/// The counters are written every this many ticks (0.6 s).
const SAVE_EVERY_TICKS: u64 = 3;

fn save(
    stats: &mut StatsFile,
    out: &Publisher,
    link: &Link,
    feed: &Feed,
    run_dir: &skywatch_runtime::RunDir,
) {
    stats.set(counter::EVENTS_PUBLISHED, out.events_published);
    stats.set(counter::ALERTS_PUBLISHED, out.alerts_published);
    stats.set(counter::MESSAGES_QUEUED, out.broker.sent);
    stats.set(counter::PUBLISH_DROPPED, out.broker.dropped);
    stats.set(counter::CONNECTS, link.connects.load(Ordering::SeqCst));
    stats.set(
        counter::CONNECTED,
        link.connected.load(Ordering::SeqCst) as u64,
    );
    stats.set(counter::REJECTED_MESSAGES, feed.rejected());
    if let Err(e) = stats.save(&run_dir.stats_dir()) {
        warn!("mqtt: cannot write stats: {e}");
    }
}

fn run(cli: &Cli, stop: &'static AtomicBool) -> Result<()> {
    let StageCtx {
        cfg,
        run_dir,
        names,
        node,
        mut stats,
        ..
    } = StageCtx::init(&cli.stage, "mqtt")?;
    let m = cfg.mqtt.clone();
    let site = cfg.site(&m.site).to_string();
    let topics = Topics {
        base: format!("{}/{site}", m.topic_prefix),
        site: site.clone(),
        discovery: m.discovery.then(|| m.discovery_prefix.clone()),
        cameras: camera_segments(&cfg),
    };
    let (opts, client_id, qos) = client_options(&m, &site, &topics)?;
    let (client, connection) = Client::new(opts, QUEUE);
    let link = Arc::new(Link::default());
    let conn_thread = spawn_connection(connection, m.broker.clone(), link.clone(), stop)?;
    let mut out = Publisher {
        broker: Broker {
            client,
            qos,
            sent: 0,
            dropped: 0,
        },
        topics,
        events_published: 0,
        alerts_published: 0,
        last_states: None,
        events: Vec::new(),
        alerts: Vec::new(),
    };
    info!(
        "mqtt: publishing to {} as {client_id} under {}/",
        m.broker, out.topics.base
    );

    let feed = Feed::open(&node, &names, &cfg, "mqtt")?;
    let mut objects = Objects::new(&site, m.update_every_s)
        .with_camera_names(CameraNames::of(&cfg))
        .with_unknown_below(cfg.classifier.unknown_below);
    stats.note("broker", m.broker.clone());
    save(&mut stats, &out, &link, &feed, &run_dir);

    let mut ticks = 0u64;
    let result = feed.wait_loop(Duration::from_millis(200), stop, |from_tick| {
        out.step(&feed, &mut objects, &link.announce, from_tick);
        if from_tick {
            ticks += 1;
            if ticks.is_multiple_of(SAVE_EVERY_TICKS) {
                save(&mut stats, &out, &link, &feed, &run_dir);
            }
        }
    });
    // Objects end with the stage; the site says it is going.
    objects.end_all(wall_ns(), &mut out.events);
    out.flush(&objects);
    let offline = out.topics.available();
    out.broker.publish(offline, true, b"offline".to_vec());
    // Give the connection a moment to send what is queued, then leave cleanly.
    if link.connected.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(300));
    }
    let _ = out.broker.client.try_disconnect();
    let t0 = std::time::Instant::now();
    while !conn_thread.is_finished() && t0.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(20));
    }
    save(&mut stats, &out, &link, &feed, &run_dir);
    info!(
        "mqtt: {} events and {} alerts published ({} dropped)",
        out.events_published, out.alerts_published, out.broker.dropped
    );
    result
}
