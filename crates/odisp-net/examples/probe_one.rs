//! Diagnose one shift-probe object: `probe_one MODEL STACKED.png RX0 RY0 RX1 RY1 K OUT.png`
//! (its right box in right-eye pixels, as `odisp eval --shift-probe --json` lists the worst
//! objects' left boxes; the right box is in the annotation). Moves the right-eye patch K pixels
//! left as the probe does, saves the shifted stacked pair to OUT.png, and prints for the original
//! and the shifted pair the detections near the box: the network's dx and the refined dx (with its
//! correlation) with the default refinement, without the distance penalty and the wide search
//! (the earlier refinement), and searching every offset up to 160 px.
use burn::tensor::Device;
use odisp_core::refine::{refine_disparity, Luma, RefineConfig};
use odisp_core::stereo::StereoPair;
use odisp_core::BBox;
use odisp_net::detector::Detector;
use odisp_net::modelfile;
use odisp_net::shift_probe::shift_patch;
use std::path::Path;

fn main() {
    let a: Vec<String> = std::env::args().collect();
    if a.len() != 9 {
        eprintln!("usage: probe_one MODEL STACKED.png RX0 RY0 RX1 RY1 K OUT.png");
        std::process::exit(2);
    }
    let dev = Device::flex();
    let m = modelfile::load(Path::new(&a[1]), &dev).unwrap();
    let mut det = Detector::new(m, dev);
    det.refine = None;
    let pair = StereoPair::load_stacked(Path::new(&a[2])).unwrap();
    let f = |i: usize| a[i].parse::<f32>().unwrap();
    let rb = BBox::new(f(3), f(4), f(5), f(6));
    let k: u32 = a[7].parse().unwrap();
    let shifted = shift_patch(&pair, &rb, k).expect("patch leaves the image");
    odisp_core::stereo::save_rgb(&shifted.stacked(), Path::new(&a[8])).unwrap();
    for (name, p) in [("original", &pair), ("shifted", &shifted)] {
        let (dets, _) = det.detect(p);
        let l = Luma::from_rgb(&p.left);
        let r = Luma::from_rgb(&p.right);
        for d in &dets {
            let lb = d.left;
            if (lb.y0 - rb.y0).abs() > 20.0 || (lb.x0 - rb.x0).abs() > 200.0 {
                continue;
            }
            let base = RefineConfig::default();
            let plain = RefineConfig {
                distance_penalty: 0.0,
                wide_below: 0.0,
                ..base
            };
            let unlimited = RefineConfig {
                radius_fraction: 0.0,
                base_radius: 160.0,
                max_radius: 160.0,
                ..base
            };
            let show = |c: &RefineConfig| {
                refine_disparity(&l, &r, &lb, d.dx, d.dy, c)
                    .map(|x| format!("{:.1} ({:.2})", x.dx, x.correlation))
                    .unwrap_or("-".into())
            };
            println!(
                "{name}: {} {:.2} left [{:.0} {:.0} {:.0} {:.0}] net dx {:.1} | default {} | no penalty, no wide search {} | unlimited {}",
                d.class, d.score, lb.x0, lb.y0, lb.x1, lb.y1, d.dx, show(&base), show(&plain), show(&unlimited)
            );
        }
    }
}
