//! `bridge`: one, opt-in (`[bridge] enabled`). Forwards what the pipeline
//! concludes — object lifecycle events and alerts, the payloads of
//! `skywatch-events` — to a Zenoh network, so that a central site can subscribe
//! to several edge boxes at once. Frames never leave the box: a camera stream is
//! megabytes per second, a track is a few hundred bytes per event.
//!
//! With `<base>` = `<bridge.key_prefix>/<site>`:
//!
//! - `<base>/events`: every `new`, `update` and `end` event (put);
//! - `<base>/alerts`: every alert (put);
//! - `<base>/objects`: a queryable; a `get` answers with the state of every live
//!   object, for a subscriber that joins late.
//!
//! A central site subscribes to `<key_prefix>/**` and sees every box. The Zenoh
//! session runs in peer mode (or client mode to a router) on the endpoints of
//! `bridge.connect` and `bridge.listen`; a peer that is not there yet is
//! retried by Zenoh, and a put with nobody listening costs nothing.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Result;
use clap::Parser;
use skywatch_config::BridgeSection;
use skywatch_events::{CameraNames, Feed, Objects};
use skywatch_runtime::names::counter;
use skywatch_runtime::{die_with_parent, init_logging, wall_ns, StageArgs, StatsFile};
use skywatch_stage::StageCtx;
use tracing::{error, info, warn};
use zenoh::Wait;

#[derive(Debug, Parser)]
#[command(about = "skywatch bridge stage: object events and alerts to Zenoh")]
struct Cli {
    #[command(flatten)]
    stage: StageArgs,
}

fn main() {
    init_logging();
    let cli = Cli::parse();
    die_with_parent(cli.stage.parent_pid);
    let stop = skywatch_runtime::stop_on_signals();
    if let Err(e) = run(&cli, stop) {
        error!("bridge: {e:#}");
        std::process::exit(2);
    }
}

/// The Zenoh configuration of the bridge section.
fn zenoh_config(b: &BridgeSection) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("bridge: Zenoh setting {key} = {value}: {e}"))
    };
    set(&mut c, "mode", serde_json::to_string(&b.mode)?)?;
    if !b.connect.is_empty() {
        set(
            &mut c,
            "connect/endpoints",
            serde_json::to_string(&b.connect)?,
        )?;
    }
    if !b.listen.is_empty() {
        set(
            &mut c,
            "listen/endpoints",
            serde_json::to_string(&b.listen)?,
        )?;
    }
    set(&mut c, "scouting/multicast/enabled", b.scouting.to_string())?;
    Ok(c)
}

/// The bridge stage: the Zenoh side (publishers, the objects queryable) and
/// what it has put so far.
struct Stage<'a> {
    feed: &'a Feed,
    objects: Objects,
    events_pub: zenoh::pubsub::Publisher<'static>,
    alerts_pub: zenoh::pubsub::Publisher<'static>,
    objects_key: String,
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    events: Vec<skywatch_events::Event>,
    alerts: Vec<serde_json::Value>,
    counts: Counts,
    ticks: u64,
    stats: StatsFile,
    run_dir: skywatch_runtime::RunDir,
}

/// The counters are written every this many ticks (0.5 s).
const SAVE_EVERY_TICKS: u64 = 5;

impl Stage<'_> {
    /// Takes in what the feed has (`from_tick`: also ends the objects gone and
    /// answers queries) and puts it.
    fn step(&mut self, from_tick: bool) {
        self.feed.take(
            &mut self.objects,
            from_tick,
            &mut self.events,
            &mut self.alerts,
        );
        self.put_all();
        if from_tick {
            // Late joiners ask for the current state.
            while let Ok(Some(q)) = self.queryable.try_recv() {
                let body = serde_json::Value::Array(self.objects.snapshot(wall_ns())).to_string();
                match q.reply(&self.objects_key, body).wait() {
                    Ok(()) => self.counts.queries += 1,
                    Err(e) => warn!("bridge: reply: {e}"),
                }
            }
            self.ticks += 1;
            if self.ticks.is_multiple_of(SAVE_EVERY_TICKS) {
                self.save();
            }
        }
    }

    /// Puts what is pending; the session never blocks on a missing peer.
    fn put_all(&mut self) {
        let c = &mut self.counts;
        for e in self.events.drain(..) {
            match self.events_pub.put(e.payload.to_string()).wait() {
                Ok(()) => c.events += 1,
                Err(err) => {
                    c.errors += 1;
                    warn!("bridge: put event: {err}");
                }
            }
        }
        for a in self.alerts.drain(..) {
            match self.alerts_pub.put(a.to_string()).wait() {
                Ok(()) => c.alerts += 1,
                Err(err) => {
                    c.errors += 1;
                    warn!("bridge: put alert: {err}");
                }
            }
        }
    }

    fn save(&mut self) {
        let (stats, c) = (&mut self.stats, &self.counts);
        stats.set(counter::EVENTS_PUBLISHED, c.events);
        stats.set(counter::ALERTS_PUBLISHED, c.alerts);
        stats.set(counter::QUERIES_ANSWERED, c.queries);
        stats.set(counter::PUBLISH_ERRORS, c.errors);
        stats.set(counter::REJECTED_MESSAGES, self.feed.rejected());
        if let Err(e) = stats.save(&self.run_dir.stats_dir()) {
            warn!("bridge: cannot write stats: {e}");
        }
    }

    /// Ends every object (the objects end with the stage) and puts the last
    /// events.
    fn finish(mut self) {
        self.objects.end_all(wall_ns(), &mut self.events);
        self.put_all();
        self.save();
        let c = &self.counts;
        info!(
            "bridge: {} events, {} alerts published, {} queries answered",
            c.events, c.alerts, c.queries
        );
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
    } = StageCtx::init(&cli.stage, "bridge")?;
    let b = cfg.bridge.clone();
    let site = cfg.site(&b.site).to_string();
    let base = format!("{}/{site}", b.key_prefix);
    let session = zenoh::open(zenoh_config(&b)?)
        .wait()
        .map_err(|e| anyhow::anyhow!("bridge: opening the Zenoh session: {e}"))?;
    let declare = |key: String| {
        session
            .declare_publisher(key.clone())
            .wait()
            .map_err(|e| anyhow::anyhow!("bridge: publisher {key}: {e}"))
    };
    let events_pub = declare(format!("{base}/events"))?;
    let alerts_pub = declare(format!("{base}/alerts"))?;
    let objects_key = format!("{base}/objects");
    let queryable = session
        .declare_queryable(&objects_key)
        .wait()
        .map_err(|e| anyhow::anyhow!("bridge: queryable {objects_key}: {e}"))?;
    info!(
        "bridge: Zenoh {} session {}, publishing {base}/events and /alerts, answering {objects_key}",
        b.mode,
        session.zid()
    );
    let feed = Feed::open(&node, &names, &cfg, "bridge")?;
    stats.note("session", session.zid().to_string());
    let mut stage = Stage {
        feed: &feed,
        objects: Objects::new(&site, b.update_every_s)
            .with_camera_names(CameraNames::of(&cfg))
            .with_unknown_below(cfg.classifier.unknown_below),
        events_pub,
        alerts_pub,
        objects_key,
        queryable,
        events: Vec::new(),
        alerts: Vec::new(),
        counts: Counts::default(),
        ticks: 0,
        stats,
        run_dir,
    };
    stage.save();
    let result = feed.wait_loop(Duration::from_millis(100), stop, |from_tick| {
        stage.step(from_tick);
    });
    stage.finish();
    if let Err(e) = session.close().wait() {
        warn!("bridge: closing the Zenoh session: {e}");
    }
    result
}

#[derive(Debug, Default)]
struct Counts {
    events: u64,
    alerts: u64,
    queries: u64,
    errors: u64,
}
