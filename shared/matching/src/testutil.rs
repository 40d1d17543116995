//! Track histories and two-camera scenes the unit tests share.
use crate::{Obs, TrackHistory, TrackKey};

pub(crate) fn hist(camera: u32, id: u64, pts: &[(u64, f64, f64)]) -> TrackHistory {
    TrackHistory {
        key: TrackKey {
            camera,
            local_id: id,
        },
        obs: pts
            .iter()
            .map(|&(t, x, y)| Obs {
                t_ns: t,
                cx: x,
                cy: y,
                size: 4.0,
            })
            .collect(),
        seen: pts.len() as u64,
        first_seen_ns: pts.first().map(|p| p.0).unwrap_or(0),
        last_seen_ns: pts.last().map(|p| p.0).unwrap_or(0),
        ..TrackHistory::empty()
    }
}

/// A 3D point seen by two pinhole cameras (second one rotated and moved).
pub(crate) fn views(p: [f64; 3]) -> ((f64, f64), (f64, f64)) {
    let f = 1000.0;
    let (x, y, z) = (p[0], p[1], p[2] + 200.0);
    let a = (f * x / z + 640.0, f * y / z + 360.0);
    let (c, s) = (0.5f64.cos(), 0.5f64.sin());
    let (x2, z2) = (
        c * (p[0] - 80.0) - s * (p[2] + 180.0),
        s * (p[0] - 80.0) + c * (p[2] + 180.0),
    );
    let b = (f * x2 / z2 + 640.0, f * (p[1] + 3.0) / z2 + 360.0);
    (a, b)
}

/// The 3D path of object `o` (0, 1, 2, …) at `t` seconds: each object on a
/// smooth path of its own.
pub(crate) fn path(o: f64, t: f64) -> [f64; 3] {
    [
        40.0 * (0.3 * t + o).sin() + 10.0 * o,
        -20.0 - 15.0 * (0.5 * t + 2.0 * o).cos(),
        30.0 * (0.2 * t + 3.0 * o).sin(),
    ]
}

/// Three objects on independent 3D paths, seen by camera 0 and camera 1;
/// camera 1 also sees an object camera 0 does not.
pub(crate) fn scene() -> Vec<TrackHistory> {
    let mut out = Vec::new();
    for obj in 0..4u64 {
        let mut a = Vec::new();
        let mut b = Vec::new();
        for k in 0..200u64 {
            let t = k as f64 / 30.0;
            let (pa, pb) = views(path(obj as f64, t));
            a.push((k * 33_333_333, pa.0, pa.1));
            b.push((k * 33_333_333 + 1_000_000, pb.0, pb.1));
        }
        if obj < 3 {
            out.push(hist(0, 10 + obj, &a));
        }
        out.push(hist(1, 20 + obj, &b));
    }
    out
}
