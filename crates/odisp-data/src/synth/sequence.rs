//! Synthetic stereo sequences with exact ground truth per frame: track ids, boxes, disparity,
//! distance, closing speed and time to collision.
//!
//! A sequence starts from the scene [`super::generate`] would draw for the same seed and index.
//! Every object becomes a mover in the camera's world (depth `Z = f B / d` ahead, lateral
//! `X = (cx - W/2) Z / f`) with a scenario drawn by its shape:
//!
//! | shape | scenarios (chance) |
//! |---|---|
//! | car, truck or bus seen from behind | parked (0.35); leading in the camera's lane at the camera's speed ± 3 m/s (0.35); leading, then braking at 2-6 m/s² from a random moment (0.15); oncoming at 5-12 m/s (0.15) |
//! | car, truck or bus seen from the side | parked (0.6); crossing at 2-8 m/s (0.4) |
//! | pedestrian | standing (0.4); crossing at 0.8-1.8 m/s (0.6) |
//! | cyclist | standing (0.5); crossing at 3-6 m/s (0.5) |
//! | unlabelled distractor | still |
//!
//! The camera moves forward at a speed drawn from [`SequenceConfig::ego_speed`]; the ground's
//! texture moves with it and everything still closes at that speed. New objects arrive as a
//! Poisson process ([`SequenceConfig::arrivals_per_s`]), 25-50 m ahead (crossing ones just outside
//! the view on the side they come from; vehicles seen from behind overtake with chance
//! [`OVERTAKE_CHANCE`]: they come in past the side of the view 4-8 m ahead, in the next lane,
//! 3-8 m/s faster than the camera). An object is drawn while it is more than 1 m ahead and
//! nearer than the far background; nearer than single images draw objects (disparity above
//! [`NEAR_LIMIT_PX`]) it is marked difficult. Distance is depth along the optical axis, closing speed is
//! `-dZ/dt`, and TTC is `Z / closing speed` while the object closes.

use super::render::{annotate, render};
use super::scene::{sample_scene, Scene, SceneConfig, SceneObject, Shape};
use super::{annotation_of, stream_seed, SynthConfig, SynthObject};
use crate::voc::Annotation;
use odisp_core::calib::Calibration;
use odisp_core::dispmap::DispMap;
use odisp_core::geometry::BBox;
use odisp_core::stereo::StereoPair;
use odisp_core::tracks::{FrameTracks, TrackedObject};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Objects whose disparity exceeds this (pixels at 640 px width; the `d_max` of single images)
/// are marked difficult in the truth: drawn and occluding, never required.
pub const NEAR_LIMIT_PX: f32 = 60.0;

/// Chance that an arriving vehicle seen from behind overtakes the camera instead of appearing
/// ahead.
pub const OVERTAKE_CHANCE: f64 = 0.3;

/// How a sequence moves.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceConfig {
    pub frames: usize,
    pub fps: f64,
    /// The camera's forward speed range (m/s); one speed per sequence.
    pub ego_speed: [f32; 2],
    /// Mean number of new objects per second.
    pub arrivals_per_s: f32,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig {
            frames: 60,
            fps: 10.0,
            ego_speed: [0.0, 10.0],
            arrivals_per_s: 0.5,
        }
    }
}

/// One object over the sequence: its look, size and motion relative to the camera's start.
#[derive(Debug, Clone)]
struct Mover {
    id: u64,
    look: SceneObject,
    height_m: f32,
    width_m: f32,
    /// Height of its bottom above the ground (floating distractors), metres.
    lift_m: f32,
    /// Position at `spawn_s` (metres, camera frame at that time).
    z0: f32,
    x0: f32,
    /// Its own velocity: lateral, and forward at the start of its braking.
    vx: f32,
    vz: f32,
    /// Braking: (start, seconds after spawn; deceleration m/s²).
    brake: Option<(f32, f32)>,
    spawn_s: f32,
    /// Overtaking the camera (its speed is the camera's plus 3-8 m/s).
    overtake: bool,
}

impl Mover {
    /// The mover's own forward distance travelled and speed `t` seconds after spawning.
    fn own_z(&self, t: f32) -> (f32, f32) {
        match self.brake {
            Some((tb, a)) if t > tb && self.vz > 0.0 => {
                let stop = tb + self.vz / a;
                let tt = t.min(stop) - tb;
                let s = self.vz * tb + self.vz * tt - 0.5 * a * tt * tt;
                (s, (self.vz - a * tt).max(0.0))
            }
            _ => (self.vz * t, self.vz),
        }
    }

    /// Position (Z, X) relative to the camera and the closing speed `-dZ/dt`, at time `t`.
    fn at(&self, t: f32, ego: f32) -> Option<(f32, f32, f32)> {
        let since = t - self.spawn_s;
        if since < 0.0 {
            return None;
        }
        let (s, v) = self.own_z(since);
        let z = self.z0 + s - ego * since;
        Some((z, self.x0 + self.vx * since, ego - v))
    }
}

/// One frame of a sequence.
pub struct SequenceFrame {
    pub index: usize,
    pub time_s: f64,
    pub pair: StereoPair,
    pub dense: DispMap,
    pub annotation: Annotation,
    pub objects: Vec<SynthObject>,
    pub truth: FrameTracks,
}

/// A drawn sequence, ready to render frame by frame.
pub struct Sequence {
    base: Scene,
    movers: Vec<Mover>,
    pub ego_speed: f32,
    pub calibration: Calibration,
    seed: u64,
}

fn scene_config(cfg: &SynthConfig) -> SceneConfig {
    SceneConfig {
        width: cfg.eye_width,
        height: cfg.eye_height,
        classes: cfg.classes.clone(),
        max_objects: cfg.max_objects,
        dy_max: cfg.dy_max,
        d_min: 1.0,
        d_max: 60.0,
        min_height: 6.0,
        style: cfg.style.clone(),
    }
}

/// A mover from a scene object, with a scenario drawn for its shape.
fn mover(o: &SceneObject, sc: &Scene, id: u64, rng: &mut ChaCha8Rng) -> Mover {
    let (w, f, b) = (sc.width as f32, sc.focal, sc.baseline);
    let z = f * b / o.d;
    let ground = sc.horizon + sc.cam_h * o.d / b;
    let mut m = Mover {
        id,
        look: o.clone(),
        height_m: o.amodal.height() * b / o.d,
        width_m: o.amodal.width() * b / o.d,
        lift_m: ((ground - o.amodal.y1) * b / o.d).max(0.0),
        z0: z,
        x0: (o.amodal.cx() - w / 2.0) * z / f,
        vx: 0.0,
        vz: 0.0,
        brake: None,
        spawn_s: 0.0,
        overtake: false,
    };
    let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
    let p: f32 = rng.gen();
    match o.shape {
        Shape::CarRear | Shape::TruckRear | Shape::BusRear => {
            if p < 0.35 {
            } else if p < 0.7 {
                m.vz = f32::NAN; // the camera's speed ± 3 m/s, set with the ego speed
            } else if p < 0.85 {
                m.vz = f32::NAN;
                m.brake = Some((rng.gen_range(0.5..4.0), rng.gen_range(2.0..6.0)));
            } else {
                m.vz = -rng.gen_range(5.0..12.0);
            }
        }
        // oncoming, or parked facing the camera
        Shape::CarFront | Shape::TruckFront if p >= 0.35 => m.vz = -rng.gen_range(5.0..12.0),
        Shape::CarSide | Shape::TruckSide | Shape::BusSide | Shape::Van if p >= 0.6 => {
            m.vx = side * rng.gen_range(2.0..8.0);
        }
        Shape::Pedestrian | Shape::Walker if p >= 0.4 => m.vx = side * rng.gen_range(0.8..1.8),
        Shape::Cyclist if p >= 0.5 => m.vx = side * rng.gen_range(3.0..6.0),
        _ => {}
    }
    m
}

/// Draw sequence `index` of the set `cfg` describes.
pub fn draw_sequence(cfg: &SynthConfig, seq: &SequenceConfig, index: usize) -> Sequence {
    let seed = stream_seed(cfg.seed, index);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let scfg = scene_config(cfg);
    let base = sample_scene(&scfg, &mut rng);
    let mut motion = ChaCha8Rng::seed_from_u64(seed ^ 0x5e9_0e1ce);
    let ego = if seq.ego_speed[0] < seq.ego_speed[1] {
        motion.gen_range(seq.ego_speed[0]..seq.ego_speed[1])
    } else {
        seq.ego_speed[0]
    };
    let mut movers: Vec<Mover> = Vec::new();
    for o in &base.objects {
        let id = movers.len() as u64 + 1;
        movers.push(mover(o, &base, id, &mut motion));
    }
    add_arrivals(cfg, seq, &base, &scfg, seed, &mut motion, &mut movers);
    for m in &mut movers {
        if m.vz.is_nan() {
            m.vz = if m.overtake {
                ego + motion.gen_range(3.0..8.0)
            } else {
                (ego + motion.gen_range(-3.0..3.0)).max(0.0)
            };
        }
    }
    let calibration = Calibration {
        focal_px: base.focal as f64,
        baseline_m: base.baseline as f64,
        image_width: Some(cfg.eye_width),
    };
    Sequence {
        base,
        movers,
        ego_speed: ego,
        calibration,
        seed,
    }
}

/// Objects arriving during the sequence, taken from fresh scenes of the same style.
fn add_arrivals(
    cfg: &SynthConfig,
    seq: &SequenceConfig,
    base: &Scene,
    scfg: &SceneConfig,
    seed: u64,
    rng: &mut ChaCha8Rng,
    movers: &mut Vec<Mover>,
) {
    let duration = seq.frames as f32 / seq.fps as f32;
    if seq.arrivals_per_s <= 0.0 {
        return;
    }
    let (w, f) = (cfg.eye_width as f32, base.focal);
    let mut t = 0.0f32;
    let mut k = 0u64;
    loop {
        // exponential gaps: a Poisson process
        t += -(1.0 - rng.gen::<f32>()).ln() / seq.arrivals_per_s;
        if t >= duration {
            break;
        }
        k += 1;
        let mut srng = ChaCha8Rng::seed_from_u64(seed ^ k.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let donor = sample_scene(scfg, &mut srng);
        let Some(o) = donor.objects.iter().find(|o| o.labelled) else {
            continue;
        };
        // the donor's look, shape and size in metres; its place and motion are drawn here
        let id = movers.len() as u64 + 1;
        let mut m = mover(o, base, id, rng);
        m.height_m = o.amodal.height() * donor.baseline / o.d;
        m.width_m = o.amodal.width() * donor.baseline / o.d;
        m.lift_m = 0.0;
        m.z0 = rng.gen_range(25.0..50.0);
        m.x0 = if m.vx != 0.0 {
            -m.vx.signum() * (m.z0 * (w / 2.0) / f + m.width_m / 2.0 + 0.5)
        } else {
            rng.gen_range(-8.0..8.0)
        };
        // a vehicle seen from behind may instead overtake: it comes in past the side of the
        // view a few metres ahead, in the next lane, faster than the camera
        let rear = matches!(o.shape, Shape::CarRear | Shape::TruckRear | Shape::BusRear);
        if rear && rng.gen_bool(OVERTAKE_CHANCE) {
            m.z0 = rng.gen_range(4.0..8.0);
            let side = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            m.x0 = side * (m.z0 * (w / 2.0) / f + m.width_m / 2.0 + rng.gen_range(0.0..0.5));
            m.vx = -side * rng.gen_range(0.3..0.8); // drifting back towards the lane ahead
            m.vz = f32::NAN; // set with the camera's speed: faster by 3-8 m/s
            m.brake = None;
            m.overtake = true;
        }
        m.spawn_s = t;
        movers.push(m);
    }
}

impl Sequence {
    /// The scene at frame `k` and the mover id of each of its objects.
    fn scene_at(&self, k: usize, fps: f64) -> (Scene, Vec<u64>, Vec<f32>) {
        let t = (k as f64 / fps) as f32;
        let sc0 = &self.base;
        let (w, h) = (sc0.width as f32, sc0.height as f32);
        let (f, b) = (sc0.focal, sc0.baseline);
        let mut placed: Vec<(SceneObject, u64, f32)> = Vec::new();
        for m in &self.movers {
            let Some((z, x, closing)) = m.at(t, self.ego_speed) else {
                continue;
            };
            if z <= 1.0 {
                continue;
            }
            let d = f * b / z;
            if d <= sc0.d_wall + 0.2 * w / 640.0 {
                continue;
            }
            let (hp, wp) = (m.height_m * d / b, m.width_m * d / b);
            let cx = w / 2.0 + f * x / z;
            let bottom = sc0.horizon + sc0.cam_h * d / b - m.lift_m * d / b;
            let amodal = BBox::new(cx - wp / 2.0, bottom - hp, cx + wp / 2.0, bottom);
            if hp < 1.0 || amodal.x1 <= 1.0 || amodal.x0 >= w - 1.0 || amodal.y0 >= h - 1.0 {
                continue;
            }
            let mut o = m.look.clone();
            o.d = d;
            o.amodal = amodal;
            placed.push((o, m.id, closing));
        }
        placed.sort_by(|a, b| b.0.d.total_cmp(&a.0.d));
        let mut sc = sc0.clone();
        sc.ground_shift = self.ego_speed * t;
        sc.objects = placed.iter().map(|p| p.0.clone()).collect();
        let ids = placed.iter().map(|p| p.1).collect();
        let closing = placed.iter().map(|p| p.2).collect();
        (sc, ids, closing)
    }

    /// Render frame `k`: both eyes, dense disparity, the VOC annotation and the truth record.
    pub fn frame(&self, cfg: &SynthConfig, seq: &SequenceConfig, k: usize) -> SequenceFrame {
        let (sc, ids, closing) = self.scene_at(k, seq.fps);
        let mut rng = ChaCha8Rng::seed_from_u64(stream_seed(self.seed, k + 1));
        let r = render(&sc, cfg.supersample, &mut rng);
        let mut objects = annotate(&sc, &r);
        // nearer than single images draw objects: drawn, but not required of a detector trained
        // on those images
        let near = NEAR_LIMIT_PX * sc.width as f32 / 640.0;
        for o in &mut objects {
            o.difficult |= o.d > near;
        }
        let id = super::image_id(k);
        let annotation = annotation_of(cfg, &id, &objects);
        let fb = sc.focal * sc.baseline;
        let truth_objects = objects
            .iter()
            .map(|o| {
                let z = fb / o.d;
                let v = closing[o.index];
                TrackedObject {
                    track: ids[o.index],
                    class: o.class.clone(),
                    score: 1.0,
                    left: o.left,
                    right: o
                        .right
                        .unwrap_or_else(|| o.left.translate(-o.d, -sc.dy_rig)),
                    dx: o.d,
                    dx_sd: None,
                    dy: sc.dy_rig,
                    distance_m: Some(z),
                    distance_sd_m: None,
                    closing_speed_mps: Some(v),
                    closing_speed_sd_mps: None,
                    ttc_s: (v > 0.0).then(|| z / v),
                    ttc_sd_s: None,
                    difficult: o.difficult,
                }
            })
            .collect();
        let time_s = k as f64 / seq.fps;
        SequenceFrame {
            index: k,
            time_s,
            pair: StereoPair {
                left: r.left,
                right: r.right,
            },
            dense: r.dense,
            annotation,
            objects,
            truth: FrameTracks {
                frame: k as u64,
                time_s,
                image: Some(format!("JPEGImages/{id}.{}", cfg.format)),
                objects: truth_objects,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> (SynthConfig, SequenceConfig) {
        let cfg = SynthConfig {
            eye_width: 160,
            eye_height: 80,
            supersample: 1,
            ..Default::default()
        };
        let seq = SequenceConfig {
            frames: 12,
            fps: 10.0,
            ego_speed: [6.0, 6.0],
            arrivals_per_s: 0.5,
        };
        (cfg, seq)
    }

    #[test]
    fn truth_follows_the_motion_exactly() {
        let (cfg, seq) = small();
        let s = draw_sequence(&cfg, &seq, 3);
        let fb = (s.calibration.focal_px * s.calibration.baseline_m) as f32;
        let frames: Vec<FrameTracks> = (0..seq.frames)
            .map(|k| s.frame(&cfg, &seq, k).truth)
            .collect();
        let mut checked = 0;
        for pair in frames.windows(2) {
            for o in &pair[1].objects {
                assert!((o.distance_m.unwrap() - fb / o.dx).abs() < 1e-3);
                if let Some(ttc) = o.ttc_s {
                    assert!(
                        (ttc * o.closing_speed_mps.unwrap() - o.distance_m.unwrap()).abs() < 1e-3
                    );
                }
                let Some(prev) = pair[0].objects.iter().find(|p| p.track == o.track) else {
                    continue;
                };
                // the distance moves by the closing speed (constant over the frame, or braking)
                let dz = prev.distance_m.unwrap() - o.distance_m.unwrap();
                let v = 0.5 * (prev.closing_speed_mps.unwrap() + o.closing_speed_mps.unwrap());
                assert!(
                    (dz - v * 0.1).abs() < 0.02,
                    "track {}: dz {dz}, v {v}",
                    o.track
                );
                checked += 1;
            }
        }
        assert!(checked > 10, "only {checked} object steps");
    }

    #[test]
    fn the_first_frame_of_a_still_sequence_is_the_image_of_the_same_index() {
        let (cfg, mut seq) = small();
        seq.ego_speed = [0.0, 0.0];
        let s = draw_sequence(&cfg, &seq, 5);
        let f0 = s.frame(&cfg, &seq, 0);
        let img = super::super::generate(&cfg, 5);
        // same scene and objects (the sensor noise stream differs)
        assert_eq!(f0.objects.len(), img.objects.len());
        for (a, b) in f0.objects.iter().zip(&img.objects) {
            let la: [f32; 4] = a.left.into();
            let lb: [f32; 4] = b.left.into();
            assert!(
                la.iter().zip(lb).all(|(x, y)| (x - y).abs() < 1e-2),
                "{la:?} vs {lb:?}"
            );
            assert!((a.d - b.d).abs() < 1e-4);
        }
    }

    #[test]
    fn a_written_sequence_holds_frames_truth_and_info() {
        let (mut cfg, seq) = small();
        cfg.count = 2;
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("seq");
        let s = write_sequences(&cfg, &seq, &out, false, &|| {}).unwrap();
        assert_eq!((s.sequences, s.frames), (2, 24));
        for name in ["000", "001"] {
            let d = out.join(name);
            let truth = odisp_core::tracks::load(&d.join(TRUTH_FILE)).unwrap();
            assert_eq!(truth.len(), 12);
            assert!((truth[3].time_s - 0.3).abs() < 1e-9);
            let info = read_info(&d).unwrap();
            assert_eq!((info.frames, info.fps, info.eye_width), (12, 10.0, 160));
            assert!(d.join("JPEGImages/000011.png").is_file());
            assert!(d.join("Annotations/000011.xml").is_file());
            assert!(d.join("Calibration/000011.json").is_file());
            let test = std::fs::read_to_string(d.join("ImageSets/Main/test.txt")).unwrap();
            assert_eq!(test.lines().count(), 12);
        }
        assert!(out.join(super::super::STYLE_FILE).is_file());
        assert!(
            write_sequences(&cfg, &seq, &out, false, &|| {}).is_err(),
            "no overwrite without force"
        );
    }

    #[test]
    fn ids_are_stable_and_the_camera_motion_moves_the_ground() {
        let (cfg, seq) = small();
        let s = draw_sequence(&cfg, &seq, 1);
        let a = s.frame(&cfg, &seq, 0);
        let b = s.frame(&cfg, &seq, 5);
        assert_ne!(a.pair.left.as_raw(), b.pair.left.as_raw());
        let again = s.frame(&cfg, &seq, 5);
        assert_eq!(
            b.pair.left.as_raw(),
            again.pair.left.as_raw(),
            "frames are deterministic"
        );
        for o in &b.truth.objects {
            assert!(o.track >= 1 && o.track as usize <= s.movers.len());
        }
    }
}

/// The file in each sequence folder that holds its ground truth, one frame per line.
pub const TRUTH_FILE: &str = "truth.jsonl";
/// The file in each sequence folder that records its timing and rig.
pub const SEQUENCE_FILE: &str = "sequence.json";

/// What a sequence folder's `sequence.json` says.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SequenceInfo {
    pub frames: usize,
    pub fps: f64,
    pub eye_width: u32,
    pub eye_height: u32,
    pub ego_speed_mps: f32,
    pub calibration: Calibration,
    pub seed: u64,
    pub index: usize,
}

/// What a sequence run wrote.
#[derive(Debug, Clone, Default)]
pub struct SequenceSummary {
    pub sequences: usize,
    pub frames: usize,
    /// Distinct annotated objects (track ids) over all sequences, and annotated object-frames.
    pub tracks: usize,
    pub objects: usize,
}

/// Write `cfg.count` sequences, each a folder `NNN/` of `out` holding a VOC dataset of its
/// frames (every frame in the `test` split), `truth.jsonl` and `sequence.json`. `tick` is called
/// once per frame.
pub fn write_sequences(
    cfg: &SynthConfig,
    seq: &SequenceConfig,
    out: &std::path::Path,
    overwrite: bool,
    tick: &(dyn Fn() + Sync),
) -> crate::error::Result<SequenceSummary> {
    use crate::dataset::DatasetWriter;
    use odisp_core::stereo::save_rgb;
    use rayon::prelude::*;
    let root = DatasetWriter::create(out, overwrite)?;
    let mut summary = SequenceSummary::default();
    for s in 0..cfg.count {
        let name = format!("{s:03}");
        let w = DatasetWriter::create(&root.root.join(&name), false)?;
        let sequence = draw_sequence(cfg, seq, s);
        let frames: Vec<crate::error::Result<FrameTracks>> = (0..seq.frames)
            .into_par_iter()
            .map(|k| {
                let f = sequence.frame(cfg, seq, k);
                let id = super::image_id(k);
                save_rgb(&f.pair.stacked(), &w.image_path(&id, &cfg.format))?;
                w.write_annotation(&id, &f.annotation)?;
                w.write_dense(&id, &f.dense)?;
                w.write_calibration(&id, &sequence.calibration)?;
                tick();
                Ok(f.truth)
            })
            .collect();
        let truth_path = w.root.join(TRUTH_FILE);
        let mut tw = odisp_core::tracks::TracksWriter::create(&truth_path)?;
        let mut ids = std::collections::BTreeSet::new();
        for f in frames {
            let f = f?;
            summary.objects += f.objects.len();
            ids.extend(f.objects.iter().map(|o| o.track));
            tw.write(&f)?;
        }
        summary.tracks += ids.len();
        let info = SequenceInfo {
            frames: seq.frames,
            fps: seq.fps,
            eye_width: cfg.eye_width,
            eye_height: cfg.eye_height,
            ego_speed_mps: sequence.ego_speed,
            calibration: sequence.calibration,
            seed: cfg.seed,
            index: s,
        };
        let info_path = w.root.join(SEQUENCE_FILE);
        std::fs::write(
            &info_path,
            serde_json::to_string_pretty(&info).expect("sequence info serialises") + "\n",
        )
        .map_err(crate::error::io(&info_path))?;
        let ids: Vec<String> = (0..seq.frames).map(super::image_id).collect();
        w.write_split("test", &ids)?;
        w.commit()?;
        summary.sequences += 1;
        summary.frames += seq.frames;
    }
    super::write_style_file(&root.root, cfg, "sequences")?;
    root.commit()?;
    Ok(summary)
}

/// Read a sequence folder's `sequence.json`.
pub fn read_info(dir: &std::path::Path) -> crate::error::Result<SequenceInfo> {
    let p = dir.join(SEQUENCE_FILE);
    let text = std::fs::read_to_string(&p).map_err(crate::error::io(&p))?;
    serde_json::from_str(&text).map_err(|e| {
        crate::error::invalid(
            &p,
            format!("{e} (expected the sequence.json that `odisp synth --frames` writes)"),
        )
    })
}
