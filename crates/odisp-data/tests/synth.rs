//! The synthetic generator's promises: determinism, annotations consistent with the exact dense
//! disparity, every edge rule exercised, occlusion, vertical misalignment.

use odisp_core::disparity::{object_disparity, EdgeTolerance, Rule};
use odisp_data::synth::{generate, SynthConfig};

fn cfg(count: usize, seed: u64) -> SynthConfig {
    SynthConfig {
        count,
        seed,
        eye_width: 320,
        eye_height: 160,
        supersample: 1,
        ..SynthConfig::default()
    }
}

#[test]
fn deterministic_for_a_seed() {
    let a = generate(&cfg(1, 7), 3);
    let b = generate(&cfg(1, 7), 3);
    assert_eq!(a.pair, b.pair);
    assert_eq!(a.annotation, b.annotation);
    assert_eq!(a.dense, b.dense);
    let c = generate(&cfg(1, 8), 3);
    assert_ne!(a.pair.left, c.pair.left);
    let d = generate(&cfg(1, 7), 4);
    assert_ne!(a.pair.left, d.pair.left);
}

/// The annotated dx of each object equals the exact dense disparity of its visible pixels.
#[test]
fn annotated_disparity_matches_dense_map() {
    let c = cfg(40, 11);
    let (w, h) = (c.eye_width as f32, c.eye_height as f32);
    let mut checked = 0;
    let mut exempt = 0;
    for i in 0..c.count {
        let s = generate(&c, i);
        let ann = &s.annotation.objects;
        assert_eq!(ann.len(), s.objects.len());
        for (o, a) in s.objects.iter().zip(ann) {
            // the dense map holds the object's disparity at every visible pixel
            let mut n = 0;
            for (p, &id) in s.left_ids.iter().enumerate() {
                if id == o.index as i32 {
                    let (x, y) = (
                        (p % c.eye_width as usize) as u32,
                        (p / c.eye_width as usize) as u32,
                    );
                    assert_eq!(
                        s.dense.get(x, y),
                        o.d,
                        "image {i}: dense map disagrees with object"
                    );
                    n += 1;
                }
            }
            assert_eq!(n, o.visible_pixels);
            let Some((dx, dy)) = a.delta else { continue };
            // an object cut by both side edges (in either eye) cannot satisfy the definition
            let r = a.right.unwrap();
            let cut_both =
                (a.left.x0 <= 0.5 || r.x0 <= 0.5) && (a.left.x1 >= w - 0.5 || r.x1 >= w - 0.5);
            let cut_both_y =
                (a.left.y0 <= 0.5 || r.y0 <= 0.5) && (a.left.y1 >= h - 0.5 || r.y1 >= h - 0.5);
            if cut_both {
                exempt += 1;
                continue;
            }
            assert!(
                (dx - o.d).abs() <= 0.5,
                "image {i} {}: annotated dx {dx} vs dense {}",
                a.name,
                o.d
            );
            if !cut_both_y {
                assert!(dy.abs() <= 0.01, "image {i}: dy {dy} in a rectified set");
            }
            checked += 1;
        }
    }
    assert!(checked > 150, "only {checked} objects checked");
    assert!(exempt * 20 < checked, "{exempt} objects cut on both sides");
}

#[test]
fn every_edge_rule_and_occlusion_occur() {
    let c = cfg(60, 5);
    let (w, h) = (c.eye_width as f32, c.eye_height as f32);
    let mut rules = std::collections::BTreeMap::new();
    let mut occluded = 0;
    let mut classes = std::collections::BTreeSet::new();
    let (mut dmin, mut dmax) = (f32::MAX, 0f32);
    for i in 0..c.count {
        let s = generate(&c, i);
        for (o, a) in s.objects.iter().zip(&s.annotation.objects) {
            classes.insert(a.name.clone());
            if let Some(r) = a.right {
                let od = object_disparity(&a.left, &r, w, h, EdgeTolerance::default());
                *rules.entry(("x", format!("{:?}", od.x_rule))).or_insert(0) += 1;
                *rules.entry(("y", format!("{:?}", od.y_rule))).or_insert(0) += 1;
                dmin = dmin.min(od.dx);
                dmax = dmax.max(od.dx);
            }
            if o.visible_fraction < 0.9 && !a.truncated {
                occluded += 1;
            }
        }
    }
    for axis in ["x", "y"] {
        for r in [Rule::NearEdge, Rule::FarEdge, Rule::Centre] {
            let n = rules.get(&(axis, format!("{r:?}"))).copied().unwrap_or(0);
            assert!(n > 0, "rule {axis} {r:?} never used: {rules:?}");
        }
    }
    assert!(occluded > 10, "only {occluded} occluded objects");
    assert_eq!(classes.len(), 4, "{classes:?}");
    // at 320 px width, disparities span about 0.5 .. 30 px (1 .. 60 at 640)
    assert!(dmin < 1.5 && dmax > 20.0, "dx range {dmin} .. {dmax}");
}

#[test]
fn vertical_misalignment_within_dy_max() {
    let mut c = cfg(20, 3);
    c.dy_max = 3.0;
    let mut nonzero = 0;
    for i in 0..c.count {
        let s = generate(&c, i);
        for a in &s.annotation.objects {
            if let Some((_, dy)) = a.delta {
                assert!(dy.abs() <= 3.0 + 1e-3, "dy {dy}");
                nonzero += (dy.abs() > 0.1) as usize;
            }
        }
    }
    assert!(nonzero > 20);
}
