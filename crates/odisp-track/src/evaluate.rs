//! Tracking metrics: CLEAR MOT (MOTA, MOTP, id switches), IDF1, mostly tracked and lost, and the
//! errors of distance, closing speed and time to collision over matched objects.
//!
//! Matching: a predicted and a true object match in a frame when their classes agree and their
//! left boxes overlap with IoU >= [`EvalParams::iou`]. Per frame (CLEAR MOT, Bernardin and
//! Stiefelhagen 2008), pairs matched in the previous frame are kept while they still match; the
//! rest are assigned by the Kuhn-Munkres method on `1 - IoU`. An id switch is a true object
//! matched to another track than the one it was last matched to. `MOTA = 1 - (FN + FP + IDSW) /
//! GT`. True objects marked `difficult` are not required: a prediction on one is neither a true
//! nor a false positive, and missing one is not a miss. IDF1 (Ristani et al. 2016) matches whole
//! true tracks to whole predicted tracks, one to one, maximising the frames they share
//! (`IDTP`): `IDF1 = 2 IDTP / (GT + predictions)`.

use crate::assignment::{max_weight, min_cost};
use odisp_core::tracks::{FrameTracks, TrackedObject};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};

/// How the evaluation matches and bins.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalParams {
    /// Smallest left-box IoU of a match.
    pub iou: f32,
    /// Upper edges of the distance bins (metres); a last bin holds everything beyond.
    pub distance_bins: Vec<f32>,
    /// TTC errors are taken where the true TTC is below this (seconds).
    pub ttc_max_s: f32,
}

impl Default for EvalParams {
    fn default() -> Self {
        EvalParams {
            iou: 0.5,
            distance_bins: vec![10.0, 20.0, 30.0],
            ttc_max_s: 5.0,
        }
    }
}

/// Distance error of matched objects whose true distance lies in `[lo_m, hi_m)`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DistanceBin {
    pub lo_m: f32,
    /// `None`: no upper edge.
    pub hi_m: Option<f32>,
    pub count: usize,
    pub mean_abs_m: f64,
    /// Mean of |error| / true distance.
    pub mean_rel: f64,
    /// |closing speed error| (m/s) of the matched objects in this bin that have one.
    pub closing_speed_error_mps: ErrorStats,
}

/// Statistics of an absolute error.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct ErrorStats {
    pub count: usize,
    pub mean: f64,
    pub median: f64,
}

impl ErrorStats {
    fn of(mut v: Vec<f64>) -> Self {
        if v.is_empty() {
            return ErrorStats::default();
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = if n % 2 == 1 {
            v[n / 2]
        } else {
            0.5 * (v[n / 2 - 1] + v[n / 2])
        };
        ErrorStats {
            count: n,
            mean: v.iter().sum::<f64>() / n as f64,
            median,
        }
    }
}

/// Everything `odisp eval-track` reports.
#[derive(Debug, Clone, PartialEq, Serialize, Default)]
pub struct TrackMetrics {
    pub frames: usize,
    /// Required true objects over all frames, and predictions counted (not on difficult ones).
    pub gt: usize,
    pub predictions: usize,
    pub true_positives: usize,
    pub false_positives: usize,
    pub misses: usize,
    pub id_switches: usize,
    pub mota: f64,
    /// Mean IoU of the matches.
    pub motp: f64,
    pub idtp: usize,
    pub idf1: f64,
    pub idp: f64,
    pub idr: f64,
    /// True tracks (with at least one required frame), and those matched in at least 80 % /
    /// under 20 % of their required frames.
    pub gt_tracks: usize,
    pub mostly_tracked: usize,
    pub mostly_lost: usize,
    /// Id switches per 100 frames per object: `100 * IDSW / GT`.
    pub id_switches_per_100: f64,
    pub distance: Vec<DistanceBin>,
    /// |closing speed error| (m/s) where both have one.
    pub closing_speed_error_mps: ErrorStats,
    /// |TTC error| / true TTC where the true TTC is below `ttc_max_s` and a TTC was predicted.
    pub ttc_rel_error: ErrorStats,
    /// Matched objects with a true TTC below `ttc_max_s`, and how many of them got a TTC.
    pub ttc_true: usize,
    pub ttc_predicted: usize,
}

fn matches(a: &TrackedObject, b: &TrackedObject, iou: f32) -> Option<f32> {
    if a.class != b.class {
        return None;
    }
    let v = a.left.iou(&b.left);
    (v >= iou).then_some(v)
}

/// Per-frame CLEAR MOT state.
#[derive(Default)]
struct Clear {
    /// true id -> predicted id, matched in the previous frame
    previous: HashMap<u64, u64>,
    /// true id -> predicted id it was last matched to
    last: HashMap<u64, u64>,
}

struct FrameResult {
    pairs: Vec<(usize, usize, f32)>,
    switches: usize,
    /// predictions on difficult objects (not counted)
    dropped: Vec<bool>,
}

impl Clear {
    fn frame(
        &mut self,
        truth: &[&TrackedObject],
        pred: &[TrackedObject],
        hard: &[&TrackedObject],
        iou: f32,
    ) -> FrameResult {
        let mut pairs = Vec::new();
        let mut t_used = vec![false; truth.len()];
        let mut p_used = vec![false; pred.len()];
        // 1. keep last frame's pairs that still match
        for (ti, t) in truth.iter().enumerate() {
            let Some(&pid) = self.previous.get(&t.track) else {
                continue;
            };
            if let Some(pi) = pred.iter().position(|p| p.track == pid) {
                if let Some(v) = matches(t, &pred[pi], iou) {
                    if !p_used[pi] {
                        pairs.push((ti, pi, v));
                        t_used[ti] = true;
                        p_used[pi] = true;
                    }
                }
            }
        }
        // 2. the rest by least total 1 - IoU
        let tr: Vec<usize> = (0..truth.len()).filter(|&i| !t_used[i]).collect();
        let pr: Vec<usize> = (0..pred.len()).filter(|&i| !p_used[i]).collect();
        let cost: Vec<Vec<f64>> = tr
            .iter()
            .map(|&ti| {
                pr.iter()
                    .map(|&pi| {
                        matches(truth[ti], &pred[pi], iou).map_or(f64::INFINITY, |v| 1.0 - v as f64)
                    })
                    .collect()
            })
            .collect();
        for (r, c) in min_cost(&cost) {
            let (ti, pi) = (tr[r], pr[c]);
            let v = matches(truth[ti], &pred[pi], iou).expect("allowed pair");
            pairs.push((ti, pi, v));
            p_used[pi] = true;
        }
        // 3. id switches and the new previous-frame pairs
        let mut switches = 0;
        self.previous.clear();
        for &(ti, pi, _) in &pairs {
            let (g, p) = (truth[ti].track, pred[pi].track);
            if self.last.get(&g).is_some_and(|&q| q != p) {
                switches += 1;
            }
            self.last.insert(g, p);
            self.previous.insert(g, p);
        }
        // 4. unmatched predictions on difficult objects are dropped
        let dropped = (0..pred.len())
            .map(|pi| !p_used[pi] && hard.iter().any(|h| matches(h, &pred[pi], iou).is_some()))
            .collect();
        FrameResult {
            pairs,
            switches,
            dropped,
        }
    }
}

/// Score predicted tracks against the truth of the same sequence. Frames are paired by their
/// `frame` number; a truth frame without predictions counts as a frame with none.
pub fn evaluate(
    truth: &[FrameTracks],
    pred: &[FrameTracks],
    p: &EvalParams,
) -> Result<TrackMetrics, String> {
    evaluate_sequences(&[(truth, pred)], p)
}

/// Score several sequences together (track ids are per sequence).
pub fn evaluate_sequences(
    seqs: &[(&[FrameTracks], &[FrameTracks])],
    p: &EvalParams,
) -> Result<TrackMetrics, String> {
    let mut m = TrackMetrics::default();
    let mut iou_sum = 0.0;
    let mut idtp = 0;
    // per true track: (required frames, matched frames)
    let mut coverage: Vec<(usize, usize)> = Vec::new();
    let mut dist: Vec<Vec<(f64, f64)>> = vec![Vec::new(); p.distance_bins.len() + 1];
    let mut bin_speed: Vec<Vec<f64>> = vec![Vec::new(); p.distance_bins.len() + 1];
    let mut speed = Vec::new();
    let mut ttc = Vec::new();
    for (truth, pred) in seqs {
        let by_frame: BTreeMap<u64, &FrameTracks> = pred.iter().map(|f| (f.frame, f)).collect();
        let known: std::collections::BTreeSet<u64> = truth.iter().map(|f| f.frame).collect();
        if let Some(f) = pred.iter().find(|f| !known.contains(&f.frame)) {
            return Err(format!(
                "predicted frame {} has no ground-truth frame",
                f.frame
            ));
        }
        let mut clear = Clear::default();
        // IDF1 co-occurrence counts, keyed by (true id, predicted id)
        let mut shared: HashMap<(u64, u64), i64> = HashMap::new();
        let mut per_track: BTreeMap<u64, (usize, usize)> = BTreeMap::new();
        for tf in *truth {
            m.frames += 1;
            let empty = Vec::new();
            let preds = by_frame.get(&tf.frame).map_or(&empty, |f| &f.objects);
            let req: Vec<&TrackedObject> = tf.objects.iter().filter(|o| !o.difficult).collect();
            let hard: Vec<&TrackedObject> = tf.objects.iter().filter(|o| o.difficult).collect();
            let r = clear.frame(&req, preds, &hard, p.iou);
            let counted = r.dropped.iter().filter(|d| !**d).count();
            m.gt += req.len();
            m.predictions += counted;
            m.true_positives += r.pairs.len();
            m.false_positives += counted - r.pairs.len();
            m.misses += req.len() - r.pairs.len();
            m.id_switches += r.switches;
            for t in &req {
                per_track.entry(t.track).or_default().0 += 1;
            }
            for &(ti, pi, v) in &r.pairs {
                iou_sum += v as f64;
                per_track.entry(req[ti].track).or_default().1 += 1;
                motion_errors(
                    req[ti],
                    &preds[pi],
                    p,
                    (&mut dist, &mut bin_speed),
                    &mut speed,
                    &mut ttc,
                    &mut m,
                );
            }
            for t in &req {
                for (pi, q) in preds.iter().enumerate() {
                    if !r.dropped[pi] && matches(t, q, p.iou).is_some() {
                        *shared.entry((t.track, q.track)).or_default() += 1;
                    }
                }
            }
        }
        idtp += id_true_positives(&shared);
        coverage.extend(per_track.into_values());
    }
    finish(
        &mut m,
        p,
        iou_sum,
        idtp,
        &coverage,
        (dist, bin_speed),
        speed,
        ttc,
    );
    Ok(m)
}

/// The frames of the best one-to-one matching of true to predicted tracks.
fn id_true_positives(shared: &HashMap<(u64, u64), i64>) -> usize {
    let mut gs: Vec<u64> = shared.keys().map(|k| k.0).collect();
    let mut ps: Vec<u64> = shared.keys().map(|k| k.1).collect();
    gs.sort_unstable();
    gs.dedup();
    ps.sort_unstable();
    ps.dedup();
    let w: Vec<Vec<i64>> = gs
        .iter()
        .map(|g| {
            ps.iter()
                .map(|q| shared.get(&(*g, *q)).copied().unwrap_or(0))
                .collect()
        })
        .collect();
    max_weight(&w)
        .into_iter()
        .map(|(r, c)| w[r][c] as usize)
        .sum()
}

fn motion_errors(
    t: &TrackedObject,
    q: &TrackedObject,
    p: &EvalParams,
    (dist, bin_speed): (&mut [Vec<(f64, f64)>], &mut [Vec<f64>]),
    speed: &mut Vec<f64>,
    ttc: &mut Vec<f64>,
    m: &mut TrackMetrics,
) {
    let bin = t.distance_m.map(|zt| {
        p.distance_bins
            .iter()
            .position(|&hi| zt < hi)
            .unwrap_or(p.distance_bins.len())
    });
    if let (Some(zt), Some(zp), Some(b)) = (t.distance_m, q.distance_m, bin) {
        let e = (zp - zt).abs() as f64;
        dist[b].push((e, e / zt.max(1e-6) as f64));
    }
    if let (Some(vt), Some(vp)) = (t.closing_speed_mps, q.closing_speed_mps) {
        let e = (vp - vt).abs() as f64;
        speed.push(e);
        if let Some(b) = bin {
            bin_speed[b].push(e);
        }
    }
    if let Some(tt) = t.ttc_s.filter(|&v| v < p.ttc_max_s && v > 0.0) {
        m.ttc_true += 1;
        if let Some(tp) = q.ttc_s {
            m.ttc_predicted += 1;
            ttc.push(((tp - tt).abs() / tt) as f64);
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn finish(
    m: &mut TrackMetrics,
    p: &EvalParams,
    iou_sum: f64,
    idtp: usize,
    coverage: &[(usize, usize)],
    (dist, bin_speed): (Vec<Vec<(f64, f64)>>, Vec<Vec<f64>>),
    speed: Vec<f64>,
    ttc: Vec<f64>,
) {
    let ratio = |a: f64, b: usize| if b == 0 { 0.0 } else { a / b as f64 };
    m.mota = if m.gt == 0 {
        0.0
    } else {
        1.0 - (m.misses + m.false_positives + m.id_switches) as f64 / m.gt as f64
    };
    m.motp = ratio(iou_sum, m.true_positives);
    m.idtp = idtp;
    m.idf1 = ratio(2.0 * idtp as f64, m.gt + m.predictions);
    m.idp = ratio(idtp as f64, m.predictions);
    m.idr = ratio(idtp as f64, m.gt);
    m.gt_tracks = coverage.iter().filter(|c| c.0 > 0).count();
    m.mostly_tracked = coverage
        .iter()
        .filter(|c| c.0 > 0 && c.1 as f64 >= 0.8 * c.0 as f64)
        .count();
    m.mostly_lost = coverage
        .iter()
        .filter(|c| c.0 > 0 && (c.1 as f64) < 0.2 * c.0 as f64)
        .count();
    m.id_switches_per_100 = ratio(100.0 * m.id_switches as f64, m.gt);
    let mut lo = 0.0;
    for (i, (errs, speeds)) in dist.into_iter().zip(bin_speed).enumerate() {
        let hi = p.distance_bins.get(i).copied();
        let n = errs.len();
        m.distance.push(DistanceBin {
            lo_m: lo,
            hi_m: hi,
            count: n,
            mean_abs_m: ratio(errs.iter().map(|e| e.0).sum(), n),
            mean_rel: ratio(errs.iter().map(|e| e.1).sum(), n),
            closing_speed_error_mps: ErrorStats::of(speeds),
        });
        lo = hi.unwrap_or(lo);
    }
    m.closing_speed_error_mps = ErrorStats::of(speed);
    m.ttc_rel_error = ErrorStats::of(ttc);
}

#[cfg(test)]
mod tests {
    use super::*;
    use odisp_core::geometry::BBox;

    fn obj(track: u64, x: f32) -> TrackedObject {
        TrackedObject {
            track,
            class: "car".into(),
            score: 1.0,
            left: BBox::new(x, 0.0, x + 10.0, 10.0),
            right: BBox::new(x - 2.0, 0.0, x + 8.0, 10.0),
            dx: 2.0,
            dx_sd: None,
            dy: 0.0,
            distance_m: None,
            distance_sd_m: None,
            closing_speed_mps: None,
            closing_speed_sd_mps: None,
            ttc_s: None,
            ttc_sd_s: None,
            difficult: false,
        }
    }

    fn frames(objs: Vec<Vec<TrackedObject>>) -> Vec<FrameTracks> {
        objs.into_iter()
            .enumerate()
            .map(|(i, objects)| FrameTracks {
                frame: i as u64,
                time_s: i as f64 * 0.1,
                image: None,
                objects,
            })
            .collect()
    }

    #[test]
    fn perfect_tracks_score_one() {
        let t = frames(
            (0..5)
                .map(|k| vec![obj(1, k as f32), obj(2, 50.0)])
                .collect(),
        );
        let p = frames(
            (0..5)
                .map(|k| vec![obj(7, k as f32), obj(9, 50.0)])
                .collect(),
        );
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        assert_eq!(
            (
                m.gt,
                m.true_positives,
                m.false_positives,
                m.misses,
                m.id_switches
            ),
            (10, 10, 0, 0, 0)
        );
        assert_eq!((m.mota, m.idf1, m.motp), (1.0, 1.0, 1.0));
        assert_eq!((m.gt_tracks, m.mostly_tracked, m.mostly_lost), (2, 2, 0));
    }

    #[test]
    fn one_switch_halves_idf1() {
        // one object over 4 frames, tracked as id 1 then id 2: TP 4, IDSW 1, MOTA 1 - 1/4;
        // IDF1: the best pairing shares 2 frames: 2 * 2 / (4 + 4) = 0.5
        let t = frames((0..4).map(|_| vec![obj(1, 0.0)]).collect());
        let p = frames(
            (0..4)
                .map(|k| vec![obj(if k < 2 { 1 } else { 2 }, 0.0)])
                .collect(),
        );
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        assert_eq!((m.true_positives, m.id_switches), (4, 1));
        assert_eq!(m.mota, 0.75);
        assert_eq!((m.idtp, m.idf1), (2, 0.5));
        assert_eq!(m.id_switches_per_100, 25.0);
    }

    #[test]
    fn misses_false_alarms_and_a_switch_back_counted_by_hand() {
        // truth: A in frames 0-4, B in frames 2-4. Predictions:
        // f0: a(A)            f1: nothing (A missed)      f2: a(A), b(B), x (false alarm)
        // f3: b on A, a on B (two switches)               f4: b on A, a on B (no new switch)
        // CLEAR: GT 8, TP 7, FN 1, FP 1, IDSW 2 -> MOTA = 1 - 4/8 = 0.5
        // IDF1: shared (A,a)=2, (A,b)=2, (B,b)=1, (B,a)=2: best (A,b)+(B,a) = 4 or (A,a)+(B,b) = 3
        // -> IDTP 4, IDF1 = 8 / (8 + 8) = 0.5
        let (a, b) = (0.0, 40.0);
        let t = frames(vec![
            vec![obj(1, a)],
            vec![obj(1, a)],
            vec![obj(1, a), obj(2, b)],
            vec![obj(1, a), obj(2, b)],
            vec![obj(1, a), obj(2, b)],
        ]);
        let p = frames(vec![
            vec![obj(10, a)],
            vec![],
            vec![obj(10, a), obj(20, b), obj(30, 100.0)],
            vec![obj(20, a), obj(10, b)],
            vec![obj(20, a), obj(10, b)],
        ]);
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        assert_eq!(
            (
                m.gt,
                m.predictions,
                m.true_positives,
                m.misses,
                m.false_positives,
                m.id_switches
            ),
            (8, 8, 7, 1, 1, 2)
        );
        assert_eq!(m.mota, 0.5);
        assert_eq!((m.idtp, m.idf1), (4, 0.5));
    }

    #[test]
    fn last_frames_pairs_are_kept_over_a_better_overlap() {
        // A is matched to a; in frame 1 b overlaps A better, but a still matches: no switch
        let t = frames(vec![vec![obj(1, 0.0)], vec![obj(1, 0.0)]]);
        let p = frames(vec![vec![obj(10, 0.0)], vec![obj(10, 2.0), obj(20, 0.5)]]);
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        assert_eq!((m.id_switches, m.false_positives), (0, 1));
    }

    #[test]
    fn difficult_objects_are_neither_required_nor_false_alarms() {
        let mut hard = obj(2, 40.0);
        hard.difficult = true;
        let t = frames(vec![
            vec![obj(1, 0.0), hard.clone()],
            vec![obj(1, 0.0), hard],
        ]);
        let p = frames(vec![vec![obj(5, 0.0), obj(6, 40.0)], vec![obj(5, 0.0)]]);
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        assert_eq!(
            (m.gt, m.predictions, m.false_positives, m.misses),
            (2, 2, 0, 0)
        );
        assert_eq!((m.mota, m.idf1), (1.0, 1.0));
    }

    #[test]
    fn other_classes_and_small_overlaps_do_not_match() {
        let mut truck = obj(1, 0.0);
        truck.class = "truck".into();
        let t = frames(vec![vec![truck, obj(2, 40.0)]]);
        let p = frames(vec![vec![obj(5, 0.0), obj(6, 46.0)]]); // IoU 4/16 = 0.25
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        assert_eq!((m.true_positives, m.false_positives, m.misses), (0, 2, 2));
        assert_eq!(m.mota, -1.0);
    }

    #[test]
    fn motion_errors_by_range_and_ttc_only_under_its_limit() {
        let with = |track, z: f32, v: f32, ttc: Option<f32>| {
            let mut o = obj(track, 0.0);
            o.distance_m = Some(z);
            o.closing_speed_mps = Some(v);
            o.ttc_s = ttc;
            o
        };
        // frame 0: true 8 m (ttc 4 s), predicted 8.4 m (ttc 5 s): bin [0, 10): 0.4 m, 5 %;
        // speed error 0.5; ttc error 25 %. frame 1: true 25 m, ttc 10 s (beyond 5 s: not counted)
        let t = frames(vec![
            vec![with(1, 8.0, 2.0, Some(4.0))],
            vec![with(1, 25.0, 2.5, Some(10.0))],
        ]);
        let p = frames(vec![
            vec![with(3, 8.4, 2.5, Some(5.0))],
            vec![with(3, 24.0, 2.0, None)],
        ]);
        let m = evaluate(&t, &p, &EvalParams::default()).unwrap();
        let b0 = &m.distance[0];
        assert_eq!(b0.count, 1);
        assert!((b0.mean_abs_m - 0.4).abs() < 1e-6 && (b0.mean_rel - 0.05).abs() < 1e-6);
        assert_eq!(
            (
                m.distance[1].count,
                m.distance[2].count,
                m.distance[3].count
            ),
            (0, 1, 0)
        );
        assert!((m.distance[2].mean_rel - 0.04).abs() < 1e-6);
        assert_eq!(m.distance[3].hi_m, None);
        assert_eq!(m.closing_speed_error_mps.count, 2);
        assert!((m.closing_speed_error_mps.mean - 0.5).abs() < 1e-6);
        assert_eq!(m.distance[0].closing_speed_error_mps.count, 1);
        assert!((m.distance[2].closing_speed_error_mps.mean - 0.5).abs() < 1e-6);
        assert_eq!((m.ttc_true, m.ttc_predicted), (1, 1));
        assert!((m.ttc_rel_error.mean - 0.25).abs() < 1e-6);
    }

    #[test]
    fn a_predicted_frame_unknown_to_the_truth_is_an_error() {
        let t = frames(vec![vec![obj(1, 0.0)]]);
        let mut p = frames(vec![vec![obj(1, 0.0)], vec![]]);
        p[1].frame = 7;
        assert!(evaluate(&t, &p, &EvalParams::default())
            .unwrap_err()
            .contains("frame 7"));
    }
}
