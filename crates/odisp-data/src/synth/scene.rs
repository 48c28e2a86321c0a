//! What a synthetic scene contains and how it is drawn at random.
//!
//! The world: a camera pair at height `cam_h` metres with baseline `baseline` metres looks along a
//! flat ground plane. With disparity `d` (pixels) and horizon row `horizon`, the ground row of a
//! point at disparity `d` is `horizon + cam_h * d / baseline`, and an object of height `S` metres at
//! that disparity is `S * d / baseline` pixels tall (both follow from `d = f B / Z`). So each object
//! is placed by drawing its disparity, and its size and ground contact follow. Beyond the ground is
//! a row of buildings (a fronto-parallel wall at a small disparity) under a sky at disparity 0.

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
    Pedestrian,
    Cyclist,
}

/// The classes `odisp synth` can draw, with their shapes and physical sizes (height, width in m).
pub const CLASSES: [&str; 4] = ["car", "pedestrian", "cyclist", "truck"];

/// Relative frequency of each class in [`CLASSES`].
const CLASS_WEIGHTS: [f32; 4] = [0.5, 0.22, 0.13, 0.15];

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
}

fn shape_size(shape: Shape) -> (f32, f32) {
    // (height, width) in metres
    match shape {
        Shape::CarSide => (1.5, 4.2),
        Shape::CarRear => (1.5, 1.8),
        Shape::TruckSide => (3.2, 7.5),
        Shape::TruckRear => (3.2, 2.5),
        Shape::Pedestrian => (1.75, 0.6),
        Shape::Cyclist => (1.75, 1.8),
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

/// Draw one scene.
pub fn sample_scene(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Scene {
    let (w, h) = (cfg.width as f32, cfg.height as f32);
    let s = w / 640.0;
    let horizon = h * rng.gen_range(0.30..0.55);
    let baseline = rng.gen_range(0.3..0.6);
    let cam_h = rng.gen_range(1.2..1.8);
    let d_wall = rng.gen_range(0.3..0.9) * s;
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
    let n = rng.gen_range(2..=cfg.max_objects.max(2));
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
            "pedestrian" => Shape::Pedestrian,
            _ => Shape::Cyclist,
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
        let photo = (matches!(shape, Shape::CarSide | Shape::TruckSide | Shape::TruckRear)
            && rng.gen_bool(0.35))
        .then(|| {
            (
                rng.gen_range(0..2),
                rng.gen_range(0.0..400.0),
                rng.gen_range(0.0..300.0),
                rng.gen_range(150.0..400.0),
            )
        });
        objects.push(SceneObject {
            class: class.to_string(),
            shape,
            d,
            amodal,
            mirror: rng.gen_bool(0.5),
            colour: pick_colour(rng, true),
            colour2: pick_colour(rng, false),
            tex_seed: rng.gen(),
            photo,
        });
    }
    objects.sort_by(|a, b| b.d.total_cmp(&a.d));
    let shared_gain = rng.gen_range(0.75..1.25);
    let mut eye = |_: usize| {
        (
            shared_gain * rng.gen_range(0.93..1.07),
            rng.gen_range(-8.0..8.0),
            [0; 3].map(|_| rng.gen_range(0.96..1.04)),
            rng.gen_range(0.0..4.0),
        )
    };
    let (l, r) = (eye(0), eye(1));
    let blur_pick: f32 = rng.gen();
    Scene {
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
            blur: [blur_pick < 0.2, (0.2..0.4).contains(&blur_pick)],
        },
    }
}
