//! Writes one synthetic stacked image to /tmp/synth_peek.png (for looking at the generator).
fn main() {
    let cfg = odisp_data::synth::SynthConfig::default();
    let i: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let t = std::time::Instant::now();
    let s = odisp_data::synth::generate(&cfg, i);
    eprintln!("generated in {:?}", t.elapsed());
    s.pair.stacked().save("/tmp/synth_peek.png").unwrap();
    for o in &s.objects {
        eprintln!(
            "{} d={:.2} left={} right={:?} trunc={} diff={}",
            o.class, o.d, o.left, o.right, o.truncated, o.difficult
        );
    }
}
