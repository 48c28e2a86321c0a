//! The tracker: each object's left box and disparity filtered over time, detections assigned to
//! tracks, tracks born and ended by documented rules.
//!
//! Per frame, in order ([`Tracker::update`]):
//! 1. **Predict** every live track to the frame's time: one constant-velocity Kalman filter each
//!    for the box centre, width and height (pixels, see [`crate::kalman`]), and one for the
//!    disparity, filtered directly (where stereo noise is roughly constant) with the motion of an
//!    object whose depth changes at a constant rate (an extended Kalman filter's prediction:
//!    `d' = d² / (d - ḋ dt)`, which a straight line in disparity would lag behind).
//! 2. **Associate** by the Kuhn-Munkres method on the cost `(1 - IoU) + |Δd| / gate` (plus
//!    [`TrackerParams::class_change_cost`] when the classes differ), between predicted and detected
//!    left boxes (each widened by [`TrackerParams::iou_pad_px`] for the IoU). A pair is allowed when IoU >= [`TrackerParams::min_iou`] and `|Δd| <= gate`,
//!    `gate = disparity_gate_px + disparity_gate_rel * d`. Detections scoring at least
//!    [`TrackerParams::birth_score`] are assigned first, to every live track; weaker ones (down to
//!    the detector's threshold) then only to confirmed tracks still unmatched, so that an object
//!    whose score dips keeps its track.
//! 3. **Update** each matched track's filters with its detection (a disparity far from the
//!    prediction is down-weighted; after [`TrackerParams::disparity_reset_after`] such in a row the
//!    disparity filter starts again from the latest).
//! 4. **End** tentative tracks that missed, and confirmed tracks unmatched for longer than
//!    [`TrackerParams::max_coast_s`] (they coast on their prediction until then, unreported).
//! 5. **Birth**: every strong detection left over starts a tentative track. A track is confirmed
//!    (gets its id and is reported) after [`TrackerParams::min_hits`] hits, or at once during the
//!    sequence's first `min_hits` frames.
//!
//! Reported objects carry the filtered box and disparity with their standard deviations and, from
//! [`crate::motion`], distance, closing speed (while its deviation is at most
//! [`TrackerParams::max_speed_sd_mps`]) and time to collision.

use crate::assignment::min_cost;
use crate::kalman::ConstantVelocity;
use crate::motion::motion;
use odisp_core::detection::Detection;
use odisp_core::disparity::right_box_from_disparity;
use odisp_core::geometry::BBox;
use odisp_core::tracks::TrackedObject;
use std::collections::BTreeMap;

/// Every rule of the tracker, with its default. Read from TOML (`odisp track --tracker FILE`), any
/// field left out keeps its default.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerParams {
    /// Detections at or above this score start tracks and are assigned first.
    pub birth_score: f64,
    /// Smallest IoU between a track's predicted left box and a detection's, both widened first
    /// by [`TrackerParams::iou_pad_px`].
    pub min_iou: f64,
    /// Pixels added on every side of both boxes before their IoU is taken for the assignment: a
    /// box a few pixels tall overlaps its own prediction little after a pixel or two of error,
    /// and widening both keeps small objects assignable (a buffered IoU). 0 = plain IoU.
    pub iou_pad_px: f64,
    /// Disparity gate: `|Δd| <= disparity_gate_px + disparity_gate_rel * d`.
    pub disparity_gate_px: f64,
    pub disparity_gate_rel: f64,
    /// Added to the cost of assigning a detection of another class than the track's.
    pub class_change_cost: f64,
    /// Hits before a track is confirmed and reported.
    pub min_hits: u32,
    /// Seconds a confirmed track survives without a detection.
    pub max_coast_s: f64,
    /// Box measurement noise: standard deviation `box_noise_px + box_noise_rel * height`.
    pub box_noise_px: f64,
    pub box_noise_rel: f64,
    /// Box acceleration standard deviation, in box heights per second squared.
    pub box_accel: f64,
    /// Disparity measurement noise: standard deviation `disparity_noise_px +
    /// disparity_noise_rel * d`.
    pub disparity_noise_px: f64,
    pub disparity_noise_rel: f64,
    /// Disparity acceleration standard deviation, `disparity_accel_rel * d` per second squared,
    /// around the motion of an object whose depth changes at a constant rate.
    pub disparity_accel_rel: f64,
    /// TTC is reported while the disparity rate exceeds this many of its standard deviations.
    pub closing_sigmas: f64,
    /// A disparity measurement further than this many standard deviations of the innovation from
    /// the prediction is down-weighted (its variance scaled by the square of the excess), so that
    /// one wrong match does not throw the rate off; a lasting change is still followed.
    pub disparity_outlier_sigmas: f64,
    /// After this many disparity measurements in a row beyond `disparity_outlier_sigmas` of the
    /// prediction, the disparity filter starts again from the latest one, its rate unknown: a
    /// track born with a wrong disparity (a box matched to a neighbour in the right eye), or one
    /// that took over another object, would otherwise follow the true one only slowly. 0 = never.
    pub disparity_reset_after: u32,
    /// Closing speed is reported while its standard deviation is at most this (m/s): for a new
    /// track's first frames, before its rate is known, the speed is left out (null) instead of
    /// guessed. Distance and TTC are not affected.
    pub max_speed_sd_mps: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        TrackerParams {
            birth_score: 0.5,
            min_iou: 0.2,
            iou_pad_px: 0.0,
            disparity_gate_px: 3.0,
            disparity_gate_rel: 0.4,
            class_change_cost: 0.3,
            min_hits: 2,
            max_coast_s: 0.5,
            box_noise_px: 1.0,
            box_noise_rel: 0.05,
            box_accel: 2.0,
            disparity_noise_px: 0.5,
            disparity_noise_rel: 0.02,
            disparity_accel_rel: 0.3,
            closing_sigmas: 1.0,
            disparity_outlier_sigmas: 3.0,
            disparity_reset_after: 3,
            max_speed_sd_mps: 3.0,
        }
    }
}

impl TrackerParams {
    /// Check every field: a message naming the first that is out of range.
    pub fn validate(&self) -> Result<(), String> {
        let unit = |name: &str, v: f64| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v}: expected a number in [0, 1]"))
            }
        };
        let non_negative = |name: &str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(format!("{name} = {v}: expected a finite number >= 0"))
            }
        };
        unit("birth_score", self.birth_score)?;
        unit("min_iou", self.min_iou)?;
        non_negative("disparity_gate_px", self.disparity_gate_px)?;
        non_negative("disparity_gate_rel", self.disparity_gate_rel)?;
        non_negative("iou_pad_px", self.iou_pad_px)?;
        non_negative("class_change_cost", self.class_change_cost)?;
        non_negative("max_coast_s", self.max_coast_s)?;
        non_negative("box_noise_rel", self.box_noise_rel)?;
        non_negative("box_accel", self.box_accel)?;
        non_negative("disparity_noise_rel", self.disparity_noise_rel)?;
        non_negative("disparity_accel_rel", self.disparity_accel_rel)?;
        non_negative("closing_sigmas", self.closing_sigmas)?;
        if !(self.disparity_outlier_sigmas.is_finite() && self.disparity_outlier_sigmas > 0.0) {
            return Err(format!(
                "disparity_outlier_sigmas = {}: expected a finite number > 0",
                self.disparity_outlier_sigmas
            ));
        }
        if !(self.max_speed_sd_mps > 0.0) {
            return Err(format!(
                "max_speed_sd_mps = {}: expected a number > 0 (inf: always report the speed)",
                self.max_speed_sd_mps
            ));
        }
        for (name, v) in [
            ("box_noise_px", self.box_noise_px),
            ("disparity_noise_px", self.disparity_noise_px),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v}: expected a finite number > 0"));
            }
        }
        if self.min_hits == 0 {
            return Err("min_hits = 0: expected at least 1".into());
        }
        Ok(())
    }
}

#[derive(Debug, Clone)]
struct Track {
    /// 0 until confirmed.
    id: u64,
    confirmed: bool,
    cx: ConstantVelocity,
    cy: ConstantVelocity,
    w: ConstantVelocity,
    h: ConstantVelocity,
    d: ConstantVelocity,
    dy: f32,
    /// Summed detection scores per class; the track's class is the largest.
    class_scores: BTreeMap<String, f32>,
    score: f32,
    hits: u32,
    /// Disparity measurements in a row beyond the outlier limit.
    outliers: u32,
    last_hit_s: f64,
    hit_now: bool,
}

impl Track {
    fn class(&self) -> &str {
        self.class_scores
            .iter()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or("", |(k, _)| k.as_str())
    }

    fn predicted_box(&self) -> BBox {
        BBox::from_center(
            self.cx.value() as f32,
            self.cy.value() as f32,
            self.w.value().max(1.0) as f32,
            self.h.value().max(1.0) as f32,
        )
    }
}

/// A tracker over one sequence. Feed it each frame's detections in time order.
#[derive(Debug, Clone)]
pub struct Tracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    next_id: u64,
    frames: u64,
    last_time: Option<f64>,
}

impl Tracker {
    pub fn new(params: TrackerParams) -> Self {
        Tracker {
            params,
            tracks: Vec::new(),
            next_id: 1,
            frames: 0,
            last_time: None,
        }
    }

    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// Live tracks (confirmed or not, coasting or not).
    pub fn live(&self) -> usize {
        self.tracks.len()
    }

    /// Take one frame at `time_s` (seconds, increasing) with its detections; `fb` is focal length
    /// (pixels at the detections' width) times baseline (metres) when the rig is known. Returns
    /// the objects tracked in this frame, ordered by track id.
    pub fn update(
        &mut self,
        time_s: f64,
        detections: &[Detection],
        fb: Option<f64>,
    ) -> Vec<TrackedObject> {
        let dt = self.last_time.map_or(0.0, |t| (time_s - t).max(0.0));
        self.last_time = Some(time_s);
        self.frames += 1;
        self.predict(dt);
        let matches = self.associate(detections);
        for t in &mut self.tracks {
            t.hit_now = false;
        }
        let mut used = vec![false; detections.len()];
        for (ti, di) in matches {
            used[di] = true;
            update_track(&mut self.tracks[ti], &detections[di], time_s, &self.params);
        }
        self.end_tracks(time_s);
        self.birth(detections, &used, time_s);
        self.confirm();
        self.report(fb)
    }

    fn predict(&mut self, dt: f64) {
        if dt <= 0.0 {
            return;
        }
        let p = &self.params;
        for t in &mut self.tracks {
            let h = t.h.value().max(1.0);
            let box_accel = p.box_accel * h;
            t.cx.predict(dt, box_accel);
            t.cy.predict(dt, box_accel);
            t.w.predict(dt, box_accel);
            t.h.predict(dt, box_accel);
            let accel = p.disparity_accel_rel * t.d.value().max(0.1);
            predict_disparity(&mut t.d, dt, accel);
        }
    }

    /// The cost of giving detection `det` to track `t`, or infinity when a gate forbids it.
    fn cost(&self, t: &Track, det: &Detection) -> f64 {
        let p = &self.params;
        let pad = p.iou_pad_px as f32;
        let iou = widened(&t.predicted_box(), pad).iou(&widened(&det.left, pad)) as f64;
        let d = t.d.value();
        let gate = p.disparity_gate_px + p.disparity_gate_rel * d.max(0.0);
        let dd = (det.dx as f64 - d).abs();
        if iou < p.min_iou || dd > gate || !iou.is_finite() {
            return f64::INFINITY;
        }
        let class = if det.class == t.class() {
            0.0
        } else {
            p.class_change_cost
        };
        (1.0 - iou) + dd / gate.max(1e-3) + class
    }

    /// Strong detections to every track, then weak ones to confirmed tracks left unmatched.
    fn associate(&self, detections: &[Detection]) -> Vec<(usize, usize)> {
        let strong: Vec<usize> = (0..detections.len())
            .filter(|&i| detections[i].score as f64 >= self.params.birth_score)
            .collect();
        let weak: Vec<usize> = (0..detections.len())
            .filter(|&i| (detections[i].score as f64) < self.params.birth_score)
            .collect();
        let all: Vec<usize> = (0..self.tracks.len()).collect();
        let mut matches = self.assign(&all, &strong, detections);
        let left: Vec<usize> = all
            .into_iter()
            .filter(|&t| self.tracks[t].confirmed && !matches.iter().any(|m| m.0 == t))
            .collect();
        matches.extend(self.assign(&left, &weak, detections));
        matches
    }

    fn assign(&self, tracks: &[usize], dets: &[usize], all: &[Detection]) -> Vec<(usize, usize)> {
        let cost: Vec<Vec<f64>> = tracks
            .iter()
            .map(|&t| {
                dets.iter()
                    .map(|&d| self.cost(&self.tracks[t], &all[d]))
                    .collect()
            })
            .collect();
        min_cost(&cost)
            .into_iter()
            .map(|(r, c)| (tracks[r], dets[c]))
            .collect()
    }

    fn end_tracks(&mut self, time_s: f64) {
        let coast = self.params.max_coast_s;
        self.tracks
            .retain(|t| t.hit_now || (t.confirmed && time_s - t.last_hit_s <= coast + 1e-9));
    }

    fn birth(&mut self, detections: &[Detection], used: &[bool], time_s: f64) {
        for (i, det) in detections.iter().enumerate() {
            if used[i] || (det.score as f64) < self.params.birth_score {
                continue;
            }
            self.tracks.push(new_track(det, time_s, &self.params));
        }
    }

    fn confirm(&mut self) {
        let warm_up = self.frames <= self.params.min_hits as u64;
        for t in &mut self.tracks {
            if !t.confirmed && t.hit_now && (t.hits >= self.params.min_hits || warm_up) {
                t.confirmed = true;
                t.id = self.next_id;
                self.next_id += 1;
            }
        }
    }

    fn report(&self, fb: Option<f64>) -> Vec<TrackedObject> {
        let mut out: Vec<TrackedObject> = self
            .tracks
            .iter()
            .filter(|t| t.confirmed && t.hit_now)
            .map(|t| tracked_object(t, fb, &self.params))
            .collect();
        out.sort_by_key(|o| o.track);
        out
    }
}

/// Predict a disparity filter `dt` ahead for an object whose depth changes at a constant rate:
/// `Z' = Z + Ż dt` gives `d' = d² / (d - ḋ dt)` and `ḋ' = ḋ d² / (d - ḋ dt)²` (exact, and free of
/// the rig), with the Jacobian of that motion for the covariance. Where the object would reach
/// the camera within `dt` (`d - ḋ dt` below a tenth of `d`) the linear motion is used instead.
fn predict_disparity(f: &mut ConstantVelocity, dt: f64, accel_sd: f64) {
    match disparity_motion(f.x[0], f.x[1], dt) {
        Some((x_new, jac)) => f.predict_with(dt, accel_sd, x_new, jac),
        None => f.predict(dt, accel_sd),
    }
}

/// The moved state and its Jacobian, or `None` where the linear motion is to be used.
fn disparity_motion(d: f64, r: f64, dt: f64) -> Option<([f64; 2], [[f64; 2]; 2])> {
    let u = d - r * dt;
    if d <= 0.0 || u < 0.1 * d {
        return None;
    }
    let (u2, u3) = (u * u, u * u * u);
    let x_new = [d * d / u, r * d * d / u2];
    let jac = [
        [(d * d - 2.0 * d * r * dt) / u2, d * d * dt / u2],
        [-2.0 * d * r * r * dt / u3, d * d * (d + r * dt) / u3],
    ];
    Some((x_new, jac))
}

/// `b` with `pad` pixels added on every side.
fn widened(b: &BBox, pad: f32) -> BBox {
    BBox {
        x0: b.x0 - pad,
        y0: b.y0 - pad,
        x1: b.x1 + pad,
        y1: b.y1 + pad,
    }
}

fn box_sd(p: &TrackerParams, height: f64) -> f64 {
    p.box_noise_px + p.box_noise_rel * height.max(0.0)
}

fn disparity_sd(p: &TrackerParams, d: f64) -> f64 {
    p.disparity_noise_px + p.disparity_noise_rel * d.abs()
}

fn new_track(det: &Detection, time_s: f64, p: &TrackerParams) -> Track {
    let b = &det.left;
    let h = b.height() as f64;
    let s = box_sd(p, h);
    // an unknown rate: up to about one box height (or half the disparity) per second
    let box_rate_var = h * h;
    let f = |v: f32| ConstantVelocity::new(v as f64, s * s, box_rate_var);
    Track {
        id: 0,
        confirmed: false,
        cx: f(b.cx()),
        cy: f(b.cy()),
        w: f(b.width()),
        h: f(b.height()),
        d: new_disparity_filter(det.dx as f64, p),
        dy: det.dy,
        class_scores: BTreeMap::from([(det.class.clone(), det.score)]),
        score: det.score,
        hits: 1,
        outliers: 0,
        last_hit_s: time_s,
        hit_now: true,
    }
}

/// A disparity filter at a first measurement `d`, its rate unknown: up to about half the
/// disparity per second.
fn new_disparity_filter(d: f64, p: &TrackerParams) -> ConstantVelocity {
    let sd = disparity_sd(p, d);
    let rate_sd = 0.5 * d.abs() + 2.0;
    ConstantVelocity::new(d, sd * sd, rate_sd * rate_sd)
}

fn update_track(t: &mut Track, det: &Detection, time_s: f64, p: &TrackerParams) {
    let b = &det.left;
    let s = box_sd(p, b.height() as f64);
    t.cx.update(b.cx() as f64, s * s);
    t.cy.update(b.cy() as f64, s * s);
    t.w.update(b.width() as f64, s * s);
    t.h.update(b.height() as f64, s * s);
    let z = det.dx as f64;
    let sd = disparity_sd(p, z);
    let r = robust_variance(&t.d, z, sd * sd, p.disparity_outlier_sigmas);
    t.outliers = if r > sd * sd { t.outliers + 1 } else { 0 };
    if p.disparity_reset_after > 0 && t.outliers >= p.disparity_reset_after {
        t.d = new_disparity_filter(z, p);
        t.outliers = 0;
    } else {
        t.d.update(z, r);
    }
    t.dy = 0.5 * t.dy + 0.5 * det.dy;
    *t.class_scores.entry(det.class.clone()).or_default() += det.score;
    t.score = det.score;
    t.hits += 1;
    t.last_hit_s = time_s;
    t.hit_now = true;
}

/// The measurement variance `r`, scaled by `(|y| / (k σ))²` when the innovation `y` lies beyond
/// `k` of its standard deviations `σ` (a Huber-like weight).
fn robust_variance(f: &ConstantVelocity, z: f64, r: f64, k: f64) -> f64 {
    let y = z - f.value();
    let limit = k * f.innovation_var(r).sqrt();
    if y.abs() <= limit {
        r
    } else {
        r * (y.abs() / limit).powi(2)
    }
}

fn tracked_object(t: &Track, fb: Option<f64>, p: &TrackerParams) -> TrackedObject {
    let left = t.predicted_box();
    let dx = t.d.value() as f32;
    let m = motion(
        t.d.value(),
        t.d.rate(),
        t.d.p,
        fb,
        p.closing_sigmas,
        p.max_speed_sd_mps,
    );
    let split = |v: Option<(f64, f64)>| (v.map(|x| x.0 as f32), v.map(|x| x.1 as f32));
    let (distance_m, distance_sd_m) = split(m.distance_m);
    let (closing_speed_mps, closing_speed_sd_mps) = split(m.closing_speed_mps);
    let (ttc_s, ttc_sd_s) = split(m.ttc_s);
    TrackedObject {
        track: t.id,
        class: t.class().to_string(),
        score: t.score,
        left,
        right: right_box_from_disparity(&left, dx, t.dy),
        dx,
        dx_sd: Some(t.d.value_var().max(0.0).sqrt() as f32),
        dy: t.dy,
        distance_m,
        distance_sd_m,
        closing_speed_mps,
        closing_speed_sd_mps,
        ttc_s,
        ttc_sd_s,
        difficult: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(class: &str, score: f32, cx: f32, cy: f32, h: f32, dx: f32) -> Detection {
        Detection::from_disparity(class, score, BBox::from_center(cx, cy, h * 1.5, h), dx, 0.0)
    }

    #[test]
    fn a_padded_iou_keeps_a_small_object_whose_box_jumps_a_few_pixels() {
        // a still object 8 px tall (12 px wide), then one detection 9 px to the right: plain IoU
        // 24 / 168 = 0.14 < min_iou 0.2; with 2 px of padding on every side 84 / 300 = 0.28
        let run = |pad: f64| {
            let mut tr = Tracker::new(TrackerParams {
                iou_pad_px: pad,
                ..Default::default()
            });
            for k in 0..4 {
                let out = tr.update(
                    k as f64 * 0.1,
                    &[det("car", 0.9, 100.0, 150.0, 8.0, 4.0)],
                    None,
                );
                assert_eq!(out.len(), 1);
            }
            tr.update(0.4, &[det("car", 0.9, 109.0, 150.0, 8.0, 4.0)], None)
        };
        // unpadded: the track misses (it coasts, unreported) and the detection starts a
        // tentative one, not reported either
        assert!(run(0.0).is_empty());
        let out = run(2.0);
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].track, 1);
    }

    #[test]
    fn a_track_born_with_a_wrong_disparity_restarts_it_after_three_outliers_in_a_row() {
        // twenty frames at dx 40 (a box matched to a neighbour in the right eye: the filter is
        // sure of it by then), then the true 30 (inside the gate 3 + 0.4 * 40 px, far beyond 3
        // sigmas of the prediction)
        let run = |reset: u32| {
            let mut tr = Tracker::new(TrackerParams {
                disparity_reset_after: reset,
                ..Default::default()
            });
            let mut last = Vec::new();
            for k in 0..23 {
                let d = if k < 20 { 40.0 } else { 30.0 };
                last = tr.update(
                    k as f64 * 0.1,
                    &[det("car", 0.9, 200.0, 150.0, 40.0, d)],
                    None,
                );
                assert_eq!(last.len(), 1, "frame {k}");
            }
            last[0].dx
        };
        assert!((run(3) - 30.0).abs() < 1e-3, "{}", run(3));
        // without the restart, three down-weighted measurements leave it far from 30
        assert!(run(0) > 32.5, "{}", run(0));
    }

    #[test]
    fn two_crossing_objects_keep_their_ids_through_a_miss() {
        // a car moving right and a pedestrian moving left at other disparities, 10 fps; at
        // frames 8 and 9 the car is not detected
        let mut tr = Tracker::new(TrackerParams::default());
        let mut ids = (None, None);
        for k in 0..30 {
            let t = k as f64 * 0.1;
            let mut dets = vec![det(
                "pedestrian",
                0.8,
                400.0 - 8.0 * k as f32,
                150.0,
                60.0,
                20.0,
            )];
            if !(8..=9).contains(&k) {
                dets.push(det("car", 0.9, 100.0 + 10.0 * k as f32, 160.0, 40.0, 12.0));
            }
            let out = tr.update(t, &dets, Some(300.0));
            for o in &out {
                let slot = if o.class == "car" {
                    &mut ids.0
                } else {
                    &mut ids.1
                };
                assert_eq!(*slot.get_or_insert(o.track), o.track, "frame {k}: {o:?}");
            }
            let expected = if (8..=9).contains(&k) { 1 } else { 2 };
            assert_eq!(out.len(), expected, "frame {k}");
        }
        assert_ne!(ids.0, ids.1);
    }

    #[test]
    fn an_object_closing_at_constant_speed_gets_its_distance_speed_and_ttc() {
        // f B = 400; Z = 30 - 5 t metres: d = 400 / Z, 10 fps for 4 s; truth at the end:
        // Z = 10 m, closing 5 m/s, TTC 2 s
        let mut tr = Tracker::new(TrackerParams::default());
        let mut last = None;
        for k in 0..=40 {
            let t = k as f64 * 0.1;
            let z = 30.0 - 5.0 * t;
            let d = (400.0 / z) as f32;
            let h = 1.5 * d / 0.5; // a 1.5 m tall object with a 0.5 m baseline
            let out = tr.update(t, &[det("car", 0.9, 320.0, 200.0, h, d)], Some(400.0));
            last = out.into_iter().next();
        }
        let o = last.expect("tracked");
        let z = o.distance_m.unwrap();
        let v = o.closing_speed_mps.unwrap();
        let ttc = o.ttc_s.unwrap();
        assert!((z - 10.0).abs() < 0.1, "distance {z}");
        assert!((v - 5.0).abs() < 0.5, "closing speed {v}");
        assert!((ttc - 2.0).abs() < 0.3, "ttc {ttc}");
        assert!(o.dx_sd.unwrap() < 1.0 && o.ttc_sd_s.unwrap() > 0.0);
    }

    #[test]
    fn a_single_false_alarm_is_never_reported_after_the_warm_up() {
        let mut tr = Tracker::new(TrackerParams::default());
        for k in 0..5 {
            assert!(tr.update(k as f64 * 0.1, &[], None).is_empty());
        }
        let out = tr.update(0.5, &[det("truck", 0.9, 300.0, 100.0, 80.0, 5.0)], None);
        assert!(out.is_empty(), "one hit is tentative: {out:?}");
        assert!(tr.update(0.6, &[], None).is_empty());
        assert_eq!(tr.live(), 0, "a tentative track ends at its first miss");
    }

    #[test]
    fn a_weak_detection_keeps_a_confirmed_track_but_starts_none() {
        let mut tr = Tracker::new(TrackerParams::default());
        tr.update(0.0, &[det("car", 0.9, 100.0, 100.0, 40.0, 10.0)], None);
        tr.update(0.1, &[det("car", 0.9, 102.0, 100.0, 40.0, 10.0)], None);
        let out = tr.update(
            0.2,
            &[
                det("car", 0.3, 104.0, 100.0, 40.0, 10.0),
                det("car", 0.3, 400.0, 100.0, 40.0, 10.0),
            ],
            None,
        );
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].track, 1);
        assert_eq!(tr.live(), 1, "the weak detection far away starts no track");
    }

    #[test]
    fn the_disparity_gate_keeps_a_near_and_a_far_object_apart() {
        // two boxes overlapping in the image, one at 40 px disparity, one at 8
        let mut tr = Tracker::new(TrackerParams::default());
        for k in 0..10 {
            let t = k as f64 * 0.1;
            // they swap image positions smoothly; disparities stay distinct
            let a = 200.0 + 4.0 * k as f32;
            let b = 236.0 - 4.0 * k as f32;
            let out = tr.update(
                t,
                &[
                    det("car", 0.9, a, 150.0, 40.0, 40.0),
                    det("car", 0.9, b, 150.0, 40.0, 8.0),
                ],
                None,
            );
            for o in out {
                let expect = if o.dx > 20.0 { 1 } else { 2 };
                assert_eq!(o.track, expect, "frame {k}: {o:?}");
            }
        }
    }

    #[test]
    fn the_disparity_motion_is_exact_and_its_jacobian_matches_finite_differences() {
        // f B = 400, Z = 20 m closing at 5 m/s: d = 20, ḋ = 400 * 5 / 400 = 5; after 0.5 s
        // Z = 17.5: d = 22.857.., ḋ = 400 * 5 / 17.5² = 6.530..
        let (x, jac) = disparity_motion(20.0, 5.0, 0.5).unwrap();
        assert!((x[0] - 400.0 / 17.5).abs() < 1e-9 && (x[1] - 2000.0 / (17.5 * 17.5)).abs() < 1e-9);
        let h = 1e-6;
        for (k, (d, r)) in [(20.0 + h, 5.0), (20.0, 5.0 + h)].into_iter().enumerate() {
            let (y, _) = disparity_motion(d, r, 0.5).unwrap();
            for i in 0..2 {
                let numeric = (y[i] - x[i]) / h;
                assert!(
                    (numeric - jac[i][k]).abs() < 1e-4,
                    "∂x{i}/∂s{k}: {numeric} vs {}",
                    jac[i][k]
                );
            }
        }
        assert!(
            disparity_motion(20.0, 50.0, 0.5).is_none(),
            "passing the camera within dt"
        );
    }

    #[test]
    fn one_wrong_disparity_does_not_throw_the_rate_off_but_a_lasting_change_is_followed() {
        let run_with = |k: f64, bad_at: Option<usize>, step_from: Option<usize>| {
            let mut tr = Tracker::new(TrackerParams {
                disparity_outlier_sigmas: k,
                ..Default::default()
            });
            let mut out = Vec::new();
            for k in 0..30 {
                let mut d = 10.0;
                if bad_at == Some(k) {
                    d = 14.0; // inside the association gate (3 + 0.4 * 10 px)
                }
                if step_from.is_some_and(|s| k >= s) {
                    d = 12.0;
                }
                let o = tr.update(
                    k as f64 * 0.1,
                    &[det("car", 0.9, 200.0, 150.0, 40.0, d)],
                    Some(300.0),
                );
                assert_eq!(o.len(), 1, "frame {k}");
                out.push(o[0].clone());
            }
            out
        };
        let run = |bad_at, step_from| run_with(3.0, bad_at, step_from);
        let clean = run(None, None);
        let spiked = run(Some(15), None);
        // the frame after the spike: dx within 0.5 px of the clean track, rate nearly unchanged
        assert!(
            (spiked[16].dx - clean[16].dx).abs() < 0.5,
            "{} vs {}",
            spiked[16].dx,
            clean[16].dx
        );
        let v = spiked[16].closing_speed_mps.unwrap();
        assert!(v.abs() < 2.0, "closing speed after one wrong dx: {v}");
        // without the down-weighting the same spike moves the track by more
        let plain = run_with(1e9, Some(15), None);
        assert!(
            (plain[16].dx - clean[16].dx).abs() > 0.5,
            "{} vs {}",
            plain[16].dx,
            clean[16].dx
        );
        let stepped = run(None, Some(15));
        assert!(
            (stepped[29].dx - 12.0).abs() < 0.3,
            "a lasting change is followed: {}",
            stepped[29].dx
        );
    }

    #[test]
    fn every_parameter_is_checked() {
        assert!(TrackerParams::default().validate().is_ok());
        let p = TrackerParams {
            min_iou: 1.5,
            ..Default::default()
        };
        assert!(p.validate().unwrap_err().contains("min_iou = 1.5"));
        let p = TrackerParams {
            max_coast_s: f64::NAN,
            ..Default::default()
        };
        assert!(p.validate().unwrap_err().contains("max_coast_s"));
        assert!(TrackerParams {
            disparity_reset_after: 0,
            ..Default::default()
        }
        .validate()
        .is_ok());
        let p = TrackerParams {
            min_hits: 0,
            ..Default::default()
        };
        assert!(p.validate().is_err());
        for bad in [0.0, -1.0, f64::NAN] {
            let p = TrackerParams {
                max_speed_sd_mps: bad,
                ..Default::default()
            };
            assert!(p.validate().unwrap_err().contains("max_speed_sd_mps"));
        }
        let p = TrackerParams {
            max_speed_sd_mps: f64::INFINITY,
            ..Default::default()
        };
        assert!(p.validate().is_ok());
    }
}
