//! The synthetic generator's promises: determinism, annotations consistent with the exact dense
//! disparity, every edge rule exercised, occlusion, vertical misalignment.

use odisp_core::disparity::{object_disparity, EdgeTolerance, Rule};
use odisp_data::synth::scene::{sample_scene, SceneConfig, SceneKind};
use odisp_data::synth::texture::photo_range;
use odisp_data::synth::{generate, PhotoSet, SynthConfig, SynthStyle};
use rand::SeedableRng;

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
    check_annotations_against_dense_map(cfg(40, 11));
}

/// The same in the domain-randomised world, where unlabelled distractors hide objects too.
#[test]
fn annotated_disparity_matches_dense_map_in_the_broad_style() {
    let mut c = cfg(40, 12);
    c.style = SynthStyle::broad();
    check_annotations_against_dense_map(c);
}

/// Buses (drawn only when asked for) are annotated like every class, consistent with the dense
/// map, and the default classes are the four of the original generator.
#[test]
fn buses_are_drawn_on_request_only() {
    assert!(!SynthConfig::default().classes.contains(&"bus".to_string()));
    let c = SynthConfig {
        classes: vec!["bus".into(), "car".into()],
        ..cfg(50, 12)
    };
    let buses: usize = (0..50)
        .map(|i| {
            generate(&c, i)
                .annotation
                .objects
                .iter()
                .filter(|o| o.name == "bus")
                .count()
        })
        .sum();
    assert!(buses >= 20, "{buses} buses in 50 images");
    check_annotations_against_dense_map(c);
}

fn check_annotations_against_dense_map(c: SynthConfig) {
    let (checked, hidden, undefined) = check_labels_against_dense_map(c);
    assert!(checked > 150, "only {checked} objects checked");
    // both rules for dropping a disparity occur, and neither takes many objects
    assert!(hidden > 0, "no object hidden in the right eye");
    assert!(
        (hidden + undefined) * 10 < checked,
        "{hidden} hidden, {undefined} cut on both sides"
    );
}

/// Check every object of `c`'s images against the dense map and the right eye's view of it:
/// `(objects with a disparity, objects hidden in the right eye, objects cut by both side edges)`.
fn check_labels_against_dense_map(c: SynthConfig) -> (usize, usize, usize) {
    let (w, h) = (c.eye_width as f32, c.eye_height as f32);
    let mut checked = 0;
    let (mut hidden, mut undefined) = (0, 0);
    for i in 0..c.count {
        let s = generate(&c, i);
        let ann = &s.annotation.objects;
        assert_eq!(ann.len(), s.objects.len());
        for (o, a) in s.objects.iter().zip(ann) {
            // the dense map holds the object's disparity at every visible pixel; of the visible
            // pixels whose match (x - d, y - dy) lies in the right image, count those the right
            // eye sees there too
            let (mut n, mut matchable, mut seen) = (0, 0, 0);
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
                    let xr = (x as f32 + 0.5 - o.d).floor();
                    let yr = (y as f32 + 0.5 - a.delta.map_or(0.0, |d| d.1)).floor();
                    if (0.0..w).contains(&xr) && (0.0..h).contains(&yr) {
                        matchable += 1;
                        let q = yr as usize * c.eye_width as usize + xr as usize;
                        seen += usize::from(s.right_ids[q] == o.index as i32);
                    }
                }
            }
            assert_eq!(n, o.visible_pixels);
            let Some((dx, dy)) = a.delta else {
                // no disparity: out of the right eye, hidden there, or not expressible by the
                // paper's definition (cut by both side edges)
                if let Some(r) = a.right {
                    panic!("image {i}: a right box {r:?} without a disparity");
                }
                if seen * 10 < matchable * 3 {
                    hidden += 1;
                } else if matchable > 0 {
                    undefined += 1;
                }
                continue;
            };
            // every annotated disparity is the object's true one, edge rules included, and the
            // right eye sees the object where the disparity puts it
            assert!(
                (dx - o.d).abs() <= 0.5,
                "image {i} {}: annotated dx {dx} vs dense {}",
                a.name,
                o.d
            );
            assert!(
                seen * 10 >= matchable * 3,
                "image {i} {}: right eye sees {seen} of {matchable} pixels",
                a.name
            );
            let r = a.right.unwrap();
            let cut_both_y =
                (a.left.y0 <= 0.5 || r.y0 <= 0.5) && (a.left.y1 >= h - 0.5 || r.y1 >= h - 0.5);
            if !cut_both_y {
                assert!(dy.abs() <= 0.01, "image {i}: dy {dy} in a rectified set");
            }
            checked += 1;
        }
    }
    (checked, hidden, undefined)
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

fn scenes(style: SynthStyle, n: u64) -> Vec<odisp_data::synth::scene::Scene> {
    let sc = SceneConfig {
        width: 320,
        height: 160,
        classes: odisp_data::synth::DEFAULT_CLASSES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        max_objects: 10,
        dy_max: 0.0,
        d_min: 1.0,
        d_max: 60.0,
        min_height: 6.0,
        style,
    };
    (0..n)
        .map(|i| sample_scene(&sc, &mut rand_chacha::ChaCha8Rng::seed_from_u64(i)))
        .collect()
}

#[test]
fn the_broad_style_draws_every_scene_kind_distractors_and_sensor_effects() {
    let all = scenes(SynthStyle::broad(), 200);
    for kind in [
        SceneKind::Street,
        SceneKind::ParkingLot,
        SceneKind::Yard,
        SceneKind::Indoor,
    ] {
        let n = all.iter().filter(|s| s.kind == kind).count();
        assert!(n > 10, "{kind:?}: {n} of 200");
    }
    // rooms always have a photographed wall and floor; streets never a photographed floor
    for s in &all {
        match s.kind {
            SceneKind::Indoor => assert!(s.backdrop.is_some() && s.floor.is_some()),
            SceneKind::Street | SceneKind::ParkingLot => assert!(s.floor.is_none()),
            SceneKind::Yard => assert!(s.floor.is_some()),
        }
    }
    let distractors: usize = all
        .iter()
        .map(|s| s.objects.iter().filter(|o| !o.labelled).count())
        .sum();
    assert!(distractors > 400, "{distractors} distractors in 200 scenes");
    let grey = all.iter().filter(|s| s.sensor.greyscale).count();
    let jpeg = all
        .iter()
        .filter(|s| s.sensor.jpeg.iter().any(|q| q.is_some()))
        .count();
    assert!(
        (40..100).contains(&grey),
        "{grey} grey of 200 (chance 0.35)"
    );
    assert!(jpeg > 50, "{jpeg} with JPEG");
    // nearest first, distractors included (the renderer's occlusion order)
    for s in &all {
        assert!(s.objects.windows(2).all(|w| w[0].d >= w[1].d));
    }
    // the street style draws none of it
    for s in scenes(SynthStyle::street(), 50) {
        assert_eq!(s.kind, SceneKind::Street);
        assert!(s.backdrop.is_none() && s.floor.is_none() && !s.sensor.greyscale);
        assert!(s.objects.iter().all(|o| o.labelled));
    }
}

/// No training style ever shows a held-out photograph, and the held-out style shows only those.
#[test]
fn held_out_photographs_stay_out_of_training_styles() {
    let held = photo_range(PhotoSet::Heldout);
    let used = |s: &odisp_data::synth::scene::Scene| {
        let mut v: Vec<usize> = [s.backdrop, s.floor]
            .iter()
            .flatten()
            .map(|m| m.index)
            .collect();
        v.extend(
            s.objects
                .iter()
                .filter(|o| !o.labelled)
                .filter_map(|o| o.photo.map(|p| p.0)),
        );
        v
    };
    let mut n = 0;
    for style in [SynthStyle::street(), SynthStyle::broad()] {
        for s in scenes(style, 150) {
            for i in used(&s) {
                assert!(!held.contains(&i), "training scene uses held-out photo {i}");
                n += 1;
            }
        }
    }
    assert!(n > 100);
    let mut m = 0;
    for s in scenes(SynthStyle::heldout(), 100) {
        assert!(s.sensor.greyscale);
        for i in used(&s) {
            assert!(held.contains(&i), "held-out scene uses training photo {i}");
            m += 1;
        }
    }
    assert!(m > 100);
}

/// Greyscale frames are grey in both eyes; colour frames are not.
#[test]
fn greyscale_frames_are_grey() {
    let mut c = cfg(12, 4);
    c.style = SynthStyle::broad();
    let (mut grey, mut colour) = (0, 0);
    for i in 0..c.count {
        let s = generate(&c, i);
        let is_grey = |img: &image::RgbImage| img.pixels().all(|p| p[0] == p[1] && p[1] == p[2]);
        let (l, r) = (is_grey(&s.pair.left), is_grey(&s.pair.right));
        assert_eq!(l, r, "image {i}: one eye grey, the other not");
        if l {
            grey += 1;
        } else {
            colour += 1;
        }
    }
    assert!(grey > 0 && colour > 0, "grey {grey}, colour {colour}");
}

/// `empty` scenes hold no annotated object, only background and distractors; at 0.5 both kinds
/// occur.
#[test]
fn empty_scenes_are_negatives_and_come_at_the_asked_rate() {
    let mut c = cfg(16, 5);
    c.style = SynthStyle::broad();
    c.style.empty = 1.0;
    for i in 0..4 {
        let s = generate(&c, i);
        assert!(
            s.annotation.objects.is_empty(),
            "image {i}: {:?}",
            s.annotation.objects
        );
        assert!(s.objects.is_empty(), "image {i}");
    }
    c.style.empty = 0.5;
    let empty = (0..c.count)
        .filter(|&i| generate(&c, i).annotation.objects.is_empty())
        .count();
    assert!((3..=13).contains(&empty), "{empty} of 16 empty at 0.5");
    c.style.empty = 1.5;
    let e = c.style.validate().unwrap_err();
    assert!(e.contains("empty"), "{e}");
}

/// Photo panels: as many as asked for, unlabelled, showing a photograph, within the object
/// disparities and nearer than the backdrop, of the asked width; objects behind them keep labels
/// consistent with the dense map; none are drawn unless asked for; bad knobs are refused.
#[test]
fn photo_panels_are_unlabelled_photographs_at_object_disparities() {
    use odisp_data::synth::scene::Shape;
    let mut style = SynthStyle::broad();
    style.panels = [2, 2];
    for s in scenes(style.clone(), 30) {
        let panels: Vec<_> = s
            .objects
            .iter()
            .filter(|o| o.shape == Shape::Panel)
            .collect();
        assert_eq!(panels.len(), 2);
        for p in panels {
            assert!(!p.labelled && p.photo.is_some());
            let s_ = 320.0 / 640.0;
            assert!(
                p.d > s.d_wall && p.d <= 60.0 * s_,
                "panel at d {} (wall {})",
                p.d,
                s.d_wall
            );
            let wf = p.amodal.width() / 320.0;
            assert!((0.2..=1.0).contains(&wf), "panel {wf} of the width");
        }
        // nearest first, panels included
        assert!(s.objects.windows(2).all(|w| w[0].d >= w[1].d));
    }
    let none = scenes(SynthStyle::broad(), 30);
    assert!(none
        .iter()
        .all(|s| s.objects.iter().all(|o| o.shape != Shape::Panel)));
    // objects partly behind panels keep labels consistent with the dense map; panels hide
    // objects from the right eye more often than the scene alone does
    let mut c = cfg(60, 21);
    c.style = style;
    let (checked, hidden, _) = check_labels_against_dense_map(c);
    assert!(
        checked > 150 && hidden > 0,
        "{checked} checked, {hidden} hidden"
    );
    let mut bad = SynthStyle::broad();
    bad.panels = [3, 1];
    assert!(bad.validate().unwrap_err().contains("panels"));
    bad.panels = [0, 2];
    bad.panel_size = [0.5, 0.1];
    assert!(bad.validate().unwrap_err().contains("panel_size"));
}

/// The added looks: every added view of car, truck and pedestrian is drawn, side lighting and
/// shadows come at the asked rates and only on annotated objects, labels stay consistent with the
/// dense map; the plain styles draw none of it.
#[test]
fn added_views_lighting_and_shadows_are_drawn_on_request_only() {
    use odisp_data::synth::scene::Shape;
    let added = [
        Shape::CarFront,
        Shape::CarOblique,
        Shape::Van,
        Shape::TruckFront,
        Shape::Walker,
    ];
    let mut style = SynthStyle::broad();
    style.extra_views = 0.5;
    style.side_light = 1.0;
    style.shadows = 0.5;
    let all = scenes(style.clone(), 80);
    let objects: Vec<_> = all.iter().flat_map(|s| &s.objects).collect();
    let labelled: Vec<_> = objects.iter().filter(|o| o.labelled).collect();
    for shape in added {
        let n = labelled.iter().filter(|o| o.shape == shape).count();
        assert!(n >= 5, "{shape:?}: {n} of {}", labelled.len());
    }
    let old_views = labelled
        .iter()
        .filter(|o| !added.contains(&o.shape))
        .count();
    assert!(
        old_views * 3 > labelled.len(),
        "the plain views stay common"
    );
    assert!(labelled
        .iter()
        .all(|o| (0.15..=0.35).contains(&o.light.abs())));
    let shadowed = labelled.iter().filter(|o| o.shadow > 0.0).count();
    assert!(
        (labelled.len() * 3 / 10..labelled.len() * 7 / 10).contains(&shadowed),
        "{shadowed} of {} cast a shadow (chance 0.5)",
        labelled.len()
    );
    assert!(objects
        .iter()
        .filter(|o| !o.labelled)
        .all(|o| o.light == 0.0 && o.shadow == 0.0 && !added.contains(&o.shape)));
    // the plain styles draw none of it
    for plain in [
        SynthStyle::broad(),
        SynthStyle::street(),
        SynthStyle::heldout(),
    ] {
        for s in scenes(plain, 40) {
            assert!(s
                .objects
                .iter()
                .all(|o| o.light == 0.0 && o.shadow == 0.0 && !added.contains(&o.shape)));
        }
    }
    let mut c = cfg(60, 23);
    c.style = style;
    check_annotations_against_dense_map(c);
    let mut bad = SynthStyle::broad();
    bad.extra_views = -0.1;
    assert!(bad.validate().unwrap_err().contains("extra_views"));
}

/// Furniture distractors: drawn on request only, never annotated, a framed picture always shows a
/// photograph and hangs above the ground, an armchair or sofa stands on it; objects behind them
/// keep labels consistent with the dense map.
#[test]
fn furniture_is_unlabelled_and_drawn_on_request_only() {
    use odisp_data::synth::scene::Shape;
    let mut style = SynthStyle::broad();
    style.furniture = 0.5;
    let all = scenes(style.clone(), 60);
    let mut counts = [0usize; 2];
    for s in &all {
        for o in &s.objects {
            if let Some(k) = Shape::FURNITURE.iter().position(|&f| f == o.shape) {
                counts[k] += 1;
                assert!(!o.labelled);
                let ground = s.horizon + s.cam_h * o.d / s.baseline;
                if o.shape == Shape::FramedPicture {
                    assert!(o.photo.is_some());
                    assert!(o.amodal.y1 <= ground + 1e-3);
                } else {
                    assert!((o.amodal.y1 - ground).abs() < 1e-3, "a sofa on the ground");
                }
            }
        }
    }
    assert!(counts.iter().all(|&n| n >= 20), "{counts:?}");
    for s in scenes(SynthStyle::broad(), 40) {
        assert!(s
            .objects
            .iter()
            .all(|o| !Shape::FURNITURE.contains(&o.shape)));
    }
    let mut c = cfg(40, 29);
    c.style = style;
    check_annotations_against_dense_map(c);
}
