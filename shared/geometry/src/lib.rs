#![warn(missing_docs)]
//! # skywatch-geometry
//!
//! Two-view geometry from point correspondences, for cameras whose poses nobody
//! knows: homography (normalised DLT) with its transfer error, fundamental matrix
//! (normalised 8-point with the rank-2 constraint) with the Sampson error, both
//! inside RANSAC with a deterministic sampler. Degenerate input (too few points,
//! collinear points) is refused, not fitted.
//!
//! Naming: `h_b_from_a` maps points of image a into image b; `f_ba` satisfies
//! `x_bᵀ · F · x_a = 0`.
//!
//! ```
//! use nalgebra::{Matrix3, Point2};
//! use skywatch_geometry::{fit_homography, transfer_error};
//! let h = Matrix3::new(1.1, 0.02, 5.0, -0.01, 0.95, -3.0, 1e-4, 0.0, 1.0);
//! let a: Vec<Point2<f64>> = (0..20).map(|i| Point2::new((i * 37 % 400) as f64, (i * 91 % 300) as f64)).collect();
//! let b: Vec<Point2<f64>> = a.iter().map(|p| skywatch_geometry::apply_h(&h, p)).collect();
//! let fit = fit_homography(&a, &b, 2.0, 100, 1).unwrap();
//! assert!(transfer_error(&fit.model, &a[3], &b[3]) < 1e-6);
//! ```

use nalgebra::{DMatrix, Matrix3, Point2, SymmetricEigen, Vector3};

/// A fitted model with the indices of its inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit {
    /// The homography or fundamental matrix, refitted on its inliers.
    pub model: Matrix3<f64>,
    /// Indices of the correspondences within the threshold.
    pub inliers: Vec<usize>,
}

/// Why a model was not fitted.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// Fewer correspondences than the model needs.
    #[error("{got} correspondences, at least {need} needed")]
    TooFewPoints {
        /// Correspondences given.
        got: usize,
        /// Correspondences the model needs.
        need: usize,
    },
    /// The two point sets differ in length.
    #[error("point sets have different lengths ({a} and {b})")]
    LengthMismatch {
        /// Points in the first image.
        a: usize,
        /// Points in the second image.
        b: usize,
    },
    /// The points do not determine a model.
    #[error("points are (nearly) collinear or coincident")]
    Degenerate,
    /// No sample gave a model that enough points agree with.
    #[error("no model with enough inliers")]
    NoConsensus,
}

/// Hartley normalisation: translate to the centroid, scale to mean distance √2.
/// Returns the transform and fails on coincident points.
fn normaliser(pts: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    let n = pts.len() as f64;
    let (mut mx, mut my) = (0.0, 0.0);
    for p in pts {
        mx += p.x;
        my += p.y;
    }
    mx /= n;
    my /= n;
    let mut d = 0.0;
    for p in pts {
        d += ((p.x - mx).powi(2) + (p.y - my).powi(2)).sqrt();
    }
    d /= n;
    if !(d.is_finite() && d > 1e-9) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / d;
    Some(Matrix3::new(
        s,
        0.0,
        -s * mx,
        0.0,
        s,
        -s * my,
        0.0,
        0.0,
        1.0,
    ))
}

/// Are the points spread in two dimensions (not on one line)?
pub fn is_spread(pts: &[Point2<f64>], min_ratio: f64) -> bool {
    if pts.len() < 3 {
        return false;
    }
    let n = pts.len() as f64;
    let (mx, my) = pts.iter().fold((0.0, 0.0), |a, p| (a.0 + p.x, a.1 + p.y));
    let (mx, my) = (mx / n, my / n);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for p in pts {
        let (dx, dy) = (p.x - mx, p.y - my);
        sxx += dx * dx;
        syy += dy * dy;
        sxy += dx * dy;
    }
    let tr = sxx + syy;
    let det = sxx * syy - sxy * sxy;
    let disc = (tr * tr / 4.0 - det).max(0.0).sqrt();
    let l1 = tr / 2.0 + disc;
    let l2 = tr / 2.0 - disc;
    l1 > 1e-9 && (l2 / l1).sqrt() >= min_ratio
}

fn apply(t: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    let v = t * Vector3::new(p.x, p.y, 1.0);
    Point2::new(v.x / v.z, v.y / v.z)
}

/// Maps a point through a homography.
pub fn apply_h(h: &Matrix3<f64>, p: &Point2<f64>) -> Point2<f64> {
    apply(h, p)
}

/// Eigenvector of the smallest eigenvalue of `AᵀA` as a 3x3 matrix (row-major).
fn null_vector(a: &DMatrix<f64>) -> Option<Matrix3<f64>> {
    let ata = a.transpose() * a;
    let eig = SymmetricEigen::new(ata);
    let (mut k, mut min) = (0, f64::INFINITY);
    for (i, v) in eig.eigenvalues.iter().enumerate() {
        if *v < min {
            min = *v;
            k = i;
        }
    }
    let v = eig.eigenvectors.column(k);
    if v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(Matrix3::new(
        v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8],
    ))
}

/// Homography `b ≈ H·a` from ≥ 4 correspondences (normalised DLT, least squares).
pub fn homography_dlt(a: &[Point2<f64>], b: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if a.len() < 4 || a.len() != b.len() {
        return None;
    }
    let ta = normaliser(a)?;
    let tb = normaliser(b)?;
    let mut m = DMatrix::zeros(2 * a.len(), 9);
    for (i, (pa, pb)) in a.iter().zip(b).enumerate() {
        let p = apply(&ta, pa);
        let q = apply(&tb, pb);
        let r = 2 * i;
        m.row_mut(r)
            .copy_from_slice(&[-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x]);
        m.row_mut(r + 1).copy_from_slice(&[
            0.0,
            0.0,
            0.0,
            -p.x,
            -p.y,
            -1.0,
            q.y * p.x,
            q.y * p.y,
            q.y,
        ]);
    }
    let hn = null_vector(&m)?;
    let h = tb.try_inverse()? * hn * ta;
    if h[(2, 2)].abs() < 1e-12 {
        return None;
    }
    let h = h / h[(2, 2)];
    h.iter().all(|v| v.is_finite()).then_some(h)
}

/// Transfer error of a correspondence under `h_b_from_a`, pixels.
pub fn transfer_error(h: &Matrix3<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let v = h * Vector3::new(a.x, a.y, 1.0);
    if v.z.abs() < 1e-12 {
        return f64::INFINITY;
    }
    ((v.x / v.z - b.x).powi(2) + (v.y / v.z - b.y).powi(2)).sqrt()
}

/// Fundamental matrix with `x_bᵀ F x_a = 0` from ≥ 8 correspondences (normalised
/// 8-point, rank 2 enforced).
pub fn fundamental_8point(a: &[Point2<f64>], b: &[Point2<f64>]) -> Option<Matrix3<f64>> {
    if a.len() < 8 || a.len() != b.len() {
        return None;
    }
    let ta = normaliser(a)?;
    let tb = normaliser(b)?;
    let mut m = DMatrix::zeros(a.len(), 9);
    for (i, (pa, pb)) in a.iter().zip(b).enumerate() {
        let p = apply(&ta, pa);
        let q = apply(&tb, pb);
        m.row_mut(i).copy_from_slice(&[
            q.x * p.x,
            q.x * p.y,
            q.x,
            q.y * p.x,
            q.y * p.y,
            q.y,
            p.x,
            p.y,
            1.0,
        ]);
    }
    let fnorm = null_vector(&m)?;
    let svd = fnorm.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let mut s = svd.singular_values;
    let (mut k, mut min) = (0, f64::INFINITY);
    for (i, v) in s.iter().enumerate() {
        if *v < min {
            min = *v;
            k = i;
        }
    }
    s[k] = 0.0;
    let f2 = u * Matrix3::from_diagonal(&s) * vt;
    let f = tb.transpose() * f2 * ta;
    let norm = f.norm();
    if !(norm.is_finite() && norm > 1e-15) {
        return None;
    }
    Some(f / norm)
}

/// Sampson distance of a correspondence under `f_ba`, pixels (first-order
/// geometric distance to the epipolar constraint).
pub fn sampson_error(f: &Matrix3<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    let xa = Vector3::new(a.x, a.y, 1.0);
    let xb = Vector3::new(b.x, b.y, 1.0);
    let fa = f * xa;
    let fb = f.transpose() * xb;
    let num = xb.dot(&fa);
    let den = fa.x * fa.x + fa.y * fa.y + fb.x * fb.x + fb.y * fb.y;
    if den <= 1e-30 {
        return f64::INFINITY;
    }
    (num * num / den).sqrt()
}

/// The epipoles of `f_ba` (`b^T F a = 0`): in the first image (`F e_a = 0`) and
/// in the second (`F^T e_b = 0`), or `None` for one at infinity (the other
/// camera's centre in the plane through this camera's centre parallel to its
/// image, to within a millionth of the null vector's length).
pub fn epipoles(f: &Matrix3<f64>) -> (Option<Point2<f64>>, Option<Point2<f64>>) {
    let point = |m: Matrix3<f64>| {
        let eig = SymmetricEigen::new(m.transpose() * m);
        let k = eig.eigenvalues.imin();
        let v: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
        (v.iter().all(|x| x.is_finite()) && v.z.abs() > 1e-6 * v.norm())
            .then(|| Point2::new(v.x / v.z, v.y / v.z))
    };
    (point(*f), point(f.transpose()))
}

/// Deterministic sampler (no dependency; the same fit on every run).
struct Lcg(u64);
impl Lcg {
    fn below(&mut self, n: usize) -> usize {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 33) % n as u64) as usize
    }
    fn sample(&mut self, n: usize, k: usize, out: &mut Vec<usize>) {
        out.clear();
        while out.len() < k {
            let i = self.below(n);
            if !out.contains(&i) {
                out.push(i);
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn ransac<M, E>(
    a: &[Point2<f64>],
    b: &[Point2<f64>],
    minimal: usize,
    threshold: f64,
    iterations: usize,
    seed: u64,
    mut model: M,
    error: E,
) -> Result<Fit, GeometryError>
where
    M: FnMut(&[Point2<f64>], &[Point2<f64>]) -> Option<Matrix3<f64>>,
    E: Fn(&Matrix3<f64>, &Point2<f64>, &Point2<f64>) -> f64,
{
    if a.len() != b.len() {
        return Err(GeometryError::LengthMismatch {
            a: a.len(),
            b: b.len(),
        });
    }
    if a.len() < minimal {
        return Err(GeometryError::TooFewPoints {
            got: a.len(),
            need: minimal,
        });
    }
    if !is_spread(a, 0.01) || !is_spread(b, 0.01) {
        return Err(GeometryError::Degenerate);
    }
    let mut rng = Lcg(seed ^ 0x9E37_79B9_7F4A_7C15);
    let mut idx = Vec::with_capacity(minimal);
    let mut sa = Vec::with_capacity(minimal);
    let mut sb = Vec::with_capacity(minimal);
    let mut best: Option<(usize, f64, Matrix3<f64>)> = None;
    let iterations = if a.len() == minimal {
        1
    } else {
        iterations.max(1)
    };
    for _ in 0..iterations {
        rng.sample(a.len(), minimal, &mut idx);
        sa.clear();
        sb.clear();
        for &i in &idx {
            sa.push(a[i]);
            sb.push(b[i]);
        }
        let Some(m) = model(&sa, &sb) else { continue };
        let mut count = 0;
        let mut cost = 0.0;
        // A model that can no longer reach the best count is not scored to the
        // end (the same model wins as when every model is).
        let floor = best.as_ref().map_or(0, |b| b.0);
        for (k, (pa, pb)) in a.iter().zip(b).enumerate() {
            let e = error(&m, pa, pb);
            if e < threshold {
                count += 1;
                cost += e;
            } else {
                cost += threshold;
            }
            if count + (a.len() - k - 1) < floor {
                break;
            }
        }
        if best
            .as_ref()
            .is_none_or(|b| count > b.0 || (count == b.0 && cost < b.1))
        {
            best = Some((count, cost, m));
        }
    }
    let Some((count, _, m)) = best else {
        return Err(GeometryError::NoConsensus);
    };
    if count < minimal {
        return Err(GeometryError::NoConsensus);
    }
    // Refit on all inliers.
    let inl: Vec<usize> = (0..a.len())
        .filter(|&i| error(&m, &a[i], &b[i]) < threshold)
        .collect();
    let ia: Vec<Point2<f64>> = inl.iter().map(|&i| a[i]).collect();
    let ib: Vec<Point2<f64>> = inl.iter().map(|&i| b[i]).collect();
    let refit = model(&ia, &ib).unwrap_or(m);
    let inliers: Vec<usize> = (0..a.len())
        .filter(|&i| error(&refit, &a[i], &b[i]) < threshold)
        .collect();
    let (model_out, inliers) = if inliers.len() >= inl.len() {
        (refit, inliers)
    } else {
        (m, inl)
    };
    Ok(Fit {
        model: model_out,
        inliers,
    })
}

/// Homography `h_b_from_a` by RANSAC (4-point samples, transfer-error threshold).
pub fn fit_homography(
    a: &[Point2<f64>],
    b: &[Point2<f64>],
    threshold_px: f64,
    iterations: usize,
    seed: u64,
) -> Result<Fit, GeometryError> {
    ransac(
        a,
        b,
        4,
        threshold_px,
        iterations,
        seed,
        homography_dlt,
        transfer_error,
    )
}

/// Fundamental matrix `f_ba` by RANSAC (8-point samples, Sampson threshold).
pub fn fit_fundamental(
    a: &[Point2<f64>],
    b: &[Point2<f64>],
    threshold_px: f64,
    iterations: usize,
    seed: u64,
) -> Result<Fit, GeometryError> {
    ransac(
        a,
        b,
        8,
        threshold_px,
        iterations,
        seed,
        fundamental_8point,
        sampson_error,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    struct Rng(u64);
    impl Rng {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn project(
        k: &Matrix3<f64>,
        r: &Matrix3<f64>,
        c: &Vector3<f64>,
        p: &Vector3<f64>,
    ) -> Point2<f64> {
        let q = k * (r * (p - c));
        Point2::new(q.x / q.z, q.y / q.z)
    }

    /// Intrinsics, then rotation and centre of each of two cameras.
    struct Rig {
        k: Matrix3<f64>,
        r1: Matrix3<f64>,
        c1: Vector3<f64>,
        r2: Matrix3<f64>,
        c2: Vector3<f64>,
    }

    fn rig() -> Rig {
        Rig {
            k: Matrix3::new(1000.0, 0.0, 640.0, 0.0, 1000.0, 360.0, 0.0, 0.0, 1.0),
            r1: Matrix3::identity(),
            c1: Vector3::new(0.0, 0.0, -200.0),
            r2: *Rotation3::from_euler_angles(0.05, -0.6, 0.02).matrix(),
            c2: Vector3::new(120.0, 5.0, -160.0),
        }
    }

    /// Two cameras looking at a cloud of 3D points; `outliers` of the pairs are
    /// replaced by random points.
    fn two_views(
        n: usize,
        outliers: usize,
        noise: f64,
    ) -> (Vec<Point2<f64>>, Vec<Point2<f64>>, Vec<bool>) {
        let mut rng = Rng(3);
        let Rig { k, r1, c1, r2, c2 } = rig();
        let (mut a, mut b, mut good) = (Vec::new(), Vec::new(), Vec::new());
        for i in 0..n {
            let p = Vector3::new(
                rng.unit() * 120.0 - 60.0,
                rng.unit() * 80.0 - 40.0,
                rng.unit() * 90.0 - 45.0,
            );
            let mut pa = project(&k, &r1, &c1, &p);
            let mut pb = project(&k, &r2, &c2, &p);
            pa.x += (rng.unit() - 0.5) * noise;
            pb.y += (rng.unit() - 0.5) * noise;
            if i < outliers {
                pb = Point2::new(rng.unit() * 1280.0, rng.unit() * 720.0);
            }
            a.push(pa);
            b.push(pb);
            good.push(i >= outliers);
        }
        (a, b, good)
    }

    #[test]
    fn fundamental_matrix_is_recovered_and_ransac_rejects_the_outliers() {
        let (a, b, good) = two_views(80, 20, 0.5);
        let fit = fit_fundamental(&a, &b, 1.5, 500, 7).unwrap();
        for (i, g) in good.iter().enumerate() {
            let e = sampson_error(&fit.model, &a[i], &b[i]);
            if *g {
                assert!(e < 1.5, "inlier {i} has error {e}");
            }
        }
        let false_inliers = fit.inliers.iter().filter(|&&i| !good[i]).count();
        assert!(false_inliers <= 2, "{false_inliers} outliers accepted");
        assert!(fit.inliers.len() >= 55);
    }

    #[test]
    fn the_epipoles_are_where_each_camera_sees_the_other() {
        let (a, b, _) = two_views(40, 0, 0.0);
        let f = fundamental_8point(&a, &b).unwrap();
        let Rig { k, r1, c1, r2, c2 } = rig();
        let (ea, eb) = epipoles(&f);
        let (ea, eb) = (ea.unwrap(), eb.unwrap());
        let (ta, tb) = (project(&k, &r1, &c1, &c2), project(&k, &r2, &c2, &c1));
        assert!((ea - ta).norm() < 1e-3, "{ea} against {ta}");
        assert!((eb - tb).norm() < 1e-3, "{eb} against {tb}");
        // Parallel image planes side by side: both epipoles at infinity.
        let f = Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
        assert_eq!(epipoles(&f), (None, None));
    }

    #[test]
    fn homography_is_recovered_from_a_plane_with_outliers() {
        let h = Matrix3::new(0.9, 0.1, 30.0, -0.05, 1.1, -12.0, 2e-4, -1e-4, 1.0);
        let mut rng = Rng(9);
        let a: Vec<Point2<f64>> = (0..60)
            .map(|_| Point2::new(rng.unit() * 1200.0, rng.unit() * 700.0))
            .collect();
        let mut b: Vec<Point2<f64>> = a.iter().map(|p| apply_h(&h, p)).collect();
        for p in b.iter_mut().take(15) {
            *p = Point2::new(rng.unit() * 1200.0, rng.unit() * 700.0);
        }
        let fit = fit_homography(&a, &b, 1.0, 300, 1).unwrap();
        assert_eq!(fit.inliers.len(), 45);
        assert!(fit.inliers.iter().all(|&i| i >= 15));
        for i in 15..60 {
            assert!(transfer_error(&fit.model, &a[i], &b[i]) < 1e-6);
        }
    }

    #[test]
    fn collinear_or_too_few_points_are_refused() {
        let a: Vec<Point2<f64>> = (0..20)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64))
            .collect();
        let b = a.clone();
        assert_eq!(
            fit_homography(&a, &b, 1.0, 50, 1).unwrap_err(),
            GeometryError::Degenerate
        );
        assert_eq!(
            fit_fundamental(&a[..5], &b[..5], 1.0, 50, 1).unwrap_err(),
            GeometryError::TooFewPoints { got: 5, need: 8 }
        );
        assert!(matches!(
            fit_fundamental(&a, &b[..3], 1.0, 50, 1),
            Err(GeometryError::LengthMismatch { .. })
        ));
    }
}
