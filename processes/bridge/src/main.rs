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

#[expect(
    clippy::too_many_lines,
    reason = "the stage's ports, state and WaitSet loop in one place; the common set-up is StageCtx"
)]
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
    let events_pub = session
        .declare_publisher(format!("{base}/events"))
        .wait()
        .map_err(|e| anyhow::anyhow!("bridge: publisher {base}/events: {e}"))?;
    let alerts_pub = session
        .declare_publisher(format!("{base}/alerts"))
        .wait()
        .map_err(|e| anyhow::anyhow!("bridge: publisher {base}/alerts: {e}"))?;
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
    let mut objects =
        Objects::new(&site, b.update_every_s).with_camera_names(CameraNames::of(&cfg));
    stats.note("session", session.zid().to_string());
    let mut counts = Counts::default();
    let save = |stats: &mut StatsFile, c: &Counts| {
        stats.set(counter::EVENTS_PUBLISHED, c.events);
        stats.set(counter::ALERTS_PUBLISHED, c.alerts);
        stats.set(counter::QUERIES_ANSWERED, c.queries);
        stats.set(counter::PUBLISH_ERRORS, c.errors);
        stats.set(counter::REJECTED_MESSAGES, feed.rejected());
        if let Err(e) = stats.save(&run_dir.stats_dir()) {
            warn!("bridge: cannot write stats: {e}");
        }
    };
    save(&mut stats, &counts);

    let mut events = Vec::new();
    let mut alerts = Vec::new();
    let mut ticks = 0u64;
    // Puts what is pending; the session never blocks on a missing peer.
    let put_all = |events: &mut Vec<skywatch_events::Event>,
                   alerts: &mut Vec<serde_json::Value>,
                   counts: &mut Counts| {
        for e in events.drain(..) {
            match events_pub.put(e.payload.to_string()).wait() {
                Ok(()) => counts.events += 1,
                Err(err) => {
                    counts.errors += 1;
                    warn!("bridge: put event: {err}");
                }
            }
        }
        for a in alerts.drain(..) {
            match alerts_pub.put(a.to_string()).wait() {
                Ok(()) => counts.alerts += 1,
                Err(err) => {
                    counts.errors += 1;
                    warn!("bridge: put alert: {err}");
                }
            }
        }
    };
    feed.wait_loop(Duration::from_millis(100), stop, |from_tick| {
        feed.take(&mut objects, from_tick, &mut events, &mut alerts);
        put_all(&mut events, &mut alerts, &mut counts);
        if from_tick {
            // Late joiners ask for the current state.
            while let Ok(Some(q)) = queryable.try_recv() {
                let body = serde_json::Value::Array(objects.snapshot(wall_ns())).to_string();
                match q.reply(&objects_key, body).wait() {
                    Ok(()) => counts.queries += 1,
                    Err(e) => warn!("bridge: reply: {e}"),
                }
            }
            ticks += 1;
            if ticks.is_multiple_of(5) {
                save(&mut stats, &counts);
            }
        }
    })?;
    // The objects end with the stage.
    objects.end_all(wall_ns(), &mut events);
    put_all(&mut events, &mut alerts, &mut counts);
    save(&mut stats, &counts);
    drop(queryable);
    if let Err(e) = session.close().wait() {
        warn!("bridge: closing the Zenoh session: {e}");
    }
    info!(
        "bridge: {} events, {} alerts published, {} queries answered",
        counts.events, counts.alerts, counts.queries
    );
    Ok(())
}

#[derive(Debug, Default)]
struct Counts {
    events: u64,
    alerts: u64,
    queries: u64,
    errors: u64,
}
