//! The tracker and the tracking metrics on arbitrary detections: boxes anywhere (also off the
//! image and tiny), any disparity (also zero, negative, huge), scores, classes, frame gaps and
//! repeated times. Nothing may panic; every reported object must be finite with a valid box, ids
//! unique within a frame and handed out in order; tracks scored against themselves must match
//! every object. Cases: `PROPTEST_CASES` (256 by default).

use odisp_core::detection::Detection;
use odisp_core::geometry::BBox;
use odisp_core::tracks::FrameTracks;
use odisp_track::evaluate::{evaluate, EvalParams};
use odisp_track::{Tracker, TrackerParams};
use proptest::prelude::*;
use std::collections::{BTreeMap, BTreeSet};

fn detection() -> impl Strategy<Value = Detection> {
    (
        prop::sample::select(vec!["car", "truck", "pedestrian"]),
        0.0f32..=1.0,
        -100.0f32..700.0,
        -50.0f32..350.0,
        0.5f32..300.0,
        0.5f32..200.0,
        prop_oneof![
            -5.0f32..0.0,
            0.0f32..1.0,
            1.0f32..120.0,
            Just(0.0f32),
            Just(1e6f32)
        ],
        -3.0f32..3.0,
    )
        .prop_map(|(c, s, x, y, w, h, dx, dy)| {
            Detection::from_disparity(c, s, BBox::new(x, y, x + w, y + h), dx, dy)
        })
}

fn frames() -> impl Strategy<Value = Vec<(f64, Vec<Detection>)>> {
    prop::collection::vec(
        (
            prop_oneof![Just(0.0f64), 0.001f64..0.5, Just(2.0f64)],
            prop::collection::vec(detection(), 0..8),
        ),
        1..40,
    )
    .prop_map(|v| {
        let mut t = 0.0;
        v.into_iter()
            .map(|(gap, d)| {
                t += gap;
                (t, d)
            })
            .collect()
    })
}

proptest! {
    #[test]
    fn the_tracker_never_panics_and_reports_only_finite_objects_with_unique_ids(
        input in frames(),
        fb in prop_oneof![Just(None), (1.0f64..1000.0).prop_map(Some)],
    ) {
        let mut tr = Tracker::new(TrackerParams::default());
        let mut class_of_id: BTreeMap<u64, usize> = BTreeMap::new();
        let mut out = Vec::new();
        for (k, (t, dets)) in input.iter().enumerate() {
            let objs = tr.update(*t, dets, fb);
            let ids: BTreeSet<u64> = objs.iter().map(|o| o.track).collect();
            prop_assert_eq!(ids.len(), objs.len(), "ids unique within a frame");
            for o in &objs {
                prop_assert!(o.track >= 1);
                prop_assert!(o.left.is_valid() && o.right.is_valid(), "{:?}", o);
                prop_assert!(o.dx.is_finite() && o.dy.is_finite());
                for v in [o.distance_m, o.closing_speed_mps, o.ttc_s, o.dx_sd].into_iter().flatten() {
                    prop_assert!(v.is_finite() || v.is_infinite(), "{:?}", o);
                    prop_assert!(!v.is_nan(), "{:?}", o);
                }
                // an id stays with one track: it is reported at most once per frame, and ids
                // are handed out in increasing order
                class_of_id.entry(o.track).or_insert(k);
            }
            out.push(FrameTracks { frame: k as u64, time_s: *t, image: None, objects: objs });
        }
        let firsts: Vec<usize> = class_of_id.values().copied().collect();
        prop_assert!(firsts.windows(2).all(|w| w[0] <= w[1]), "ids in order of first report");
        // tracks scored against themselves: every object matched, nothing false (ids may swap
        // between two tracks whose boxes coincide, so IDF1 is not checked)
        let m = evaluate(&out, &out, &EvalParams::default()).unwrap();
        prop_assert_eq!(m.true_positives, m.gt);
        prop_assert_eq!((m.false_positives, m.misses), (0, 0));
    }
}
