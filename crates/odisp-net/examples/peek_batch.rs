//! Draw what goes into training: augmented pairs with their boxes and disparities.
//! `cargo run --release -p odisp-net --example peek_batch -- DATA OUT.png [N]`
use odisp_core::detection::Detection;
use odisp_core::draw::draw_detections;
use odisp_data::dataset::Dataset;
use odisp_net::config::TrainConfig;
use odisp_net::train::{augment_config, load_train};
use odisp_ssd::augment::{augment, AugSample};
use rand::SeedableRng;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let ds = Dataset::open(std::path::Path::new(&a[1])).unwrap();
    let n: usize = a.get(3).map_or(4, |s| s.parse().unwrap());
    let classes: Vec<String> = ["car", "cyclist", "pedestrian", "truck"]
        .map(String::from)
        .to_vec();
    let (data, _) = load_train(&ds, "val", &classes, false, &|| {}).unwrap();
    let cfg = TrainConfig::default();
    let aug = augment_config(&cfg, 320, 160);
    let mut tiles = Vec::new();
    for (i, s) in data.iter().take(n).enumerate() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(i as u64);
        let mut x = AugSample {
            pair: s.pair.clone(),
            objects: s.objects.clone(),
        };
        augment(&mut x, &aug, &mut rng);
        let dets: Vec<Detection> = x
            .objects
            .iter()
            .map(|o| Detection {
                class: classes[o.class].clone(),
                score: 1.0,
                left: o.left,
                right: o.right.unwrap_or(o.left),
                dx: o.disparity.map_or(0.0, |d| d.0),
                dy: o.disparity.map_or(0.0, |d| d.1),
                dx_net: None,
                dy_net: None,
                distance_m: None,
            })
            .collect();
        tiles.push(draw_detections(&x.pair, &dets, None));
    }
    let (w, h) = (tiles[0].width(), tiles[0].height());
    let mut out = image::RgbImage::new(w * tiles.len() as u32, h);
    for (i, t) in tiles.iter().enumerate() {
        image::imageops::replace(&mut out, t, (i as u32 * w) as i64, 0);
    }
    out.save(&a[2]).unwrap();
}
