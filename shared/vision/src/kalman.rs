//! Discrete constant-velocity Kalman filter of a box centre.
//!
//! State `[x, y, vx, vy]` (pixels, pixels per frame), measurement `[x, y]`.
//! `Q = q·I₄`, `R = r·I₂` as in seed 001 (q = 10, r = 0.001: the filter trusts the
//! detections and adapts fast to changes of speed).

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Matrix4x2, Vector2, Vector4};

/// A constant-velocity filter; `dt` is one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kalman {
    /// State: centre x, y (px) and velocity vx, vy (px per frame).
    pub x: Vector4<f64>,
    /// State covariance.
    pub p: Matrix4<f64>,
    q: f64,
    r: f64,
}

fn transition() -> Matrix4<f64> {
    Matrix4::new(
        1.0, 0.0, 1.0, 0.0, //
        0.0, 1.0, 0.0, 1.0, //
        0.0, 0.0, 1.0, 0.0, //
        0.0, 0.0, 0.0, 1.0,
    )
}

fn observation() -> Matrix2x4<f64> {
    Matrix2x4::new(
        1.0, 0.0, 0.0, 0.0, //
        0.0, 1.0, 0.0, 0.0,
    )
}

impl Kalman {
    /// Starts at position `(x, y)` with zero velocity; the initial covariance is
    /// `p0_pos` for the position and `p0_vel` for the velocity.
    pub fn new(x: f64, y: f64, q: f64, r: f64, p0_pos: f64, p0_vel: f64) -> Self {
        Self {
            x: Vector4::new(x, y, 0.0, 0.0),
            p: Matrix4::from_diagonal(&Vector4::new(p0_pos, p0_pos, p0_vel, p0_vel)),
            q,
            r,
        }
    }

    /// Advances one frame; returns the predicted position.
    pub fn predict(&mut self) -> (f64, f64) {
        let f = transition();
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + Matrix4::identity() * self.q;
        (self.x[0], self.x[1])
    }

    /// Corrects with a measured position.
    pub fn update(&mut self, zx: f64, zy: f64) {
        let h = observation();
        let z = Vector2::new(zx, zy);
        let y = z - h * self.x;
        let s = h * self.p * h.transpose() + Matrix2::identity() * self.r;
        // S is symmetric positive definite (P is, R > 0); fall back to no update if
        // it is not invertible (r = 0 with a degenerate P).
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let k: Matrix4x2<f64> = self.p * h.transpose() * s_inv;
        self.x += k * y;
        let i_kh = Matrix4::identity() - k * h;
        // Joseph form keeps P symmetric positive semi-definite.
        self.p =
            i_kh * self.p * i_kh.transpose() + k * (Matrix2::identity() * self.r) * k.transpose();
    }

    /// The estimated centre, px.
    pub fn position(&self) -> (f64, f64) {
        (self.x[0], self.x[1])
    }
    /// The estimated velocity, px per frame.
    pub fn velocity(&self) -> (f64, f64) {
        (self.x[2], self.x[3])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_predict_update_step_matches_the_closed_form_gain() {
        // Per axis the state is [p, v] with P0 = diag(a, c); after predict
        // P = [[a + c + q, c], [c, c + q]], gain K = [P00, P10] / (P00 + r).
        let (a, c, q, r) = (4.0, 2.0, 0.5, 1.0);
        let mut k = Kalman::new(10.0, -3.0, q, r, a, c);
        k.x[2] = 1.0; // vx
        k.predict();
        assert!((k.x[0] - 11.0).abs() < 1e-12);
        let p00 = a + c + q;
        let p10 = c;
        let gain_p = p00 / (p00 + r);
        let gain_v = p10 / (p00 + r);
        let z = 13.0;
        k.update(z, -3.0);
        let innov = z - 11.0;
        assert!((k.x[0] - (11.0 + gain_p * innov)).abs() < 1e-12);
        assert!((k.x[2] - (1.0 + gain_v * innov)).abs() < 1e-12);
        // Posterior position variance (1 - K_p) P00 (Joseph form agrees).
        assert!((k.p[(0, 0)] - (1.0 - gain_p) * p00).abs() < 1e-9);
        // The y axis saw a zero innovation: its state is unchanged.
        assert!((k.x[1] + 3.0).abs() < 1e-12);
        assert!(k.x[3].abs() < 1e-12);
    }

    #[test]
    fn filter_learns_a_constant_velocity_from_exact_measurements() {
        let mut k = Kalman::new(0.0, 0.0, 10.0, 0.001, 10.0, 100.0);
        for t in 1..30 {
            k.predict();
            k.update(2.5 * t as f64, -(t as f64));
        }
        let (vx, vy) = k.velocity();
        assert!((vx - 2.5).abs() < 1e-3, "vx {vx}");
        assert!((vy + 1.0).abs() < 1e-3, "vy {vy}");
        let (px, py) = k.predict();
        assert!((px - 75.0).abs() < 1e-2 && (py + 30.0).abs() < 1e-2);
    }
}
