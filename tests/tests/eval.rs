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
