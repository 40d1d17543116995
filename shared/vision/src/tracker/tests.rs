//! Unit tests of the tracker.
use super::*;

fn det(x: f32, y: f32) -> Measurement {
    Measurement {
        x: x - 2.0,
        y: y - 2.0,
        w: 4.0,
        h: 4.0,
        score: 1.0,
        clutter: false,
        verified: false,
        head: false,
    }
}

#[test]
fn two_crossing_targets_keep_their_ids() {
    let mut tr = Tracker::new(TrackerParams::plain(), 1);
    let mut ids_a = std::collections::HashSet::new();
    for f in 0..60u64 {
        let t = f as f32;
        let a = det(100.0 + 3.0 * t, 100.0 + 0.5 * t);
        let b = det(280.0 - 3.0 * t, 100.0 + 2.0 * t);
        tr.step(f, &[a, b]);
        for trk in tr.tracks() {
            if trk.phase == Phase::Confirmed {
                let (x, y, _, _) = trk.bbox();
                // Track whose box is near target a.
                if (x + 2.0 - (100.0 + 3.0 * t)).abs() < 2.0
                    && (y + 2.0 - (100.0 + 0.5 * t)).abs() < 2.0
                {
                    ids_a.insert(trk.id);
                }
            }
        }
    }
    assert_eq!(ids_a.len(), 1, "target a changed id: {ids_a:?}");
    let confirmed: Vec<_> = tr.tracks().iter().filter(|t| t.id != 0).collect();
    assert_eq!(confirmed.len(), 2);
}

#[test]
fn detections_marked_as_clutter_keep_a_track_going_but_never_confirm_one() {
    let p = TrackerParams {
        confirm_hits: 5,
        ..TrackerParams::plain()
    };
    let clutter = |x: f32| Measurement {
        clutter: true,
        ..det(x, 300.0)
    };
    let mut tr = Tracker::new(p, 1);
    for f in 0..30u64 {
        tr.step(f, &[clutter(100.0 + f as f32)]);
    }
    assert!(tr.tracks().iter().all(|t| t.id == 0), "clutter confirmed");
    // A clean object is confirmed after five hits and then followed over
    // clutter-marked detections (a target crossing a tree line).
    let mut tr = Tracker::new(p, 1);
    for f in 0..30u64 {
        let x = 100.0 + 2.0 * f as f32;
        let m = if f < 5 { det(x, 300.0) } else { clutter(x) };
        tr.step(f, &[m]);
    }
    let ids: Vec<_> = tr.tracks().iter().map(|t| t.id).collect();
    assert_eq!(ids, vec![1], "{ids:?}");
    assert_eq!(tr.tracks()[0].phase, Phase::Confirmed);
    assert_eq!(tr.tracks()[0].hits, 30);
}

#[test]
fn a_verified_measurement_confirms_the_track_it_starts_or_updates_at_once() {
    let p = TrackerParams {
        confirm_hits: 10,
        confirm_min_travel_px: 50.0,
        ..TrackerParams::plain()
    };
    let verified = |x: f32, y: f32| Measurement {
        verified: true,
        ..det(x, y)
    };
    // A new track from a verified measurement is confirmed in its first frame,
    // though it has neither the hits nor the travel.
    let mut tr = Tracker::new(p, 1);
    tr.step(0, &[verified(100.0, 100.0)]);
    assert_eq!(tr.tracks().len(), 1);
    assert_eq!(
        (tr.tracks()[0].id, tr.tracks()[0].phase),
        (1, Phase::Confirmed)
    );
    // A tentative track is confirmed by the first verified measurement it
    // gets, and keeps its state (hits so far).
    let mut tr = Tracker::new(p, 1);
    for f in 0..3u64 {
        tr.step(f, &[det(200.0, 100.0)]);
    }
    assert_eq!(tr.tracks()[0].id, 0);
    tr.step(3, &[verified(200.0, 100.0)]);
    assert_eq!(tr.tracks().len(), 1);
    assert_eq!((tr.tracks()[0].id, tr.tracks()[0].hits), (1, 4));
    // Unverified, the same measurements leave it tentative.
    let mut tr = Tracker::new(p, 1);
    for f in 0..4u64 {
        tr.step(f, &[det(200.0, 100.0)]);
    }
    assert_eq!(tr.tracks()[0].id, 0);
}

#[test]
fn a_track_that_has_not_travelled_far_enough_stays_tentative() {
    let p = TrackerParams {
        confirm_hits: 3,
        confirm_min_travel_px: 10.0,
        ..TrackerParams::plain()
    };
    let mut still = Tracker::new(p, 1);
    let mut moving = Tracker::new(p, 1);
    for f in 0..20u64 {
        still.step(f, &[det(200.0 + 0.1 * f as f32, 100.0)]);
        moving.step(f, &[det(200.0 + 1.5 * f as f32, 100.0)]);
    }
    assert!(still.tracks().iter().all(|t| t.id == 0));
    assert!(moving.tracks().iter().any(|t| t.id != 0));
}

#[test]
fn clutter_seen_once_never_becomes_a_confirmed_track() {
    let mut tr = Tracker::new(TrackerParams::plain(), 1);
    for f in 0..50u64 {
        // A new blink somewhere else every frame.
        let x = 50.0 + (f * 97 % 500) as f32;
        tr.step(f, &[det(x, 300.0)]);
        assert!(tr.tracks().iter().all(|t| t.id == 0));
    }
}

#[test]
fn track_lost_longer_than_idle_limit_is_removed_and_relinked_when_motion_agrees() {
    let params = TrackerParams {
        max_idle_frames: 5,
        ..TrackerParams::plain()
    };
    let mut tr = Tracker::new(params, 1);
    let mut first_id = 0;
    for f in 0..20u64 {
        tr.step(f, &[det(100.0 + 2.0 * f as f32, 200.0)]);
        if let Some(t) = tr.tracks().iter().find(|t| t.id != 0) {
            first_id = t.id;
        }
    }
    assert_ne!(first_id, 0);
    // Occluded for 15 frames (longer than F_S = 5): the track is removed.
    for f in 20..35u64 {
        tr.step(f, &[]);
    }
    assert!(tr.tracks().iter().all(|t| t.id != first_id));
    // Reappears where constant motion puts it: the old id comes back.
    let mut relinked = None;
    for f in 35..45u64 {
        tr.step(f, &[det(100.0 + 2.0 * f as f32, 200.0)]);
        if let Some(t) = tr.tracks().iter().find(|t| t.id != 0) {
            relinked = Some(t.id);
        }
    }
    assert_eq!(relinked, Some(first_id));
}

#[test]
fn a_large_object_whose_centre_jumps_is_relinked_under_a_size_scaled_link_gate() {
    // A 60-px object lost for 15 frames comes back 55 px from where constant
    // motion puts it: beyond the 40 px (+ 0.5 px per frame away) link gate of
    // a point target, within one grown by its size.
    let run = |link_gate_per_size: f64| {
        let params = TrackerParams {
            max_idle_frames: 5,
            link_gate_per_size,
            ..TrackerParams::plain()
        };
        let big = |x: f32, y: f32| Measurement {
            x: x - 30.0,
            y: y - 30.0,
            w: 60.0,
            h: 60.0,
            ..det(x, y)
        };
        let mut tr = Tracker::new(params, 1);
        for f in 0..20u64 {
            tr.step(f, &[big(100.0 + 2.0 * f as f32, 200.0)]);
        }
        for f in 20..35u64 {
            tr.step(f, &[]);
        }
        for f in 35..45u64 {
            tr.step(f, &[big(100.0 + 2.0 * f as f32, 255.0)]);
        }
        let ids: Vec<u64> = tr.tracks().iter().map(|t| t.id).collect();
        ids
    };
    assert_eq!(run(0.0), vec![2], "a point target's gate gives a new id");
    assert_eq!(
        run(1.0),
        vec![1],
        "the size-scaled gate gives the old id back"
    );
}

#[test]
fn target_reappearing_elsewhere_gets_a_new_id() {
    let params = TrackerParams {
        max_idle_frames: 5,
        ..TrackerParams::plain()
    };
    let mut tr = Tracker::new(params, 1);
    for f in 0..20u64 {
        tr.step(f, &[det(100.0 + 2.0 * f as f32, 200.0)]);
    }
    for f in 20..35u64 {
        tr.step(f, &[]);
    }
    let mut ids = Vec::new();
    for f in 35..45u64 {
        tr.step(f, &[det(600.0, 50.0 + f as f32)]);
        ids.extend(tr.tracks().iter().filter(|t| t.id != 0).map(|t| t.id));
    }
    assert!(!ids.is_empty() && ids.iter().all(|&i| i == 2), "{ids:?}");
}

#[test]
fn confirmed_track_without_detection_is_kept_by_the_rescue_search() {
    let mut tr = Tracker::new(TrackerParams::plain(), 1);
    for f in 0..10u64 {
        tr.step(f, &[det(100.0 + 2.0 * f as f32, 50.0)]);
    }
    let id = tr.tracks()[0].id;
    // The target stops: no detection; the rescue finds it where it stands.
    for f in 10..60u64 {
        tr.step_with_rescue(f, &[], |_| Some(det(120.0, 50.0)));
        assert_eq!(tr.tracks().len(), 1);
        assert_eq!(tr.tracks()[0].id, id);
        assert_eq!(tr.tracks()[0].phase, Phase::Confirmed);
    }
    // Without the rescue it would have been removed after F_S frames.
    for f in 60..90u64 {
        tr.step(f, &[]);
    }
    assert!(tr.tracks().is_empty());
}

#[test]
fn an_object_the_rescue_finds_for_two_tracks_goes_to_one_and_the_other_coasts_to_its_own_target() {
    // Two targets pass 8 px apart; for eight frames the difference shows one
    // blob around both, and the rescue finds that blob for any track near it.
    let mut tr = Tracker::new(TrackerParams::plain(), 1);
    let (a, b) = (
        |t: f32| (100.0 + 3.0 * t, 100.0_f32),
        |t: f32| (300.0 - 3.0 * t, 108.0_f32),
    );
    let merged = |t: f32| {
        let ((xa, ya), (xb, yb)) = (a(t), b(t));
        Measurement {
            x: xa.min(xb) - 2.0,
            y: ya.min(yb) - 2.0,
            w: (xa - xb).abs() + 4.0,
            h: (ya - yb).abs() + 4.0,
            ..det(0.0, 0.0)
        }
    };
    let id_near = |tr: &Tracker, (x, y): (f32, f32)| {
        tr.tracks()
            .iter()
            .filter(|k| k.id != 0)
            .find(|k| {
                let (kx, ky) = k.kf.position();
                (kx - x as f64).hypot(ky - y as f64) < 2.0
            })
            .map(|k| k.id)
    };
    let mut ids = None;
    for f in 0..50u64 {
        let t = f as f32;
        if (30..38).contains(&f) {
            let m = merged(t);
            tr.step_with_rescue(f, &[m], |_| Some(m));
            let mut at: Vec<(f64, f64)> = tr
                .tracks()
                .iter()
                .filter(|k| k.id != 0)
                .map(|k| k.kf.position())
                .collect();
            at.sort_by(|p, q| p.0.total_cmp(&q.0));
            assert_eq!(at.len(), 2, "frame {f}: {at:?}");
            assert!(
                (at[0].0 - at[1].0).hypot(at[0].1 - at[1].1) > 1.0,
                "frame {f}: both tracks on one box {at:?}"
            );
        } else {
            let ((xa, ya), (xb, yb)) = (a(t), b(t));
            tr.step(f, &[det(xa, ya), det(xb, yb)]);
        }
        if f == 20 {
            ids = Some((id_near(&tr, a(t)), id_near(&tr, b(t))));
        }
    }
    let (ia, ib) = ids.unwrap();
    assert!(ia.is_some() && ib.is_some() && ia != ib, "{ia:?} {ib:?}");
    assert_eq!(id_near(&tr, a(49.0)), ia, "target a changed id");
    assert_eq!(id_near(&tr, b(49.0)), ib, "target b changed id");
}

fn boxed(x: f32, y: f32, w: f32, h: f32) -> Measurement {
    Measurement {
        x,
        y,
        w,
        h,
        ..det(0.0, 0.0)
    }
}

#[test]
fn two_confirmed_tracks_on_the_parts_of_one_large_object_become_one_with_the_earlier_id() {
    // A large object's difference in two overlapping parts, each seen on
    // every frame: two tracks are confirmed on it, then one of them ends;
    // then the parts take turns, and the part the track does not take starts
    // no new track.
    let p = TrackerParams {
        size_gate: 2.0,
        ..TrackerParams::plain()
    };
    let mut tr = Tracker::new(p, 1);
    let mut removed = Vec::new();
    let mut both = 0;
    for f in 0..30u64 {
        let x = 100.0 + f as f32;
        let parts = [
            boxed(x, 100.0, 40.0, 40.0),
            boxed(x + 15.0, 105.0, 40.0, 40.0),
        ];
        let shown: &[Measurement] = if f < 15 {
            &parts
        } else {
            &parts[(f % 2) as usize..][..1]
        };
        tr.step(f, shown);
        let confirmed = tr.tracks().iter().filter(|t| t.id != 0).count();
        both = both.max(confirmed);
        removed.extend(tr.events().iter().filter_map(|e| match e {
            TrackEvent::Removed { id } => Some(*id),
            _ => None,
        }));
    }
    assert_eq!(both, 2, "the two parts were confirmed as two tracks first");
    let ids: Vec<u64> = tr
        .tracks()
        .iter()
        .filter(|t| t.id != 0)
        .map(|t| t.id)
        .collect();
    assert_eq!(ids, [1], "one track with the earlier id holds the object");
    assert_eq!(removed, [2], "the later one ended");
    let (x, _, _, _) = tr.tracks()[0].bbox();
    assert!((x - 129.0).abs() < 20.0, "it follows the object: {x}");
}

#[test]
fn a_detection_inside_a_held_objects_box_starts_a_track_only_when_far_smaller() {
    let p = TrackerParams {
        size_gate: 2.0,
        ..TrackerParams::plain()
    };
    let mut tr = Tracker::new(p, 1);
    for f in 0..5u64 {
        tr.step(f, &[boxed(100.0, 100.0, 40.0, 40.0)]);
    }
    assert_eq!(tr.tracks().iter().filter(|t| t.id != 0).count(), 1);
    // A 24 px part of it inside its box: no new track.
    tr.step(
        5,
        &[
            boxed(100.0, 100.0, 40.0, 40.0),
            boxed(112.0, 112.0, 24.0, 24.0),
        ],
    );
    assert_eq!(
        tr.tracks().len(),
        1,
        "a part of the held object started a track"
    );
    // A 4 px target inside its box is an object of its own.
    tr.step(6, &[boxed(100.0, 100.0, 40.0, 40.0), det(110.0, 110.0)]);
    assert_eq!(
        tr.tracks().len(),
        2,
        "a small target in front of it started no track"
    );
}

#[test]
fn a_still_target_keeps_its_track_when_a_far_larger_blob_passes_within_the_gate() {
    // A 4 px target the rescue search holds where it stands; a 60 x 40 blob
    // (tree-line flicker) appears 12 px away and moves off to the right.
    let run = |size_gate: f64| {
        let p = TrackerParams {
            size_gate,
            gate_px: 30.0,
            ..TrackerParams::plain()
        };
        let mut tr = Tracker::new(p, 1);
        for f in 0..10u64 {
            tr.step(f, &[det(100.0, 100.0)]);
        }
        let id = tr.tracks()[0].id;
        for f in 10..16u64 {
            let x = 112.0 + 20.0 * (f - 10) as f32;
            let blob = Measurement {
                x: x - 30.0,
                y: 80.0,
                w: 60.0,
                h: 40.0,
                ..det(x, 100.0)
            };
            tr.step_with_rescue(f, &[blob], |_| Some(det(100.0, 100.0)));
        }
        let t = tr
            .tracks()
            .iter()
            .find(|t| t.id == id)
            .map(|t| t.kf.position());
        t.map(|(x, y)| (x - 100.0).hypot(y - 100.0))
    };
    let off = run(0.0).expect("the track lives on without the gate too");
    assert!(
        off > 20.0,
        "without the gate the blob takes the track ({off} px)"
    );
    let kept = run(2.0).expect("the track lives on");
    assert!(
        kept < 1.0,
        "the gated track stays on its target ({kept} px off)"
    );
}

#[test]
fn restarted_tracker_hands_out_ids_from_its_own_range() {
    let mut tr = Tracker::new(TrackerParams::plain(), 1_000_001);
    for f in 0..5u64 {
        tr.step(f, &[det(10.0 + f as f32, 10.0)]);
    }
    assert_eq!(tr.tracks()[0].id, 1_000_001);
}
