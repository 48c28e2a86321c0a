//! The dense percentile code on real data: Middlebury Cones' ground truth, compared with NumPy
//! (`tests/fixtures/middlebury-cones/reference_percentiles.py`, numpy.percentile with linear interpolation).

use odisp_core::dispmap::DispMap;
use odisp_core::BBox;
use std::path::Path;

#[derive(serde::Deserialize)]
struct Reference {
    width: u32,
    height: u32,
    boxes: Vec<RefBox>,
}
#[derive(serde::Deserialize)]
struct RefBox {
    #[serde(rename = "box")]
    b: [f32; 4],
    valid: usize,
    p95: f64,
    p97: f64,
}

#[test]
fn dense_percentiles_match_numpy_on_middlebury() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/middlebury-cones");
    let m = DispMap::load(&dir.join("disp_left_gt_x256.png")).unwrap();
    let r: Reference = serde_json::from_str(
        &std::fs::read_to_string(dir.join("reference_percentiles.json")).unwrap(),
    )
    .unwrap();
    assert_eq!((m.width, m.height), (r.width, r.height));
    let (lo, hi) = m.range().unwrap();
    assert!(
        lo > 0.0 && hi < 64.0,
        "Cones disparities lie in about 0..55 px: {lo}..{hi}"
    );
    for rb in &r.boxes {
        let b = BBox::from(rb.b);
        assert_eq!(m.values_in(&b).len(), rb.valid, "box {:?}", rb.b);
        let p95 = m.box_percentile(&b, 95.0).unwrap() as f64;
        let p97 = m.box_percentile(&b, 97.0).unwrap() as f64;
        // f32 arithmetic against NumPy's f64: well below the 1/256 px quantisation
        assert!((p95 - rb.p95).abs() < 1e-4, "p95 {p95} vs {}", rb.p95);
        assert!((p97 - rb.p97).abs() < 1e-4, "p97 {p97} vs {}", rb.p97);
    }
}
