//! The box convention of a dataset's labels, fitted from the labels of the
//! training folds: how much larger than the object its annotators drew each
//! box (`scale`, `pad_px` of `tracker_stage.boxes`). A property of how the
//! ground truth was drawn, not of the tracker, so it is estimated rather than
//! typed in, and each held-out fold is scored with the fit of the others.
use skywatch_eval::MotRow;
use skywatch_vision::BoxConvention;

/// Pairs of (reported side, labelled side) from the frames where a track's
/// centre lies within half the labelled box's larger side of a label's
/// (`res` sorted by frame, as a replay writes it).
fn side_pairs(gt: &[MotRow], res: &[MotRow], out: &mut Vec<(f64, f64)>) {
    let centre = |r: &MotRow| (r.x + r.w / 2.0, r.y + r.h / 2.0);
    for g in gt {
        let i = res.partition_point(|r| r.frame < g.frame);
        let (gx, gy) = centre(g);
        let reach = 0.5 * g.w.max(g.h);
        let near = res[i..]
            .iter()
            .take_while(|r| r.frame == g.frame)
            .map(|r| {
                let (x, y) = centre(r);
                ((x - gx).hypot(y - gy), r)
            })
            .filter(|(d, _)| *d <= reach)
            .min_by(|a, b| a.0.total_cmp(&b.0));
        if let Some((_, r)) = near {
            out.push((r.w, g.w));
            out.push((r.h, g.h));
        }
    }
}

/// Least squares of `label = scale · side + pad` over `pairs`.
fn line(pairs: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = pairs.len() as f64;
    if pairs.len() < 20 {
        return None;
    }
    let (sx, sy) = pairs
        .iter()
        .fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
    let (mx, my) = (sx / n, sy / n);
    let (mut sxx, mut sxy) = (0.0, 0.0);
    for (x, y) in pairs {
        sxx += (x - mx) * (x - mx);
        sxy += (x - mx) * (y - my);
    }
    if sxx <= f64::EPSILON {
        return Some((1.0, my - mx));
    }
    let scale = sxy / sxx;
    Some((scale, my - scale * mx))
}

/// The convention that maps the reported boxes of `videos` (each `(labels,
/// rows)`, rows frame-sorted, in the identity convention) onto their labels:
/// a least-squares line of labelled against reported sides, fitted again on
/// the pairs within three median deviations of the first (a track on the
/// wrong object, a label cut by the frame's edge). `None` with fewer than ten
/// matched boxes.
pub fn fit<'a>(
    videos: impl Iterator<Item = (&'a [MotRow], &'a [MotRow])>,
) -> Option<BoxConvention> {
    let mut pairs = Vec::new();
    for (gt, res) in videos {
        side_pairs(gt, res, &mut pairs);
    }
    let (s, p) = line(&pairs)?;
    let mut dev: Vec<f64> = pairs.iter().map(|(x, y)| (y - (s * x + p)).abs()).collect();
    dev.sort_by(f64::total_cmp);
    let limit = 3.0 * dev[dev.len() / 2].max(0.5);
    let kept: Vec<(f64, f64)> = pairs
        .into_iter()
        .filter(|(x, y)| (y - (s * x + p)).abs() <= limit)
        .collect();
    let (scale, pad) = line(&kept).unwrap_or((s, p));
    Some(BoxConvention {
        scale: scale.clamp(0.25, 4.0) as f32,
        pad_px: pad.clamp(-64.0, 256.0) as f32,
    })
}

/// `rows` redrawn in convention `c`, each box about its centre.
pub fn apply(c: &BoxConvention, rows: &mut [MotRow]) {
    for r in rows {
        let (x, y, w, h) = c.apply((r.x as f32, r.y as f32, r.w as f32, r.h as f32));
        (r.x, r.y, r.w, r.h) = (x as f64, y as f64, w as f64, h as f64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(frame: u64, x: f64, w: f64) -> MotRow {
        MotRow {
            frame,
            id: 1,
            x,
            y: 100.0,
            w,
            h: w * 0.8,
            conf: 1.0,
            class: -1,
        }
    }

    #[test]
    fn the_labels_convention_is_recovered_from_boxes_drawn_larger_than_the_objects() {
        // Labels drawn 1.2 x the object + 22 px about its centre; objects of
        // 8 to 60 px; one frame in ten a track on something else far away.
        let truth = BoxConvention {
            scale: 1.2,
            pad_px: 22.0,
        };
        let (mut gt, mut res) = (Vec::new(), Vec::new());
        for f in 1..=300u64 {
            let w = 8.0 + (f % 53) as f64;
            let obj = row(f, 200.0 + f as f64, w);
            let mut label = vec![obj];
            apply(&truth, &mut label);
            gt.push(label[0]);
            res.push(if f % 10 == 0 { row(f, 600.0, w) } else { obj });
        }
        let c = fit(std::iter::once((&gt[..], &res[..]))).unwrap();
        assert!((c.scale - 1.2).abs() < 0.02, "{c:?}");
        assert!((c.pad_px - 22.0).abs() < 0.5, "{c:?}");
        // Too little to fit: nothing.
        assert!(fit(std::iter::once((&gt[..3], &res[..3]))).is_none());
    }
}
