//! `mqtt`: one, opt-in (`[mqtt] enabled`). Publishes what the pipeline sees to
//! an MQTT broker (3.1.1 over TCP), in the style of Frigate and Home Assistant.
//! With `<base>` = `<mqtt.topic_prefix>/<site>`:
//!
//! | topic | payload | retained |
//! |---|---|---|
//! | `<base>/available` | `online` / `offline` (also the last will) | yes |
//! | `<base>/events` | object lifecycle JSON: `new`, `update`, `end` (`skywatch-events`) | no |
//! | `<base>/alerts` | alert JSON | no |
//! | `<base>/objects/<class>` | live objects of the class (`aircraft`, `drone`, `bird`, `cloud`, `unknown`, `all`) | yes |
//! | `<discovery_prefix>/sensor/skywatch_<site>_<class>/config` | Home Assistant discovery of those counts | yes |
//!
//! The broker may be down when the stage starts or go away later: the client
//! reconnects with back-off and announces itself again; messages published
//! while the broker is away wait in a bounded queue (`publish_dropped` counts
//! what did not fit). The stage never waits on the broker in its own loop.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use rumqttc::{Client, Event, LastWill, MqttOptions, Packet, QoS};
use serde_json::{json, Value};
use skywatch_contract::Names;
use skywatch_events::{Feed, Objects};
use skywatch_runtime::{
    create_node, die_with_parent, init_logging, wall_ns, RunDir, StageArgs, StatsFile,
};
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
}

/// Count topics: every class, objects without a class, all objects.
const COUNTS: [&str; 6] = ["aircraft", "drone", "bird", "cloud", "unknown", "all"];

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
    fn count(&self, what: &str) -> String {
        format!("{}/objects/{what}", self.base)
    }
    /// Home Assistant discovery of one count: (topic, config).
    fn discovery(&self, what: &str) -> Option<(String, Value)> {
        let prefix = self.discovery.as_ref()?;
        let id = format!("skywatch_{}_{what}", self.site);
        Some((
            format!("{prefix}/sensor/{id}/config"),
            json!({
                "name": format!("{what} objects"),
                "unique_id": id,
                "state_topic": self.count(what),
                "availability_topic": self.available(),
                "unit_of_measurement": "objects",
                "state_class": "measurement",
                "icon": "mdi:radar",
                "device": {
                    "identifiers": [format!("skywatch_{}", self.site)],
                    "name": format!("skywatch {}", self.site),
                    "manufacturer": "skywatch",
                    "model": "multi-camera sky tracker",
                },
            }),
        ))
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
    /// Counts last published (`COUNTS` order).
    last_counts: Option<Vec<u32>>,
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
            for what in COUNTS {
                if let Some((t, c)) = self.topics.discovery(what) {
                    self.broker.publish(t, true, c.to_string().into_bytes());
                }
            }
            self.last_counts = None;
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
        let (per_class, unknown) = objects.counts();
        let mut counts: Vec<u32> = per_class.to_vec();
        counts.push(unknown);
        counts.push(objects.len() as u32);
        if self.last_counts.as_ref() != Some(&counts) {
            for (i, what) in COUNTS.iter().enumerate() {
                if self.last_counts.as_ref().map(|l| l[i]) != Some(counts[i]) {
                    self.broker.publish(
                        self.topics.count(what),
                        true,
                        counts[i].to_string().into_bytes(),
                    );
                }
            }
            self.last_counts = Some(counts);
        }
    }
}

fn run(cli: &Cli, stop: &'static AtomicBool) -> Result<()> {
    let cfg = cli.stage.load_config()?;
    let run_dir = RunDir::new(&cli.stage.run_dir);
    let m = cfg.mqtt.clone();
    let site = cfg.site(&m.site).to_string();
    let topics = Topics {
        base: format!("{}/{site}", m.topic_prefix),
        site: site.clone(),
        discovery: m.discovery.then(|| m.discovery_prefix.clone()),
    };
    let (host, port) = m
        .broker
        .rsplit_once(':')
        .and_then(|(h, p)| Some((h.to_string(), p.parse::<u16>().ok()?)))
        .ok_or_else(|| anyhow::anyhow!("mqtt.broker '{}' is not host:port", m.broker))?;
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
    let mut opts = MqttOptions::new(client_id.clone(), host, port);
    opts.set_keep_alive(Duration::from_secs(m.keep_alive_s))
        .set_clean_session(true)
        .set_last_will(LastWill::new(topics.available(), "offline", qos, true));
    if !m.username.is_empty() {
        opts.set_credentials(m.username.clone(), m.password.clone());
    }
    let (client, mut connection) = Client::new(opts, QUEUE);
    let connected = Arc::new(AtomicBool::new(false));
    let announce = Arc::new(AtomicBool::new(false));
    let connects = Arc::new(AtomicU64::new(0));
    let conn_thread = {
        let (connected, announce, connects) =
            (connected.clone(), announce.clone(), connects.clone());
        let broker = m.broker.clone();
        std::thread::Builder::new()
            .name("mqtt-connection".into())
            .spawn(move || {
                let mut backoff = Duration::from_millis(250);
                for n in connection.iter() {
                    match n {
                        Ok(Event::Incoming(Packet::ConnAck(_))) => {
                            info!("mqtt: connected to {broker}");
                            connected.store(true, Ordering::SeqCst);
                            announce.store(true, Ordering::SeqCst);
                            connects.fetch_add(1, Ordering::SeqCst);
                            backoff = Duration::from_millis(250);
                        }
                        Ok(Event::Outgoing(rumqttc::Outgoing::Disconnect)) => break,
                        Ok(_) => {}
                        Err(e) => {
                            if connected.swap(false, Ordering::SeqCst) {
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
            })?
    };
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
        last_counts: None,
        events: Vec::new(),
        alerts: Vec::new(),
    };
    info!(
        "mqtt: publishing to {} as {client_id} under {}/",
        m.broker, out.topics.base
    );

    let names = Names::new(&cli.stage.namespace)?;
    let node = create_node(&format!("skywatch-{}-mqtt", names.namespace()))?;
    let feed = Feed::open(&node, &names, &cfg, "mqtt")?;
    let mut objects = Objects::new(&site, m.update_every_s);
    let mut stats = StatsFile::new("mqtt", cli.stage.generation);
    stats.note("broker", m.broker.clone());
    let save = |stats: &mut StatsFile, out: &Publisher| {
        stats.set("events_published", out.events_published);
        stats.set("alerts_published", out.alerts_published);
        stats.set("messages_queued", out.broker.sent);
        stats.set("publish_dropped", out.broker.dropped);
        stats.set("connects", connects.load(Ordering::SeqCst));
        stats.set("connected", connected.load(Ordering::SeqCst) as u64);
        stats.set("rejected_messages", feed.rejected());
        if let Err(e) = stats.save(&run_dir.stats_dir()) {
            warn!("mqtt: cannot write stats: {e}");
        }
    };
    save(&mut stats, &out);

    let mut ticks = 0u64;
    feed.wait_loop(Duration::from_millis(200), stop, |from_tick| {
        out.step(&feed, &mut objects, &announce, from_tick);
        if from_tick {
            ticks += 1;
            if ticks.is_multiple_of(3) {
                save(&mut stats, &out);
            }
        }
    })?;
    // Objects end with the stage; the site says it is going.
    objects.end_all(wall_ns(), &mut out.events);
    out.flush(&objects);
    let offline = out.topics.available();
    out.broker.publish(offline, true, b"offline".to_vec());
    // Give the connection a moment to send what is queued, then leave cleanly.
    if connected.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(300));
    }
    let _ = out.broker.client.try_disconnect();
    let t0 = std::time::Instant::now();
    while !conn_thread.is_finished() && t0.elapsed() < Duration::from_secs(2) {
        std::thread::sleep(Duration::from_millis(20));
    }
    save(&mut stats, &out);
    info!(
        "mqtt: {} events and {} alerts published ({} dropped)",
        out.events_published, out.alerts_published, out.broker.dropped
    );
    Ok(())
}
