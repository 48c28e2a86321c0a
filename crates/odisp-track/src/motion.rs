//! Distance, closing speed and time to collision from a filtered disparity and its rate.
//!
//! With `Z = f B / d` (depth along the optical axis), `Ż = -f B ḋ / d²`, so the closing speed is
//! `v = -Ż = f B ḋ / d²` and the time to collision, distance over closing speed, is
//! `τ = Z / v = d / ḋ`: it needs no calibration at all. Uncertainties are propagated to first
//! order from the filter's covariance of `(d, ḋ)` (the delta method): `σ² = gᵀ P g` with `g` the
//! gradient of the quantity with respect to `(d, ḋ)`.

/// The motion figures of one object at one time; distance and speed need the rig.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    pub distance_m: Option<(f64, f64)>,
    pub closing_speed_mps: Option<(f64, f64)>,
    pub ttc_s: Option<(f64, f64)>,
}

/// Disparity `d` (px), its rate `rate` (px/s) and their covariance `p`; `fb` is focal length
/// (pixels) times baseline (metres) when known. TTC is given while the object closes: its
/// disparity grows by more than `closing_sigmas` standard deviations of the rate. The closing speed
/// is given while its standard deviation is at most `max_speed_sd` (m/s; infinity for always): a
/// new track's rate is not yet known, and an unknown speed is said so rather than guessed.
pub fn motion(
    d: f64,
    rate: f64,
    p: [[f64; 2]; 2],
    fb: Option<f64>,
    closing_sigmas: f64,
    max_speed_sd: f64,
) -> Motion {
    let sd = |g: [f64; 2]| {
        (g[0] * g[0] * p[0][0] + 2.0 * g[0] * g[1] * p[0][1] + g[1] * g[1] * p[1][1])
            .max(0.0)
            .sqrt()
    };
    let mut m = Motion::default();
    if d <= 0.0 || !d.is_finite() || !rate.is_finite() {
        return m;
    }
    if let Some(fb) = fb {
        m.distance_m = Some((fb / d, sd([-fb / (d * d), 0.0])));
        let speed_sd = sd([-2.0 * fb * rate / (d * d * d), fb / (d * d)]);
        if speed_sd <= max_speed_sd {
            m.closing_speed_mps = Some((fb * rate / (d * d), speed_sd));
        }
    }
    let rate_sd = p[1][1].max(0.0).sqrt();
    if rate > 0.0 && rate > closing_sigmas * rate_sd {
        m.ttc_s = Some((d / rate, sd([1.0 / rate, -d / (rate * rate)])));
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_object_closing_at_constant_speed() {
        // f B = 500 px m; at Z = 10 m closing at 5 m/s: d = 50 px, ḋ = f B v / Z² = 25 px/s,
        // τ = 2 s, which is also d / ḋ
        let m = motion(50.0, 25.0, [[0.0; 2]; 2], Some(500.0), 1.0, f64::INFINITY);
        assert_eq!(m.distance_m, Some((10.0, 0.0)));
        assert_eq!(m.closing_speed_mps, Some((5.0, 0.0)));
        assert_eq!(m.ttc_s, Some((2.0, 0.0)));
    }

    #[test]
    fn uncertainties_follow_the_delta_method() {
        // σ_d = 0.5 px, σ_ḋ = 2 px/s, uncorrelated, at d = 50, ḋ = 25, f B = 500:
        // σ_Z = f B σ_d / d² = 0.1; σ_v² = (2 f B ḋ / d³)² σ_d² + (f B / d²)² σ_ḋ²
        //      = (0.2)² 0.25 + (0.2)² 4 = 0.17; σ_τ² = σ_d² / ḋ² + d² σ_ḋ² / ḋ⁴ = 0.0004 + 0.0256
        let p = [[0.25, 0.0], [0.0, 4.0]];
        let m = motion(50.0, 25.0, p, Some(500.0), 1.0, f64::INFINITY);
        let close = |a: f64, b: f64| (a - b).abs() < 1e-9;
        assert!(close(m.distance_m.unwrap().1, 0.1));
        assert!(close(m.closing_speed_mps.unwrap().1, 0.17f64.sqrt()));
        assert!(close(m.ttc_s.unwrap().1, 0.026f64.sqrt()));
    }

    #[test]
    fn no_ttc_while_receding_or_within_the_noise_and_no_distance_without_a_rig() {
        let p = [[0.25, 0.0], [0.0, 4.0]];
        assert!(motion(50.0, -3.0, p, Some(500.0), 1.0, f64::INFINITY)
            .ttc_s
            .is_none());
        assert!(motion(50.0, 1.5, p, Some(500.0), 1.0, f64::INFINITY)
            .ttc_s
            .is_none());
        assert!(motion(50.0, 2.5, p, Some(500.0), 1.0, f64::INFINITY)
            .ttc_s
            .is_some());
        let m = motion(50.0, 25.0, p, None, 1.0, f64::INFINITY);
        assert!(m.distance_m.is_none() && m.closing_speed_mps.is_none());
        assert_eq!(m.ttc_s.unwrap().0, 2.0);
        assert_eq!(
            motion(0.0, 1.0, p, Some(500.0), 1.0, f64::INFINITY),
            Motion::default()
        );
    }

    #[test]
    fn an_uncertain_closing_speed_is_withheld_but_distance_and_ttc_stay() {
        // σ_v = √0.17 ≈ 0.41 m/s (the delta-method case above)
        let p = [[0.25, 0.0], [0.0, 4.0]];
        let m = motion(50.0, 25.0, p, Some(500.0), 1.0, 0.42);
        assert_eq!(m.closing_speed_mps.unwrap().0, 5.0);
        let m = motion(50.0, 25.0, p, Some(500.0), 1.0, 0.40);
        assert!(m.closing_speed_mps.is_none());
        assert_eq!(m.distance_m.unwrap().0, 10.0);
        assert_eq!(m.ttc_s.unwrap().0, 2.0);
    }
}
