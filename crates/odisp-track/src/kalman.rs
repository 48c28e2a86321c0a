//! A constant-velocity Kalman filter of one quantity: the state is (value, rate), the model moves
//! the value by its rate and lets the rate wander by white-noise acceleration.
//!
//! Predict over `dt` seconds with acceleration standard deviation `a`:
//! `x = F x`, `P = F P Fᵀ + Q` with `F = [[1, dt], [0, 1]]` and
//! `Q = a² [[dt⁴/4, dt³/2], [dt³/2, dt²]]`. Update with a measurement `z` of the value of variance
//! `r`: innovation `y = z - x₀`, `S = P₀₀ + r`, gain `K = P[:, 0] / S`, `x += K y`,
//! `P = (I - K H) P`.

/// State and covariance of one filtered quantity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConstantVelocity {
    /// (value, rate per second)
    pub x: [f64; 2],
    /// Covariance of `x`.
    pub p: [[f64; 2]; 2],
}

impl ConstantVelocity {
    /// Start at `value` with variance `value_var`, rate 0 with variance `rate_var`.
    pub fn new(value: f64, value_var: f64, rate_var: f64) -> Self {
        ConstantVelocity {
            x: [value, 0.0],
            p: [[value_var, 0.0], [0.0, rate_var]],
        }
    }

    pub fn value(&self) -> f64 {
        self.x[0]
    }

    pub fn rate(&self) -> f64 {
        self.x[1]
    }

    pub fn value_var(&self) -> f64 {
        self.p[0][0]
    }

    pub fn rate_var(&self) -> f64 {
        self.p[1][1]
    }

    /// Covariance of value and rate.
    pub fn cross_var(&self) -> f64 {
        self.p[0][1]
    }

    /// Move the state `dt` seconds ahead; `accel_sd` is the acceleration's standard deviation.
    pub fn predict(&mut self, dt: f64, accel_sd: f64) {
        let [v, r] = self.x;
        self.x = [v + r * dt, r];
        let [[a, b], [_, d]] = self.p;
        // F P Fᵀ
        let p00 = a + 2.0 * b * dt + d * dt * dt;
        let p01 = b + d * dt;
        let q = accel_sd * accel_sd;
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        self.p = [
            [p00 + q * dt4 / 4.0, p01 + q * dt3 / 2.0],
            [p01 + q * dt3 / 2.0, d + q * dt2],
        ];
    }

    /// Move the state `dt` seconds ahead under a non-linear motion: `x_new` is the moved state
    /// and `jac` the Jacobian of the motion at the current state (an extended Kalman filter's
    /// prediction), with the same white-acceleration noise as [`Self::predict`].
    pub fn predict_with(&mut self, dt: f64, accel_sd: f64, x_new: [f64; 2], jac: [[f64; 2]; 2]) {
        let p = self.p;
        // J P Jᵀ
        let mut jp = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                jp[i][j] = jac[i][0] * p[0][j] + jac[i][1] * p[1][j];
            }
        }
        let mut q = [[0.0; 2]; 2];
        for i in 0..2 {
            for j in 0..2 {
                q[i][j] = jp[i][0] * jac[j][0] + jp[i][1] * jac[j][1];
            }
        }
        let a = accel_sd * accel_sd;
        let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
        let off = 0.5 * (q[0][1] + q[1][0]) + a * dt3 / 2.0;
        self.x = x_new;
        self.p = [[q[0][0] + a * dt4 / 4.0, off], [off, q[1][1] + a * dt2]];
    }

    /// Variance of the innovation for a measurement of variance `meas_var`.
    pub fn innovation_var(&self, meas_var: f64) -> f64 {
        self.p[0][0] + meas_var
    }

    /// Correct the state with a measurement `z` of the value (variance `meas_var`); returns the
    /// innovation `z - predicted value`.
    pub fn update(&mut self, z: f64, meas_var: f64) -> f64 {
        let y = z - self.x[0];
        let s = self.innovation_var(meas_var);
        let [[a, b], [_, d]] = self.p;
        let k = [a / s, b / s];
        self.x = [self.x[0] + k[0] * y, self.x[1] + k[1] * y];
        // (I - K H) P, kept symmetric
        let p00 = (1.0 - k[0]) * a;
        let p01 = (1.0 - k[0]) * b;
        let p11 = d - k[1] * b;
        self.p = [[p00, p01], [p01, p11]];
        y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_matches_the_hand_computed_filter() {
        // P0 = diag(4, 1), x0 = (10, 2), dt = 1, no process noise:
        // x' = (12, 2), P' = [[5, 1], [1, 1]]; z = 14, r = 5: S = 10, K = (0.5, 0.1),
        // x = (12 + 0.5 * 2, 2 + 0.1 * 2) = (13, 2.2), P = [[2.5, 0.5], [0.5, 0.9]].
        let mut f = ConstantVelocity {
            x: [10.0, 2.0],
            p: [[4.0, 0.0], [0.0, 1.0]],
        };
        f.predict(1.0, 0.0);
        assert_eq!(f.x, [12.0, 2.0]);
        assert_eq!(f.p, [[5.0, 1.0], [1.0, 1.0]]);
        let y = f.update(14.0, 5.0);
        assert_eq!(y, 2.0);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(f.x[0], 13.0) && close(f.x[1], 2.2), "{:?}", f.x);
        assert!(close(f.p[0][0], 2.5) && close(f.p[0][1], 0.5) && close(f.p[1][1], 0.9));
        assert_eq!(f.p[0][1], f.p[1][0]);
    }

    #[test]
    fn the_linear_motion_through_predict_with_equals_predict() {
        let mut a = ConstantVelocity {
            x: [3.0, -1.0],
            p: [[2.0, 0.3], [0.3, 0.7]],
        };
        let mut b = a;
        a.predict(0.2, 1.5);
        b.predict_with(0.2, 1.5, [3.0 - 0.2, -1.0], [[1.0, 0.2], [0.0, 1.0]]);
        assert_eq!(a.x, b.x);
        for i in 0..2 {
            for j in 0..2 {
                assert!((a.p[i][j] - b.p[i][j]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn process_noise_follows_the_white_acceleration_model() {
        // from zero covariance, Q alone: a² [[dt⁴/4, dt³/2], [dt³/2, dt²]], a = 2, dt = 0.5
        let mut f = ConstantVelocity::new(0.0, 0.0, 0.0);
        f.predict(0.5, 2.0);
        assert!((f.p[0][0] - 4.0 * 0.0625 / 4.0).abs() < 1e-12);
        assert!((f.p[0][1] - 4.0 * 0.125 / 2.0).abs() < 1e-12);
        assert!((f.p[1][1] - 4.0 * 0.25).abs() < 1e-12);
    }

    #[test]
    fn a_noisy_ramp_gives_its_slope() {
        // value 3 + 1.5 t, measured every 0.1 s with a deterministic ±0.3 wobble
        let mut f = ConstantVelocity::new(3.0, 1.0, 100.0);
        for k in 1..200 {
            let t = k as f64 * 0.1;
            let wobble = if k % 2 == 0 { 0.3 } else { -0.3 };
            f.predict(0.1, 0.05);
            f.update(3.0 + 1.5 * t + wobble, 0.09);
        }
        assert!((f.rate() - 1.5).abs() < 0.05, "rate {}", f.rate());
        assert!(
            (f.value() - (3.0 + 1.5 * 19.9)).abs() < 0.3,
            "value {}",
            f.value()
        );
        assert!(f.rate_var() < 0.05 && f.value_var() < 0.09);
    }
}
