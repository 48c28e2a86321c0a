//! Prior boxes on the left eye's image plane.
//!
//! Map `k` of `rows x cols` cells has separate strides `eye_w / cols` and `eye_h / rows`; each
//! cell centre carries 6 priors: a square of size `s_k`, a square of `sqrt(s_k * s_{k+1})`, and
//! `s_k` at aspect ratios (width / height) 2, 1/2, 3, 1/3 (configurable). Sizes are in left-eye
//! pixels. Priors are stored in pixels as `(cx, cy, w, h)`.

use crate::preset::Preset;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prior {
    pub cx: f32,
    pub cy: f32,
    pub w: f32,
    pub h: f32,
}

impl Prior {
    pub fn to_box(&self) -> odisp_core::BBox {
        odisp_core::BBox::from_center(self.cx, self.cy, self.w, self.h)
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PriorConfig {
    pub eye_width: u32,
    pub eye_height: u32,
    /// `(rows, cols)` of each head's folded map.
    pub maps: Vec<(u32, u32)>,
    /// `s_k` per map plus one extra (for the last map's second square), in left-eye pixels.
    pub sizes: Vec<f32>,
    /// Aspect ratios besides 1 (each gives one prior per cell); four gives 6 priors per cell.
    pub aspect_ratios: Vec<f32>,
}

impl PriorConfig {
    /// The layout of new models (a model file carries its own, see [`PriorConfig::check`]).
    ///
    /// At od320 (320 px eye width) the squares are 16, 40, 80, 140, 200 and 260 px on the six maps (strides
    /// 8, 16, 32, ~60, ~100, 160), scaled with the first map's stride (od640's are twice as large;
    /// od640f8 has od320's and a seventh map of 320 px). A same-size object can only reach
    /// IoU 0.5 with a prior whose centre is within about 0.18 of its size, so a prior needs to be
    /// some 2-3 strides wide for every object of its size to find one: with these sizes 90 % of
    /// the objects at least 32 px tall in `odisp synth` scenes (at 320 px) have a prior at IoU >= 0.5
    /// (4.0 on average), against 36 % (0.7) for the first layout (geometric from 7 px), whose
    /// priors were narrower than their stride; objects under 8 px are matched to their best prior
    /// only, as before. `cargo run --release -p odisp-ssd --example match_stats` measures it.
    pub fn for_preset(p: &Preset) -> Self {
        // the sizes follow the first map's cell (the fold stride), so that each map's priors keep
        // their size in cells: od640 (stride 16) has twice od320's, od640f8 (stride 8) od320's
        let s = p.fold_stride as f32 / 8.0;
        let base = [16.0f32, 40.0, 80.0, 140.0, 200.0, 260.0, 320.0];
        Self::with_sizes(p, |k, _| {
            s * base
                .get(k)
                .copied()
                .unwrap_or(320.0 + 60.0 * (k as f32 - 6.0))
        })
    }

    /// The first layout (kept so that older model files load): squares geometric from
    /// 7 px (at 320 px width) to 1.5 eye heights.
    pub fn geometric_from_7px(p: &Preset) -> Self {
        let s = p.eye_width as f32 / 320.0;
        let (lo, hi) = (7.0 * s, 0.95 * p.eye_height as f32 * 1.6);
        Self::with_sizes(p, |k, n| lo * (hi / lo).powf(k as f32 / n as f32))
    }

    /// The preset's maps with square size `size(k, maps)` for `k` in `0..=maps` and the aspect
    /// ratios 2, 1/2, 3, 1/3.
    fn with_sizes(p: &Preset, size: impl Fn(usize, usize) -> f32) -> Self {
        let maps = p.feature_maps();
        let n = maps.len();
        PriorConfig {
            eye_width: p.eye_width,
            eye_height: p.eye_height,
            maps,
            sizes: (0..=n).map(|k| size(k, n)).collect(),
            aspect_ratios: vec![2.0, 0.5, 3.0, 1.0 / 3.0],
        }
    }

    /// Whether this layout fits a network of preset `p` with `anchors` priors per cell: the same
    /// eye size and maps, one size per map plus one, all sizes and ratios finite and positive.
    pub fn check(&self, p: &Preset, anchors: usize) -> Result<(), String> {
        if (self.eye_width, self.eye_height) != (p.eye_width, p.eye_height)
            || self.maps != p.feature_maps()
        {
            return Err(format!(
                "priors are laid out for {}x{} eyes with maps {:?}, the preset `{}` has {}x{} and {:?}",
                self.eye_width,
                self.eye_height,
                self.maps,
                p.name,
                p.eye_width,
                p.eye_height,
                p.feature_maps()
            ));
        }
        if self.sizes.len() != self.maps.len() + 1 {
            return Err(format!(
                "{} prior sizes for {} maps (one per map plus one expected)",
                self.sizes.len(),
                self.maps.len()
            ));
        }
        if self.per_cell() != anchors {
            return Err(format!(
                "{} priors per cell, the network has {anchors}",
                self.per_cell()
            ));
        }
        if !self
            .sizes
            .iter()
            .chain(&self.aspect_ratios)
            .all(|v| v.is_finite() && *v > 0.0)
        {
            return Err("prior sizes and aspect ratios must be finite and positive".into());
        }
        Ok(())
    }

    pub fn per_cell(&self) -> usize {
        2 + self.aspect_ratios.len()
    }

    /// All priors, map by map, row-major over cells, `per_cell` consecutive priors per cell
    /// (the order the heads' outputs are flattened in).
    pub fn priors(&self) -> Vec<Prior> {
        let mut out = Vec::new();
        for (k, &(rows, cols)) in self.maps.iter().enumerate() {
            let sx = self.eye_width as f32 / cols as f32;
            let sy = self.eye_height as f32 / rows as f32;
            let s = self.sizes[k];
            let s2 = (s * self.sizes[k + 1]).sqrt();
            for r in 0..rows {
                for c in 0..cols {
                    let cx = (c as f32 + 0.5) * sx;
                    let cy = (r as f32 + 0.5) * sy;
                    out.push(Prior { cx, cy, w: s, h: s });
                    out.push(Prior {
                        cx,
                        cy,
                        w: s2,
                        h: s2,
                    });
                    for &ar in &self.aspect_ratios {
                        let q = ar.sqrt();
                        out.push(Prior {
                            cx,
                            cy,
                            w: s * q,
                            h: s / q,
                        });
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_and_layout() {
        let cfg = PriorConfig::for_preset(&Preset::od320());
        let p = cfg.priors();
        let cells: u32 = cfg.maps.iter().map(|(r, c)| r * c).sum();
        assert_eq!(p.len(), cells as usize * 6);
        // first map 20x40 on a 320x160 eye: 8 px strides both ways
        assert_eq!((p[0].cx, p[0].cy), (4.0, 4.0));
        assert_eq!((p[6].cx, p[6].cy), (12.0, 4.0));
        assert_eq!(p[40 * 6].cy, 12.0);
        assert!((p[0].w - 16.0).abs() < 1e-4);
        // aspect 2: twice as wide as tall, same area as the square
        assert!((p[2].w / p[2].h - 2.0).abs() < 1e-4);
        assert!((p[2].w * p[2].h - 256.0).abs() < 1e-2);
        // sizes grow, and scale with the eye
        assert!(cfg.sizes.windows(2).all(|w| w[1] > w[0]));
        let big = PriorConfig::for_preset(&Preset::od640());
        assert!((big.sizes[0] - 32.0).abs() < 1e-4);
        // od640f8: od320's sizes in its six maps, and a seventh
        let f8 = PriorConfig::for_preset(&Preset::od640f8());
        assert_eq!(f8.sizes[..7], cfg.sizes[..]);
        assert_eq!(f8.sizes.len(), 8);
        assert!((f8.sizes[7] - 380.0).abs() < 1e-4);
        assert_eq!(f8.maps[1..], cfg.maps[..]);
        let old = PriorConfig::geometric_from_7px(&Preset::od320());
        assert!((old.sizes[0] - 7.0).abs() < 1e-4);
    }

    #[test]
    fn check_accepts_either_layout_and_names_what_does_not_fit() {
        let p = Preset::od320();
        assert!(PriorConfig::for_preset(&p).check(&p, 6).is_ok());
        assert!(PriorConfig::geometric_from_7px(&p).check(&p, 6).is_ok());
        let e = PriorConfig::for_preset(&Preset::od640())
            .check(&p, 6)
            .unwrap_err();
        assert!(e.contains("640x320"), "{e}");
        assert!(PriorConfig::for_preset(&p)
            .check(&p, 4)
            .unwrap_err()
            .contains("6 priors per cell"));
        let mut bad = PriorConfig::for_preset(&p);
        bad.sizes[2] = f32::NAN;
        assert!(bad.check(&p, 6).is_err());
        bad.sizes.pop();
        assert!(bad.check(&p, 6).unwrap_err().contains("prior sizes"));
    }
}
