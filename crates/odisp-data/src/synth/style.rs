//! A synthesis style: every knob of the world `odisp synth` draws from, in one place.
//!
//! Three styles are built in (see `docs/SYNTH.md` for each knob):
//! - `street` (the default): the road world the first models were trained on; the same seed gives
//!   the same images as before styles existed.
//! - `broad`: domain-randomised pretraining data. Streets, parking lots, yards and indoor rooms;
//!   real photographs as backdrops and floors; unlabelled distractors (boxes, poles, signs, fences,
//!   blobs, lone wheels, window rows); greyscale frames, JPEG artefacts, vignetting, focal lengths
//!   and camera heights over a wide range.
//! - `heldout`: a world no training style draws from, for measuring transfer: greyscale indoor
//!   and yard scenes over a separate set of photographs ([`PhotoSet::Heldout`]).
//!
//! A style file (TOML) starts from a built-in style (`base = "broad"`, default `street`) and
//! overrides any knob; unknown keys are refused.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which embedded photographs a style may use for backdrops and floors.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PhotoSet {
    /// `assets/photos/backdrops/`: for training data.
    Train,
    /// `assets/photos/heldout/`: never used by a training style.
    Heldout,
}

/// Every knob of the synthetic world. Ranges are `[low, high]`; probabilities are 0 to 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthStyle {
    /// Relative weights of the scene kinds: street (road, pavement, verge), parking lot (plain
    /// asphalt with bay lines), yard (grass or a photographed floor outdoors) and indoor (a
    /// photographed wall and floor, no sky).
    pub street: f32,
    pub parking_lot: f32,
    pub yard: f32,
    pub indoor: f32,
    /// Horizon row as a share of the eye height.
    pub horizon: [f32; 2],
    /// Camera height above the ground, metres (outdoor scenes).
    pub camera_height: [f32; 2],
    /// Camera height indoors, metres.
    pub indoor_camera_height: [f32; 2],
    /// Baseline between the eyes, metres (sets how object sizes map to disparities).
    pub baseline: [f32; 2],
    /// Focal length as a share of the eye width (used for distances and ground texture scale).
    pub focal: [f32; 2],
    /// Chance that an outdoor scene's far background is a photograph instead of sky and buildings.
    pub backdrop_photo: f32,
    /// Disparity of the far background outdoors, pixels at 640 px width.
    pub backdrop_disparity: [f32; 2],
    /// Disparity of an indoor room's back wall, pixels at 640 px width.
    pub indoor_wall_disparity: [f32; 2],
    /// Chance that an object's body carries a photo texture.
    pub object_photo: f32,
    /// Unlabelled distractors per image.
    pub distractors: [u32; 2],
    /// Chance that a scene holds no annotated object at all (background and distractors only):
    /// negatives that teach the detector what is not an object. 0 in the built-in styles; a style
    /// file that leaves it out gets 0.
    #[serde(default)]
    pub empty: f32,
    /// Photo panels per image, `[low, high]`: unlabelled fronto-parallel rectangles showing an
    /// embedded photograph as it is (a poster, a door, a wall of a room), floating anywhere in the
    /// frame at any disparity the objects may have. `[0, 0]` in the built-in styles; a style file
    /// that leaves it out gets none.
    #[serde(default)]
    pub panels: [u32; 2],
    /// A panel's width as a share of the eye width, `[low, high]` (its height is the width times
    /// an aspect ratio from 0.5 to 2, in the eye's pixels).
    #[serde(default = "default_panel_size")]
    pub panel_size: [f32; 2],
    /// Chance that an annotated object takes one of the added looks of its class instead of the
    /// plain side or rear view: a car seen from the front, at an angle (a rear or front face beside
    /// its side), or a van; a truck's cab from the front; a pedestrian walking in profile, arms and
    /// legs apart. 0 in the built-in styles; a style file that leaves it out gets 0.
    #[serde(default)]
    pub extra_views: f32,
    /// Chance that an annotated object is lit from one side: its brightness ramps across its width
    /// by up to a third either way, with a highlight band along its upper body. 0 in the built-in
    /// styles.
    #[serde(default)]
    pub side_light: f32,
    /// Chance that an annotated object standing on the ground casts a shadow there: the ground
    /// under and just in front of it, from its depth to 0.6 m nearer, darkened (on the ground
    /// itself, so both eyes see it at the ground's disparity). 0 in the built-in styles.
    #[serde(default)]
    pub shadows: f32,
    /// Chance that a distractor is furniture instead of one of the plain kinds: an upholstered
    /// armchair or sofa standing on the ground, or a framed photograph hanging anywhere. 0 in the
    /// built-in styles.
    #[serde(default)]
    pub furniture: f32,
    /// Embedded photographs to draw from.
    pub photos: PhotoSet,
    /// Chance that both eyes are greyscale (as OAK-D and most machine-vision stereo cameras).
    pub greyscale: f32,
    /// Chance that each eye is JPEG-compressed, and the quality range.
    pub jpeg: f32,
    pub jpeg_quality: [u8; 2],
    /// Chance of vignetting (darker corners), and its strength at the corners.
    pub vignette: f32,
    pub vignette_strength: [f32; 2],
    /// Sensor noise standard deviation per eye, grey levels.
    pub noise: [f32; 2],
    /// Chance that each eye is blurred by a 3x3 box filter.
    pub blur: f32,
    /// Shared exposure gain range, and how far each eye's gain may differ from it.
    pub gain: [f32; 2],
    pub eye_gain_jitter: f32,
    /// Per-eye brightness offset range, grey levels.
    pub eye_bias: f32,
    /// Per-eye white-balance jitter per channel (0.04 = up to 4 %).
    pub white_balance_jitter: f32,
}

fn default_panel_size() -> [f32; 2] {
    [0.2, 1.0]
}

impl SynthStyle {
    /// The road world (and the default): identical images for a seed to those before styles.
    pub fn street() -> SynthStyle {
        SynthStyle {
            street: 1.0,
            parking_lot: 0.0,
            yard: 0.0,
            indoor: 0.0,
            horizon: [0.30, 0.55],
            camera_height: [1.2, 1.8],
            indoor_camera_height: [0.6, 1.6],
            baseline: [0.3, 0.6],
            focal: [0.9, 0.9],
            backdrop_photo: 0.0,
            backdrop_disparity: [0.3, 0.9],
            indoor_wall_disparity: [2.0, 10.0],
            object_photo: 0.35,
            distractors: [0, 0],
            empty: 0.0,
            panels: [0, 0],
            panel_size: default_panel_size(),
            extra_views: 0.0,
            side_light: 0.0,
            shadows: 0.0,
            furniture: 0.0,
            photos: PhotoSet::Train,
            greyscale: 0.0,
            jpeg: 0.0,
            jpeg_quality: [40, 90],
            vignette: 0.0,
            vignette_strength: [0.1, 0.4],
            noise: [0.0, 4.0],
            blur: 0.2,
            gain: [0.75, 1.25],
            eye_gain_jitter: 0.07,
            eye_bias: 8.0,
            white_balance_jitter: 0.04,
        }
    }

    /// Domain-randomised pretraining data.
    pub fn broad() -> SynthStyle {
        SynthStyle {
            street: 0.4,
            parking_lot: 0.15,
            yard: 0.15,
            indoor: 0.3,
            horizon: [0.2, 0.65],
            camera_height: [0.8, 2.2],
            indoor_camera_height: [0.5, 1.6],
            baseline: [0.25, 0.7],
            focal: [0.6, 1.3],
            backdrop_photo: 0.5,
            backdrop_disparity: [0.3, 2.0],
            indoor_wall_disparity: [2.0, 12.0],
            object_photo: 0.4,
            distractors: [2, 10],
            empty: 0.0,
            panels: [0, 0],
            panel_size: default_panel_size(),
            extra_views: 0.0,
            side_light: 0.0,
            shadows: 0.0,
            furniture: 0.0,
            photos: PhotoSet::Train,
            greyscale: 0.35,
            jpeg: 0.3,
            jpeg_quality: [35, 90],
            vignette: 0.3,
            vignette_strength: [0.1, 0.5],
            noise: [0.0, 7.0],
            blur: 0.25,
            gain: [0.6, 1.35],
            eye_gain_jitter: 0.1,
            eye_bias: 12.0,
            white_balance_jitter: 0.08,
        }
    }

    /// A world held out of training: greyscale yards and rooms over photographs no training
    /// style uses.
    pub fn heldout() -> SynthStyle {
        SynthStyle {
            street: 0.0,
            parking_lot: 0.2,
            yard: 0.3,
            indoor: 0.5,
            horizon: [0.25, 0.6],
            camera_height: [0.9, 2.0],
            indoor_camera_height: [0.6, 1.5],
            baseline: [0.3, 0.6],
            focal: [0.65, 0.75],
            backdrop_photo: 1.0,
            backdrop_disparity: [0.5, 2.0],
            indoor_wall_disparity: [3.0, 10.0],
            object_photo: 0.3,
            distractors: [3, 8],
            empty: 0.0,
            panels: [0, 0],
            panel_size: default_panel_size(),
            extra_views: 0.0,
            side_light: 0.0,
            shadows: 0.0,
            furniture: 0.0,
            photos: PhotoSet::Heldout,
            greyscale: 1.0,
            jpeg: 0.0,
            jpeg_quality: [40, 90],
            vignette: 0.5,
            vignette_strength: [0.15, 0.35],
            noise: [1.0, 5.0],
            blur: 0.2,
            gain: [0.7, 1.2],
            eye_gain_jitter: 0.05,
            eye_bias: 6.0,
            white_balance_jitter: 0.0,
        }
    }

    /// The built-in style called `name`.
    pub fn builtin(name: &str) -> Option<SynthStyle> {
        match name {
            "street" => Some(Self::street()),
            "broad" => Some(Self::broad()),
            "heldout" => Some(Self::heldout()),
            _ => None,
        }
    }

    /// Names of the built-in styles.
    pub const BUILTIN: [&'static str; 3] = ["street", "broad", "heldout"];

    /// A built-in style's name, or a TOML style file.
    pub fn resolve(spec: &str) -> Result<SynthStyle, String> {
        if let Some(s) = Self::builtin(spec) {
            return Ok(s);
        }
        let path = Path::new(spec);
        if !path.exists() {
            return Err(format!(
                "--style `{spec}`: not a built-in style ({}) and no such file",
                Self::BUILTIN.join(", ")
            ));
        }
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read style file {}: {e}", path.display()))?;
        Self::from_toml(&text).map_err(|e| format!("style file {}: {e}", path.display()))
    }

    /// Parse a style file: `base = "NAME"` (default `street`) and any knobs to override.
    pub fn from_toml(text: &str) -> Result<SynthStyle, String> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        let base = match table.remove("base") {
            None => "street".to_string(),
            Some(toml::Value::String(s)) => s,
            Some(v) => return Err(format!("`base` must be a style name, not {v}")),
        };
        let base_style = Self::builtin(&base).ok_or_else(|| {
            format!(
                "base = \"{base}\": choose from {}",
                Self::BUILTIN.join(", ")
            )
        })?;
        let mut merged = toml::Table::try_from(&base_style).map_err(|e| e.to_string())?;
        for (k, v) in table {
            if !merged.contains_key(&k) {
                return Err(format!("unknown knob `{k}`"));
            }
            merged.insert(k, v);
        }
        let style: SynthStyle = toml::Value::Table(merged)
            .try_into()
            .map_err(|e: toml::de::Error| e.to_string())?;
        style.validate()?;
        Ok(style)
    }

    /// The style as a complete TOML file (every knob), for `odisp synth --print-style`.
    pub fn to_toml(&self) -> String {
        odisp_core::float_text::tidy_f32_literals(
            &toml::to_string(self).expect("a style serialises"),
        )
    }

    /// Check every knob: one message naming the knob, its value and what is allowed.
    pub fn validate(&self) -> Result<(), String> {
        let prob = |name: &str, v: f32| {
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(format!("{name} = {v}: expected a probability from 0 to 1"))
            }
        };
        let range = |name: &str, r: [f32; 2], lo: f32, hi: f32| {
            if r.iter().all(|v| v.is_finite() && *v >= lo && *v <= hi) && r[0] <= r[1] {
                Ok(())
            } else {
                Err(format!(
                    "{name} = [{}, {}]: expected low <= high, both from {lo} to {hi}",
                    r[0], r[1]
                ))
            }
        };
        for (n, v) in [
            ("street", self.street),
            ("parking_lot", self.parking_lot),
            ("yard", self.yard),
            ("indoor", self.indoor),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{n} = {v}: expected a non-negative weight"));
            }
        }
        if self.street + self.parking_lot + self.yard + self.indoor <= 0.0 {
            return Err("street, parking_lot, yard and indoor are all 0: give one a weight".into());
        }
        range("horizon", self.horizon, 0.05, 0.95)?;
        range("camera_height", self.camera_height, 0.1, 10.0)?;
        range("indoor_camera_height", self.indoor_camera_height, 0.1, 10.0)?;
        range("baseline", self.baseline, 0.01, 5.0)?;
        range("focal", self.focal, 0.1, 10.0)?;
        range("backdrop_disparity", self.backdrop_disparity, 0.0, 20.0)?;
        range(
            "indoor_wall_disparity",
            self.indoor_wall_disparity,
            0.1,
            40.0,
        )?;
        range("vignette_strength", self.vignette_strength, 0.0, 1.0)?;
        range("noise", self.noise, 0.0, 64.0)?;
        range("gain", self.gain, 0.05, 4.0)?;
        for (n, v) in [
            ("backdrop_photo", self.backdrop_photo),
            ("object_photo", self.object_photo),
            ("empty", self.empty),
            ("extra_views", self.extra_views),
            ("side_light", self.side_light),
            ("shadows", self.shadows),
            ("furniture", self.furniture),
            ("greyscale", self.greyscale),
            ("jpeg", self.jpeg),
            ("vignette", self.vignette),
            ("blur", self.blur),
            ("eye_gain_jitter", self.eye_gain_jitter),
            ("white_balance_jitter", self.white_balance_jitter),
        ] {
            prob(n, v)?;
        }
        if !(self.eye_bias.is_finite() && (0.0..=128.0).contains(&self.eye_bias)) {
            return Err(format!(
                "eye_bias = {}: expected 0 to 128 grey levels",
                self.eye_bias
            ));
        }
        let [q0, q1] = self.jpeg_quality;
        if !(1..=100).contains(&q0) || !(1..=100).contains(&q1) || q0 > q1 {
            return Err(format!(
                "jpeg_quality = [{q0}, {q1}]: expected low <= high, both from 1 to 100"
            ));
        }
        let [d0, d1] = self.distractors;
        if d0 > d1 || d1 > 100 {
            return Err(format!(
                "distractors = [{d0}, {d1}]: expected low <= high, at most 100"
            ));
        }
        let [p0, p1] = self.panels;
        if p0 > p1 || p1 > 20 {
            return Err(format!(
                "panels = [{p0}, {p1}]: expected low <= high, at most 20"
            ));
        }
        range("panel_size", self.panel_size, 0.02, 2.0)?;
        Ok(())
    }
}

impl Default for SynthStyle {
    fn default() -> Self {
        Self::street()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_styles_are_valid_and_round_trip_through_toml() {
        for name in SynthStyle::BUILTIN {
            let s = SynthStyle::builtin(name).unwrap();
            s.validate().unwrap();
            let text = format!("base = \"{name}\"\n");
            assert_eq!(SynthStyle::from_toml(&text).unwrap(), s);
            // a full dump read back (on any base) is the same style
            assert_eq!(SynthStyle::from_toml(&s.to_toml()).unwrap(), s);
        }
    }

    #[test]
    fn a_style_file_overrides_its_base() {
        let s = SynthStyle::from_toml("base = \"broad\"\ngreyscale = 1.0\ndistractors = [0, 3]\n")
            .unwrap();
        assert_eq!(s.greyscale, 1.0);
        assert_eq!(s.distractors, [0, 3]);
        assert_eq!(s.indoor, SynthStyle::broad().indoor);
    }

    #[test]
    fn bad_style_files_are_refused_with_the_knob_named() {
        let cases = [
            ("greyscal = 1.0", "greyscal"),
            ("base = \"fog\"", "fog"),
            ("greyscale = 1.5", "greyscale"),
            ("horizon = [0.6, 0.3]", "horizon"),
            ("noise = [0.0, nan]", "noise"),
            ("jpeg_quality = [0, 50]", "jpeg_quality"),
            ("street = 0.0", "all 0"),
            ("distractors = [5, 2]", "distractors"),
            ("shadows = 2.0", "shadows"),
        ];
        for (text, needle) in cases {
            let e = SynthStyle::from_toml(text).unwrap_err();
            assert!(e.contains(needle), "{text}: {e}");
        }
    }
}
