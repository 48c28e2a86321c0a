//! The proposer on a synthetic test split (640x320 eyes, held-out seed): the share of visible,
//! untruncated objects whose proposed shift is within 2 px of the true disparity, and the time
//! per proposal. The bar is 90 %.

use odisp_data::synth::{generate, SynthConfig};
use odisp_label::propose::{propose, to_grey, ProposeConfig};
use std::time::Instant;

#[test]
fn proposals_within_2px_on_synthetic_test_split() {
    let cfg = SynthConfig {
        seed: 9001,
        eye_width: 640,
        eye_height: 320,
        ..SynthConfig::default()
    };
    let pc = ProposeConfig::default();
    let (mut good, mut total) = (0usize, 0usize);
    let mut errs = Vec::new();
    let mut elapsed = 0.0;
    for i in 0..36 {
        let s = generate(&cfg, i);
        let (l, r) = (to_grey(&s.pair.left), to_grey(&s.pair.right));
        for (a, o) in s.annotation.objects.iter().zip(&s.objects) {
            let Some((dx, _)) = a.delta else { continue };
            if a.truncated || a.difficult || o.visible_fraction < 0.5 {
                continue;
            }
            let t = Instant::now();
            let p = propose(&l, &r, &a.left, &pc);
            elapsed += t.elapsed().as_secs_f64();
            total += 1;
            if let Some(p) = p {
                let e = (p.shift_x - dx).abs();
                errs.push(e);
                good += (e <= 2.0) as usize;
                if e > 2.0 {
                    println!(
                        "miss {} {} dx {dx:.1} got {:.1} score {:.2} vis {:.2}",
                        a.name, a.left, p.shift_x, p.score, o.visible_fraction
                    );
                }
            }
        }
    }
    let share = good as f64 / total as f64;
    errs.sort_by(f32::total_cmp);
    println!(
        "proposer: {good} of {total} objects within 2 px ({:.1} %), median error {:.2} px, {:.2} ms per proposal (test profile)",
        100.0 * share,
        errs[errs.len() / 2],
        1e3 * elapsed / total as f64
    );
    assert!(total > 100, "only {total} objects");
    assert!(share >= 0.9, "{:.1} % within 2 px", 100.0 * share);
}
