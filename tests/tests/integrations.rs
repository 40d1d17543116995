//! The pipeline seen from the tools operators already run: the metrics endpoint
//! scraped over HTTP while a pipeline runs.

use std::io::{Read, Write};
use std::path::PathBuf;
use std::time::Duration;

use skywatch_e2e::*;

/// One HTTP GET on loopback: (status line, headers and body).
fn get(port: u16, path: &str) -> (String, String) {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).expect("metrics listens");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: */*\r\n\r\n"
    )
    .unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    (head.to_string(), body.to_string())
}

/// Value of the sample line `name{labels} value`.
fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.trim().parse().ok())
}

/// `promtool check metrics` finds no error in an exposition page.
fn promtool_accepts(page: &str) {
    let mut child = std::process::Command::new("promtool")
        .args(["check", "metrics"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("promtool (the launcher's test command installs the prometheus package)");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(page.as_bytes())
        .unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "promtool rejects the page: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_metrics_endpoint_serves_live_counters_and_latency_quantiles_on_loopback() {
    let _g = serial();
    let dir = temp_dir("metrics");
    let port = free_port();
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &format!(
            r#"
[pipeline]
name = "metrics"
seconds = 10
runs_dir = "{}"

[scene]
cameras = 2

[classifier]
enabled = false

[metrics]
enabled = true
listen = "127.0.0.1:{port}"
"#,
            runs.display()
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(15)).expect("pipeline runs");
    std::thread::sleep(Duration::from_secs(3));
    let (head, first) = get(port, "/metrics");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(head.contains("text/plain; version=0.0.4"), "{head}");
    let published =
        "skywatch_frames_published_total{stage=\"capture\",camera=\"cam0\",camera_id=\"0\"}";
    let a = sample(&first, published).unwrap_or_else(|| panic!("no {published} in:\n{first}"));
    let tracked = "skywatch_latency_seconds_count{stage=\"tracker\",camera=\"cam0\",camera_id=\"0\",metric=\"capture_to_tracks\"}";
    let n = sample(&first, tracked).unwrap_or_else(|| panic!("no {tracked} in:\n{first}"));
    assert!(n > 0.0, "{tracked} is {n}");
    let sum = sample(&first, &tracked.replace("_count{", "_sum{")).expect("histogram sum");
    assert!(
        sum > 0.0 && sum / n < 1.0,
        "mean capture-to-tracks {} s",
        sum / n
    );
    assert_eq!(
        sample(
            &first,
            "skywatch_stage_restarts_total{stage=\"tracker\",camera=\"cam1\",camera_id=\"1\"}"
        ),
        Some(0.0)
    );
    // What Prometheus itself would make of the page.
    promtool_accepts(&first);
    std::thread::sleep(Duration::from_secs(2));
    let (_, second) = get(port, "/metrics");
    let b = sample(&second, published).unwrap();
    assert!(b > a + 20.0, "frames published did not grow: {a} then {b}");
    // The same figures as JSON, and nothing else is served.
    let (head, body) = get(port, "/metrics.json");
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let v: serde_json::Value = serde_json::from_str(&body).expect("JSON");
    assert!(
        v["stages"]["capture-0"]["counters"]["frames_published"]
            .as_u64()
            .unwrap()
            > 0
    );
    assert!(v["latency"]
        .as_array()
        .unwrap()
        .iter()
        .any(|l| l["metric"] == "capture_to_tracks"));
    let (head, _) = get(port, "/secret");
    assert!(head.starts_with("HTTP/1.1 404"), "{head}");
    succeeded(child.wait_with_output().unwrap());
    // The endpoint went away with the pipeline.
    assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Ground-truth boxes (x, y, w, h) of frame `frame` (1-based) in a MOTChallenge file.
fn truth_boxes(path: &std::path::Path, frame: u64) -> Vec<[f64; 4]> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    text.lines()
        .filter_map(|l| {
            let f: Vec<f64> = l.split(',').filter_map(|v| v.trim().parse().ok()).collect();
            (f.len() >= 6 && f[0] as u64 == frame).then(|| [f[2], f[3], f[4], f[5]])
        })
        .collect()
}

#[test]
fn the_web_view_shows_every_camera_in_a_headless_browser_with_boxes_on_the_synthetic_targets() {
    use skywatch_e2e::webdriver::{have_chromium, Browser};
    assert!(
        have_chromium(),
        "chromium and chromium-driver are missing (./launch/skywatch test installs them)"
    );
    let _g = serial();
    let dir = temp_dir("webview");
    let port = free_port();
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "webview",
            16,
            2,
            &runs,
            &format!(
                "[classifier]\nenabled = false\n\n[webview]\nenabled = true\nlisten = \"127.0.0.1:{port}\"\nfps = 8\n"
            ),
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(15)).expect("pipeline runs");
    // Until the trackers have confirmed tracks in both cameras.
    let t0 = std::time::Instant::now();
    loop {
        let (head, body) = get(port, "/state.json");
        assert!(head.starts_with("HTTP/1.1 200"), "{head}");
        let v: serde_json::Value = serde_json::from_str(&body).expect("state is JSON");
        let cams = v["cameras"].as_array().expect("cameras").clone();
        assert_eq!(cams.len(), 2);
        if cams
            .iter()
            .all(|c| !c["tracks"].as_array().unwrap().is_empty())
        {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(8),
            "no tracks in every camera: {v}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }

    let browser = Browser::start(1100, 900);
    browser.goto(&format!("http://127.0.0.1:{port}/"));
    let tiles = browser
        .wait_for(
            "const imgs = [...document.querySelectorAll('figure.cam img')];
             return imgs.length > 0 && imgs.every(i => i.dataset.seq && i.naturalWidth > 0) ? imgs.length : null;",
            Duration::from_secs(10),
        )
        .expect("every camera picture loads in the browser");
    assert_eq!(tiles, 2, "one picture per camera");
    // Let the global tracks and latency tables fill, then hold the pictures.
    std::thread::sleep(Duration::from_secs(2));
    browser.exec("document.getElementById('pause').click(); return true;");
    std::thread::sleep(Duration::from_millis(600));
    let shown = browser.exec(
        "return [...document.querySelectorAll('figure.cam')].map(f => {
           const i = f.querySelector('img'); const r = i.getBoundingClientRect();
           return {camera: +f.dataset.camera, seq: +i.dataset.seq, size: i.dataset.frameSize,
                   x: r.left, y: r.top, w: r.width, h: r.height};
         });",
    );
    let global_rows = browser.exec("return document.querySelectorAll('#global tbody tr').length;");
    let latency_rows =
        browser.exec("return document.querySelectorAll('#latency tbody tr').length;");
    let png = browser.screenshot();
    drop(browser);
    let artefacts = repo_root().join("target").join("test-artifacts");
    std::fs::create_dir_all(&artefacts).unwrap();
    std::fs::write(artefacts.join("webview.png"), &png).unwrap();
    let shot = image::load_from_memory(&png)
        .expect("the screenshot is a PNG")
        .to_rgb8();

    succeeded(child.wait_with_output().unwrap());
    assert!(
        global_rows.as_u64().unwrap_or(0) >= 1,
        "no global track listed"
    );
    assert!(latency_rows.as_u64().unwrap_or(0) >= 3, "no latency listed");
    let overlay = |x: i64, y: i64| {
        if x < 0 || y < 0 || x >= shot.width() as i64 || y >= shot.height() as i64 {
            return false;
        }
        let p = shot.get_pixel(x as u32, y as u32).0;
        let (max, min) = (
            *p.iter().max().unwrap() as i32,
            *p.iter().min().unwrap() as i32,
        );
        max - min >= 100
    };
    for cam in shown.as_array().expect("tiles") {
        let c = cam["camera"].as_u64().unwrap();
        let seq = cam["seq"].as_u64().unwrap();
        let (fw, fh) = cam["size"]
            .as_str()
            .and_then(|s| s.split_once('x'))
            .map(|(a, b)| (a.parse::<f64>().unwrap(), b.parse::<f64>().unwrap()))
            .expect("frame size");
        let (x0, y0) = (cam["x"].as_f64().unwrap(), cam["y"].as_f64().unwrap());
        let (sx, sy) = (
            cam["w"].as_f64().unwrap() / fw,
            cam["h"].as_f64().unwrap() / fh,
        );
        // The drawn overlays are a small part of the picture.
        let (mut lit, mut all) = (0u64, 0u64);
        for y in (y0 as i64..(y0 + cam["h"].as_f64().unwrap()) as i64).step_by(2) {
            for x in (x0 as i64..(x0 + cam["w"].as_f64().unwrap()) as i64).step_by(2) {
                all += 1;
                lit += overlay(x, y) as u64;
            }
        }
        assert!(
            all > 1000 && lit * 5 < all,
            "camera {c}: {lit} of {all} pixels coloured"
        );
        let truth = truth_boxes(&run_dir.join("gt").join(format!("cam{c}.txt")), seq + 1);
        assert!(
            !truth.is_empty(),
            "camera {c}: no ground truth at frame {seq}"
        );
        // A box is drawn around a target: coloured pixels within 10 px of its centre.
        let boxed = truth
            .iter()
            .filter(|b| {
                let cx = x0 + (b[0] + b[2] / 2.0) * sx;
                let cy = y0 + (b[1] + b[3] / 2.0) * sy;
                (-10..=10).any(|dy| (-10..=10).any(|dx| overlay(cx as i64 + dx, cy as i64 + dy)))
            })
            .count();
        assert!(
            boxed >= 1,
            "camera {c}: no drawn box at any of the {} targets of frame {seq} (screenshot in {})",
            truth.len(),
            artefacts.join("webview.png").display()
        );
        eprintln!(
            "camera {c}: frame {seq}, {boxed} of {} targets boxed, {lit}/{all} coloured",
            truth.len()
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

const MOSQUITTO: &str = "/usr/sbin/mosquitto";
const MOSQUITTO_SUB: &str = "/usr/bin/mosquitto_sub";

/// A Mosquitto broker on loopback `port` (anonymous, no persistence).
fn start_broker(dir: &std::path::Path, port: u16) -> std::process::Child {
    start_broker_with(dir, port, None)
}

/// A Mosquitto broker on loopback `port`, no persistence; with `login`
/// (user, password) it admits that user only.
fn start_broker_with(
    dir: &std::path::Path,
    port: u16,
    login: Option<(&str, &str)>,
) -> std::process::Child {
    let conf = dir.join("mosquitto.conf");
    let access = match login {
        None => "allow_anonymous true\n".to_string(),
        Some((user, password)) => {
            let file = dir.join("mosquitto.passwd");
            let st = std::process::Command::new("/usr/bin/mosquitto_passwd")
                .args(["-c", "-b"])
                .arg(&file)
                .args([user, password])
                .status()
                .expect("mosquitto_passwd runs");
            assert!(st.success(), "mosquitto_passwd failed");
            format!("allow_anonymous false\npassword_file {}\n", file.display())
        }
    };
    std::fs::write(
        &conf,
        format!("listener {port} 127.0.0.1\n{access}persistence false\n"),
    )
    .unwrap();
    let child = std::process::Command::new(MOSQUITTO)
        .arg("-c")
        .arg(&conf)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("mosquitto starts");
    let t0 = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "mosquitto did not listen"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    child
}

/// `mosquitto_sub -v` on every skywatch and discovery topic, into `out`.
fn start_subscriber(port: u16, out: &std::path::Path) -> std::process::Child {
    let child = std::process::Command::new(MOSQUITTO_SUB)
        .args(["-h", "127.0.0.1", "-p", &port.to_string(), "-v", "-q", "1"])
        .args(["-t", "skywatch/#", "-t", "homeassistant/#"])
        .stdout(std::fs::File::create(out).unwrap())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("mosquitto_sub starts");
    std::thread::sleep(Duration::from_millis(300));
    child
}

/// (topic, payload) lines a subscriber received.
fn received(path: &std::path::Path) -> Vec<(String, String)> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .filter_map(|l| l.split_once(' '))
        .map(|(t, p)| (t.to_string(), p.to_string()))
        .collect()
}

/// A certificate authority made with openssl in `dir`, and certificates it
/// signed: one for the broker at 127.0.0.1, one for a client.
struct TlsFiles {
    ca: PathBuf,
    server_cert: PathBuf,
    server_key: PathBuf,
    client_cert: PathBuf,
    client_key: PathBuf,
}

fn tls_files(dir: &std::path::Path, tag: &str) -> TlsFiles {
    let f = |n: &str| dir.join(format!("{tag}-{n}"));
    let p = |p: &PathBuf| p.to_str().unwrap().to_string();
    let openssl = |args: &[&str]| {
        let out = std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl runs");
        assert!(
            out.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let (ca, ca_key) = (f("ca.pem"), f("ca.key"));
    let subject = format!("/CN=skywatch test {tag} CA");
    openssl(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-days",
        "2",
        "-subj",
        &subject,
        "-keyout",
        &p(&ca_key),
        "-out",
        &p(&ca),
    ]);
    // A key and a certificate signed by the authority, with these extensions.
    let issue = |name: &str, cn: &str, ext: &str| -> (PathBuf, PathBuf) {
        let (cert, key, csr, cnf) = (
            f(&format!("{name}.pem")),
            f(&format!("{name}.key")),
            f(&format!("{name}.csr")),
            f(&format!("{name}.cnf")),
        );
        openssl(&[
            "req",
            "-newkey",
            "rsa:2048",
            "-nodes",
            "-subj",
            cn,
            "-keyout",
            &p(&key),
            "-out",
            &p(&csr),
        ]);
        std::fs::write(&cnf, ext).unwrap();
        openssl(&[
            "x509",
            "-req",
            "-in",
            &p(&csr),
            "-CA",
            &p(&ca),
            "-CAkey",
            &p(&ca_key),
            "-CAcreateserial",
            "-days",
            "2",
            "-extfile",
            &p(&cnf),
            "-out",
            &p(&cert),
        ]);
        // mosquitto started as root reads them as its own user.
        for file in [&cert, &key] {
            std::fs::set_permissions(file, std::os::unix::fs::PermissionsExt::from_mode(0o644))
                .unwrap();
        }
        (cert, key)
    };
    let (server_cert, server_key) = issue(
        "server",
        "/CN=127.0.0.1",
        "subjectAltName=IP:127.0.0.1,DNS:localhost\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth\n",
    );
    let (client_cert, client_key) = issue(
        "client",
        "/CN=skywatch-edge",
        "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=clientAuth\n",
    );
    std::fs::set_permissions(&ca, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    TlsFiles {
        ca,
        server_cert,
        server_key,
        client_cert,
        client_key,
    }
}

#[test]
fn events_reach_a_tls_broker_whose_certificate_the_configured_authority_signed_and_that_accepts_the_client_certificate(
) {
    let _g = serial();
    let dir = temp_dir("mqtt-tls");
    let port = free_port();
    let runs = dir.join("runs");
    let site = tls_files(&dir, "site");
    let other = tls_files(&dir, "other");
    let conf = dir.join("mosquitto-tls.conf");
    std::fs::write(
        &conf,
        format!(
            "listener {port} 127.0.0.1\ncafile {}\ncertfile {}\nkeyfile {}\nrequire_certificate true\nallow_anonymous true\npersistence false\n",
            site.ca.display(), site.server_cert.display(), site.server_key.display()
        ),
    )
    .unwrap();
    let mut broker = std::process::Command::new(MOSQUITTO)
        .arg("-c")
        .arg(&conf)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("mosquitto starts");
    let t0 = std::time::Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "mosquitto did not listen"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let heard = dir.join("sub.txt");
    let mut sub = std::process::Command::new(MOSQUITTO_SUB)
        .args(["-h", "127.0.0.1", "-p", &port.to_string(), "-v", "-q", "1"])
        .arg("--cafile")
        .arg(&site.ca)
        .arg("--cert")
        .arg(&site.client_cert)
        .arg("--key")
        .arg(&site.client_key)
        .args(["-t", "skywatch/#"])
        .stdout(std::fs::File::create(&heard).unwrap())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("mosquitto_sub starts");
    std::thread::sleep(Duration::from_millis(300));
    let run = |name: &str, ca_file: &std::path::Path, client: Option<&TlsFiles>| -> PathBuf {
        let client = client
            .map(|c| {
                format!(
                    "client_cert = \"{}\"\nclient_key = \"{}\"\n",
                    c.client_cert.display(),
                    c.client_key.display()
                )
            })
            .unwrap_or_default();
        let cfg = write_config(
            &dir,
            &synthetic_config(
                name,
                6,
                2,
                &runs.join(name),
                &format!(
                    "[classifier]\nenabled = false\n\n[mqtt]\nenabled = true\nbroker = \"mqtts://127.0.0.1:{port}\"\nca_file = \"{}\"\n{client}site = \"{name}\"\n",
                    ca_file.display()
                ),
            ),
        );
        succeeded(run_launcher(&["run", cfg.to_str().unwrap()]));
        find_run_dir(&runs.join(name), Duration::from_secs(1)).expect("run folder")
    };
    // A broker certificate the configured authority did not sign: refused,
    // retried, and the pipeline runs on. Then the right authority but no client
    // certificate, which this broker demands; then both.
    let refused = run("refused", &other.ca, Some(&site));
    let anonymous = run("anonymous", &site.ca, None);
    let accepted = run("accepted", &site.ca, Some(&site));
    std::thread::sleep(Duration::from_millis(500));
    let _ = sub.kill();
    let _ = sub.wait();
    kill(broker.id(), libc::SIGTERM);
    let _ = broker.wait();
    let msgs = received(&heard);
    assert_eq!(stage_counter(&refused, "mqtt", "connects"), 0);
    let log = std::fs::read_to_string(refused.join("logs/mqtt.log")).unwrap_or_default();
    assert!(
        log.to_lowercase().contains("certificate") && log.contains("retrying"),
        "no certificate error in the log:\n{log}"
    );
    assert!(msgs
        .iter()
        .all(|(t, _)| !t.starts_with("skywatch/refused/")));
    assert!(
        read_summary(&refused)["cameras"][0]["frames_processed"]
            .as_u64()
            .unwrap()
            > 100
    );
    assert_eq!(stage_counter(&anonymous, "mqtt", "connects"), 0);
    let log = std::fs::read_to_string(anonymous.join("logs/mqtt.log")).unwrap_or_default();
    assert!(log.contains("retrying"), "{log}");
    assert!(msgs
        .iter()
        .all(|(t, _)| !t.starts_with("skywatch/anonymous/")));
    // The authority that signed it and a client certificate: online and object
    // events, over mutual TLS.
    assert!(stage_counter(&accepted, "mqtt", "connects") >= 1);
    assert!(msgs
        .iter()
        .any(|(t, p)| t == "skywatch/accepted/available" && p == "online"));
    assert!(
        msgs.iter()
            .any(|(t, p)| t == "skywatch/accepted/events" && p.contains("\"type\":\"new\"")),
        "no event over TLS: {msgs:?}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn object_events_and_alerts_reach_a_real_mqtt_broker_and_the_stage_reconnects_after_it_restarts() {
    assert!(
        std::path::Path::new(MOSQUITTO).exists() && std::path::Path::new(MOSQUITTO_SUB).exists(),
        "mosquitto and mosquitto-clients are missing (./launch/skywatch test installs them)"
    );
    let _g = serial();
    let dir = temp_dir("mqtt");
    let port = free_port();
    let runs = dir.join("runs");
    let mut broker = start_broker(&dir, port);
    let first = dir.join("sub1.txt");
    let mut sub1 = start_subscriber(port, &first);
    // Alerts on aircraft at a low bar, so that a short run raises some.
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "mqtt",
            18,
            2,
            &runs,
            &format!(
                "[alerts]\nclass = \"aircraft\"\nmin_prob = 0.3\nmin_votes = 1\n\n[mqtt]\nenabled = true\nbroker = \"127.0.0.1:{port}\"\nsite = \"fence\"\nupdate_every_s = 1.0\n"
            ),
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(20)).expect("pipeline runs");
    std::thread::sleep(Duration::from_secs(6));
    // The broker goes away for 1.5 s and comes back empty (no persistence).
    kill(broker.id(), libc::SIGTERM);
    let _ = broker.wait();
    let _ = sub1.kill();
    let _ = sub1.wait();
    std::thread::sleep(Duration::from_millis(1500));
    let mut broker = start_broker(&dir, port);
    let second = dir.join("sub2.txt");
    let mut sub2 = start_subscriber(port, &second);
    succeeded(child.wait_with_output().unwrap());
    std::thread::sleep(Duration::from_millis(500));
    let _ = sub2.kill();
    let _ = sub2.wait();
    kill(broker.id(), libc::SIGTERM);
    let _ = broker.wait();

    let (a, b) = (received(&first), received(&second));
    let base = "skywatch/fence";
    let on = |msgs: &[(String, String)], topic: &str| -> Vec<String> {
        msgs.iter()
            .filter(|(t, _)| t == topic)
            .map(|(_, p)| p.clone())
            .collect()
    };
    // Before the outage: online, discovery, lifecycle events with global ids.
    assert_eq!(
        on(&a, &format!("{base}/available"))
            .first()
            .map(|s| s.as_str()),
        Some("online")
    );
    for class in ["aircraft", "drone", "bird", "cloud", "unknown", "all"] {
        let cfg = on(
            &a,
            &format!("homeassistant/sensor/skywatch_fence_{class}/config"),
        );
        let v: serde_json::Value = serde_json::from_str(cfg.first().expect("discovery config"))
            .expect("discovery config is JSON");
        assert_eq!(v["state_topic"], format!("{base}/objects/{class}"));
        assert_eq!(v["availability_topic"], format!("{base}/available"));
    }
    // Per camera too (Frigate's `<camera>/<object>` counts), and a drone
    // occupancy sensor for the site and each camera.
    for scope in ["", "_cam0", "_cam1"] {
        let topic = format!("homeassistant/binary_sensor/skywatch_fence{scope}_drone/config");
        let v: serde_json::Value =
            serde_json::from_str(on(&a, &topic).first().expect("drone sensor discovery"))
                .expect("discovery config is JSON");
        assert_eq!(v["device_class"], "occupancy");
        let state = v["state_topic"].as_str().unwrap().to_string();
        let states = on(&a, &state);
        assert!(
            !states.is_empty() && states.iter().all(|p| p == "ON" || p == "OFF"),
            "{state}: {states:?}"
        );
    }
    for cam in ["cam0", "cam1"] {
        let counts = on(&a, &format!("{base}/cameras/{cam}/objects/all"));
        assert!(
            counts.iter().any(|n| n.parse::<u32>().unwrap() > 0),
            "{cam} never saw an object: {counts:?}"
        );
    }
    let events = |msgs: &[(String, String)]| -> Vec<serde_json::Value> {
        on(msgs, &format!("{base}/events"))
            .iter()
            .map(|p| serde_json::from_str(p).expect("event is JSON"))
            .collect()
    };
    let (ev1, ev2) = (events(&a), events(&b));
    let new: std::collections::HashSet<String> = ev1
        .iter()
        .chain(&ev2)
        .filter(|e| e["type"] == "new")
        .map(|e| e["id"].as_str().unwrap().to_string())
        .collect();
    assert!(new.len() >= 3, "only {} new objects: {ev1:?}", new.len());
    assert!(ev1
        .iter()
        .all(|e| e["global_id"].as_u64().is_some() && e["site"] == "fence"));
    // Frigate's event fields, and the cameras by name.
    for e in &ev1 {
        let names: Vec<&str> = e["camera_names"]
            .as_array()
            .unwrap()
            .iter()
            .map(|n| n.as_str().unwrap())
            .collect();
        assert!(
            !names.is_empty() && names.iter().all(|n| *n == "cam0" || *n == "cam1"),
            "{e}"
        );
        assert!(e["start_time"].as_f64().unwrap() > 1.6e9, "{e}");
        assert!(e["label"].is_string(), "{e}");
        assert_eq!(e["end_time"].is_null(), e["type"] != "end", "{e}");
    }
    assert!(ev1.iter().any(|e| e["type"] == "update"), "no update event");
    // After the broker came back: the stage reconnected and announced itself again.
    let avail2 = on(&b, &format!("{base}/available"));
    assert_eq!(
        avail2.first().map(|s| s.as_str()),
        Some("online"),
        "{avail2:?}"
    );
    assert_eq!(
        avail2.last().map(|s| s.as_str()),
        Some("offline"),
        "{avail2:?}"
    );
    assert!(
        !on(&b, "homeassistant/sensor/skywatch_fence_all/config").is_empty(),
        "discovery not published again after the reconnect"
    );
    assert!(ev2
        .iter()
        .any(|e| e["type"] == "new" || e["type"] == "update"));
    // Every object still live at the stop ends, and the counts fall to zero.
    let ended: std::collections::HashSet<&str> = ev1
        .iter()
        .chain(&ev2)
        .filter(|e| e["type"] == "end")
        .map(|e| e["id"].as_str().unwrap())
        .collect();
    assert!(!ended.is_empty());
    assert_eq!(
        on(&b, &format!("{base}/objects/all"))
            .last()
            .map(|s| s.as_str()),
        Some("0")
    );
    assert!(stage_counter(&run_dir, "mqtt", "connects") >= 2);
    // Alerts: each one the monitor raised and no other.
    let alerts: Vec<serde_json::Value> = on(&a, &format!("{base}/alerts"))
        .iter()
        .chain(on(&b, &format!("{base}/alerts")).iter())
        .map(|p| serde_json::from_str(p).expect("alert is JSON"))
        .collect();
    assert!(!alerts.is_empty(), "no alert reached the broker");
    let log = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap();
    let raised: std::collections::HashSet<u64> = log
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["event"] == "alert")
        .filter_map(|v| v["global_id"].as_u64())
        .collect();
    for a in &alerts {
        assert_eq!(a["class"], "aircraft");
        let g = a["global_id"].as_u64().expect("a global id");
        assert!(
            raised.contains(&g),
            "alert for G{g} the monitor did not raise"
        );
    }
    eprintln!(
        "mqtt: {} messages before the outage, {} after; {} objects, {} alerts",
        a.len(),
        b.len(),
        new.len(),
        alerts.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_central_zenoh_peer_receives_the_object_events_and_alerts_of_an_edge_bridge_and_can_query_its_objects(
) {
    use zenoh::Wait;
    let _g = serial();
    let dir = temp_dir("bridge");
    let port = free_port();
    let runs = dir.join("runs");
    // The central site: a Zenoh peer listening on loopback, no scouting.
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"peer\"").unwrap();
    zc.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))
        .unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    let central = zenoh::open(zc).wait().expect("central Zenoh peer opens");
    let sub = central
        .declare_subscriber("skywatch/**")
        .wait()
        .expect("subscriber");
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "bridge",
            14,
            2,
            &runs,
            &format!(
                "[alerts]\nclass = \"aircraft\"\nmin_prob = 0.3\nmin_votes = 1\n\n[bridge]\nenabled = true\nconnect = [\"tcp/127.0.0.1:{port}\"]\nsite = \"yard\"\n"
            ),
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(20)).expect("pipeline runs");
    std::thread::sleep(Duration::from_secs(7));
    // A late joiner asks for the live objects.
    let replies = central
        .get("skywatch/yard/objects")
        .timeout(Duration::from_secs(5))
        .wait()
        .expect("query sent");
    let mut state: Vec<serde_json::Value> = Vec::new();
    while let Ok(r) = replies.recv() {
        let sample = r.result().expect("a reply, not an error");
        let text = sample.payload().try_to_string().unwrap().to_string();
        state = serde_json::from_str(&text).expect("state is a JSON array");
    }
    succeeded(child.wait_with_output().unwrap());
    std::thread::sleep(Duration::from_millis(300));
    let mut got: Vec<(String, serde_json::Value)> = Vec::new();
    while let Ok(Some(s)) = sub.try_recv() {
        let text = s.payload().try_to_string().unwrap().to_string();
        got.push((
            s.key_expr().as_str().to_string(),
            serde_json::from_str(&text).expect("payload is JSON"),
        ));
    }
    let _ = central.close().wait();
    assert!(!state.is_empty(), "the objects query answered nothing");
    assert!(state
        .iter()
        .all(|o| o["type"] == "state" && o["site"] == "yard"));
    let events: Vec<&serde_json::Value> = got
        .iter()
        .filter(|(k, _)| k == "skywatch/yard/events")
        .map(|(_, v)| v)
        .collect();
    let alerts: Vec<&serde_json::Value> = got
        .iter()
        .filter(|(k, _)| k == "skywatch/yard/alerts")
        .map(|(_, v)| v)
        .collect();
    assert!(
        got.iter().all(|(k, _)| k.starts_with("skywatch/yard/")),
        "unexpected keys"
    );
    let ids = |step: &str| -> std::collections::HashSet<String> {
        events
            .iter()
            .filter(|e| e["type"] == step)
            .map(|e| e["id"].as_str().unwrap().to_string())
            .collect()
    };
    let (new, ended) = (ids("new"), ids("end"));
    assert!(new.len() >= 3, "only {} new objects", new.len());
    // Every object that began also ended (at the latest when the stage stopped).
    assert_eq!(new, ended, "objects that began and ended differ");
    // The queried objects are among those announced.
    for o in &state {
        assert!(
            new.contains(o["id"].as_str().unwrap()),
            "unknown object {o}"
        );
    }
    assert!(!alerts.is_empty(), "no alert crossed the bridge");
    assert_eq!(
        alerts.len() as u64,
        stage_counter(&run_dir, "monitor", "alerts"),
        "alerts forwarded differ from those raised"
    );
    eprintln!(
        "bridge: {} events ({} objects), {} alerts, {} objects in the query",
        events.len(),
        new.len(),
        alerts.len(),
        state.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn render_writes_an_annotated_video_per_camera_with_boxes_on_the_tracks_and_a_paths_picture() {
    let _g = serial();
    let dir = temp_dir("render");
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &synthetic_config("render", 6, 2, &runs, "[classifier]\nenabled = false\n"),
    );
    let (run_dir, _) = finished_run(run_launcher(&["run", cfg.to_str().unwrap()]), &runs);
    let v = launcher_json(&[
        "render",
        run_dir.to_str().unwrap(),
        "--width",
        "640",
        "--json",
    ]);
    let cams = v.as_array().expect("one entry per camera");
    assert_eq!(cams.len(), 2);
    for c in cams {
        let cam = c["camera"].as_u64().unwrap();
        let frames = c["frames"].as_u64().unwrap();
        assert!(frames >= 150, "camera {cam}: {frames} frames");
        assert!(c["tracks"].as_u64().unwrap() >= 2);
        let video = c["video"].as_str().expect("a video");
        let probe = std::process::Command::new("ffprobe")
            .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
            .args([
                "-show_entries",
                "stream=width,height,nb_read_frames,codec_name",
                "-of",
                "csv=p=0",
            ])
            .arg(video)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&probe.stdout).trim().to_string();
        assert_eq!(text, format!("h264,640,360,{frames}"), "camera {cam}");
        // A frame of the video carries a box where the result file has a track.
        let mot =
            std::fs::read_to_string(run_dir.join("mot").join(format!("cam{cam}.txt"))).unwrap();
        let row: Vec<f64> = mot
            .lines()
            .map(|l| {
                l.split(',')
                    .filter_map(|x| x.parse().ok())
                    .collect::<Vec<f64>>()
            })
            .find(|r| r[0] >= 60.0)
            .expect("a track after two seconds");
        let png = dir.join(format!("f{cam}.png"));
        let st = std::process::Command::new("ffmpeg")
            .args(["-loglevel", "error", "-y", "-i", video, "-vf"])
            .arg(format!("select=eq(n\\,{})", row[0] as u64 - 1))
            .args(["-frames:v", "1"])
            .arg(&png)
            .status()
            .unwrap();
        assert!(st.success());
        let img = image::open(&png).unwrap().to_rgb8();
        let s = 640.0 / 1280.0;
        let (cx, cy) = (
            ((row[2] + row[4] / 2.0) * s) as i64,
            ((row[3] + row[5] / 2.0) * s) as i64,
        );
        let coloured = (-8..=8)
            .flat_map(|dy| (-8..=8).map(move |dx| (cx + dx, cy + dy)))
            .filter(|&(x, y)| x >= 0 && y >= 0 && x < 640 && y < 360)
            .filter(|&(x, y)| {
                let p = img.get_pixel(x as u32, y as u32).0;
                let (mx, mn) = (
                    *p.iter().max().unwrap() as i32,
                    *p.iter().min().unwrap() as i32,
                );
                mx - mn >= 80
            })
            .count();
        assert!(
            coloured > 0,
            "camera {cam}: no box drawn around the track of frame {}",
            row[0]
        );
        let paths = image::open(c["paths"].as_str().unwrap()).unwrap().to_rgb8();
        assert_eq!((paths.width(), paths.height()), (640, 360));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_killed_web_view_is_restarted_and_serves_again_and_one_whose_port_is_taken_leaves_the_pipeline_running(
) {
    let _g = serial();
    let dir = temp_dir("webview-faults");
    let runs = dir.join("runs");
    let port = free_port();
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "wvfault",
            10,
            2,
            &runs,
            &format!("[classifier]\nenabled = false\n\n[webview]\nenabled = true\nlisten = \"127.0.0.1:{port}\"\n"),
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    let first = stage_pid(&run_dir, "webview", Duration::from_secs(15)).expect("web view runs");
    stage_pid(&run_dir, "capture-1", Duration::from_secs(15)).expect("pipeline runs");
    std::thread::sleep(Duration::from_secs(2));
    assert!(get(port, "/state.json").0.starts_with("HTTP/1.1 200"));
    kill(first, libc::SIGKILL);
    // A new instance binds the same port and serves live pictures again.
    let t0 = std::time::Instant::now();
    let served = loop {
        // Connections that race the killed instance's end are refused or reset.
        let ok = skywatch_http::get(&format!("127.0.0.1:{port}"), "/frame/0.jpg")
            .is_ok_and(|(code, body)| code == 200 && body.starts_with(&[0xff, 0xd8]));
        if ok || t0.elapsed() > Duration::from_secs(5) {
            break ok;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(served, "the restarted web view did not serve within 5 s");
    let second = stage_pid(&run_dir, "webview", Duration::from_secs(1)).expect("a new instance");
    assert_ne!(first, second);
    succeeded(child.wait_with_output().unwrap());
    let s = read_summary(&run_dir);
    let wv = summary_process(&s, "webview");
    assert_eq!(wv["restarts"], 1, "{wv}");
    assert!(s["cameras"][0]["idf1"].as_f64().unwrap_or(0.0) > 0.5, "{s}");

    // A port another program holds: the stage says so and is not restarted;
    // the pipeline runs on.
    let holder = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let taken = holder.local_addr().unwrap().port();
    let runs2 = dir.join("runs2");
    let cfg2 = write_config(
        &dir,
        &synthetic_config(
            "wvtaken",
            5,
            1,
            &runs2,
            &format!("[classifier]\nenabled = false\n\n[webview]\nenabled = true\nlisten = \"127.0.0.1:{taken}\"\n"),
        ),
    );
    let (_, s2) = finished_run(run_launcher(&["run", cfg2.to_str().unwrap()]), &runs2);
    let wv2 = summary_process(&s2, "webview");
    assert_eq!(wv2["restarts"], 0, "{wv2}");
    assert!(
        wv2["failed"]
            .as_str()
            .unwrap_or("")
            .contains("cannot start"),
        "{wv2}"
    );
    assert!(
        s2["cameras"][0]["frames_processed"].as_u64().unwrap_or(0) > 100,
        "{s2}"
    );
    drop(holder);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Milliseconds one `GET path` on loopback took, with its status code.
fn timed_get(port: u16, path: &str) -> (u16, f64) {
    let t = std::time::Instant::now();
    let code = skywatch_http::get(&format!("127.0.0.1:{port}"), path)
        .map(|(c, _)| c)
        .unwrap_or(0);
    (code, t.elapsed().as_secs_f64() * 1e3)
}

/// Clients that hold, drip-feed or flood a port until `stop`: `idle` connections
/// that send nothing (reopened when the server closes them), three that send one
/// byte every 1.5 s, and one request head of 10 MB.
fn hostile_clients(
    port: u16,
    idle: usize,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Vec<std::thread::JoinHandle<()>> {
    use std::sync::atomic::Ordering;
    let mut threads = Vec::new();
    let s = stop.clone();
    threads.push(std::thread::spawn(move || {
        let mut held: Vec<std::net::TcpStream> = Vec::new();
        while !s.load(Ordering::SeqCst) {
            // Drop the ones the server closed, open new ones in their place.
            held.retain(|mut c| {
                let mut b = [0u8; 1];
                c.set_nonblocking(true).is_ok()
                    && c.read(&mut b)
                        .is_err_and(|e| e.kind() == std::io::ErrorKind::WouldBlock)
            });
            while held.len() < idle {
                match std::net::TcpStream::connect(("127.0.0.1", port)) {
                    Ok(c) => held.push(c),
                    Err(_) => break,
                }
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }));
    for _ in 0..3 {
        let s = stop.clone();
        threads.push(std::thread::spawn(move || {
            while !s.load(Ordering::SeqCst) {
                let Ok(mut c) = std::net::TcpStream::connect(("127.0.0.1", port)) else {
                    std::thread::sleep(Duration::from_millis(100));
                    continue;
                };
                for b in b"GET /metrics HTTP/1.1\r\nHost: x\r\n\r\n" {
                    if s.load(Ordering::SeqCst) || c.write_all(&[*b]).is_err() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(1500));
                }
            }
        }));
    }
    threads.push(std::thread::spawn(move || {
        if let Ok(mut c) = std::net::TcpStream::connect(("127.0.0.1", port)) {
            let _ = c.write_all(b"GET / HTTP/1.1\r\nX-Fill: ");
            let chunk = vec![b'a'; 64 * 1024];
            for _ in 0..160 {
                if c.write_all(&chunk).is_err() {
                    break;
                }
            }
        }
    }));
    threads
}

#[test]
fn idle_dripping_and_flooding_http_clients_neither_restart_a_stage_nor_hold_up_the_answers() {
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    let _g = serial();
    let dir = temp_dir("http-hostile");
    let (mport, wport) = (free_port(), free_port());
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &synthetic_config(
            "http-hostile",
            24,
            2,
            &runs,
            &format!(
                "[classifier]\nenabled = false\n\n[metrics]\nenabled = true\nlisten = \"127.0.0.1:{mport}\"\n\n[webview]\nenabled = true\nlisten = \"127.0.0.1:{wport}\"\n"
            ),
        ),
    );
    let child = spawn_launcher(&["run", cfg.to_str().unwrap()]);
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "webview", Duration::from_secs(15)).expect("web view runs");
    stage_pid(&run_dir, "metrics", Duration::from_secs(15)).expect("metrics runs");
    std::thread::sleep(Duration::from_secs(2));
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = hostile_clients(mport, 40, stop.clone());
    threads.extend(hostile_clients(wport, 40, stop.clone()));
    // Probes of both ports while the hostile clients run, longer than the
    // supervisor's hang deadline.
    let mut ms = Vec::new();
    let start = std::time::Instant::now();
    while start.elapsed() < Duration::from_secs(8) {
        for (port, path) in [(mport, "/metrics"), (wport, "/"), (wport, "/state.json")] {
            let (code, t) = timed_get(port, path);
            assert_eq!(code, 200, "{path} on {port} while clients hold connections");
            ms.push(t);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // 200 clients at once on each port: every one is answered.
    for port in [mport, wport] {
        let burst: Vec<_> = (0..200)
            .map(|_| std::thread::spawn(move || timed_get(port, "/metrics")))
            .collect();
        let codes: Vec<u16> = burst.into_iter().map(|t| t.join().unwrap().0).collect();
        let ok = codes.iter().filter(|c| matches!(c, 200 | 404)).count();
        assert_eq!(ok, 200, "port {port}: {codes:?}");
    }
    stop.store(true, Ordering::SeqCst);
    for t in threads {
        let _ = t.join();
    }
    ms.sort_by(f64::total_cmp);
    eprintln!(
        "http under hostile clients: {} probes, p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms",
        ms.len(),
        ms[ms.len() / 2],
        ms[(ms.len() * 99 / 100).min(ms.len() - 1)],
        ms[ms.len() - 1]
    );
    let (run_dir, s) = finished_run(child.wait_with_output().unwrap(), &runs);
    for stage in ["metrics", "webview"] {
        assert_eq!(summary_process(&s, stage)["restarts"], 0, "{stage}: {s}");
    }
    let events = std::fs::read_to_string(run_dir.join("events.jsonl")).unwrap_or_default();
    assert!(!events.contains("stage_hung"), "{events}");
    // The servers counted what they refused or timed out.
    assert!(stage_counter(&run_dir, "metrics", "http_timed_out") > 0);
    assert!(stage_counter(&run_dir, "webview", "bad_requests") > 0);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every file under `dir` whose bytes contain `needle`.
fn files_containing(dir: &std::path::Path, needle: &str) -> Vec<std::path::PathBuf> {
    let mut found = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).into_iter().flatten().flatten() {
            let p = e.path();
            if p.is_dir() {
                todo.push(p);
            } else if std::fs::read(&p)
                .map(|b| b.windows(needle.len()).any(|w| w == needle.as_bytes()))
                .unwrap_or(false)
            {
                found.push(p);
            }
        }
    }
    found
}

#[test]
fn camera_and_broker_passwords_are_used_but_never_written_to_the_run_folder_or_the_logs() {
    let _g = serial();
    let dir = temp_dir("secrets");
    let runs = dir.join("runs");
    let (rtsp_port, mqtt_port) = (free_port(), free_port());
    let cam_pw = "rtsp-Hunter2-secret";
    let mqtt_pw = "mqtt-Hunter2-secret";
    let mut camera = start_rtsp_server(rtsp_port, Some(&format!("viewer:{cam_pw}")));
    let mut broker = start_broker_with(&dir, mqtt_port, Some(("skywatch", mqtt_pw)));
    // The camera password comes from the environment through a placeholder; the
    // broker password is written out in the file, as a user might.
    let cfg = write_config(
        &dir,
        &format!(
            r#"
[pipeline]
name = "secrets"
seconds = 10
runs_dir = "{}"

[classifier]
enabled = false

[mqtt]
enabled = true
broker = "127.0.0.1:{mqtt_port}"
username = "skywatch"
password = "{mqtt_pw}"

[[camera]]
id = 0
name = "east fence"
source = "video"
path = "rtsp://viewer:{{SKYWATCH_FENCE_PASSWORD}}@127.0.0.1:{rtsp_port}/cam"
reopen = true
"#,
            runs.display()
        ),
    );
    let out = launcher_command(&["run", cfg.to_str().unwrap()])
        .env("SKYWATCH_FENCE_PASSWORD", cam_pw)
        .output()
        .expect("launcher starts");
    let _ = camera.kill();
    let _ = camera.wait();
    kill(broker.id(), libc::SIGTERM);
    let _ = broker.wait();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let out = succeeded(out);
    let run_dir = find_run_dir(&runs, Duration::from_secs(1)).expect("run folder");
    // Both credentials worked: frames came through the camera that asks for
    // its password, and the MQTT stage logged in to the broker that asks for one.
    let s = read_summary(&run_dir);
    let frames = s["cameras"][0]["frames_processed"].as_u64().unwrap();
    assert!(frames > 100, "{frames} frames from the camera");
    assert!(
        stage_counter(&run_dir, "mqtt", "connects") >= 1,
        "the MQTT stage never logged in"
    );
    // The user is told to move the written-out password out of the file.
    assert!(
        stderr.contains("SKYWATCH_MQTT_PASSWORD"),
        "no warning about the password in the file:\n{stderr}"
    );
    // Neither password is anywhere in the run folder, the launcher's output or
    // its messages; the stored configuration holds the placeholders.
    for pw in [cam_pw, mqtt_pw] {
        let files = files_containing(&run_dir, pw);
        assert!(files.is_empty(), "{pw} written to {files:?}");
        assert!(!stderr.contains(pw) && !String::from_utf8_lossy(&out.stdout).contains(pw));
    }
    let stored = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    assert!(stored.contains("{SKYWATCH_FENCE_PASSWORD}"), "{stored}");
    assert!(stored.contains("{SKYWATCH_MQTT_PASSWORD}"), "{stored}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_placeholder_without_a_value_stops_the_camera_with_a_message_naming_it() {
    let _g = serial();
    let dir = temp_dir("secrets-missing");
    let runs = dir.join("runs");
    let cfg = write_config(
        &dir,
        &format!(
            r#"
[pipeline]
name = "secrets-missing"
seconds = 4
runs_dir = "{}"

[classifier]
enabled = false

[[camera]]
id = 0
source = "video"
path = "rtsp://viewer:{{SKYWATCH_NOT_SET_ANYWHERE}}@127.0.0.1:9/cam"
"#,
            runs.display()
        ),
    );
    let out = launcher_command(&["run", cfg.to_str().unwrap()])
        .env_remove("SKYWATCH_NOT_SET_ANYWHERE")
        .output()
        .expect("launcher starts");
    let run_dir = find_run_dir(&runs, Duration::from_secs(1)).expect("run folder");
    let log = std::fs::read_to_string(run_dir.join("logs/capture-0.log")).unwrap_or_default();
    let all = format!("{log}{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        all.contains("SKYWATCH_NOT_SET_ANYWHERE") && all.contains("camera 0 path"),
        "the missing credential is not named:\n{all}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// An address of this machine that is not loopback (None on a box without one).
fn non_loopback_ip() -> Option<std::net::IpAddr> {
    let s = std::net::UdpSocket::bind("0.0.0.0:0").ok()?;
    s.connect("192.0.2.1:9").ok()?;
    let ip = s.local_addr().ok()?.ip();
    (!ip.is_loopback() && !ip.is_unspecified()).then_some(ip)
}

/// GET `path` from `ip:port` with extra header lines; the status code.
fn status_of(ip: std::net::IpAddr, port: u16, path: &str, headers: &str) -> u16 {
    let mut s = std::net::TcpStream::connect((ip, port)).expect("listener answers");
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\n{headers}\r\n").unwrap();
    let mut text = String::new();
    let _ = s.read_to_string(&mut text);
    text.split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0)
}

#[test]
fn listeners_beyond_loopback_refuse_to_start_without_a_credential_and_ask_remote_clients_for_it() {
    let _g = serial();
    let dir = temp_dir("listen-auth");
    let runs = dir.join("runs");
    let (mport, wport) = (free_port(), free_port());
    // No credential: the configuration is refused, naming the key.
    let open = write_config(
        &dir,
        &synthetic_config(
            "auth",
            5,
            1,
            &runs,
            &format!("[metrics]\nenabled = true\nlisten = \"0.0.0.0:{mport}\"\n"),
        ),
    );
    let out = run_launcher(&["run", open.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("metrics.listen") && err.contains("metrics.token"),
        "{err}"
    );
    // A placeholder whose value is not there: the stage does not start.
    let cfg = synthetic_config(
        "auth",
        12,
        1,
        &runs,
        &format!(
            "[classifier]\nenabled = false\n\n[metrics]\nenabled = true\nlisten = \"0.0.0.0:{mport}\"\ntoken = \"{{SKYWATCH_TEST_METRICS_TOKEN}}\"\n\n[webview]\nenabled = true\nlisten = \"0.0.0.0:{wport}\"\nusername = \"ops\"\npassword = \"{{SKYWATCH_TEST_WEB_PASSWORD}}\"\n"
        ),
    );
    let path = write_config(&dir, &cfg);
    let child = launcher_command(&["run", path.to_str().unwrap()])
        .env("SKYWATCH_TEST_METRICS_TOKEN", "m-token-1")
        .env("SKYWATCH_TEST_WEB_PASSWORD", "w-pass-2")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let run_dir = find_run_dir(&runs, Duration::from_secs(10)).expect("run folder");
    stage_pid(&run_dir, "metrics", Duration::from_secs(15)).expect("metrics runs");
    stage_pid(&run_dir, "webview", Duration::from_secs(15)).expect("webview runs");
    std::thread::sleep(Duration::from_secs(2));
    // Local tools need nothing.
    let lo: std::net::IpAddr = "127.0.0.1".parse().unwrap();
    assert_eq!(status_of(lo, mport, "/metrics", ""), 200);
    assert_eq!(status_of(lo, wport, "/state.json", ""), 200);
    let remote = non_loopback_ip();
    if let Some(ip) = remote {
        assert_eq!(status_of(ip, mport, "/metrics", ""), 401);
        assert_eq!(
            status_of(ip, mport, "/metrics", "Authorization: Bearer nope\r\n"),
            401
        );
        assert_eq!(
            status_of(ip, mport, "/metrics", "Authorization: Bearer m-token-1\r\n"),
            200
        );
        assert_eq!(status_of(ip, wport, "/", ""), 401);
        // base64("ops:w-pass-2")
        assert_eq!(
            status_of(
                ip,
                wport,
                "/state.json",
                "Authorization: Basic b3BzOnctcGFzcy0y\r\n"
            ),
            200
        );
    } else {
        eprintln!("no address beside loopback: the remote-client half is not run here");
    }
    succeeded(child.wait_with_output().unwrap());
    // The credentials are in no file of the run.
    for f in ["config.toml", "logs/metrics.log", "logs/webview.log"] {
        let text = std::fs::read_to_string(run_dir.join(f)).unwrap();
        assert!(
            !text.contains("m-token-1") && !text.contains("w-pass-2"),
            "{f}"
        );
    }
    if remote.is_some() {
        assert!(stage_counter(&run_dir, "metrics", "http_unauthorized") >= 2);
        assert!(stage_counter(&run_dir, "webview", "http_unauthorized") >= 1);
    }
    // Missing value: the listener refuses to start, the pipeline runs without it.
    let runs2 = dir.join("runs2");
    let cfg2 = write_config(
        &dir,
        &cfg.replace(&runs.display().to_string(), &runs2.display().to_string())
            .replace("seconds = 12", "seconds = 4"),
    );
    let out = launcher_command(&["run", cfg2.to_str().unwrap()])
        .env_remove("SKYWATCH_TEST_METRICS_TOKEN")
        .env("SKYWATCH_TEST_WEB_PASSWORD", "w-pass-2")
        .output()
        .unwrap();
    let (run2, s) = finished_run(out, &runs2);
    let m = summary_process(&s, "metrics");
    assert!(
        m["failed"]
            .as_str()
            .is_some_and(|f| f.contains("cannot start")),
        "{m}"
    );
    let log = std::fs::read_to_string(run2.join("logs/metrics.log")).unwrap();
    assert!(log.contains("SKYWATCH_TEST_METRICS_TOKEN"), "{log}");
    let _ = std::fs::remove_dir_all(&dir);
}
