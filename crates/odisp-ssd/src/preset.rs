//! Input presets. `od640`: 640x320 per eye (the paper's 640x640 stacked input); `od320`: 320x160;
//! `od640f8`: 640x320 per eye through od320's network (folded at stride 8, so its layers are
//! od320's, with one more extra map), which can start from an od320 model's weights.
//!
//! The base network reduces the stacked image by `fold_stride` before folding; each folded map
//! has `eye_h / stride` rows and `eye_w / stride` columns (rounded up, as ceil-mode pooling and
//! stride-2 convolutions with padding give), and the SSD-lite extras halve it until one row is left.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Preset {
    pub name: String,
    pub eye_width: u32,
    pub eye_height: u32,
    /// Stride (in stacked-image pixels) of the base map that is folded: 8 or 16.
    pub fold_stride: u32,
}

impl Preset {
    pub fn od320() -> Self {
        Preset {
            name: "od320".into(),
            eye_width: 320,
            eye_height: 160,
            fold_stride: 8,
        }
    }
    pub fn od640() -> Self {
        Preset {
            name: "od640".into(),
            eye_width: 640,
            eye_height: 320,
            fold_stride: 16,
        }
    }
    /// od320's network on 640x320 eyes: the first map's cells are 8 px of the eye, not 16 as in
    /// od640 or od320's 16 px of a halved 640x320 pair, so objects half od320's size get its cells.
    /// Its layers have od320's shapes (plus one extra map for the larger image), so `--init` can
    /// start it from an od320 model.
    pub fn od640f8() -> Self {
        Preset {
            name: "od640f8".into(),
            eye_width: 640,
            eye_height: 320,
            fold_stride: 8,
        }
    }
    /// The preset names [`Preset::by_name`] knows, for messages.
    pub const NAMES: &'static str = "od320, od640 or od640f8";

    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "od320" => Some(Self::od320()),
            "od640" => Some(Self::od640()),
            "od640f8" => Some(Self::od640f8()),
            _ => None,
        }
    }

    /// Folded feature-map sizes `(rows, cols)` for the heads, first (largest) map first,
    /// down to a map one cell high.
    pub fn feature_maps(&self) -> Vec<(u32, u32)> {
        let mut maps = Vec::new();
        for m in self.halvings() {
            maps.push(m);
            if m.0 == 1 {
                break;
            }
        }
        maps
    }

    /// The first `n` folded map sizes at this preset's eye size: a network built for another
    /// size (with `n` heads) run on this one, e.g. od320 on 640x320 eyes (`--zoom 2`).
    pub fn feature_maps_of(&self, n: usize) -> Vec<(u32, u32)> {
        self.halvings().take(n).collect()
    }

    /// The fold's map (`eye / fold_stride`, rounded up) and each extra's, halving it rounded up.
    fn halvings(&self) -> impl Iterator<Item = (u32, u32)> {
        let first = (
            self.eye_height.div_ceil(self.fold_stride),
            self.eye_width.div_ceil(self.fold_stride),
        );
        std::iter::successors(Some(first), |&(h, w)| Some((h.div_ceil(2), w.div_ceil(2))))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn map_sizes() {
        // od640 with the paper's stride-16 fold: stacked [256, 40, 40] -> folded [512, 20, 40]
        assert_eq!(
            Preset::od640().feature_maps(),
            vec![(20, 40), (10, 20), (5, 10), (3, 5), (2, 3), (1, 2)]
        );
        assert_eq!(
            Preset::od320().feature_maps(),
            vec![(20, 40), (10, 20), (5, 10), (3, 5), (2, 3), (1, 2)]
        );
        // od320's maps and one more, at twice the size
        assert_eq!(
            Preset::od640f8().feature_maps(),
            vec![
                (40, 80),
                (20, 40),
                (10, 20),
                (5, 10),
                (3, 5),
                (2, 3),
                (1, 2)
            ]
        );
        for name in ["od320", "od640", "od640f8"] {
            assert_eq!(Preset::by_name(name).unwrap().name, name);
            assert!(Preset::NAMES.contains(name));
        }
        assert!(Preset::by_name("od1280").is_none());
        // od320's six heads on 640x320 eyes
        let zoomed = Preset {
            eye_width: 640,
            eye_height: 320,
            ..Preset::od320()
        };
        assert_eq!(
            zoomed.feature_maps_of(6),
            vec![(40, 80), (20, 40), (10, 20), (5, 10), (3, 5), (2, 3)]
        );
    }
}
