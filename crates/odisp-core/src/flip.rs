//! Test-time stereo flip: detect in the pair and in its stereo mirror image, and merge the two.
//!
//! The stereo flip (the training augmentation of the same name) mirrors both eyes and swaps them,
//! so that the new left eye is the mirrored right eye: disparities stay positive, `dx` keeps its
//! value and `dy` changes sign. A detection in the flipped pair maps back through its *right* box:
//! the original left box is that box mirrored ([`unflip`]).
//!
//! [`merge_flipped`] pairs the detections of the two passes (same class, IoU >= `pair_iou`); a
//! pair becomes one detection with the mean score and the score-weighted mean box and disparity,
//! a detection found in one pass only keeps half its score (the other pass said "not above its
//! threshold", counted as 0). The merged list then goes through per-class NMS again. Objects both
//! passes agree on keep their scores; spurious detections of one pass lose half.

use crate::detection::Detection;
use crate::disparity::right_box_from_disparity;
use crate::geometry::BBox;
use crate::nms::nms_detections;
use crate::stereo::StereoPair;
use image::imageops::flip_horizontal;

/// The stereo mirror image of a pair: both eyes mirrored, and swapped.
pub fn flip_pair(pair: &StereoPair) -> StereoPair {
    StereoPair {
        left: flip_horizontal(&pair.right),
        right: flip_horizontal(&pair.left),
    }
}

fn mirror(b: &BBox, eye_width: f32) -> BBox {
    BBox::new(eye_width - b.x1, b.y0, eye_width - b.x0, b.y1)
}

/// A detection made in [`flip_pair`]'s image, in the original pair's coordinates (eyes
/// `eye_width` pixels wide): left box from the mirrored right box, `dy` negated. The right box
/// is taken from the detection's disparity (refined, where it was), not from its (clipped) right
/// box, so that the left box is not cut where the flipped right box left the image; it is clipped
/// afterwards. The result carries the network's own disparity (`dx_net`, `dy_net` where the
/// detection was refined, else `dx`, `dy`) with no refinement record: the refined value only
/// places the box, and the merged detection is refined again in the original pair.
pub fn unflip(d: &Detection, eye_width: f32, eye_height: f32) -> Detection {
    let right = right_box_from_disparity(&d.left, d.dx, d.dy);
    let left = mirror(&right, eye_width).clip(eye_width, eye_height);
    let left = if left.is_valid() {
        left
    } else {
        mirror(&d.right, eye_width)
    };
    let (dx, dy) = (d.dx_net.unwrap_or(d.dx), -d.dy_net.unwrap_or(d.dy));
    Detection {
        class: d.class.clone(),
        score: d.score,
        left,
        right: right_box_from_disparity(&left, dx, dy).clip(eye_width, eye_height),
        dx,
        dy,
        dx_net: None,
        dy_net: None,
        distance_m: d.distance_m,
    }
}

/// How the two passes' detections are merged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MergeConfig {
    /// Detections of the two passes at this IoU or more (same class) are one object.
    pub pair_iou: f32,
    /// Per-class NMS on the merged list (as the decoder's).
    pub nms_iou: f32,
    /// Merged detections below this score are dropped.
    pub score_threshold: f32,
    /// At most this many detections are kept, best first.
    pub max_detections: usize,
}

/// Merge the detections of the pair (`a`) with those of its stereo mirror image already mapped
/// back by [`unflip`] (`b`); both in the same pixels. Returns detections sorted by score.
pub fn merge_flipped(a: &[Detection], b: &[Detection], cfg: &MergeConfig) -> Vec<Detection> {
    let mut order_a: Vec<usize> = (0..a.len()).collect();
    order_a.sort_by(|&i, &j| a[j].score.total_cmp(&a[i].score));
    let mut used_b = vec![false; b.len()];
    let mut merged = Vec::with_capacity(a.len() + b.len());
    for &i in &order_a {
        let da = &a[i];
        let best = (0..b.len())
            .filter(|&j| !used_b[j] && b[j].class == da.class)
            .map(|j| (j, da.left.iou(&b[j].left)))
            .filter(|&(_, iou)| iou >= cfg.pair_iou)
            .max_by(|p, q| p.1.total_cmp(&q.1));
        match best {
            Some((j, _)) => {
                used_b[j] = true;
                merged.push(combine(da, &b[j]));
            }
            None => merged.push(Detection {
                score: da.score / 2.0,
                ..da.clone()
            }),
        }
    }
    for (j, db) in b.iter().enumerate() {
        if !used_b[j] {
            merged.push(Detection {
                score: db.score / 2.0,
                ..db.clone()
            });
        }
    }
    // the score threshold, per-class NMS over the merged list, and the cap
    merged.retain(|d| d.score >= cfg.score_threshold);
    nms_detections(&merged, cfg.nms_iou, cfg.max_detections)
        .into_iter()
        .map(|k| merged[k].clone())
        .collect()
}

/// One detection from a pair of the two passes: mean score, score-weighted box and disparity.
fn combine(a: &Detection, b: &Detection) -> Detection {
    let (wa, wb) = (a.score, b.score);
    let w = (wa + wb).max(f32::MIN_POSITIVE);
    let mix = |x: f32, y: f32| (x * wa + y * wb) / w;
    let mix_box = |p: &BBox, q: &BBox| {
        BBox::new(
            mix(p.x0, q.x0),
            mix(p.y0, q.y0),
            mix(p.x1, q.x1),
            mix(p.y1, q.y1),
        )
    };
    let opt = |x: Option<f32>, y: Option<f32>| match (x, y) {
        (Some(x), Some(y)) => Some(mix(x, y)),
        (x, y) => x.or(y),
    };
    Detection {
        class: a.class.clone(),
        score: (wa + wb) / 2.0,
        left: mix_box(&a.left, &b.left),
        right: mix_box(&a.right, &b.right),
        dx: mix(a.dx, b.dx),
        dy: mix(a.dy, b.dy),
        dx_net: opt(a.dx_net, b.dx_net),
        dy_net: opt(a.dy_net, b.dy_net),
        distance_m: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    fn cfg() -> MergeConfig {
        MergeConfig {
            pair_iou: 0.5,
            nms_iou: 0.45,
            score_threshold: 0.5,
            max_detections: 100,
        }
    }

    #[test]
    fn flipping_twice_gives_the_pair_back_and_unflip_inverts_the_geometry() {
        let left = RgbImage::from_fn(8, 3, |x, y| Rgb([x as u8, y as u8, 0]));
        let right = RgbImage::from_fn(8, 3, |x, y| Rgb([0, x as u8, 10 + y as u8]));
        let p = StereoPair {
            left: left.clone(),
            right: right.clone(),
        };
        let f = flip_pair(&p);
        // the new left eye is the mirrored right eye
        assert_eq!(f.left.get_pixel(0, 1), right.get_pixel(7, 1));
        assert_eq!(f.right.get_pixel(2, 2), left.get_pixel(5, 2));
        let back = flip_pair(&f);
        assert_eq!((back.left, back.right), (left, right));

        // An object at left [100, 40, 140, 70] with dx 12, dy 1 in a 320-px eye lies in the
        // right eye at [88, 39, 128, 69]; in the flipped pair its left box is that right box
        // mirrored, [192, 39, 232, 69], with dx 12 and dy -1.
        let in_flipped =
            Detection::from_disparity("car", 0.8, BBox::new(192.0, 39.0, 232.0, 69.0), 12.0, -1.0);
        let d = unflip(&in_flipped, 320.0, 160.0);
        assert_eq!(d.left, BBox::new(100.0, 40.0, 140.0, 70.0));
        assert_eq!(d.right, BBox::new(88.0, 39.0, 128.0, 69.0));
        assert_eq!((d.dx, d.dy), (12.0, 1.0));
        assert_eq!((d.dx_net, d.dy_net), (None, None));
        // Refined in the flipped pair (network 14, -0.5): the refined disparity places the box,
        // the network's is what comes back.
        let refined = Detection {
            dx_net: Some(14.0),
            dy_net: Some(-0.5),
            ..in_flipped
        };
        let d = unflip(&refined, 320.0, 160.0);
        assert_eq!(d.left, BBox::new(100.0, 40.0, 140.0, 70.0));
        assert_eq!((d.dx, d.dy), (14.0, 0.5));
        assert_eq!(d.right, BBox::new(86.0, 39.5, 126.0, 69.5));
        assert_eq!((d.dx_net, d.dy_net), (None, None));
    }

    #[test]
    fn agreeing_detections_keep_their_score_and_single_ones_lose_half() {
        let det = |c: &str, s: f32, b: [f32; 4], dx: f32| {
            Detection::from_disparity(c, s, BBox::from(b), dx, 0.0)
        };
        let a = vec![
            det("car", 0.9, [0.0, 0.0, 20.0, 20.0], 10.0), // also in b (IoU 0.9)
            det("car", 0.8, [100.0, 0.0, 120.0, 20.0], 5.0), // only in a -> 0.4, dropped
            det("car", 0.7, [200.0, 0.0, 220.0, 20.0], 3.0), // b has a truck there: not a pair
        ];
        let b = vec![
            det("car", 0.7, [1.0, 0.0, 21.0, 20.0], 12.0),
            det("truck", 0.95, [200.0, 0.0, 220.0, 20.0], 3.0), // only in b -> 0.475, dropped
            det("car", 0.3, [300.0, 0.0, 320.0, 20.0], 1.0),
        ];
        let m = merge_flipped(&a, &b, &cfg());
        assert_eq!(m.len(), 1, "{m:?}");
        let d = &m[0];
        assert!((d.score - 0.8).abs() < 1e-6);
        // score-weighted: (0 * 0.9 + 1 * 0.7) / 1.6 and (10 * 0.9 + 12 * 0.7) / 1.6
        assert!((d.left.x0 - 0.7 / 1.6).abs() < 1e-5, "{:?}", d.left);
        assert!((d.dx - 17.4 / 1.6).abs() < 1e-5, "{}", d.dx);
        // with a lower threshold the single ones stay at half score, best first, and the
        // truck does not suppress the car at the same place (per-class NMS)
        let low = MergeConfig {
            score_threshold: 0.1,
            ..cfg()
        };
        let m = merge_flipped(&a, &b, &low);
        let scores: Vec<(String, f32)> = m.iter().map(|d| (d.class.clone(), d.score)).collect();
        assert_eq!(m.len(), 5, "{scores:?}");
        assert!((m[1].score - 0.475).abs() < 1e-6 && m[1].class == "truck");
        assert!((m[2].score - 0.4).abs() < 1e-6);
        assert!((m[3].score - 0.35).abs() < 1e-6 && m[3].class == "car");
        assert!((m[4].score - 0.15).abs() < 1e-6);
    }

    #[test]
    fn merged_duplicates_are_suppressed() {
        let det =
            |s: f32, b: [f32; 4]| Detection::from_disparity("car", s, BBox::from(b), 4.0, 0.0);
        // a's second box pairs with nothing and overlaps the merged first one at IoU 0.68
        let a = vec![
            det(0.9, [0.0, 0.0, 20.0, 20.0]),
            det(0.85, [0.0, 0.0, 20.0, 13.6]),
        ];
        let b = vec![det(0.9, [0.0, 0.0, 20.0, 20.0])];
        let m = merge_flipped(
            &a,
            &b,
            &MergeConfig {
                score_threshold: 0.1,
                ..cfg()
            },
        );
        assert_eq!(m.len(), 1, "{m:?}");
        assert!((m[0].score - 0.9).abs() < 1e-6);
    }
}
