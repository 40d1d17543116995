//! The evaluation commands of the launcher on hand-made result files.

use skywatch_e2e::*;

/// Two objects seen by two cameras for 20 frames; `b_id_cam1` is the id object B
/// has in camera 1 (8 = the same global id as in camera 0).
fn write_two_cameras(
    dir: &std::path::Path,
    b_id_cam1: u64,
) -> (std::path::PathBuf, std::path::PathBuf) {
    let gt = dir.join("gt");
    let res = dir.join("res");
    std::fs::create_dir_all(&gt).unwrap();
    std::fs::create_dir_all(&res).unwrap();
    for cam in 0..2u64 {
        let (mut g, mut r) = (String::new(), String::new());
        for f in 1..=20u64 {
            for (obj, x) in [(1u64, 100 + f), (2, 400 + f)] {
                g.push_str(&format!("{f},{obj},{x},50,10,10,1,1,1\n"));
                let id = match (obj, cam) {
                    (1, _) => 7,
                    (2, 0) => 8,
                    _ => b_id_cam1,
                };
                r.push_str(&format!("{f},{id},{x},50,10,10,1,-1,-1,-1\n"));
            }
        }
        std::fs::write(gt.join(format!("cam{cam}.txt")), g).unwrap();
        std::fs::write(res.join(format!("cam{cam}.txt")), r).unwrap();
    }
    (gt, res)
}

fn mtmc_json(gt: &std::path::Path, res: &std::path::Path) -> serde_json::Value {
    launcher_json(&[
        "eval",
        "mtmc",
        "--gt",
        gt.to_str().unwrap(),
        "--res",
        res.to_str().unwrap(),
        "--json",
    ])
}

#[test]
fn eval_mtmc_counts_an_object_with_two_global_ids_against_the_identity_score() {
    let dir = temp_dir("mtmc");
    let (gt, res) = write_two_cameras(&dir.join("same"), 8);
    let same = mtmc_json(&gt, &res);
    assert_eq!(same["overall"]["idf1"].as_f64(), Some(1.0), "{same}");
    assert_eq!(same["cameras"].as_array().unwrap().len(), 2);

    // Object B keeps one id within camera 1, but not the id it has in camera 0:
    // each camera alone is perfect, the multi-camera identity score is not.
    let (gt, res) = write_two_cameras(&dir.join("split"), 9);
    let split = mtmc_json(&gt, &res);
    for c in split["cameras"].as_array().unwrap() {
        assert_eq!(c["idf1"].as_f64(), Some(1.0), "{c}");
    }
    let idf1 = split["overall"]["idf1"].as_f64().unwrap();
    assert!((idf1 - 0.75).abs() < 1e-9, "overall IDF1 {idf1}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_mtmc_counts_a_missing_camera_file_as_all_missed() {
    let dir = temp_dir("mtmc-missing");
    let (gt, res) = write_two_cameras(&dir, 8);
    std::fs::remove_file(res.join("cam1.txt")).unwrap();
    let r = mtmc_json(&gt, &res);
    let cams = r["cameras"].as_array().unwrap();
    assert_eq!(cams[1]["has_result"].as_bool(), Some(false));
    let idr = r["overall"]["idr"].as_f64().unwrap();
    assert!((idr - 0.5).abs() < 1e-9, "overall IDR {idr}");

    let out = run_launcher(&[
        "eval",
        "mtmc",
        "--gt",
        dir.join("nowhere").to_str().unwrap(),
        "--res",
        res.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("nowhere"),
        "error does not name the folder: {err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_matcher_refuses_a_run_without_recorded_tracks_saying_how_to_record() {
    let dir = temp_dir("matcher-norec");
    std::fs::write(dir.join("config.toml"), "[scene]\ncameras = 2\n").unwrap();
    let out = run_launcher(&["eval", "matcher", "--run", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("record_tracks"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn scene_json(extra: &[&str]) -> serde_json::Value {
    let config = repo_root().join("launch/configs/demo.toml");
    let mut args = vec![
        "eval",
        "scene",
        "--config",
        config.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    launcher_json(&args)
}

#[test]
fn the_synthetic_scene_is_tracked_in_process_per_camera_and_seed_against_its_truth() {
    let report = scene_json(&["--seeds", "7-8", "--seconds", "10"]);
    let cams = report["cameras"].as_array().unwrap();
    assert_eq!(cams.len(), 8, "4 cameras of 2 seeds: {report}");
    for c in cams {
        assert_eq!(c["frames"], 300, "{c}");
        assert!(c["gt_tracks"].as_u64().unwrap() > 0, "{c}");
    }
    let idf1: Vec<f64> = cams.iter().map(|c| c["idf1"].as_f64().unwrap()).collect();
    let mean = idf1.iter().sum::<f64>() / idf1.len() as f64;
    assert!((report["mean_idf1"].as_f64().unwrap() - mean).abs() < 1e-9);
    // The demo's configuration follows the scene's targets.
    assert!(report["pooled"]["idf1"].as_f64().unwrap() > 0.6, "{report}");
    assert!(
        report["pooled"]["tp_tracks_pct"].as_f64().unwrap() > 90.0,
        "{report}"
    );
    // Rendering and tracking are deterministic: one seed gives the same
    // figures alone as beside another.
    let alone = scene_json(&["--seeds", "8", "--seconds", "10"]);
    let seed8: Vec<&serde_json::Value> = cams.iter().filter(|c| c["seed"] == 8).collect();
    assert_eq!(
        alone["cameras"]
            .as_array()
            .unwrap()
            .iter()
            .collect::<Vec<_>>(),
        seed8
    );
    // A seed list that is not one says so.
    let out = run_launcher(&["eval", "scene", "--seeds", "9-3"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--seeds 9-3"), "{err}");
}

/// Grey level of the scene at scene point (x, y): a smooth sky above y = 170, a
/// textured field below, a bright mast at x = 260 rising from the field.
fn scene_pixel(x: i32, y: i32) -> u8 {
    if (258..264).contains(&x) && (110..170).contains(&y) {
        return 235;
    }
    if y >= 170 {
        let h = (x.wrapping_mul(73_856_093) ^ y.wrapping_mul(19_349_663)) as u32;
        return (70 + (h >> 8) % 50) as u8;
    }
    (150 + (y / 8) + (x / 40) % 3) as u8
}

/// A camera panning over [`scene_pixel`] (a known, changing offset per frame) with
/// two dark 10x10 targets flying in the sky: writes `videos/V_DRONE_004.mp4`
/// (lossless H.264, 320x256, 30 fps) and its ground truth `gt/V_DRONE_004.txt`.
fn write_panning_video(dir: &std::path::Path, frames: usize) {
    let (w, h) = (320usize, 256usize);
    std::fs::create_dir_all(dir.join("videos")).unwrap();
    std::fs::create_dir_all(dir.join("gt")).unwrap();
    let mut gt = String::new();
    let mut all = Vec::with_capacity(frames);
    for f in 0..frames {
        let mut frame = vec![0u8; w * h];
        let t = f as f64;
        // Camera offset in the scene: a pan right with a slow tilt.
        let (ox, oy) = ((3.0 * t) as i32, (8.0 * (t / 15.0).sin()) as i32);
        // Targets in scene coordinates: one follows the pan closely (almost
        // still in the image), one crosses against it.
        let targets = [
            (1u64, 120.0 + 3.4 * t, 60.0 + 0.3 * t),
            (2, 420.0 + 1.0 * t, 120.0 - 0.5 * t),
        ];
        for y in 0..h {
            for x in 0..w {
                frame[y * w + x] = scene_pixel(x as i32 + ox, y as i32 + oy);
            }
        }
        for (id, sx, sy) in targets {
            let (x0, y0) = (sx as i32 - ox, sy as i32 - oy);
            if x0 < 0 || y0 < 0 || x0 + 10 > w as i32 || y0 + 10 > h as i32 {
                continue;
            }
            for y in y0..y0 + 10 {
                for x in x0..x0 + 10 {
                    frame[y as usize * w + x as usize] = 40;
                }
            }
            gt.push_str(&format!("{},{id},{x0},{y0},10,10,1,3,1\n", f + 1));
        }
        all.push(frame);
    }
    encode_gray(&dir.join("videos/V_DRONE_004.mp4"), (w, h), &all, &[]);
    std::fs::write(dir.join("gt/V_DRONE_004.txt"), gt).unwrap();
}

fn halmstad_json(
    data: &std::path::Path,
    config: &std::path::Path,
    runs: &std::path::Path,
    extra: &[&str],
) -> serde_json::Value {
    let mut args = vec![
        "eval",
        "halmstad",
        "--data",
        data.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--runs-dir",
        runs.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    launcher_json(&args)
}

/// Two pooled `eval halmstad` results agree on every figure of the tracks.
fn assert_same_tracks(piped: &serde_json::Value, in_process: &serde_json::Value) {
    for key in [
        "idf1",
        "mota",
        "fp",
        "fn_",
        "idsw",
        "num_hyp",
        "false_tracks",
    ] {
        assert_eq!(
            piped[key], in_process[key],
            "{key}: {piped} vs {in_process}"
        );
    }
}

#[test]
fn a_panning_camera_is_compensated_so_the_targets_are_tracked_and_the_field_and_mast_make_no_track()
{
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let dir = temp_dir("panning");
    write_panning_video(&dir, 150);
    let config = |mc: bool| {
        write_config(
            &dir.join(if mc { "mc" } else { "plain" }),
            &format!(
                "[pipeline]\nname = \"panning\"\n\n[tracker_stage]\nmotion_compensation = {mc}\n\n\
                 {NO_MODEL_CHECKS}"
            ),
        )
    };
    std::fs::create_dir_all(dir.join("mc")).unwrap();
    std::fs::create_dir_all(dir.join("plain")).unwrap();
    let with = halmstad_json(&dir, &config(true), &dir.join("runs"), &["--in-process"]);
    let all = &with["pooled"]["all"];
    let idf1 = all["idf1"].as_f64().unwrap();
    assert!(idf1 >= 0.8, "IDF1 {idf1} with motion compensation: {all}");
    assert_eq!(all["false_tracks"].as_u64(), Some(0), "{all}");
    assert_eq!(all["gt_tracks"].as_u64(), Some(2), "{all}");
    assert_eq!(all["detected_tracks"].as_u64(), Some(2), "{all}");

    // The same video through the real capture and tracker processes gives the
    // same figures as the in-process replay.
    let piped = halmstad_json(&dir, &config(true), &dir.join("runs"), &[]);
    assert_same_tracks(&piped["pooled"]["all"], all);

    // Without compensation the panning field and mast fire the detector.
    let without = halmstad_json(&dir, &config(false), &dir.join("runs"), &["--in-process"]);
    let plain = &without["pooled"]["all"];
    eprintln!(
        "panning scene: IDF1 {idf1:.3} with compensation ({} false tracks), {:.3} without ({} false tracks)",
        all["false_tracks"], plain["idf1"].as_f64().unwrap_or(f64::NAN), plain["false_tracks"]
    );
    assert!(
        plain["idf1"].as_f64().unwrap() < idf1,
        "IDF1 without compensation {plain} vs with {all}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_truncated_video_is_scored_up_to_where_it_ends_and_the_evaluation_names_the_frames_lost() {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let dir = temp_dir("truncated-eval");
    write_panning_video(&dir, 150);
    // The index first (as a camera's recorder writes it), then cut in half: the
    // first half decodes.
    let video = dir.join("videos/V_DRONE_004.mp4");
    let indexed = dir.join("indexed.mp4");
    let st = std::process::Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-i"])
        .arg(&video)
        .args(["-c", "copy", "-movflags", "+faststart"])
        .arg(&indexed)
        .status()
        .unwrap();
    assert!(st.success());
    let bytes = std::fs::read(&indexed).unwrap();
    std::fs::write(&video, &bytes[..bytes.len() / 2]).unwrap();
    // A second video whose file holds no index at all cannot be read: it is
    // named and scored as missed, and the evaluation goes on.
    let plain = std::fs::read(dir.join("gt/V_DRONE_004.txt")).unwrap();
    std::fs::write(dir.join("gt/V_DRONE_008.txt"), plain).unwrap();
    std::fs::write(
        dir.join("videos/V_DRONE_008.mp4"),
        &bytes[bytes.len() / 2..],
    )
    .unwrap();
    let out = run_launcher(&[
        "eval",
        "halmstad",
        "--data",
        dir.to_str().unwrap(),
        "--runs-dir",
        dir.join("runs").to_str().unwrap(),
        "--in-process",
        "--json",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let v = &r["videos"][0];
    let (frames, labelled) = (
        v["frames"].as_u64().unwrap(),
        v["labelled_frames"].as_u64().unwrap(),
    );
    assert!(frames > 0 && frames < labelled && labelled == 150, "{v}");
    assert!(
        err.contains("V_DRONE_004")
            && err.contains(&format!("frames {}-150 are scored as missed", frames + 1)),
        "{err}"
    );
    let broken = &r["videos"][1];
    assert_eq!(broken["video"], "V_DRONE_008", "{r}");
    assert_eq!(broken["frames"].as_u64(), Some(0), "{broken}");
    assert_eq!(broken["idtp"].as_u64(), Some(0), "{broken}");
    assert!(
        err.contains("V_DRONE_008") && err.contains("scored as missed"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// The panning clip's targets are dark squares, not the footage the
/// classifier's model knows: its checks (the sky search) are left out where a
/// test is about the chain around them.
const NO_MODEL_CHECKS: &str = "[tracker_stage.sky_search]\nevery_frames = 0\n";

/// Four videos of one class (the panning clip under four names) and a
/// configuration that tracks them on the defaults (motion compensation on)
/// with two values changed: one that does nothing here, and no model checks.
fn four_panning_videos(dir: &std::path::Path) -> std::path::PathBuf {
    write_panning_video(dir, 90);
    for n in [1, 2, 3] {
        for (sub, ext) in [("videos", "mp4"), ("gt", "txt")] {
            std::fs::copy(
                dir.join(format!("{sub}/V_DRONE_004.{ext}")),
                dir.join(format!("{sub}/V_DRONE_00{n}.{ext}")),
            )
            .unwrap();
        }
    }
    write_config(
        dir,
        &format!(
            "[pipeline]\nname = \"folds\"\n\n[tracker]\nmax_idle_frames = 30\n\n{NO_MODEL_CHECKS}"
        ),
    )
}

#[test]
fn an_ablation_keeps_the_values_that_earn_their_place_on_the_training_folds() {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let dir = temp_dir("ablate");
    let config = four_panning_videos(&dir);
    let r = halmstad_json(
        &dir,
        &config,
        &dir.join("runs"),
        &["--in-process", "--folds", "2", "--ablate"],
    );
    let a = &r["ablation"];
    let keys: Vec<&str> = a["keys"]
        .as_array()
        .unwrap()
        .iter()
        .map(|k| k["key"].as_str().unwrap())
        .collect();
    assert_eq!(
        keys,
        [
            "tracker.max_idle_frames",
            "tracker_stage.sky_search.every_frames"
        ],
        "{a}"
    );
    // The model rejects a dark square and confirms a false track: the search
    // left off earns its place in every fold; the idle frames make no
    // difference here and are set back in every fold.
    let (idle, sky) = (&a["keys"][0], &a["keys"][1]);
    assert!(sky["gain"].as_f64().unwrap() > 0.0, "{sky}");
    assert_eq!(sky["kept_in_folds"].as_u64(), Some(2), "{sky}");
    assert_eq!(idle["kept_in_folds"].as_u64(), Some(0), "{idle}");
    for fold in a["kept_per_fold"].as_array().unwrap() {
        assert_eq!(
            fold.as_array().unwrap(),
            &[serde_json::json!("tracker_stage.sky_search.every_frames")],
            "{fold}"
        );
    }
    let pruned = a["pruned"]
        .as_array()
        .unwrap()
        .iter()
        .find(|g| g["group"] == "all")
        .unwrap();
    let idf1 = pruned["figures"][0]["pooled"].as_f64().unwrap();
    assert!(idf1 >= 0.8, "pruned IDF1 {idf1}: {pruned}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cross_validation_scores_each_fold_with_the_value_chosen_on_the_other_folds() {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let dir = temp_dir("folds");
    let config = four_panning_videos(&dir);
    // A value that never confirms a track is listed first: every fold's
    // training folds show the second one better, so every fold takes it.
    let r = halmstad_json(
        &dir,
        &config,
        &dir.join("runs"),
        &[
            "--in-process",
            "--folds",
            "2",
            "--try",
            "tracker.confirm_hits=100000,10",
        ],
    );
    let cv = &r["cross_validation"];
    assert_eq!(cv["folds"].as_u64(), Some(2), "{cv}");
    let assignment = cv["assignment"].as_array().unwrap();
    assert_eq!(assignment.len(), 4);
    for f in 0..2 {
        let n = assignment
            .iter()
            .filter(|a| a[1].as_u64() == Some(f))
            .count();
        assert_eq!(n, 2, "fold {f}: {assignment:?}");
    }
    let choices = cv["choices"].as_array().unwrap();
    assert!(
        choices.iter().all(|c| c["chosen"].as_u64() == Some(1)),
        "{choices:?}"
    );
    let idf1 = |groups: &serde_json::Value| {
        let all = groups
            .as_array()
            .unwrap()
            .iter()
            .find(|g| g["group"] == "all")
            .cloned()
            .unwrap();
        all["figures"][0]["pooled"].as_f64().unwrap()
    };
    // Candidate 0 (as given, with the first value) finds nothing; the chosen
    // value's held-out figures are the tracked ones.
    assert_eq!(idf1(&cv["given"]), 0.0, "{}", cv["given"]);
    let chosen = idf1(&cv["chosen"]);
    assert!(chosen >= 0.8, "chosen IDF1 {chosen}: {}", cv["chosen"]);
    let candidates = cv["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 2);
    assert!(
        candidates[1]["mean"].as_f64().unwrap() >= 0.8,
        "{candidates:?}"
    );
    // A key the configuration does not have is refused, naming it.
    let out = run_launcher(&[
        "eval",
        "halmstad",
        "--data",
        dir.to_str().unwrap(),
        "--in-process",
        "--folds",
        "2",
        "--try",
        "tracker.confirm_hitz=1,2",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("tracker.confirm_hitz: no such key"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The Halmstad folder beside the project (`../shared/data/halmstad`).
fn halmstad_data() -> std::path::PathBuf {
    let dir = repo_root().join("../shared/data/halmstad");
    assert!(
        dir.join("videos/V_AIRPLANE_042.mp4").is_file(),
        "{} holds no V_AIRPLANE_042.mp4: the real-footage tests need the shared data beside the project",
        dir.display()
    );
    dir
}

#[test]
fn an_airplane_the_camera_holds_still_is_found_only_by_the_sky_search_with_the_classifier_check() {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let data = halmstad_data();
    let dir = temp_dir("sky-search");
    // V_AIRPLANE_042: a distant airplane the pan/tilt camera keeps in the middle
    // of a plain sky from the first frame on; it leaves almost no frame difference.
    // The Halmstad configuration leaves the search at its default, which is on.
    let tuned = std::fs::read_to_string(repo_root().join("launch/configs/halmstad.toml")).unwrap();
    assert!(!tuned.contains("sky_search"), "{tuned}");
    for sub in ["with", "without"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let with = write_config(&dir.join("with"), &tuned);
    let without = write_config(
        &dir.join("without"),
        &format!("{tuned}\n[tracker_stage.sky_search]\nevery_frames = 0\n"),
    );
    let runs = dir.join("runs");
    let run = |config: &std::path::Path, in_process: bool| {
        let mut extra = vec!["--filter", "V_AIRPLANE_042"];
        if in_process {
            extra.push("--in-process");
        }
        halmstad_json(&data, config, &runs, &extra)["pooled"]["all"].clone()
    };
    let found = run(&with, true);
    assert_eq!(found["videos"].as_u64(), Some(1), "{found}");
    assert_eq!(found["detected_tracks"].as_u64(), Some(1), "{found}");
    // At most one confirmed track elsewhere (the early check of tentative
    // tracks confirms a one-frame one here).
    assert!(found["false_tracks"].as_u64().unwrap() <= 1, "{found}");
    let idf1 = found["idf1"].as_f64().unwrap();
    assert!(idf1 >= 0.3, "IDF1 {idf1} with the sky search: {found}");
    // The tracker process loads the same check and gives the same tracks.
    let piped = run(&with, false);
    assert_same_tracks(&piped, &found);
    let lost = run(&without, true);
    eprintln!(
        "V_AIRPLANE_042: IDF1 {idf1:.3} with the sky search, {:.3} without",
        lost["idf1"].as_f64().unwrap_or(f64::NAN)
    );
    assert_eq!(lost["detected_tracks"].as_u64(), Some(0), "{lost}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_albl_replay_joins_two_copies_of_a_real_flight_across_six_cameras() {
    let data = repo_root().join("../shared/data/albl/dataset3");
    assert!(
        data.join("sync.txt").is_file(),
        "{} holds no sync.txt: the ALBL test needs the shared data beside the project",
        data.display()
    );
    let config = repo_root().join("launch/configs/albl.toml");
    let r = launcher_json(&[
        "eval",
        "albl",
        "--data",
        data.to_str().unwrap(),
        "--copies",
        "2",
        "--config",
        config.to_str().unwrap(),
        "--json",
    ]);
    let idf1 = r["mct_idf1"].as_f64().unwrap();
    eprintln!("ALBL dataset 3, 2 copies: multi-camera IDF1 {idf1:.3}");
    // 0.89 measured; 0.54 without the configuration's re-identification.
    assert!(idf1 > 0.8, "multi-camera IDF1 {idf1}: {r}");
    let pairs = r["pairs"].as_array().unwrap();
    assert_eq!(pairs.len(), 5, "{r}");
    let learned: Vec<&serde_json::Value> = pairs
        .iter()
        .filter(|p| p["geometry_learned"] == true)
        .collect();
    assert!(learned.len() >= 4, "geometry learned for {learned:?}");
    // Held-out epipolar error of the learned geometry: the well-synchronised
    // Sony pair 0-5 is within a couple of pixels.
    let sony = pairs.iter().find(|p| p["camera"] == 5).unwrap();
    let median = sony["sampson_median_px"].as_f64().unwrap();
    assert!(median < 2.0, "pair 0-5 Sampson median {median}: {sony}");
    // Camera 2's alpha: 0.4960 in sync.txt, narrowed by the README's tables
    // (0.4960 ± 5e-5 and 1 / (2.0163 ± 5e-5)) to [0.49595, 0.49597].
    let cam2 = pairs.iter().find(|p| p["camera"] == 2).unwrap();
    let alpha = cam2["pairing_alpha"].as_f64().unwrap();
    assert!(
        (0.49595..=0.49597).contains(&alpha),
        "camera 2 alpha {alpha}"
    );
}

#[test]
fn each_labelled_track_is_scored_by_the_class_the_system_reports_and_the_calibration_is_fitted_on_other_videos(
) {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let data = halmstad_data();
    let dir = temp_dir("track-classes");
    let cal = dir.join("fitted.calibration.json");
    // One airplane, bird, drone and helicopter video of the validation split
    // (the shipped model was trained on the others).
    let r = launcher_json(&[
        "eval",
        "classifier",
        "--tracks",
        "--videos",
        data.join("videos").to_str().unwrap(),
        "--gt",
        data.join("gt").to_str().unwrap(),
        "--filter",
        "_004",
        "--folds",
        "2",
        "--motion-from",
        "none",
        "--write-calibration",
        cal.to_str().unwrap(),
        "--json",
    ]);
    assert!(r["motion"].is_null(), "{r}");
    assert_eq!(r["videos"].as_u64(), Some(4), "{r}");
    assert_eq!(r["folds"].as_u64(), Some(2), "{r}");
    let cv = &r["cross_validated"];
    assert_eq!(cv["gt_tracks"].as_u64(), Some(5), "{cv}");
    assert_eq!(cv["tracked"].as_u64(), Some(5), "{cv}");
    // Every followed track is reported as its class, with its calibration
    // fitted on the other fold's videos.
    assert_eq!(cv["track_macro_f1"].as_f64(), Some(1.0), "{cv}");
    // The drone raises the alert; nothing else does.
    assert_eq!(cv["alert_recall"].as_f64(), Some(1.0), "{cv}");
    assert_eq!(cv["alert_precision"].as_f64(), Some(1.0), "{cv}");
    assert_eq!(cv["alerts_on_false_tracks"].as_u64(), Some(0), "{cv}");
    assert!(cv["snapshots"].as_u64().unwrap() >= 20, "{cv}");
    let secs = cv["seconds_to_class_p50"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&secs), "{cv}");
    // Without calibration the unknown rule withholds classes the model is not
    // sure of: fewer tracks reported right.
    let plain = &r["uncalibrated"];
    assert!(plain["unknown_share"].as_f64().unwrap() > 0.0, "{plain}");
    assert_eq!(r["fold_calibrations"].as_array().unwrap().len(), 2);
    // The calibration of every video is written where the classifier reads it.
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cal).unwrap()).unwrap();
    assert_eq!(written, r["calibration_all"], "{written}");
    let t = written["temperature"].as_f64().unwrap();
    assert!((0.05..=20.0).contains(&t) && t != 1.0, "{written}");
    assert!(
        written["fitted_on"].as_str().unwrap().contains("4 videos"),
        "{written}"
    );
    let model = dir.join("fitted.onnx");
    let back = skywatch_classify::Calibration::load_beside(&model).unwrap();
    let back = back.expect("the calibration beside fitted.onnx");
    assert!((back.temperature as f64 - t).abs() < 1e-6, "{back:?}");
    assert!(back.motion.is_none());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_motion_model_learns_from_the_other_split_and_its_fusion_is_judged_by_folds() {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let data = halmstad_data();
    let dir = temp_dir("track-motion");
    let cal = dir.join("m.calibration.json");
    let videos = data.join("videos");
    let gt = data.join("gt");
    let args = |split: &'static str, motion: &'static str| {
        vec![
            "eval".to_string(),
            "classifier".into(),
            "--tracks".into(),
            "--videos".into(),
            videos.display().to_string(),
            "--gt".into(),
            gt.display().to_string(),
            "--split".into(),
            split.into(),
            "--motion-from".into(),
            motion.into(),
            "--filter".into(),
            "_00".into(),
            "--folds".into(),
            "2".into(),
        ]
    };
    // Learning motion from the videos it is judged on is refused.
    let same = args("val", "val");
    let out = run_launcher(&same.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("other videos"),
        "{out:?}"
    );
    // Videos 001-009 of the development split teach the motion model; 004 and
    // 008 of the validation split judge it.
    let mut a = args("val", "dev");
    a.extend([
        "--write-calibration".into(),
        cal.display().to_string(),
        "--json".into(),
    ]);
    let r = launcher_json(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert_eq!(r["videos"].as_u64(), Some(8), "{r}");
    let m = &r["motion"];
    assert!(m["videos"].as_u64().unwrap() >= 20, "{m}");
    assert!(m["tracks"].as_u64().unwrap() >= 20, "{m}");
    assert_eq!(
        m["figures"]["tracked"], r["cross_validated"]["tracked"],
        "{m}"
    );
    assert_eq!(m["fold_calibrations"].as_array().unwrap().len(), 2, "{m}");
    let f1 = m["figures"]["track_macro_f1"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&f1), "{m}");
    // The calibration written carries the motion model the trackers fuse.
    let back = skywatch_classify::Calibration::load_beside(&dir.join("m.onnx"))
        .unwrap()
        .expect("the calibration beside m.onnx");
    let motion = back.motion.expect("a motion model");
    assert!(motion.is_valid(), "{motion:?}");
    assert_eq!(motion.min_frames, 10);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The first `n` frames of a Halmstad clip as gray bytes (640 x 512 each).
fn gray_frames(video: &std::path::Path, n: usize) -> Vec<Vec<u8>> {
    let out = std::process::Command::new("ffmpeg")
        .args(["-loglevel", "error", "-i"])
        .arg(video)
        .args([
            "-frames:v",
            &n.to_string(),
            "-f",
            "rawvideo",
            "-pix_fmt",
            "gray",
            "-",
        ])
        .output()
        .expect("ffmpeg runs");
    assert!(out.status.success(), "{out:?}");
    out.stdout.chunks(640 * 512).map(<[u8]>::to_vec).collect()
}

/// Encodes gray `frames` of `w` x `h` losslessly; `extra` goes before the
/// output (filters, container).
fn encode_gray(out: &std::path::Path, (w, h): (usize, usize), frames: &[Vec<u8>], extra: &[&str]) {
    use std::io::Write;
    let mut ff = std::process::Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "gray",
        ])
        .args(["-s", &format!("{w}x{h}"), "-r", "30", "-i", "-"])
        .args(extra)
        .args(["-c:v", "libx264", "-qp", "0", "-pix_fmt", "yuv420p"])
        .arg(out)
        .stdin(std::process::Stdio::piped())
        .spawn()
        .expect("ffmpeg starts");
    let mut stdin = ff.stdin.take().unwrap();
    for f in frames {
        stdin.write_all(f).unwrap();
    }
    drop(stdin);
    assert!(ff.wait().unwrap().success());
}

#[test]
fn black_frozen_resized_and_variable_rate_videos_are_tracked_through_and_said_by_frame() {
    if !have_ffmpeg() {
        panic!("ffmpeg is missing: ./launch/skywatch setup installs it");
    }
    let _g = serial();
    let data = halmstad_data();
    let dir = temp_dir("bad-input");
    for sub in ["videos", "gt"] {
        std::fs::create_dir_all(dir.join(sub)).unwrap();
    }
    let frames = gray_frames(&data.join("videos/V_DRONE_004.mp4"), 120);
    assert_eq!(frames.len(), 120);
    // 001: frames 21-30 black, 41-50 the same picture as frame 40.
    let mut stalled = frames[..90].to_vec();
    for f in &mut stalled[20..30] {
        f.fill(0);
    }
    for i in 40..50 {
        stalled[i] = stalled[39].clone();
    }
    encode_gray(
        &dir.join("videos/V_DRONE_001.mp4"),
        (640, 512),
        &stalled,
        &[],
    );
    // 002: 60 frames at 640 x 512, then 60 at 320 x 256 in the same stream.
    let half: Vec<Vec<u8>> = frames[60..]
        .iter()
        .map(|f| {
            (0..256)
                .flat_map(|y| (0..320).map(move |x| f[2 * y * 640 + 2 * x]))
                .collect()
        })
        .collect();
    let (a, b) = (dir.join("a.ts"), dir.join("b.ts"));
    encode_gray(&a, (640, 512), &frames[..60], &["-f", "mpegts"]);
    encode_gray(&b, (320, 256), &half, &["-f", "mpegts"]);
    let mut both = std::fs::read(&a).unwrap();
    both.extend(std::fs::read(&b).unwrap());
    std::fs::write(dir.join("ab.ts"), both).unwrap();
    let remux = std::process::Command::new("ffmpeg")
        .args(["-loglevel", "error", "-y", "-i"])
        .arg(dir.join("ab.ts"))
        .args(["-c", "copy"])
        .arg(dir.join("videos/V_DRONE_002.mp4"))
        .status()
        .unwrap();
    assert!(remux.success());
    // 003: the second half of the clip at half the frame rate (variable rate):
    // each stored frame is one frame, none repeated to fill the gaps.
    encode_gray(
        &dir.join("videos/V_DRONE_003.mp4"),
        (640, 512),
        &frames[..90],
        &[
            "-vf",
            "setpts='if(lt(N,45),N,2*N-45)/(30*TB)'",
            "-fps_mode",
            "vfr",
        ],
    );
    // Each video's labels are those of the frames it holds.
    let gt = std::fs::read_to_string(data.join("gt/V_DRONE_004.txt")).unwrap();
    for (n, frames) in [(1, 90u64), (2, 120), (3, 90)] {
        let kept: String = gt
            .lines()
            .filter(|l| {
                l.split(',')
                    .next()
                    .and_then(|f| f.parse::<u64>().ok())
                    .is_some_and(|f| f <= frames)
            })
            .map(|l| format!("{l}\n"))
            .collect();
        std::fs::write(dir.join(format!("gt/V_DRONE_00{n}.txt")), kept).unwrap();
    }
    let config = repo_root().join("launch/configs/halmstad.toml");
    let out = run_launcher(&[
        "eval",
        "halmstad",
        "--data",
        dir.to_str().unwrap(),
        "--config",
        config.to_str().unwrap(),
        "--runs-dir",
        dir.join("runs").to_str().unwrap(),
        "--in-process",
        "--per-video",
        "--json",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let videos = r["videos"].as_array().expect("per-video results");
    let v = |name: &str| {
        videos
            .iter()
            .find(|v| v["video"] == name)
            .unwrap_or_else(|| panic!("{name} in {r}"))
            .clone()
    };
    let stalled = v("V_DRONE_001");
    let said = &stalled["input"];
    assert_eq!(said["black"], serde_json::json!([[21, 30]]), "{stalled}");
    assert_eq!(said["frozen"], serde_json::json!([[41, 50]]), "{stalled}");
    assert!(
        err.contains("V_DRONE_001: black frames 21-30; frozen frames 41-50; tracking went on"),
        "{err}"
    );
    // The drone is found before and after the stretches.
    assert!(stalled["idf1"].as_f64().unwrap() > 0.3, "{stalled}");
    let resized = v("V_DRONE_002");
    assert_eq!(resized["frames"].as_u64(), Some(120), "{resized}");
    let change = resized["input"]["format_change"]
        .as_str()
        .unwrap_or_default();
    assert!(
        change.contains("320x256") && change.contains("640x512"),
        "{resized}"
    );
    let vfr = v("V_DRONE_003");
    assert_eq!(vfr["frames"].as_u64(), Some(90), "{vfr}");
    assert!(vfr["input"].is_null(), "no frozen frames: {vfr}");
    assert!(vfr["idf1"].as_f64().unwrap() > 0.3, "{vfr}");
    let _ = std::fs::remove_dir_all(&dir);
}
