//! Unit tests of the configuration: parsing, defaults and the checks.
use super::*;

#[test]
fn broker_addresses_are_read_as_plain_tcp_or_tls_with_default_ports() {
    let e = |b: &str| MqttEndpoint::parse(b);
    assert_eq!(
        e("127.0.0.1:1883").unwrap(),
        MqttEndpoint {
            host: "127.0.0.1".into(),
            port: 1883,
            tls: false
        }
    );
    assert_eq!(
        e("mqtts://broker.lan").unwrap(),
        MqttEndpoint {
            host: "broker.lan".into(),
            port: 8883,
            tls: true
        }
    );
    assert_eq!(e("mqtt://broker.lan:1884/").unwrap().port, 1884);
    assert_eq!(e("mqtts://[::1]:8884").unwrap().host, "::1");
    for bad in ["broker.lan", "ws://b:1", "mqtts://:8883", "b:0", "b:x"] {
        assert!(e(bad).is_err(), "{bad} accepted");
    }
    let err = e("mqtts://user:secret@b:8883").unwrap_err();
    assert!(
        !err.contains("secret") && err.contains("mqtt.password"),
        "{err}"
    );
}

#[test]
fn empty_config_gives_the_four_camera_synthetic_scene_and_the_chain_of_every_camera() {
    let c = PipelineConfig::from_toml("", "x.toml").unwrap();
    assert_eq!(c.cameras().len(), 4);
    assert_eq!(c.detector, skywatch_vision::DetectorParams::default());
    assert_eq!(c.tracker, skywatch_vision::TrackerParams::default());
    assert_eq!(
        c.tracker_stage.chain,
        skywatch_vision::ChainParams::default()
    );
    // One chain for still and moving cameras: motion measured, clutter rules,
    // the slow-target difference and the model-checked sky search all on.
    let chain = &c.tracker_stage.chain;
    assert!(chain.motion_compensation && chain.zoom_roll_compensation);
    assert!(chain.clutter_texture > 0.0 && chain.still_baseline_frames > 0);
    assert!(chain.sky_search.every_frames > 0 && !c.classifier.model.is_empty());
    // Nested sections left out of a file take the same defaults.
    let partial = PipelineConfig::from_toml(
        "[tracker_stage]
max_shift_px = 32
",
        "x.toml",
    )
    .unwrap()
    .tracker_stage
    .chain;
    assert_eq!(partial.sky_search, chain.sky_search);
    assert_eq!(partial.clutter_texture, chain.clutter_texture);
}

#[test]
fn unknown_key_is_an_error_naming_the_key() {
    let e = PipelineConfig::from_toml("[detector]\nthresh_mni = 3\n", "p.toml").unwrap_err();
    let s = e.to_string();
    assert!(s.contains("p.toml") && s.contains("thresh_mni"), "{s}");
}

#[test]
fn wrong_type_is_an_error_naming_the_key() {
    let e = PipelineConfig::from_toml("[tracker]\ngate_px = \"far\"\n", "p.toml").unwrap_err();
    let s = e.to_string();
    assert!(s.contains("gate_px"), "{s}");
}

/// A value out of range in each section, and the key its error must name.
const OUT_OF_RANGE: &[(&str, &str)] = &[
        ("[tracker]\ngate_px = -1.0\n", "tracker.gate_px"),
        ("[tracker]\nsize_gate = 0.5\n", "tracker.size_gate"),
        (
            "[tracker]\nlink_gate_per_size = -1\n",
            "tracker.link_gate_per_size",
        ),
        (
            "[detector]\nthresh_min = 200\nthresh_max = 100\n",
            "detector.thresh_min",
        ),
        ("[scene]\ncameras = 0\n", "scene.cameras"),
        ("[pipeline]\nbudget_ms = 0\n", "pipeline.budget_ms"),
        ("[[camera]]\nid = 0\nsource = \"video\"\n", "camera[0].path"),
        (
            "[[camera]]\nid = 0\nsource = \"video\"\npath = \"-i evil\"\n",
            "camera[0].path",
        ),
        ("[[camera]]\nid = 1\n[[camera]]\nid = 1\n", "camera[1].id"),
        (
            "[tracker]\nconfirm_min_travel_px = -2\n",
            "tracker.confirm_min_travel_px",
        ),
        (
            "[tracker_stage]\nclutter_texture = -1\n",
            "tracker_stage.clutter_texture",
        ),
        (
            "[tracker_stage]\nclutter_min_fill = 1.5\n",
            "tracker_stage.clutter_min_fill",
        ),
        (
            "[tracker_stage]\nstill_baseline_frames = 61\n",
            "tracker_stage.still_baseline_frames",
        ),
        (
            "[tracker_stage.sky_search]\ncontrast = 0\n",
            "tracker_stage.sky_search.contrast",
        ),
        (
            "[tracker_stage.sky_search]\nmax_candidates = 100\n",
            "tracker_stage.sky_search.max_candidates",
        ),
        (
            "[tracker_stage.sky_search]\nmin_probability = 2\n",
            "tracker_stage.sky_search.min_probability",
        ),
        (
            "[tracker_stage.sky_search]\nreject_below = 0.99\n",
            "tracker_stage.sky_search.reject_below",
        ),
        (
            "[tracker_stage.sky_search]\ncontrail_head_px = -5\n",
            "tracker_stage.sky_search.contrail_head_px",
        ),
        (
            "[tracker_stage.sky_search]\ncheck_clutter_hits = 5000\n",
            "tracker_stage.sky_search.check_clutter_hits",
        ),
        (
            "[tracker_stage.boxes]\nscale = 0\n",
            "tracker_stage.boxes.scale",
        ),
        (
            "[tracker_stage.boxes]\npad_px = 1000\n",
            "tracker_stage.boxes.pad_px",
        ),
        ("[matcher]\nreid_window_s = -1\n", "matcher.reid_window_s"),
        ("[matcher]\nwindow_frames = 5\n", "matcher.window_frames"),
        ("[tracker]\nmax_tracks = 65\n", "tracker.max_tracks"),
        ("[snapshots]\ninterval_s = 0\n", "snapshots.interval_s"),
        ("[alerts]\nclass = \"kite\"\n", "alerts.class"),
        ("[retention]\nrotate_mb = 1000\n", "retention.rotate_mb"),
        (
            "[supervisor]\nrestart_backoff_ms = 0\n",
            "supervisor.restart_backoff_ms",
        ),
        ("[classifier]\nthreads = 0\n", "classifier.threads"),
        (
            "[tracker_stage.sky_search]\nevery_frames = 5\n[classifier]\nenabled = false\nmodel = \"\"\n",
            "tracker_stage.sky_search.every_frames",
        ),
        ("[scene]\ncameras = 2\n[[camera]]\nid = 3\n", "camera[0].id"),
        (
            "[[camera]]\nid = 0\nname = \"a\"\n[[camera]]\nid = 1\nname = \"a\"\n",
            "camera[1].name",
        ),
        (
            "[matcher]\nreid_gate_px_per_s = nan\n",
            "matcher.reid_gate_px_per_s",
        ),
];

#[test]
fn out_of_range_values_name_their_key() {
    for (text, key) in OUT_OF_RANGE {
        let e = PipelineConfig::from_toml(text, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{text:?} gave {e}");
    }
}

#[test]
fn bad_web_view_mqtt_and_bridge_settings_name_their_key() {
    for (text, key) in [
        ("[webview]\nlisten = \"localhost\"\n", "webview.listen"),
        ("[webview]\nfps = 0\n", "webview.fps"),
        (
            "[pipeline]\nlossless = true\n[webview]\nenabled = true\n",
            "webview.enabled",
        ),
        ("[mqtt]\nbroker = \"broker.local\"\n", "mqtt.broker"),
        ("[mqtt]\nqos = 2\n", "mqtt.qos"),
        (
            "[mqtt]\nbroker = \"mqtts://b\"\nclient_cert = \"c.pem\"\n",
            "mqtt.client_cert",
        ),
        ("[mqtt]\nca_file = \"ca.pem\"\n", "mqtt.broker"),
        ("[mqtt]\ntopic_prefix = \"sky/#\"\n", "mqtt.topic_prefix"),
        ("[mqtt]\nsite = \"a b\"\n", "mqtt.site"),
        ("[bridge]\nmode = \"router\"\n", "bridge.mode"),
        ("[bridge]\nmode = \"client\"\n", "bridge.connect"),
        (
            "[bridge]\nconnect = [\"10.0.0.5:7447\"]\n",
            "bridge.connect",
        ),
        ("[stages]\nclassifer = \"x\"\n", "classifer"),
    ] {
        let e = PipelineConfig::from_toml(text, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(key), "{text:?} gave {e}");
    }
    let c = PipelineConfig::from_toml("[mqtt]\nsite = \"\"\n[bridge]\nsite = \"yard\"\n", "p.toml")
        .unwrap();
    assert_eq!(c.site(&c.mqtt.site), "run", "pipeline.name");
    assert_eq!(c.site(&c.bridge.site), "yard");
}

#[test]
fn effective_config_round_trips_through_toml() {
    let mut c = PipelineConfig::default();
    c.scene.cameras = 2;
    c.camera.push(CameraConfig {
        id: 1,
        source: SourceKind::Video,
        path: Some("a.mp4".into()),
        pace: Pace::Fast,
        name: "east fence".into(),
        input_args: vec!["-fflags".into(), "+genpts".into()],
        ..CameraConfig::default()
    });
    let back = PipelineConfig::from_toml(&c.to_toml(), "t").unwrap();
    assert_eq!(back, c);
}

#[test]
fn written_out_passwords_are_replaced_by_placeholders_and_kept_apart() {
    let c = PipelineConfig::from_toml(
        r#"
[mqtt]
username = "sky"
password = "mqtt pw"

[[camera]]
id = 3
source = "video"
path = "rtsp://admin:s3cret@10.0.0.5:554/stream1"

[[camera]]
id = 4
source = "video"
path = "rtsp://admin:{SKYWATCH_GATE}@10.0.0.6/s"
"#,
        "t",
    )
    .unwrap();
    let (stored, values) = c.without_secrets();
    assert_eq!(
        stored.camera[0].path.as_deref(),
        Some("rtsp://admin:{SKYWATCH_CAMERA3_PASSWORD}@10.0.0.5:554/stream1")
    );
    assert_eq!(stored.camera[1].path, c.camera[1].path);
    assert_eq!(stored.mqtt.password, "{SKYWATCH_MQTT_PASSWORD}");
    assert_eq!(stored.mqtt.username, "sky");
    assert_eq!(
        values,
        vec![
            ("SKYWATCH_CAMERA3_PASSWORD".into(), "s3cret".into()),
            ("SKYWATCH_MQTT_PASSWORD".into(), "mqtt pw".into())
        ]
    );
    let text = stored.to_toml();
    assert!(
        !text.contains("s3cret") && !text.contains("mqtt pw"),
        "{text}"
    );
    // Nothing to take out of a configuration without passwords.
    assert!(stored.without_secrets().1.is_empty());
}

#[test]
fn a_key_neither_the_tracker_stage_nor_its_chain_knows_is_refused() {
    // `[tracker_stage]` holds the stage's own keys and those of the camera
    // chain (`ChainParams`), read as one section.
    let ok = PipelineConfig::from_toml(
        "[tracker_stage]\nreset_gap_frames = 3\nclutter_texture = 2\n",
        "p.toml",
    )
    .unwrap();
    assert_eq!(ok.tracker_stage.reset_gap_frames, 3);
    assert_eq!(ok.tracker_stage.chain.clutter_texture, 2.0);
    let e = PipelineConfig::from_toml("[tracker_stage]\nclutter_texure = 2\n", "p.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("p.toml") && e.contains("clutter_texure"), "{e}");
}

#[test]
fn an_out_of_range_scene_value_names_its_key_and_says_why() {
    let e = PipelineConfig::from_toml("[scene]\nfps = 0\n", "p.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("scene.fps") && e.contains("(0, 240]"), "{e}");
}

#[test]
fn one_value_set_by_its_dotted_key_is_checked_like_a_file() {
    let base = PipelineConfig::default();
    let c = base.with_value("tracker.gate_px", "42", "--try").unwrap();
    assert_eq!(c.tracker.gate_px, 42.0);
    assert_eq!(c.tracker.max_idle_frames, base.tracker.max_idle_frames);
    // A key of the flattened camera chain.
    let c = base
        .with_value("tracker_stage.clutter_texture", "2.5", "--try")
        .unwrap();
    assert_eq!(c.tracker_stage.chain.clutter_texture, 2.5);
    for (key, value, says) in [
        ("tracker.gate_pxx", "3", "tracker.gate_pxx: no such key"),
        ("tracker.gate_px", "\"wide\"", "gate_px"),
        ("tracker.gate_px", "3 3", "not a TOML value"),
        ("scene.fps", "0", "scene.fps"),
    ] {
        let e = base
            .with_value(key, value, "--try")
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--try") && e.contains(says),
            "{key} = {value}: {e}"
        );
    }
}

#[test]
fn the_keys_a_configuration_changes_are_listed_with_their_defaults() {
    let c = PipelineConfig::from_toml(
        "[pipeline]\nname = \"x\"\n[tracker]\ngate_px = 50\n[tracker_stage.sky_search]\nevery_frames = 5\n",
        "p.toml",
    )
    .unwrap();
    let d = PipelineConfig::default();
    let changed = c.changed_keys(&["tracker", "tracker_stage"]);
    assert_eq!(
        changed,
        vec![
            (
                "tracker.gate_px".to_string(),
                "50.0".to_string(),
                format!("{:?}", d.tracker.gate_px)
            ),
            (
                "tracker_stage.sky_search.every_frames".to_string(),
                "5".to_string(),
                d.tracker_stage.chain.sky_search.every_frames.to_string()
            ),
        ]
    );
    // Set back to the default, a key is no longer listed.
    let (key, _, default) = &changed[0];
    let back = c.with_value(key, default, "test").unwrap();
    assert_eq!(back.changed_keys(&["tracker"]), vec![]);
    assert!(PipelineConfig::default()
        .changed_keys(&["tracker"])
        .is_empty());
}
