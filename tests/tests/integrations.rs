//! The pipeline seen from the tools operators already run: the metrics endpoint
//! scraped over HTTP while a pipeline runs.

use std::io::{Read, Write};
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
    let published = "skywatch_frames_published_total{stage=\"capture-0\"}";
    let a = sample(&first, published).unwrap_or_else(|| panic!("no {published} in:\n{first}"));
    let p99 =
        "skywatch_latency_ms{stage=\"tracker-0\",metric=\"capture_to_tracks\",quantile=\"0.99\"}";
    let q = sample(&first, p99).unwrap_or_else(|| panic!("no {p99} in:\n{first}"));
    assert!(q > 0.0 && q < 1000.0, "p99 {q} ms");
    assert_eq!(
        sample(&first, "skywatch_stage_restarts_total{stage=\"tracker-1\"}"),
        Some(0.0)
    );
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
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The endpoint went away with the pipeline.
    assert!(std::net::TcpStream::connect(("127.0.0.1", port)).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}
