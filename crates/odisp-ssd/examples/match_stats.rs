//! How well the priors fit a dataset's objects at a preset: per object, the best prior IoU and
//! the number of positives it gets.
//! `cargo run --release -p odisp-ssd --example match_stats -- DATA [N [RELATIVE [first]]]`:
//! N images, positives also at RELATIVE x the best IoU (1 = plain IoU 0.5 + best prior), `first`
//! for the first prior layout (geometric from 7 px) instead of the current one, or a comma list of
//! square sizes at 320 px width (one per map plus one).
use odisp_data::dataset::Dataset;
use odisp_ssd::{
    match_priors_relative, Preset, PriorConfig, TrainObject, Variances, DEFAULT_IGNORE_CAP,
};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&a[1])).unwrap();
    let n: usize = a.get(2).map_or(200, |s| s.parse().unwrap());
    let rel: f32 = a.get(3).map_or(1.0, |s| s.parse().unwrap());
    let preset = Preset::od320();
    let priors = match a.get(4).map(String::as_str) {
        Some("first") => PriorConfig::geometric_from_7px(&preset),
        // square sizes at 320 px eye width, one per map plus one, e.g. 10,40,80,140,200,260,320
        Some(list) => {
            let mut c = PriorConfig::for_preset(&preset);
            c.sizes = list.split(',').map(|v| v.parse().unwrap()).collect();
            c.check(&preset, 6).unwrap();
            c
        }
        None => PriorConfig::for_preset(&preset),
    }
    .priors();
    let v = Variances::default();
    let mut bands: Vec<(f32, usize, f32, usize, usize)> = vec![(0.0, 0, 0.0, 0, 0); 4]; // sum best iou, objects, sum positives, forced, ignored
    let mut total_ignored = 0usize;
    let mut total_pos = 0usize;
    for it in ds.split("all").unwrap().iter().take(n) {
        let Some(l) = it.load_annotation().unwrap() else {
            continue;
        };
        let s = preset.eye_width as f32 / l.annotation.eye_width() as f32;
        let objs: Vec<TrainObject> = l
            .annotation
            .objects
            .iter()
            .filter(|o| !o.difficult)
            .map(|o| TrainObject {
                class: 0,
                left: o.left.scale(s, s),
                disparity: o.delta,
            })
            .collect();
        let t = match_priors_relative(&priors, &objs, 0.5, rel, DEFAULT_IGNORE_CAP, &v);
        total_pos += t.positives();
        total_ignored += t.ignore.iter().filter(|&&x| x).count();
        for o in &objs {
            let h = o.left.height();
            let b = if h < 8.0 {
                0
            } else if h < 16.0 {
                1
            } else if h < 32.0 {
                2
            } else {
                3
            };
            let ious: Vec<f32> = priors.iter().map(|p| p.to_box().iou(&o.left)).collect();
            let best = ious.iter().cloned().fold(0f32, f32::max);
            let pos = ious.iter().filter(|&&x| x >= 0.5).count();
            bands[b].0 += best;
            bands[b].1 += 1;
            bands[b].2 += pos.max(1) as f32;
            if pos == 0 {
                bands[b].3 += 1;
            }
        }
    }
    println!(
        "od320 priors: {} ; per image: {:.1} positives, {:.1} ignored",
        priors.len(),
        total_pos as f32 / n as f32,
        total_ignored as f32 / n as f32
    );
    for (name, b) in ["<8 px", "8-16", "16-32", "32+"].iter().zip(&bands) {
        println!("height {name:>6} (at 320): {:>5} objects, mean best IoU {:.2}, mean positives {:.1}, forced only {:.0}%",
            b.1, b.0 / b.1.max(1) as f32, b.2 / b.1.max(1) as f32, 100.0 * b.3 as f32 / b.1.max(1) as f32);
    }
}
