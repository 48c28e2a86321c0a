//! What a synthetic scene contains and how it is drawn at random.
//!
//! The world: a camera pair at height `cam_h` metres with baseline `baseline` metres looks along a
//! flat ground plane. With disparity `d` (pixels) and horizon row `horizon`, the ground row of a
//! point at disparity `d` is `horizon + cam_h * d / baseline`, and an object of height `S` metres at
//! that disparity is `S * d / baseline` pixels tall (both follow from `d = f B / Z`). So each object
//! is placed by drawing its disparity, and its size and ground contact follow. Beyond the ground is
//! a row of buildings (a fronto-parallel wall at a small disparity) under a sky at disparity 0.

use super::style::{PhotoSet, SynthStyle};
use super::texture::photo_range;
use odisp_core::BBox;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Object shapes; each has its own silhouette, parts and palette.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    CarSide,
    CarRear,
    TruckSide,
    TruckRear,
    BusSide,
    BusRear,
    Pedestrian,
    Cyclist,
    // the added looks of [`SynthStyle::extra_views`]
    /// A car from the front: windscreen, headlights, grille.
    CarFront,
    /// A car at an angle: its rear (or front) face beside its side.
    CarOblique,
    /// A van from the side: a tall box with a row of windows.
    Van,
    /// A truck's cab from the front: a tall windscreen over a grille.
    TruckFront,
    /// A pedestrian walking in profile: legs apart, arms swinging.
    Walker,
    // unlabelled distractors
    /// A box, crate or cabinet.
    Block,
    /// A thin vertical post.
    Pole,
    /// A plate on a post.
    Sign,
    /// Vertical slats between two rails.
    Fence,
    /// An object-coloured ellipse.
    Blob,
    /// A wheel on its own (a look-alike of a car's part).
    LoneWheel,
    /// A band of dark windows between pillars (a look-alike of a car's glasshouse).
    WindowRow,
    /// A table or bench: a top slab on legs.
    Table,
    /// A photograph on a fronto-parallel rectangle, as it is (a poster, a door, a room's wall).
    Panel,
    // the furniture of [`SynthStyle::furniture`] (unlabelled)
    /// An upholstered armchair or sofa: a rounded back, two arms, seat cushions.
    Sofa,
    /// A photograph in a frame, hanging anywhere in the frame (on a wall, in a room).
    FramedPicture,
}

impl Shape {
    /// Distractor shapes (never annotated).
    pub const DISTRACTORS: [Shape; 8] = [
        Shape::Block,
        Shape::Pole,
        Shape::Sign,
        Shape::Fence,
        Shape::Blob,
        Shape::LoneWheel,
        Shape::WindowRow,
        Shape::Table,
    ];

    /// The furniture distractors ([`SynthStyle::furniture`]).
    pub const FURNITURE: [Shape; 2] = [Shape::Sofa, Shape::FramedPicture];
}

/// What kind of place a scene is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SceneKind {
    Street,
    ParkingLot,
    Yard,
    Indoor,
}

/// A photograph mapped onto a surface: index into [`super::texture::photos`], offset and scale.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhotoMap {
    pub index: usize,
    pub offset: (f32, f32),
    /// Photo pixels per surface unit (image pixel for a backdrop, metre for a floor).
    pub scale: f32,
}

/// What the camera does to both images after rendering.
#[derive(Debug, Clone, Default)]
pub struct Sensor {
    pub greyscale: bool,
    /// JPEG quality per eye, when compressed.
    pub jpeg: [Option<u8>; 2],
    /// Darkening at the corners (0 = none).
    pub vignette: f32,
}

/// The classes `odisp synth` can draw, with their shapes and physical sizes (height, width in m).
pub const CLASSES: [&str; 5] = ["car", "pedestrian", "cyclist", "truck", "bus"];

/// The classes drawn unless others are asked for (`bus` is drawn only on request, so that the
/// default draws stay those of the four-class generator).
pub const DEFAULT_CLASSES: [&str; 4] = ["car", "pedestrian", "cyclist", "truck"];

/// Relative frequency of each class in [`CLASSES`].
const CLASS_WEIGHTS: [f32; 5] = [0.5, 0.22, 0.13, 0.15, 0.15];

#[derive(Debug, Clone)]
pub struct SceneObject {
    pub class: String,
    pub shape: Shape,
    /// Horizontal disparity in pixels (constant: every object is parallel to the image plane).
    pub d: f32,
    /// The whole object's box in the left eye (may extend beyond the image).
    pub amodal: BBox,
    pub mirror: bool,
    pub colour: [f32; 3],
    pub colour2: [f32; 3],
    pub tex_seed: u32,
    /// Photo texture on the main part: (photo index, offset x, offset y, pixels per unit).
    pub photo: Option<(usize, f32, f32, f32)>,
    /// False for distractors: drawn, in the dense disparity, never annotated.
    pub labelled: bool,
    /// Side lighting ([`SynthStyle::side_light`]): the brightness changes by this share across
    /// the object's width (its sign picks the side); 0 = evenly lit.
    pub light: f32,
    /// Ground shadow ([`SynthStyle::shadows`]): how much of the light the ground under the object
    /// loses (0 = no shadow).
    pub shadow: f32,
}

#[derive(Debug, Clone)]
pub struct Photometric {
    pub gain: [f32; 2],
    pub bias: [f32; 2],
    pub white_balance: [[f32; 3]; 2],
    pub noise_sigma: [f32; 2],
    pub blur: [bool; 2],
}

#[derive(Debug, Clone)]
pub struct Scene {
    pub width: u32,
    pub height: u32,
    pub horizon: f32,
    pub baseline: f32,
    pub cam_h: f32,
    pub focal: f32,
    /// Disparity of the building wall.
    pub d_wall: f32,
    /// Vertical offset of the right eye: a left point at row `y` appears at row `y - dy_rig`.
    pub dy_rig: f32,
    pub road_half_width: f32,
    pub building_width: f32,
    pub building_offset: f32,
    pub building_max: f32,
    pub seed: u32,
    /// Nearest first.
    pub objects: Vec<SceneObject>,
    pub photometric: Photometric,
    pub kind: SceneKind,
    /// A photographed far background (a fronto-parallel plane at `d_wall`) instead of sky and
    /// buildings.
    pub backdrop: Option<PhotoMap>,
    /// A photographed floor (yards and rooms), mapped in ground metres.
    pub floor: Option<PhotoMap>,
    pub sensor: Sensor,
    /// Metres the camera has moved forward since the first frame of a sequence (the ground's
    /// texture moves by it); 0 for single images.
    pub ground_shift: f32,
}

impl Scene {
    /// Ground disparity at (left-eye) row `y`; negative above the horizon.
    pub fn ground_d(&self, y: f32) -> f32 {
        self.baseline * (y - self.horizon) / self.cam_h
    }
    /// First row (from the top) where the ground is nearer than the wall.
    pub fn wall_bottom(&self) -> f32 {
        self.horizon + self.cam_h * self.d_wall / self.baseline
    }
}

/// Settings for drawing scenes.
#[derive(Debug, Clone)]
pub struct SceneConfig {
    pub width: u32,
    pub height: u32,
    pub classes: Vec<String>,
    pub max_objects: usize,
    /// Largest |vertical misalignment| between the eyes, pixels.
    pub dy_max: f32,
    /// Disparity range of objects, pixels at this width.
    pub d_min: f32,
    pub d_max: f32,
    /// Smallest object height drawn, pixels.
    pub min_height: f32,
    pub style: SynthStyle,
}

fn shape_size(shape: Shape) -> (f32, f32) {
    // (height, width) in metres
    match shape {
        Shape::CarSide => (1.5, 4.2),
        Shape::CarRear => (1.5, 1.8),
        Shape::TruckSide => (3.2, 7.5),
        Shape::TruckRear => (3.2, 2.5),
        Shape::BusSide => (3.0, 11.0),
        Shape::BusRear => (3.0, 2.5),
        Shape::Pedestrian => (1.75, 0.6),
        Shape::Cyclist => (1.75, 1.8),
        Shape::CarFront => (1.5, 1.8),
        Shape::CarOblique => (1.5, 3.6),
        Shape::Van => (2.0, 4.9),
        Shape::TruckFront => (3.2, 2.5),
        Shape::Walker => (1.75, 0.8),
        Shape::Block => (1.0, 1.2),
        Shape::Pole => (3.5, 0.15),
        Shape::Sign => (2.4, 0.7),
        Shape::Fence => (1.3, 6.0),
        Shape::Blob => (1.0, 1.4),
        Shape::LoneWheel => (0.65, 0.65),
        Shape::WindowRow => (0.6, 2.8),
        Shape::Table => (0.8, 1.6),
        // sized in pixels by `add_panels`
        Shape::Panel => (1.0, 1.0),
        Shape::Sofa => (0.85, 1.4),
        Shape::FramedPicture => (0.6, 0.5),
    }
}

/// A draw from `[lo, hi]`; no draw when the range is one value (so fixed knobs use no randomness).
fn draw(rng: &mut ChaCha8Rng, r: [f32; 2]) -> f32 {
    if r[0] < r[1] {
        rng.gen_range(r[0]..r[1])
    } else {
        r[0]
    }
}

/// A count from `[lo, hi]` (both included); no draw when the range is one value.
fn draw_count(rng: &mut ChaCha8Rng, [lo, hi]: [u32; 2]) -> u32 {
    if lo < hi {
        rng.gen_range(lo..=hi)
    } else {
        lo
    }
}

/// A coin with chance `p` (taken to six decimals, so `0.35` is the f64 0.35); no draw when `p` is
/// 0 or 1.
fn chance(rng: &mut ChaCha8Rng, p: f32) -> bool {
    if p <= 0.0 {
        false
    } else if p >= 1.0 {
        true
    } else {
        rng.gen_bool((p as f64 * 1e6).round() / 1e6)
    }
}

fn pick_kind(st: &SynthStyle, rng: &mut ChaCha8Rng) -> SceneKind {
    let kinds = [
        (SceneKind::Street, st.street),
        (SceneKind::ParkingLot, st.parking_lot),
        (SceneKind::Yard, st.yard),
        (SceneKind::Indoor, st.indoor),
    ];
    let live: Vec<_> = kinds.iter().filter(|k| k.1 > 0.0).collect();
    if live.len() == 1 {
        return live[0].0;
    }
    let total: f32 = live.iter().map(|k| k.1).sum();
    let mut r = rng.gen_range(0.0..total);
    for k in &live {
        if r < k.1 {
            return k.0;
        }
        r -= k.1;
    }
    live[live.len() - 1].0
}

fn photo_map(rng: &mut ChaCha8Rng, set: PhotoSet, scale: [f32; 2]) -> PhotoMap {
    let r = photo_range(set);
    PhotoMap {
        index: rng.gen_range(r),
        offset: (rng.gen_range(0.0..600.0), rng.gen_range(0.0..600.0)),
        scale: draw(rng, scale),
    }
}

fn pick_colour(rng: &mut ChaCha8Rng, vivid: bool) -> [f32; 3] {
    const PALETTE: [[f32; 3]; 10] = [
        [200.0, 30.0, 30.0],
        [30.0, 60.0, 170.0],
        [230.0, 230.0, 225.0],
        [25.0, 25.0, 30.0],
        [150.0, 150.0, 155.0],
        [60.0, 120.0, 60.0],
        [220.0, 180.0, 40.0],
        [110.0, 70.0, 40.0],
        [90.0, 30.0, 120.0],
        [240.0, 110.0, 20.0],
    ];
    let base = PALETTE[rng.gen_range(0..PALETTE.len())];
    let j = if vivid { 40.0 } else { 20.0 };
    base.map(|c| (c + rng.gen_range(-j..j)).clamp(0.0, 255.0))
}

/// An object (or, with an empty class, an unlabelled distractor) with its look drawn from `rng`.
fn scene_object(
    rng: &mut ChaCha8Rng,
    class: &str,
    shape: Shape,
    d: f32,
    amodal: BBox,
    photo: Option<(usize, f32, f32, f32)>,
) -> SceneObject {
    SceneObject {
        class: class.to_string(),
        shape,
        d,
        amodal,
        mirror: rng.gen_bool(0.5),
        colour: pick_colour(rng, true),
        colour2: pick_colour(rng, false),
        tex_seed: rng.gen(),
        photo,
        labelled: !class.is_empty(),
        light: 0.0,
        shadow: 0.0,
    }
}

/// One of the added looks of a class ([`SynthStyle::extra_views`]), or `None` for a class that
/// has none.
fn extra_view(rng: &mut ChaCha8Rng, class: &str) -> Option<Shape> {
    match class {
        "car" => Some([Shape::CarFront, Shape::CarOblique, Shape::Van][rng.gen_range(0..3)]),
        "truck" => Some(Shape::TruckFront),
        "pedestrian" => Some(Shape::Walker),
        _ => None,
    }
}

/// Draw one scene.
pub fn sample_scene(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Scene {
    let st = &cfg.style;
    let (w, h) = (cfg.width as f32, cfg.height as f32);
    let s = w / 640.0;
    let kind = pick_kind(st, rng);
    let indoor = kind == SceneKind::Indoor;
    let horizon = h * draw(rng, st.horizon);
    let baseline = draw(rng, st.baseline);
    let cam_h = draw(
        rng,
        if indoor {
            st.indoor_camera_height
        } else {
            st.camera_height
        },
    );
    let d_wall = draw(
        rng,
        if indoor {
            st.indoor_wall_disparity
        } else {
            st.backdrop_disparity
        },
    ) * s;
    let dy_rig = if cfg.dy_max > 0.0 {
        rng.gen_range(-cfg.dy_max..=cfg.dy_max)
    } else {
        0.0
    };
    let allowed: Vec<usize> = CLASSES
        .iter()
        .enumerate()
        .filter(|(_, c)| cfg.classes.iter().any(|k| k == *c))
        .map(|(i, _)| i)
        .collect();
    let total: f32 = allowed.iter().map(|&i| CLASS_WEIGHTS[i]).sum();
    let mut n = rng.gen_range(2..=cfg.max_objects.max(2));
    // drawn only when asked for, so that styles without empty scenes keep their images
    if st.empty > 0.0 && rng.gen_bool(st.empty as f64) {
        n = 0;
    }
    let mut objects = Vec::new();
    let mut tries = 0;
    while objects.len() < n && tries < n * 10 {
        tries += 1;
        let mut r = rng.gen_range(0.0..total);
        let mut ci = allowed[0];
        for &i in &allowed {
            if r < CLASS_WEIGHTS[i] {
                ci = i;
                break;
            }
            r -= CLASS_WEIGHTS[i];
        }
        let class = CLASSES[ci];
        let shape = match class {
            "car" => {
                if rng.gen_bool(0.5) {
                    Shape::CarSide
                } else {
                    Shape::CarRear
                }
            }
            "truck" => {
                if rng.gen_bool(0.5) {
                    Shape::TruckSide
                } else {
                    Shape::TruckRear
                }
            }
            "bus" => {
                if rng.gen_bool(0.5) {
                    Shape::BusSide
                } else {
                    Shape::BusRear
                }
            }
            "pedestrian" => Shape::Pedestrian,
            _ => Shape::Cyclist,
        };
        // drawn only when asked for, so that styles without the added looks keep their images
        let shape = if chance(rng, st.extra_views) {
            extra_view(rng, class).unwrap_or(shape)
        } else {
            shape
        };
        let (hm, wm) = shape_size(shape);
        let size_jitter = rng.gen_range(0.88..1.12);
        let (hm, wm) = (
            hm * size_jitter,
            wm * size_jitter * rng.gen_range(0.92..1.08),
        );
        let d_lo = (cfg.min_height * baseline / hm)
            .max(cfg.d_min * s)
            .max(d_wall + 0.2 * s);
        let d_hi = cfg.d_max * s;
        if d_lo >= d_hi {
            continue;
        }
        let d = (rng.gen_range(d_lo.ln()..d_hi.ln())).exp();
        let (hp, wp) = (hm * d / baseline, wm * d / baseline);
        let bottom = horizon + cam_h * d / baseline;
        let cx = rng.gen_range(-0.25 * wp..w + 0.25 * wp);
        let amodal = BBox::new(cx - wp / 2.0, bottom - hp, cx + wp / 2.0, bottom);
        if amodal.x1 <= 1.0 || amodal.x0 >= w - 1.0 || amodal.y0 >= h - 1.0 {
            continue;
        }
        let photo = (matches!(
            shape,
            Shape::CarSide | Shape::TruckSide | Shape::TruckRear | Shape::Van
        ) && chance(rng, st.object_photo))
        .then(|| {
            (
                rng.gen_range(0..2),
                rng.gen_range(0.0..400.0),
                rng.gen_range(0.0..300.0),
                rng.gen_range(150.0..400.0),
            )
        });
        let mut o = scene_object(rng, class, shape, d, amodal, photo);
        if chance(rng, st.side_light) {
            o.light = rng.gen_range(0.15..0.35) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
        }
        if chance(rng, st.shadows) {
            o.shadow = rng.gen_range(0.3..0.65);
        }
        objects.push(o);
    }
    objects.sort_by(|a, b| b.d.total_cmp(&a.d));
    let shared_gain = draw(rng, st.gain);
    let (gj, wj, bias) = (st.eye_gain_jitter, st.white_balance_jitter, st.eye_bias);
    let mut eye = |_: usize| {
        (
            shared_gain * draw(rng, [1.0 - gj, 1.0 + gj]),
            draw(rng, [-bias, bias]),
            [0; 3].map(|_| draw(rng, [1.0 - wj, 1.0 + wj])),
            draw(rng, st.noise),
        )
    };
    let (l, r) = (eye(0), eye(1));
    let blur_pick: f32 = rng.gen();
    let mut scene = Scene {
        width: cfg.width,
        height: cfg.height,
        horizon,
        baseline,
        cam_h,
        focal: 0.9 * w,
        d_wall,
        dy_rig,
        road_half_width: rng.gen_range(3.5..7.0),
        building_width: rng.gen_range(40.0..140.0) * s,
        building_offset: rng.gen_range(0.0..1000.0),
        building_max: rng.gen_range(0.2..0.9) * (horizon + cam_h * d_wall / baseline),
        seed: rng.gen(),
        objects,
        photometric: Photometric {
            gain: [l.0, r.0],
            bias: [l.1, r.1],
            white_balance: [l.2, r.2],
            noise_sigma: [l.3, r.3],
            blur: [
                blur_pick < st.blur,
                (st.blur..2.0 * st.blur).contains(&blur_pick),
            ],
        },
        kind,
        backdrop: None,
        floor: None,
        sensor: Sensor::default(),
        ground_shift: 0.0,
    };
    // Everything below draws nothing for the `street` style, so its images stay as they were.
    scene.focal = draw(rng, st.focal) * w;
    add_surfaces(&mut scene, st, rng);
    add_distractors(&mut scene, cfg, rng);
    if st.panels[1] > 0 {
        add_panels(&mut scene, cfg, rng);
    }
    scene.sensor = sample_sensor(st, rng);
    scene
}

/// Backdrop and floor photographs for the scene's kind.
fn add_surfaces(sc: &mut Scene, st: &SynthStyle, rng: &mut ChaCha8Rng) {
    let s = sc.width as f32 / 640.0;
    let backdrop = sc.kind == SceneKind::Indoor || chance(rng, st.backdrop_photo);
    if backdrop {
        sc.backdrop = Some(photo_map(rng, st.photos, [0.45 / s, 1.3 / s]));
    }
    if matches!(sc.kind, SceneKind::Yard | SceneKind::Indoor) {
        sc.floor = Some(photo_map(rng, st.photos, [30.0, 220.0]));
    }
}

/// Unlabelled distractors standing on the ground (or floating, for blobs and window rows) at
/// disparities between the far background and the nearest objects.
fn add_distractors(sc: &mut Scene, cfg: &SceneConfig, rng: &mut ChaCha8Rng) {
    let st = &cfg.style;
    let n = draw_count(rng, st.distractors);
    let (w, h) = (sc.width as f32, sc.height as f32);
    let s = w / 640.0;
    for _ in 0..n {
        // drawn only when asked for, so that styles without furniture keep their images
        let shape = if chance(rng, st.furniture) {
            Shape::FURNITURE[rng.gen_range(0..Shape::FURNITURE.len())]
        } else {
            Shape::DISTRACTORS[rng.gen_range(0..Shape::DISTRACTORS.len())]
        };
        let (hm, wm) = shape_size(shape);
        let (hm, wm) = (hm * rng.gen_range(0.4..2.2), wm * rng.gen_range(0.4..2.2));
        let d_lo = (cfg.min_height * sc.baseline / hm).max(sc.d_wall + 0.2 * s);
        let d_hi = cfg.d_max * s;
        if d_lo >= d_hi {
            continue;
        }
        let d = (rng.gen_range(d_lo.ln()..d_hi.ln())).exp();
        let (hp, wp) = (hm * d / sc.baseline, wm * d / sc.baseline);
        let ground = sc.horizon + sc.cam_h * d / sc.baseline;
        let floating = shape == Shape::FramedPicture
            || matches!(shape, Shape::Blob | Shape::WindowRow) && rng.gen_bool(0.5);
        let bottom = if floating {
            rng.gen_range(hp.min(ground)..ground.max(hp.min(ground) + 1.0))
        } else {
            ground
        };
        let cx = rng.gen_range(-0.25 * wp..w + 0.25 * wp);
        let amodal = BBox::new(cx - wp / 2.0, bottom - hp, cx + wp / 2.0, bottom);
        if amodal.x1 <= 1.0 || amodal.x0 >= w - 1.0 || amodal.y0 >= h - 1.0 {
            continue;
        }
        // a framed picture always shows a photograph
        let photo = (shape == Shape::FramedPicture || chance(rng, 0.3)).then(|| {
            let r = photo_range(st.photos);
            (
                rng.gen_range(r),
                rng.gen_range(0.0..400.0),
                rng.gen_range(0.0..300.0),
                rng.gen_range(100.0..400.0),
            )
        });
        sc.objects
            .push(scene_object(rng, "", shape, d, amodal, photo));
    }
    if n > 0 {
        sc.objects.sort_by(|a, b| b.d.total_cmp(&a.d));
    }
}

/// Photo panels ([`SynthStyle::panels`]): rectangles of a photograph, anywhere in the frame, at a
/// disparity drawn log-uniformly between the far background's and the nearest objects'.
fn add_panels(sc: &mut Scene, cfg: &SceneConfig, rng: &mut ChaCha8Rng) {
    let st = &cfg.style;
    let n = draw_count(rng, st.panels);
    let (w, h) = (sc.width as f32, sc.height as f32);
    let s = w / 640.0;
    let (d_lo, d_hi) = ((sc.d_wall + 0.2 * s).max(0.5 * s), cfg.d_max * s);
    if d_lo >= d_hi {
        return;
    }
    for _ in 0..n {
        let pw = draw(rng, st.panel_size) * w;
        let ph = (pw * rng.gen_range(0.5..2.0)).min(1.2 * h);
        let (cx, cy) = (rng.gen_range(0.0..w), rng.gen_range(0.0..h));
        let amodal = BBox::new(cx - pw / 2.0, cy - ph / 2.0, cx + pw / 2.0, cy + ph / 2.0);
        let d = (rng.gen_range(d_lo.ln()..d_hi.ln())).exp();
        let r = photo_range(st.photos);
        // photo pixels across the panel: the photo at 0.5 to 1.5 times its own scale
        let photo = Some((
            rng.gen_range(r),
            rng.gen_range(0.0..300.0),
            rng.gen_range(0.0..200.0),
            pw * rng.gen_range(0.7..2.0),
        ));
        sc.objects
            .push(scene_object(rng, "", Shape::Panel, d, amodal, photo));
    }
    if n > 0 {
        sc.objects.sort_by(|a, b| b.d.total_cmp(&a.d));
    }
}

fn sample_sensor(st: &SynthStyle, rng: &mut ChaCha8Rng) -> Sensor {
    let greyscale = chance(rng, st.greyscale);
    let [q0, q1] = st.jpeg_quality;
    let mut jpeg = [None; 2];
    for q in &mut jpeg {
        if chance(rng, st.jpeg) {
            *q = Some(if q0 < q1 { rng.gen_range(q0..=q1) } else { q0 });
        }
    }
    let vignette = if chance(rng, st.vignette) {
        draw(rng, st.vignette_strength)
    } else {
        0.0
    };
    Sensor {
        greyscale,
        jpeg,
        vignette,
    }
}
