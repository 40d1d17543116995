//! The sections of the stages that talk to the network: metrics, web view,
//! MQTT and the Zenoh bridge.
use serde::{Deserialize, Serialize};

use crate::Invalid;

/// The metrics stage: counters and latency percentiles over HTTP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsSection {
    /// Run the metrics stage (no network listener otherwise).
    pub enabled: bool,
    /// Address it listens on; loopback unless set otherwise. Beyond loopback a
    /// `token` or `username` + `password` is required.
    pub listen: String,
    /// Bearer token clients not on loopback must send (a `{SKYWATCH_…}`
    /// placeholder, from the environment or a systemd credential).
    pub token: String,
    /// Basic-auth user clients not on loopback may send instead.
    pub username: String,
    /// The password of `username`.
    pub password: String,
}

impl Default for MetricsSection {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: "127.0.0.1:9464".into(),
            token: String::new(),
            username: String::new(),
            password: String::new(),
        }
    }
}

/// The live web view stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WebviewSection {
    /// Run the web view stage (no listener otherwise).
    pub enabled: bool,
    /// Address it listens on; loopback unless set otherwise. Beyond loopback a
    /// `token` or `username` + `password` is required.
    pub listen: String,
    /// Bearer token clients not on loopback must send (a `{SKYWATCH_…}`
    /// placeholder).
    pub token: String,
    /// Basic-auth user clients not on loopback may send instead (what a
    /// browser asks for).
    pub username: String,
    /// The password of `username`.
    pub password: String,
    /// Width of the served camera pictures, pixels (the height keeps the aspect).
    pub width: u32,
    /// Pictures per second and camera it prepares at most.
    pub fps: f64,
    /// JPEG quality 1..=100.
    pub jpeg_quality: u8,
    /// Scheduling niceness (0..=19): it yields the CPU to the frame path.
    pub nice: i32,
}

impl Default for WebviewSection {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: "127.0.0.1:8090".into(),
            token: String::new(),
            username: String::new(),
            password: String::new(),
            width: 480,
            fps: 5.0,
            jpeg_quality: 75,
            nice: 10,
        }
    }
}

/// A network listener of the pipeline (the metrics endpoint, the web view): its
/// section, address and the credential clients not on loopback must send.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Listener<'a> {
    /// Its section (`metrics`, `webview`).
    pub section: &'static str,
    /// Whether its stage runs.
    pub enabled: bool,
    /// Address and port.
    pub listen: &'a str,
    /// Bearer token clients not on loopback must send (may be a placeholder).
    pub token: &'a str,
    /// Basic-auth user, instead of a token.
    pub username: &'a str,
    /// Basic-auth password.
    pub password: &'a str,
}

impl MetricsSection {
    /// This section as a listener.
    pub fn listener(&self) -> Listener<'_> {
        Listener {
            section: "metrics",
            enabled: self.enabled,
            listen: &self.listen,
            token: &self.token,
            username: &self.username,
            password: &self.password,
        }
    }
}

impl WebviewSection {
    /// This section as a listener.
    pub fn listener(&self) -> Listener<'_> {
        Listener {
            section: "webview",
            enabled: self.enabled,
            listen: &self.listen,
            token: &self.token,
            username: &self.username,
            password: &self.password,
        }
    }
}

/// The MQTT publisher stage: alerts and global-track events to a broker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MqttSection {
    /// Run the MQTT stage.
    pub enabled: bool,
    /// Broker: `host:port` or `mqtt://host[:port]` (MQTT 3.1.1 over TCP, port
    /// 1883), `mqtts://host[:port]` (over TLS, port 8883).
    pub broker: String,
    /// PEM file of the certificate authorities a TLS broker's certificate is
    /// checked against; empty: the system's (`/etc/ssl/certs/ca-certificates.crt`).
    pub ca_file: String,
    /// PEM client certificate and its private key, for a TLS broker that asks
    /// for one (mutual TLS); both or neither.
    pub client_cert: String,
    /// The private key of `client_cert` (PEM).
    pub client_key: String,
    /// Client id; empty: `skywatch-<site>`.
    pub client_id: String,
    /// First topic level: topics are `<topic_prefix>/<site>/...`.
    pub topic_prefix: String,
    /// Site name in topics and ids; empty: `pipeline.name`.
    pub site: String,
    /// User name; empty: none.
    pub username: String,
    /// Password of `username`.
    pub password: String,
    /// QoS of event and alert messages (0 or 1).
    pub qos: u8,
    /// Keep-alive interval, seconds.
    pub keep_alive_s: u64,
    /// Seconds between two `update` events of one object (0: none).
    pub update_every_s: f64,
    /// Publish Home Assistant discovery configs (retained) under `discovery_prefix`.
    pub discovery: bool,
    /// Topic prefix of the discovery configs (Home Assistant's `homeassistant`).
    pub discovery_prefix: String,
}

impl Default for MqttSection {
    fn default() -> Self {
        Self {
            enabled: false,
            broker: "127.0.0.1:1883".into(),
            ca_file: String::new(),
            client_cert: String::new(),
            client_key: String::new(),
            client_id: String::new(),
            topic_prefix: "skywatch".into(),
            site: String::new(),
            username: String::new(),
            password: String::new(),
            qos: 1,
            keep_alive_s: 30,
            update_every_s: 1.0,
            discovery: true,
            discovery_prefix: "homeassistant".into(),
        }
    }
}

/// Where the MQTT broker is and how to talk to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MqttEndpoint {
    /// Host name or address.
    pub host: String,
    /// TCP port (1883 plain, 8883 TLS by default).
    pub port: u16,
    /// `mqtts://`: TLS.
    pub tls: bool,
}

impl MqttEndpoint {
    /// From `host:port`, `mqtt://host[:port]` or `mqtts://host[:port]`.
    pub fn parse(broker: &str) -> Result<Self, String> {
        let usage = "must be host:port, mqtt://host[:port] or mqtts://host[:port] (TLS)";
        let (tls, rest, default_port) = if let Some(r) = broker.strip_prefix("mqtts://") {
            (true, r, Some(8883))
        } else if let Some(r) = broker.strip_prefix("mqtt://") {
            (false, r, Some(1883))
        } else if broker.contains("://") {
            return Err(format!("'{broker}': unknown scheme; {usage}"));
        } else {
            (false, broker, None)
        };
        let rest = rest.trim_end_matches('/');
        if rest.contains('@') {
            return Err(format!(
                "'{}': no credentials in the URL; use mqtt.username and mqtt.password",
                crate::secrets::redact(broker)
            ));
        }
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) if !h.ends_with(':') => match p.parse::<u16>() {
                Ok(p) if p > 0 => (h, p),
                _ => return Err(format!("'{broker}': bad port '{p}'; {usage}")),
            },
            _ => match default_port {
                Some(p) => (rest, p),
                None => return Err(format!("'{broker}' {usage}")),
            },
        };
        let host = host.trim_start_matches('[').trim_end_matches(']');
        if host.is_empty() || host.contains('/') {
            return Err(format!("'{broker}': no host; {usage}"));
        }
        Ok(Self {
            host: host.to_string(),
            port,
            tls,
        })
    }
}

/// The bridge stage: global tracks and alerts (never frames) to Zenoh.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeSection {
    /// Run the bridge stage.
    pub enabled: bool,
    /// Zenoh mode: `peer` or `client`.
    pub mode: String,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.5:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`; empty: Zenoh's default.
    pub listen: Vec<String>,
    /// Multicast scouting of other peers on the network.
    pub scouting: bool,
    /// First key level: keys are `<key_prefix>/<site>/...`.
    pub key_prefix: String,
    /// Site name in keys; empty: `pipeline.name`.
    pub site: String,
    /// Seconds between two `update` events of one object (0: none).
    pub update_every_s: f64,
}

impl Default for BridgeSection {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: "peer".into(),
            connect: Vec::new(),
            listen: Vec::new(),
            scouting: false,
            key_prefix: "skywatch".into(),
            site: String::new(),
            update_every_s: 1.0,
        }
    }
}

/// Is `listen` (an `addr:port`) a loopback address?
pub fn is_loopback(listen: &str) -> bool {
    if let Ok(a) = listen.parse::<std::net::SocketAddr>() {
        return a.ip().is_loopback();
    }
    listen
        .rsplit_once(':')
        .is_some_and(|(host, _)| host.eq_ignore_ascii_case("localhost"))
}

impl Listener<'_> {
    /// The credential rules of a listener: username and password go together,
    /// and one reachable beyond loopback needs a credential. Keys within its
    /// section.
    fn validate(&self) -> Result<(), Invalid> {
        let (section, listen) = (self.section, self.listen);
        if self.username.is_empty() != self.password.is_empty() {
            return Err((
                "username".into(),
                format!("{section}.username and {section}.password go together"),
            ));
        }
        if self.enabled && !is_loopback(listen) && self.token.is_empty() && self.username.is_empty()
        {
            return Err((
                "listen".into(),
                format!(
                    "{listen} is reachable from the network: set {section}.token (or {section}.username and {section}.password), e.g. token = \"{{SKYWATCH_{}_TOKEN}}\" with the value in the environment or a systemd credential",
                    section.to_uppercase()
                ),
            ));
        }
        Ok(())
    }
}

impl MetricsSection {
    /// The first value out of range: its key within `[metrics]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        self.listener().validate()?;
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            return Err((
                "listen".into(),
                "must be an address and port such as 127.0.0.1:9464".into(),
            ));
        }
        Ok(())
    }
}

impl WebviewSection {
    /// The first value out of range: its key within `[webview]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        self.listener().validate()?;
        if self.listen.parse::<std::net::SocketAddr>().is_err() {
            return bad(
                "listen",
                "must be an address and port such as 127.0.0.1:8090",
            );
        }
        if !(16..=4096).contains(&self.width) {
            return bad("width", "must be 16..=4096");
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 60.0) {
            return bad("fps", "must be in (0, 60]");
        }
        if !(1..=100).contains(&self.jpeg_quality) {
            return bad("jpeg_quality", "must be 1..=100");
        }
        if !(0..=19).contains(&self.nice) {
            return bad("nice", "must be 0..=19");
        }
        Ok(())
    }
}

/// An MQTT topic or Zenoh key prefix: no wildcards, no leading or trailing `/`.
fn topic_ok(t: &str) -> bool {
    !t.is_empty()
        && !t.contains(['+', '#', '*', '$', '?'])
        && !t.starts_with('/')
        && !t.ends_with('/')
}

/// A site name: characters of `[A-Za-z0-9_-]` (empty: `pipeline.name`).
fn site_ok(s: &str) -> bool {
    s.chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
}

impl MqttSection {
    /// The first value out of range: its key within `[mqtt]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        let ep = MqttEndpoint::parse(&self.broker).map_err(|e| ("broker".to_string(), e))?;
        if self.client_cert.is_empty() != self.client_key.is_empty() {
            return bad(
                "client_cert",
                "mqtt.client_cert and mqtt.client_key go together: set both or neither",
            );
        }
        if (!self.ca_file.is_empty() || !self.client_cert.is_empty()) && !ep.tls {
            return bad(
                "broker",
                "mqtt.ca_file and mqtt.client_cert need a TLS broker (mqtts://host[:port])",
            );
        }
        if self.qos > 1 {
            return bad("qos", "must be 0 or 1");
        }
        if self.keep_alive_s < 5 {
            return bad("keep_alive_s", "must be >= 5");
        }
        if !(self.update_every_s.is_finite() && self.update_every_s >= 0.0) {
            return bad("update_every_s", "must be a number >= 0");
        }
        for (key, v) in [
            ("topic_prefix", &self.topic_prefix),
            ("discovery_prefix", &self.discovery_prefix),
        ] {
            if !topic_ok(v) {
                return bad(
                    key,
                    "must be a topic without wildcards or leading/trailing '/'",
                );
            }
        }
        if !site_ok(&self.site) {
            return bad("site", "characters of [A-Za-z0-9_-] only");
        }
        Ok(())
    }
}

impl BridgeSection {
    /// The first value out of range: its key within `[bridge]` and why.
    pub fn validate(&self) -> Result<(), Invalid> {
        let bad = |k: &str, r: &str| Err((k.to_string(), r.to_string()));
        if !(self.update_every_s.is_finite() && self.update_every_s >= 0.0) {
            return bad("update_every_s", "must be a number >= 0");
        }
        if !topic_ok(&self.key_prefix) {
            return bad(
                "key_prefix",
                "must be a topic without wildcards or leading/trailing '/'",
            );
        }
        if !site_ok(&self.site) {
            return bad("site", "characters of [A-Za-z0-9_-] only");
        }
        if !matches!(self.mode.as_str(), "peer" | "client") {
            return bad("mode", "must be 'peer' or 'client'");
        }
        if self.mode == "client" && self.connect.is_empty() {
            return bad("connect", "a Zenoh client needs an endpoint to connect to");
        }
        for (i, e) in self.connect.iter().chain(&self.listen).enumerate() {
            let ok = e
                .split_once('/')
                .is_some_and(|(proto, addr)| !proto.is_empty() && !addr.is_empty());
            if !ok {
                return bad(
                    "connect",
                    &format!("endpoint {i} '{e}' must look like tcp/127.0.0.1:7447"),
                );
            }
        }
        Ok(())
    }
}
