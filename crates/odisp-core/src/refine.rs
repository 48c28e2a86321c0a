//! Refining a detection's object disparity by matching its left box in the right eye.
//!
//! The network regresses `dx` from feature maps of stride 8 and coarser, which places the right
//! box to a few pixels. Given that estimate, the left box's pixels are compared with the right eye
//! at each whole-pixel offset `d` within `dx ± r` (not below 0), at the row of the network's
//! rounded `dy`. Each offset is scored by the mean zero-mean normalised cross-correlation (luma) of
//! the box's 3 x 3 cells, each normalised on its own, so that a high-contrast part of the box (the
//! edge of a nearer object over one side) does not decide alone; a parabola through the best offset
//! and its two neighbours gives the sub-pixel `dx`. Then rows `± dy_radius` are scored at that `dx` for the
//! sub-pixel `dy` (and `dx` searched once more where another row wins). Only one box-sized window
//! per object and a few dozen offsets are compared: no disparity map is computed, and objects the
//! network did not find are not looked at. Where no offset correlates (a flat, textureless box, a
//! box outside the image) the network's values are kept.
//!
//! The search radius grows with the estimate, `r = clamp(fraction * |dx| + base, base, max)`,
//! because the network's error does: near objects have large disparities and large errors. With
//! the default fraction 1 the search reaches down to 0 (below 92 px): the network's largest errors
//! are overestimates, a far object partly behind a nearer one given (close to) the nearer one's
//! disparity. Validation split, od320-v4 detections, fraction 0.5 / 1 / 1.5 / unlimited (0 to
//! dx + 110): within 3 px 96.5 / 97.3 / 97.0 / 94.9 %, shift probe k = 40: 2.59 / 2.82 / 2.78 /
//! 4.35 px, k = 60: 5.92 / 5.13 / 5.06 / 5.34 px: a wider search finds more false matches.
//!
//! Two guards against such false matches, and one against the network's underestimates (measured
//! on the validation split of `odisp synth --seed 2`, od320-v10, box voting, all objects / shift probe
//! k = 20 / 40 / 60):
//! * the offset is chosen on its correlation minus `distance_penalty * |d - dx| / r`, so a match at
//!   the far end of the search must correlate `distance_penalty` better than one at the network's
//!   estimate. The probe showed why: a small box moved 60 px, the network followed (dx 62), and a
//!   smooth stretch of the right eye at d = 0 correlated 0.79 against 0.64 at the true 63.
//!   Penalty 0 / 0.2 / 0.4: mean |dx error| 1.01 / 0.88 / 0.76 px, probe 0.72 / 1.08 / 3.10, 0.59 /
//!   1.03 / 2.39, 0.52 / 0.96 / 2.38 px (a first build, which took the penalised best offset itself
//!   rather than climbing to its correlation peak: it pinned many sub-pixel fits to +-0.5).
//! * the wide search: where the best correlation within the radius is under `wide_below`, the
//!   estimate did not verify, and offsets beyond the radius up to `wide_max_fraction` of the width
//!   are scored too; a match there is taken only if it correlates at least `wide_accept` and
//!   `wide_margin` better. Its cases: the network followed part of the way (dx 3.5 -> 12 for a
//!   true 63; best correlation in the radius 0.39, at 63: 0.63). With penalty 0.4, below / accept /
//!   margin 0.5 / 0.6 / 0: dx 1.00 px, probe 0.92 / 0.97 / 1.80; 0.5 / 0.6 / 0.3: 0.85 px, 0.80 /
//!   0.73 / 1.80; 0.5 / 0.7 / 0.2: 0.84 px, 0.85 / 0.88 / 1.85 (the first build). With the climb,
//!   penalty 0.2 / 0.4 and the wide search 0.5 / 0.6 / 0.3: 1.05 / 0.85 px, probe 0.93 / 0.83 /
//!   1.81, 0.77 / 0.67 / 1.76 px: the defaults are the latter.

use crate::detection::Detection;
use crate::disparity::right_box_from_disparity;
use crate::geometry::BBox;
use crate::stereo::StereoPair;
use crate::zncc::{parabola_vertex, Sums};
pub use crate::zncc::{Luma, LumaSource, RgbLuma};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

/// How far around the network's `dx` to search, and how many pixels of a box to compare.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RefineConfig {
    /// Radius per pixel of estimated disparity.
    pub radius_fraction: f32,
    /// Smallest radius, and the constant added to `radius_fraction * |dx|` (pixels).
    pub base_radius: f32,
    /// Largest radius (pixels).
    pub max_radius: f32,
    /// A large box is compared on a regular grid of at most about this many pixels (validation
    /// split, od320-v3: 2,048 / 4,096 / 8,192 gave 95.1 / 96.1 / 96.1 % within 3 px, 0.79 / 0.72 /
    /// 0.69 px; 4,096 costs half of 8,192).
    pub max_samples: usize,
    /// The box is split into `cells x cells` parts, each correlated on its own, and their mean
    /// scores an offset (1: the whole box as one).
    pub cells: usize,
    /// Smallest cell side in pixels; smaller boxes are matched whole.
    pub min_cell_side: usize,
    /// Rows searched above and below the network's rounded dy (0: dy is kept).
    pub dy_radius: usize,
    /// The best score must exceed this, else the network's `dx` is kept.
    pub min_correlation: f32,
    /// Detections scoring below this are left as the network made them (`odisp eval` keeps
    /// low-scoring detections for AP, whose disparities it does not score).
    pub min_score: f32,
    /// The best offset is chosen on `correlation - distance_penalty * |d - dx| / radius`: a match
    /// at the edge of the search must correlate this much better than one at the network's
    /// estimate (0: the highest correlation anywhere in the radius wins).
    pub distance_penalty: f32,
    /// The wide search: where the best correlation within the radius is below this, the network's
    /// estimate did not verify, and the offsets beyond the radius up to `wide_max_fraction` of the
    /// image width are tried as well (0 = never).
    pub wide_below: f32,
    /// How far the wide search reaches, as a fraction of the image width.
    pub wide_max_fraction: f32,
    /// A match the wide search finds replaces the one within the radius only if it correlates at
    /// least this well, and by `wide_margin` better than that one.
    pub wide_accept: f32,
    /// See `wide_accept`.
    pub wide_margin: f32,
    /// Boxes narrower or shorter than this (pixels) get no wide search (0: every box may). Over a
    /// few pixels some offset far along the row can correlate well by chance (with `--zoom 2` the
    /// shift probe's tiny cars matched 100-150 px away), but the wide search also finds tiny boxes
    /// that did move: 12 on the seed-2 validation split moved the one-pass dx error 0.93 -> 0.83
    /// px and the probe at k = 60 not at all (1.81 px), and `--zoom 2`'s probe 2.29 -> 2.09 px, yet
    /// on the test split the one-pass probe at k = 60 went 1.88 -> 2.13 px (dx unchanged): off by
    /// default.
    pub wide_min_side: usize,
}

impl Default for RefineConfig {
    /// Chosen on the validation split of `odisp synth --seed 1` (see `models/README.md`).
    fn default() -> Self {
        RefineConfig {
            radius_fraction: 1.0,
            base_radius: 4.0,
            max_radius: 96.0,
            max_samples: 4096,
            cells: 3,
            min_cell_side: 8,
            dy_radius: 2,
            min_correlation: 0.0,
            min_score: 0.0,
            distance_penalty: 0.4,
            wide_below: 0.5,
            wide_max_fraction: 0.25,
            wide_accept: 0.6,
            wide_margin: 0.3,
            wide_min_side: 0,
        }
    }
}

impl RefineConfig {
    /// The search radius in whole pixels for an estimate `dx`.
    pub fn radius(&self, dx: f32) -> i64 {
        let r = (self.radius_fraction * dx.abs() + self.base_radius)
            .clamp(self.base_radius, self.max_radius.max(self.base_radius));
        r.round() as i64
    }
}

/// The refined disparity and how well the box matched there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    pub dx: f32,
    /// The network's dy where `dy_radius` is 0, else the best row refined to sub-pixel.
    pub dy: f32,
    /// The match score at the best whole-pixel offset: the mean normalised cross-correlation of
    /// the box's cells, in [-1, 1].
    pub correlation: f32,
}

/// The box's sample grid: sampled rows with their cell row, and for each cell column the run of
/// sampled columns `x0 + k * step` for `k` in `cols[j]`.
struct Grid {
    ys: Vec<(i64, usize)>,
    x0: i64,
    step: i64,
    cols: Vec<std::ops::Range<i64>>,
    g: usize,
}

impl Grid {
    fn new((x0, y0, x1, y1): (i64, i64, i64, i64), step: usize, g: usize) -> Grid {
        let cell = |v: i64, a: i64, b: i64| -> usize {
            (((v - a) as f64 / (b - a) as f64 * g as f64) as usize).min(g - 1)
        };
        let ys = (y0..y1)
            .step_by(step)
            .map(|y| (y, cell(y, y0, y1)))
            .collect();
        let n = (x1 - x0 + step as i64 - 1) / step as i64;
        let mut cols = vec![0..0; g];
        for k in 0..n {
            let j = cell(x0 + k * step as i64, x0, x1);
            if cols[j].is_empty() {
                cols[j] = k..k + 1;
            } else {
                cols[j].end = k + 1;
            }
        }
        Grid {
            ys,
            x0,
            step: step as i64,
            cols,
            g,
        }
    }
}

/// The sums of one cell at one offset: those over the right samples (`sb`, `sbb`, `sab`) in f32
/// lanes, so that the one loop over the samples vectorises, and the left side's (`sa`, `saa`)
/// from prefix sums ([`Samples`]), which do not depend on the offset. Samples are centred on grey
/// 128.
#[derive(Debug, Clone, Copy, Default)]
struct CellSums {
    right: [[f32; LANES]; 3],
    left: [f64; 2],
    n: usize,
}

const LANES: usize = 4;

/// `sum r[i]`, `sum r[i]^2` and `sum l[i] * r[i]` over `i < n`, in lanes.
#[inline]
fn right_lanes(acc: &mut [[f32; LANES]; 3], l: &[f32], r: &[f32], n: usize) {
    let (l, r) = (&l[..n], &r[..n]);
    let [mut sb, mut sbb, mut sab] = *acc;
    let (lc, lt) = l.as_chunks::<LANES>();
    let (rc, rt) = r.as_chunks::<LANES>();
    // Plain per-lane loops over fixed-size arrays: the compiler makes each a packed operation.
    // The last part-chunk is padded with zeros, which leave every sum as it is (adding +0 to a
    // sum changes no bits: no sum here is -0), rather than indexing the lanes by a counter, which
    // keeps the sums out of whole registers.
    let mut last = ([0f32; LANES], [0f32; LANES]);
    last.0[..lt.len()].copy_from_slice(lt);
    last.1[..rt.len()].copy_from_slice(rt);
    let tail = (!lt.is_empty()).then_some((&last.0, &last.1));
    for (a, b) in lc.iter().zip(rc).chain(tail) {
        for i in 0..LANES {
            sb[i] += b[i];
            sbb[i] += b[i] * b[i];
            sab[i] += a[i] * b[i];
        }
    }
    *acc = [sb, sbb, sab];
}

impl CellSums {
    fn sums(&self) -> Sums {
        let t = |k: usize| self.right[k].iter().map(|&v| v as f64).sum::<f64>();
        Sums {
            n: self.n as f64,
            sa: self.left[0],
            saa: self.left[1],
            sb: t(0),
            sbb: t(1),
            sab: t(2),
        }
    }
}

/// A box's samples laid out for [`match_score`] at one row offset `dy`, centred on grey 128 (the
/// correlation does not change; the f32 products keep their precision): the left eye's sampled
/// pixels of each sampled row gathered into one contiguous run, and the right eye's row `y - dy`
/// of each sampled row `y` split into `step` decimated copies (column `x` at copy `x % step`,
/// index `x / step`), so that the right samples of any offset `d` are contiguous too; with f64
/// prefix sums of the left runs' values and squares, which do not depend on the offset. Only the
/// right columns the offsets `reach` can bring under the box are filled.
struct Samples<'a> {
    grid: &'a Grid,
    width: i64,
    /// Sampled columns per row: `k` in `0..nk` at `x0 + k * step`.
    nk: usize,
    left: Vec<f32>,
    /// Per sampled row, `nk + 1` prefix sums of `(a, a * a)`.
    left_prefix: Vec<[f64; 2]>,
    /// Per sampled row (whose right row lies in the image), `step` copies of `wd` values.
    right: Vec<f32>,
    /// Per sampled row, its index among those with a right row, or `None`.
    right_row: Vec<Option<usize>>,
    wd: usize,
}

/// The grey level the samples are centred on.
const CENTRE: f32 = 128.0;

/// Prefix sums of `(v, v * v)` of `run`, appended to `out` (`run.len() + 1` entries).
fn push_prefix(run: &[f32], out: &mut Vec<[f64; 2]>) {
    let mut acc = [0f64; 2];
    out.push(acc);
    for &v in run {
        let v = v as f64;
        acc = [acc[0] + v, acc[1] + v * v];
        out.push(acc);
    }
}

impl<'a> Samples<'a> {
    fn new(
        left: &impl LumaSource,
        right: &impl LumaSource,
        grid: &'a Grid,
        dy: i64,
        reach: std::ops::RangeInclusive<i64>,
    ) -> Self {
        let (w, h) = (left.width() as i64, left.height() as i64);
        let step = grid.step as usize;
        let nk = grid.cols.iter().map(|c| c.end).max().unwrap_or(0).max(0) as usize;
        let wd = (w as usize).div_ceil(step);
        // the right columns `x - d` of the sampled columns `x` at the offsets `d` in `reach`
        let last = grid.x0 + (nk.max(1) as i64 - 1) * grid.step;
        let c_lo = (grid.x0 - reach.end()).clamp(0, w) as usize;
        let c_hi = (last + 1 - reach.start()).clamp(0, w) as usize;
        let rows = grid.ys.len();
        let mut lsamples = Vec::with_capacity(rows * nk);
        let mut left_prefix = Vec::with_capacity(rows * (nk + 1));
        let mut rsamples = vec![0f32; rows * step * wd];
        let mut right_row = Vec::with_capacity(rows);
        let mut used = 0;
        let mut buf = Vec::new();
        for &(y, _) in &grid.ys {
            let at = lsamples.len();
            lsamples
                .extend((0..nk).map(|k| left.at(grid.x0 as usize + k * step, y as usize) - CENTRE));
            push_prefix(&lsamples[at..], &mut left_prefix);
            let yr = y.saturating_sub(dy);
            if !(0..h).contains(&yr) {
                right_row.push(None);
                continue;
            }
            if c_lo < c_hi {
                let src = right.row(yr as usize, c_lo..c_hi, &mut buf);
                for res in 0..step {
                    // the first column at or after `c_lo` of this copy
                    let first = c_lo + (res + step - c_lo % step) % step;
                    if first >= c_hi {
                        continue;
                    }
                    let at = (used * step + res) * wd;
                    let dst = &mut rsamples[at + first / step..at + wd];
                    let src = src[first - c_lo..].iter().step_by(step);
                    for (d, &v) in dst.iter_mut().zip(src) {
                        *d = v - CENTRE;
                    }
                }
            }
            right_row.push(Some(used));
            used += 1;
        }
        rsamples.truncate(used * step * wd);
        Samples {
            grid,
            width: w,
            nk,
            left: lsamples,
            left_prefix,
            right: rsamples,
            right_row,
            wd,
        }
    }
}

/// How well the left box matches the right eye at offset `d` (at the row offset of `s`): the average
/// correlation of its cells, each normalised on its own, so that one high-contrast part (an
/// occluder's edge) cannot outvote the rest of the object; the whole box's correlation where it
/// has one cell. `cells` is scratch space of `grid.g * grid.g` entries, `runs` of one per cell column.
fn match_score(
    s: &Samples,
    d: i64,
    cells: &mut [CellSums],
    runs: &mut Vec<Option<(usize, usize, usize)>>,
) -> Option<f64> {
    let grid = s.grid;
    let (w, step) = (s.width, grid.step);
    // Sampled columns whose right-eye column `x - d` lies inside the image: `k` in `k_lo..k_hi`.
    let k_lo = (d - grid.x0 + step - 1).div_euclid(step).max(0);
    let k_hi = (w + d - grid.x0 + step - 1).div_euclid(step);
    cells.fill(CellSums::default());
    // Each cell column's run of samples at this offset is the same on every row: its first
    // sampled column `k0`, its length, and where its right samples start in a row's copies (right
    // column x - d, at copy (x - d) % step, index (x - d) / step).
    runs.clear();
    runs.extend(grid.cols.iter().map(|c| {
        let (k0, k1) = (c.start.max(k_lo), c.end.min(k_hi));
        (k1 > k0).then(|| {
            let xr = grid.x0 + k0 * step - d;
            let at = (xr % step) as usize * s.wd + (xr / step) as usize;
            (k0 as usize, (k1 - k0) as usize, at)
        })
    }));
    let lp_row = s.nk + 1;
    let row_len = step as usize * s.wd;
    for (i, &(_, cy)) in grid.ys.iter().enumerate() {
        // The left pixel (x, y) shows in the right eye at (x - dx, y - dy) (docs/FORMAT.md).
        let Some(ri) = s.right_row[i] else {
            continue;
        };
        let lrow = &s.left[i * s.nk..(i + 1) * s.nk];
        let lpre = &s.left_prefix[i * lp_row..(i + 1) * lp_row];
        let rrow = &s.right[ri * row_len..(ri + 1) * row_len];
        for (j, run) in runs.iter().enumerate() {
            let Some((k0, n, at)) = *run else {
                continue;
            };
            let cell = &mut cells[cy * grid.g + j];
            right_lanes(&mut cell.right, &lrow[k0..], &rrow[at..], n);
            let (la, lb) = (lpre[k0], lpre[k0 + n]);
            cell.left[0] += lb[0] - la[0];
            cell.left[1] += lb[1] - la[1];
            cell.n += n;
        }
    }
    let mut whole = Sums::default();
    let (mut sum, mut count) = (0.0, 0usize);
    for c in cells.iter() {
        let c = c.sums();
        whole.merge(&c);
        if let Some(v) = c.ncc() {
            sum += v;
            count += 1;
        }
    }
    let whole = whole.ncc()?;
    if grid.g == 1 || count == 0 {
        return Some(whole);
    }
    Some(sum / count as f64)
}

/// [`match_scores_direct`] at one row offset: the reference the laid-out sums are tested against.
#[cfg(test)]
fn match_score_direct(
    left: &impl LumaSource,
    right: &impl LumaSource,
    grid: &Grid,
    d: i64,
    dy: i64,
) -> Option<f64> {
    match_scores_direct(left, right, grid, d, &[dy])[0]
}

/// [`match_score`] at offset `d` on each row offset of `dys`, computed sample by sample in f64
/// without laying the samples out first: for the few offsets of the row search, where the layout
/// would cost more than it saves. One pass reads each left sample once for all the rows; each
/// row's sums take the same additions in the same order as on its own.
fn match_scores_direct(
    left: &impl LumaSource,
    right: &impl LumaSource,
    grid: &Grid,
    d: i64,
    dys: &[i64],
) -> Vec<Option<f64>> {
    let (w, h) = (left.width() as i64, left.height() as i64);
    let gg = grid.g * grid.g;
    let mut cells = vec![Sums::default(); dys.len() * gg];
    for &(y, cy) in &grid.ys {
        for (j, c) in grid.cols.iter().enumerate() {
            for k in c.clone() {
                let x = grid.x0 + k * grid.step;
                if x - d < 0 || x - d >= w {
                    continue;
                }
                let a = left.at(x as usize, y as usize) as f64;
                for (v, &dy) in dys.iter().enumerate() {
                    let yr = y - dy;
                    if yr < 0 || yr >= h {
                        continue;
                    }
                    let b = right.at((x - d) as usize, yr as usize) as f64;
                    cells[v * gg + cy * grid.g + j].add(a, b);
                }
            }
        }
    }
    cells
        .chunks_exact(gg)
        .map(|cells| {
            let mut whole = Sums::default();
            cells.iter().for_each(|c| whole.merge(c));
            let whole = whole.ncc()?;
            let per_cell: Vec<f64> = cells.iter().filter_map(Sums::ncc).collect();
            if grid.g == 1 || per_cell.is_empty() {
                return Some(whole);
            }
            Some(per_cell.iter().sum::<f64>() / per_cell.len() as f64)
        })
        .collect()
}

/// The sub-pixel peak of `scores` (one per offset in `offsets`, consecutive whole pixels): the
/// offset of highest `rank(offset, score)`, then up its own correlation peak (while a neighbour
/// scores higher: the rank picks a peak, it does not move one), moved by the vertex of the parabola
/// through its score and its two neighbours' (within half a pixel). Returns the offset, its score
/// and its index; `None` where no offset scored.
fn peak(
    offsets: &[i64],
    scores: &[Option<f64>],
    rank: impl Fn(i64, f64) -> f64,
) -> Option<(f64, f64, usize)> {
    let (mut best, mut score) = scores
        .iter()
        .enumerate()
        .filter_map(|(i, s)| s.map(|s| (i, s)))
        .max_by(|a, b| rank(offsets[a.0], a.1).total_cmp(&rank(offsets[b.0], b.1)))?;
    loop {
        let higher = [best.checked_sub(1), Some(best + 1)]
            .into_iter()
            .flatten()
            .filter_map(|i| scores.get(i).copied().flatten().map(|s| (i, s)))
            .filter(|&(_, s)| s > score)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match higher {
            Some((i, s)) => (best, score) = (i, s),
            None => break,
        }
    }
    let mut v = offsets[best] as f64;
    if best > 0 && best + 1 < offsets.len() {
        if let (Some(a), Some(c)) = (scores[best - 1], scores[best + 1]) {
            v += parabola_vertex(a, score, c);
        }
    }
    Some((v, score, best))
}

/// The fewest offsets of one search a worker thread takes on at once (a few dozen microseconds).
const OFFSETS_PER_TASK: usize = 8;

/// Refine one detection's `(dx, dy)` (pixels of these images) by matching its left box in the
/// right eye; `None` keeps the network's values. `dx` is searched at the network's rounded `dy`;
/// then `dy` within `± dy_radius` rows at the best whole-pixel `dx`, and where a different row
/// matches better, `dx` once more at that row. This relies on the network's row being close enough
/// for the box to correlate there (neighbouring rows of real images are alike).
pub fn refine_disparity(
    left: &impl LumaSource,
    right: &impl LumaSource,
    b: &BBox,
    dx: f32,
    dy: f32,
    cfg: &RefineConfig,
) -> Option<Refined> {
    if !(dx.is_finite() && dy.is_finite() && b.is_valid()) {
        return None;
    }
    let (w, h) = (left.width() as i64, left.height() as i64);
    let x0 = (b.x0.round() as i64).max(0);
    let y0 = (b.y0.round() as i64).max(0);
    let x1 = (b.x1.round() as i64).min(w);
    let y1 = (b.y1.round() as i64).min(h);
    if x1 - x0 < 2 || y1 - y0 < 2 {
        return None;
    }
    let area = ((x1 - x0) * (y1 - y0)) as f64;
    let step = ((area / cfg.max_samples.max(1) as f64).sqrt().ceil() as usize).max(1);
    let r = cfg.radius(dx);
    let centre = dx.round() as i64;
    // Disparities are never negative: the right eye sees an object further left.
    let dxs: Vec<i64> = ((centre - r).max(0)..=(centre + r).max(0)).collect();
    if dxs.len() < 3 {
        return None;
    }
    // Cells only where each is at least `min_cell_side` pixels wide and tall.
    let side = (x1 - x0).min(y1 - y0) as usize;
    let g = if cfg.cells > 1 && side >= cfg.cells * cfg.min_cell_side.max(1) {
        cfg.cells
    } else {
        1
    };
    let grid = Grid::new((x0, y0, x1, y1), step, g);
    // The distance penalty ranks offsets within the radius; beyond it (the wide search) the
    // highest correlation wins, on every row searched.
    let pen = cfg.distance_penalty as f64 / r.max(1) as f64;
    let row = dy.round() as i64;
    // offsets along one row, each scored on the samples laid out for that row (spread over the
    // worker threads in runs of offsets, each with its own scratch cells)
    let along_x = |dxs: &[i64], row: i64, pen: f64| -> Option<(f64, f64, usize)> {
        let reach = dxs[0]..=*dxs.last().expect("offsets");
        let samples = Samples::new(left, right, &grid, row, reach);
        let scores: Vec<Option<f64>> = dxs
            .par_iter()
            .with_min_len(OFFSETS_PER_TASK)
            .map_init(
                || (vec![CellSums::default(); g * g], Vec::with_capacity(g)),
                |(cells, runs), &d| match_score(&samples, d, cells, runs),
            )
            .collect();
        peak(dxs, &scores, |d, s| s - pen * (d as f64 - dx as f64).abs())
    };
    let mut best = along_x(&dxs, row, pen);
    let (mut dxs, mut pen) = (dxs, pen);
    // The wide search: where nothing within the radius correlates well, look further along the row.
    let near = best.map_or(f64::NEG_INFINITY, |b| b.1);
    if near < cfg.wide_below as f64 && side >= cfg.wide_min_side {
        let lo = *dxs.last().expect("at least 3 offsets") + 1;
        let hi = (cfg.wide_max_fraction * w as f32).round() as i64;
        if hi >= lo + 2 {
            let wide: Vec<i64> = (lo..=hi).collect();
            if let Some(far) = along_x(&wide, row, 0.0) {
                if far.1 >= cfg.wide_accept as f64 && far.1 > near + cfg.wide_margin as f64 {
                    (best, dxs, pen) = (Some(far), wide, 0.0);
                }
            }
        }
    }
    let (mut fx, mut score, bi) = best?;
    let mut fy = dy as f64;
    if cfg.dy_radius > 0 {
        let dys: Vec<i64> = (row - cfg.dy_radius as i64..=row + cfg.dy_radius as i64).collect();
        let scores = match_scores_direct(left, right, &grid, dxs[bi], &dys);
        if let Some((vy, _, yi)) = peak(&dys, &scores, |_, s| s) {
            fy = vy;
            if dys[yi] != row {
                if let Some((vx, s, _)) = along_x(&dxs, dys[yi], pen) {
                    (fx, score) = (vx, s);
                }
            }
        }
    }
    if score <= cfg.min_correlation as f64 {
        return None;
    }
    Some(Refined {
        dx: fx as f32,
        dy: fy as f32,
        correlation: score as f32,
    })
}

/// Refine every detection of a pair in place (boxes and disparities in the pair's own pixels):
/// `dx` and `dy` become the matched values, the network's are kept in `dx_net` and `dy_net`, and
/// the right box is the left box moved by the new `(dx, dy)`.
pub fn refine_detections(pair: &StereoPair, dets: &mut [Detection], cfg: &RefineConfig) {
    refine_detections_with(pair, dets, &[], cfg);
}

/// [`refine_detections`] with other estimates of each detection's dx (`alternatives[i]` for
/// `dets[i]`; missing or empty: none), e.g. from a second network pass: the search runs from the
/// detection's own dx and from each alternative, and the match that correlates best wins (the
/// detection's own on a tie). `dx_net` is then the estimate the winning search started from.
pub fn refine_detections_with(
    pair: &StereoPair,
    dets: &mut [Detection],
    alternatives: &[Vec<f32>],
    cfg: &RefineConfig,
) {
    if !dets.iter().any(|d| d.score >= cfg.min_score) {
        return;
    }
    // each box's sampled pixels are converted to luma as its search reads them
    let (left, right) = (RgbLuma::new(&pair.left), RgbLuma::new(&pair.right));
    let (w, h) = (pair.width() as f32, pair.height() as f32);
    // Each detection is matched on its own: spread them over the worker threads.
    dets.par_iter_mut()
        .enumerate()
        .filter(|(_, d)| d.score >= cfg.min_score)
        .for_each(|(i, det)| {
            let seeds =
                std::iter::once(det.dx).chain(alternatives.get(i).into_iter().flatten().copied());
            let mut best: Option<(f32, Refined)> = None;
            for seed in seeds {
                if let Some(r) = refine_disparity(&left, &right, &det.left, seed, det.dy, cfg) {
                    if best.is_none_or(|(_, b)| r.correlation > b.correlation) {
                        best = Some((seed, r));
                    }
                }
            }
            let Some((seed, r)) = best else {
                return;
            };
            det.dx_net = Some(seed);
            det.dy_net = Some(det.dy);
            det.dx = r.dx;
            det.dy = r.dy;
            let rb = right_box_from_disparity(&det.left, r.dx, r.dy).clip(w, h);
            if rb.is_valid() {
                det.right = rb;
            }
        });
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{Rgb, RgbImage};

    /// A deterministic texture value at continuous `x` (linear interpolation between whole
    /// pixels), varying from pixel to pixel along a row and smoothly over rows (a cycle of 4
    /// rows), as the rows of a real image do.
    fn tex(seed: u32, x: f32, y: u32) -> f32 {
        let v = |xi: i64, yi: u32| {
            let mut s = (xi as u32)
                .wrapping_mul(2_654_435_761)
                .wrapping_add(yi.wrapping_mul(40_503))
                .wrapping_add(seed.wrapping_mul(97));
            s ^= s >> 13;
            s = s.wrapping_mul(1_274_126_177);
            (s >> 24) as f32
        };
        let row = |yi: u32| {
            let xf = x.floor();
            let t = x - xf;
            v(xf as i64, yi) * (1.0 - t) + v(xf as i64 + 1, yi) * t
        };
        let (ya, t) = (y / 4, (y % 4) as f32 / 4.0);
        row(ya) * (1.0 - t) + row(ya + 1) * t
    }

    /// A 200x80 pair: background texture at disparity 3, an object (x 60..140, y 20..70 in the
    /// left eye) with its own texture at disparity `d` (fractional).
    fn pair(d: f32) -> StereoPair {
        let (w, h) = (200u32, 80u32);
        let obj = |x: f32, y: u32| (60.0..140.0).contains(&x) && (20..70).contains(&y);
        let paint = |shift_obj: f32, shift_bg: f32| {
            RgbImage::from_fn(w, h, |x, y| {
                // Right eye: the pixel at x shows the left eye's point x + disparity.
                let xo = x as f32 + shift_obj;
                let v = if obj(xo, y) {
                    tex(1, xo, y)
                } else {
                    tex(2, x as f32 + shift_bg, y)
                };
                let g = v.round().clamp(0.0, 255.0) as u8;
                Rgb([g, g, g])
            })
        };
        StereoPair {
            left: paint(0.0, 0.0),
            right: paint(d, 3.0),
        }
    }

    fn det(dx: f32) -> Detection {
        Detection::from_disparity("car", 0.9, BBox::new(60.0, 20.0, 140.0, 70.0), dx, 0.0)
    }

    #[test]
    fn finds_the_true_disparity_from_an_estimate_several_pixels_off() {
        for (truth, estimate) in [(13.4f32, 9.0f32), (13.4, 18.0), (27.75, 22.0), (6.0, 2.5)] {
            let p = pair(truth);
            let mut dets = vec![det(estimate)];
            refine_detections(&p, &mut dets, &RefineConfig::default());
            let d = &dets[0];
            assert!(
                (d.dx - truth).abs() < 0.25,
                "truth {truth}, estimate {estimate}: refined {}",
                d.dx
            );
            assert_eq!(d.dx_net, Some(estimate));
            assert_eq!(d.dy_net, Some(0.0));
            assert!(d.dy.abs() < 0.25, "dy {}", d.dy);
            assert!(
                (d.left.x0 - d.right.x0 - d.dx).abs() < 1e-4,
                "right box follows dx"
            );
        }
    }

    #[test]
    fn an_estimate_beyond_the_radius_is_rescued_only_by_the_wide_search() {
        // Truth 30, estimate 10: radius 10 + 4 = 14 reaches 24 only.
        let p = pair(30.0);
        let l = Luma::from_rgb(&p.left);
        let r = Luma::from_rgb(&p.right);
        let b = BBox::new(60.0, 20.0, 140.0, 70.0);
        let narrow = RefineConfig {
            wide_below: 0.0,
            ..RefineConfig::default()
        };
        let got = refine_disparity(&l, &r, &b, 10.0, 0.0, &narrow).map(|r| r.dx);
        assert!(got.is_none_or(|d| (0.0..=24.0 + 0.5).contains(&d)));
        assert_eq!(RefineConfig::default().radius(10.0), 14);
        assert_eq!(RefineConfig::default().radius(0.0), 4);
        assert_eq!(RefineConfig::default().radius(100.0), 96);
        assert_eq!(RefineConfig::default().radius(40.0), 44);
        // Nothing in 0..=24 correlates 0.5, so the default looks on up to 200 / 4 = 50 and finds 30.
        let got = refine_disparity(&l, &r, &b, 10.0, 0.0, &RefineConfig::default()).expect("match");
        assert!((got.dx - 30.0).abs() < 0.25, "{got:?}");
        assert!(got.correlation > 0.9, "{got:?}");
        // Not beyond the quarter width: truth 60 stays out of reach.
        let far = pair(60.0);
        let (l, r) = (Luma::from_rgb(&far.left), Luma::from_rgb(&far.right));
        let got = refine_disparity(&l, &r, &b, 10.0, 0.0, &RefineConfig::default()).map(|r| r.dx);
        assert!(got.is_none_or(|d| d <= 50.5), "{got:?}");
    }

    #[test]
    fn an_alternative_estimate_is_taken_where_it_matches_better() {
        // Truth 30, own estimate 10, wide search off: the own search cannot reach 30.
        let p = pair(30.0);
        let narrow = RefineConfig {
            wide_below: 0.0,
            ..RefineConfig::default()
        };
        let mut alone = vec![det(10.0)];
        refine_detections(&p, &mut alone, &narrow);
        assert!(alone[0].dx < 24.5, "{:?}", alone[0]);
        // A second estimate of 27 (the other pass's) finds it, and is named as the start.
        let mut dets = vec![det(10.0), det(28.0)];
        refine_detections_with(&p, &mut dets, &[vec![27.0], vec![70.0]], &narrow);
        assert!((dets[0].dx - 30.0).abs() < 0.25, "{:?}", dets[0]);
        assert_eq!(dets[0].dx_net, Some(27.0));
        // An alternative that matches worse leaves the detection's own result.
        assert!((dets[1].dx - 30.0).abs() < 0.25, "{:?}", dets[1]);
        assert_eq!(dets[1].dx_net, Some(28.0));
    }

    #[test]
    fn boxes_under_wide_min_side_get_no_wide_search() {
        // A 10 x 10 px part of the object, truth 30, estimate 10 (radius reaches 24).
        let p = pair(30.0);
        let (l, r) = (Luma::from_rgb(&p.left), Luma::from_rgb(&p.right));
        let b = BBox::new(90.0, 40.0, 100.0, 50.0);
        let anywhere = RefineConfig {
            wide_min_side: 0,
            ..RefineConfig::default()
        };
        let got = refine_disparity(&l, &r, &b, 10.0, 0.0, &anywhere).expect("match");
        assert!((got.dx - 30.0).abs() < 0.25, "{got:?}");
        let twelve = RefineConfig {
            wide_min_side: 12,
            ..RefineConfig::default()
        };
        let got = refine_disparity(&l, &r, &b, 10.0, 0.0, &twelve);
        assert!(got.is_none_or(|g| g.dx < 24.5), "{got:?}");
    }

    #[test]
    fn the_rank_picks_a_peak_and_the_fit_climbs_to_its_top() {
        let offsets: Vec<i64> = (0..6).collect();
        let scores = [Some(0.1), Some(0.5), Some(0.9), Some(0.8), None, Some(0.95)];
        // A rank favouring offset 0 strongly picks offset 0, on the slope of the peak 0.1 -> 0.9,
        // not the 0.95 beyond the gap; the fit climbs to 0.9, its vertex between offsets 2 and 3.
        let (v, s, i) = peak(&offsets, &scores, |d, s| s - 1.0 * d as f64).expect("a peak");
        assert_eq!((i, s), (2, 0.9));
        assert!((v - 2.3).abs() < 1e-9, "{v}");
        // Without the rank the highest score wins (no neighbours on one side: no fit).
        assert_eq!(peak(&offsets, &scores, |_, s| s), Some((5.0, 0.95, 5)));
        assert_eq!(peak(&offsets, &[None; 6], |_, s| s), None);
    }

    #[test]
    fn a_match_far_from_the_estimate_must_correlate_better() {
        // A 30-px object (left x 200..230, y 20..70) at disparity 50, its right-eye copy slightly
        // noisy; an exact decoy copy at disparity 4. Estimate 48: radius 52 covers both.
        let (w, h) = (400u32, 80u32);
        let inside = |x: f32, y: u32| (200.0..230.0).contains(&x) && (20..70).contains(&y);
        let left = RgbImage::from_fn(w, h, |x, y| {
            let v = if inside(x as f32, y) {
                tex(1, x as f32, y)
            } else {
                tex(2, x as f32, y)
            };
            let g = v.round() as u8;
            Rgb([g, g, g])
        });
        let right = RgbImage::from_fn(w, h, |x, y| {
            let (t, d) = (x as f32 + 50.0, x as f32 + 4.0);
            let v = if inside(t, y) {
                0.75 * tex(1, t, y) + 0.25 * tex(5, t, y)
            } else if inside(d, y) {
                tex(1, d, y)
            } else {
                tex(2, x as f32 + 3.0, y)
            };
            let g = v.round() as u8;
            Rgb([g, g, g])
        });
        let (l, r) = (Luma::from_rgb(&left), Luma::from_rgb(&right));
        let b = BBox::new(200.0, 20.0, 230.0, 70.0);
        let plain = RefineConfig {
            distance_penalty: 0.0,
            ..RefineConfig::default()
        };
        let got = refine_disparity(&l, &r, &b, 48.0, 0.0, &plain).expect("match");
        assert!((got.dx - 4.0).abs() < 0.25, "highest correlation: {got:?}");
        let got = refine_disparity(&l, &r, &b, 48.0, 0.0, &RefineConfig::default()).expect("match");
        assert!((got.dx - 50.0).abs() < 0.25, "penalised: {got:?}");
        assert!(got.correlation < 0.99, "the noisy copy: {got:?}");
    }

    #[test]
    fn an_overestimate_is_searched_down_to_zero() {
        // Truth 6, estimate 26: the default radius 26 + 4 reaches 0; with fraction 0.5 the
        // search (26 +- 17) stops at 9.
        let p = pair(6.0);
        let l = Luma::from_rgb(&p.left);
        let r = Luma::from_rgb(&p.right);
        let b = BBox::new(60.0, 20.0, 140.0, 70.0);
        let cfg = RefineConfig::default();
        let got = refine_disparity(&l, &r, &b, 26.0, 0.0, &cfg).expect("a match");
        assert!((got.dx - 6.0).abs() < 0.25, "{got:?}");
        let half = RefineConfig {
            radius_fraction: 0.5,
            ..cfg
        };
        let got = refine_disparity(&l, &r, &b, 26.0, 0.0, &half).map(|r| r.dx);
        assert!(got.is_none_or(|d| d >= 9.0 - 0.5), "{got:?}");
    }

    #[test]
    fn flat_or_outside_boxes_keep_the_network_value() {
        let flat = StereoPair {
            left: RgbImage::from_pixel(100, 50, Rgb([90, 90, 90])),
            right: RgbImage::from_pixel(100, 50, Rgb([90, 90, 90])),
        };
        let mut dets = vec![det(7.0)];
        refine_detections(&flat, &mut dets, &RefineConfig::default());
        assert_eq!(dets[0].dx, 7.0);
        assert_eq!(dets[0].dx_net, None);

        let p = pair(10.0);
        let l = Luma::from_rgb(&p.left);
        let r = Luma::from_rgb(&p.right);
        let cfg = RefineConfig::default();
        let outside = BBox::new(300.0, 10.0, 340.0, 30.0);
        assert!(refine_disparity(&l, &r, &outside, 10.0, 0.0, &cfg).is_none());
        let sliver = BBox::new(50.0, 10.0, 51.0, 30.0);
        assert!(refine_disparity(&l, &r, &sliver, 10.0, 0.0, &cfg).is_none());
        let b = BBox::new(60.0, 20.0, 140.0, 70.0);
        assert!(refine_disparity(&l, &r, &b, f32::NAN, 0.0, &cfg).is_none());
    }

    #[test]
    fn a_vertical_offset_is_found_and_large_boxes_are_subsampled() {
        // Right eye 2 rows lower than the left: right = left - (dx, dy) gives dy = -2.
        let p = pair(12.0);
        let mut right = RgbImage::new(200, 80);
        for (x, y, px) in p.right.enumerate_pixels() {
            if y + 2 < 80 {
                right.put_pixel(x, y + 2, *px);
            }
        }
        let l = Luma::from_rgb(&p.left);
        let r = Luma::from_rgb(&right);
        let b = BBox::new(60.0, 20.0, 140.0, 70.0);
        let cfg = RefineConfig::default();
        // The network said dy = -1: one row off.
        let got = refine_disparity(&l, &r, &b, 15.0, -1.0, &cfg).expect("a match");
        assert!((got.dx - 12.0).abs() < 0.25, "{got:?}");
        assert!((got.dy + 2.0).abs() < 0.25, "{got:?}");
        assert!(got.correlation > 0.9, "{got:?}");
        // With the row search off, dy stays and dx is still found (one row off matches less well).
        let fixed = RefineConfig {
            dy_radius: 0,
            ..cfg
        };
        let got = refine_disparity(&l, &r, &b, 15.0, -2.0, &fixed).expect("a match");
        assert!((got.dx - 12.0).abs() < 0.25 && got.dy == -2.0, "{got:?}");
        // 4,000 box pixels compared on a grid of about 1,000: still the same answer.
        let sparse = RefineConfig {
            max_samples: 1000,
            ..cfg
        };
        let got = refine_disparity(&l, &r, &b, 15.0, -1.0, &sparse).expect("a match");
        assert!(
            (got.dx - 12.0).abs() < 0.25 && (got.dy + 2.0).abs() < 0.25,
            "{got:?}"
        );
    }

    #[test]
    fn a_nearer_high_contrast_post_over_one_side_does_not_decide() {
        // An object (x 60..140, y 20..70, disparity 12) whose right eighth is covered by a
        // nearer pale post (x 130..140, disparity 22) whose edge against the object is the
        // strongest contrast in the box.
        let (w, h) = (200u32, 80u32);
        let paint = |right: bool| {
            RgbImage::from_fn(w, h, |x, y| {
                let at = |d: f32| x as f32 + if right { d } else { 0.0 };
                let post = |xp: f32| (130.0..140.0).contains(&xp) && (20..70).contains(&y);
                let obj = |xo: f32| (60.0..140.0).contains(&xo) && (20..70).contains(&y);
                let v = if post(at(22.0)) {
                    220.0 + tex(3, at(22.0), y) / 16.0
                } else if obj(at(12.0)) {
                    80.0 + tex(1, at(12.0), y) / 3.0
                } else {
                    100.0 + tex(2, at(3.0), y) / 6.0
                };
                let g = v.round() as u8;
                Rgb([g, g, g])
            })
        };
        let l = Luma::from_rgb(&paint(false));
        let r = Luma::from_rgb(&paint(true));
        let b = BBox::new(60.0, 20.0, 140.0, 70.0);
        let cfg = RefineConfig::default();
        let got = refine_disparity(&l, &r, &b, 17.0, 0.0, &cfg).expect("a match");
        assert!((got.dx - 12.0).abs() < 0.3, "cells: {got:?}");
        // The whole box alone follows the post: this is what the cells are for.
        let whole = RefineConfig { cells: 1, ..cfg };
        let got = refine_disparity(&l, &r, &b, 17.0, 0.0, &whole).expect("a match");
        assert!((got.dx - 12.0).abs() > 3.0, "whole box: {got:?}");
    }

    #[test]
    fn the_lane_summed_score_equals_the_sample_by_sample_reference() {
        let p = pair(13.4);
        let (l, r) = (Luma::from_rgb(&p.left), Luma::from_rgb(&p.right));
        let mut worst = 0f64;
        let mut compared = 0;
        // boxes inside, at the left edge (offsets push samples out of the right eye) and at the
        // bottom (rows out of range); one cell and 3 x 3; every sample and every 2nd / 3rd
        for (b, step, g) in [
            ((60, 20, 140, 70), 1, 3),
            ((60, 20, 140, 70), 2, 3),
            ((0, 5, 37, 40), 1, 1),
            ((0, 5, 37, 40), 3, 3),
            ((150, 60, 200, 80), 1, 3),
            ((3, 0, 200, 80), 2, 3),
        ] {
            let grid = Grid::new(b, step, g);
            let mut cells = vec![CellSums::default(); g * g];
            let mut runs = Vec::new();
            // the row search's several rows in one pass give each row's own scores
            for d in [0i64, 13, 120] {
                let rows = [-3i64, 0, 2];
                let together = match_scores_direct(&l, &r, &grid, d, &rows);
                let alone = rows.map(|dy| match_score_direct(&l, &r, &grid, d, dy));
                assert_eq!(
                    together
                        .iter()
                        .map(|s| s.map(f64::to_bits))
                        .collect::<Vec<_>>(),
                    alone
                        .iter()
                        .map(|s| s.map(f64::to_bits))
                        .collect::<Vec<_>>(),
                    "box {b:?} d {d}"
                );
            }
            for dy in [-3i64, 0, 2] {
                let samples = Samples::new(&l, &r, &grid, dy, 0..=120);
                for d in [0i64, 3, 9, 13, 14, 40, 120] {
                    let want = match_score_direct(&l, &r, &grid, d, dy);
                    let got = match_score(&samples, d, &mut cells, &mut runs);
                    // laid out for this offset only: the columns it reaches suffice
                    let alone = Samples::new(&l, &r, &grid, dy, d..=d);
                    assert_eq!(
                        match_score(&alone, d, &mut cells, &mut runs).map(f64::to_bits),
                        got.map(f64::to_bits),
                        "box {b:?} d {d} dy {dy}"
                    );
                    assert_eq!(want.is_some(), got.is_some(), "box {b:?} d {d} dy {dy}");
                    if let (Some(a), Some(b)) = (want, got) {
                        worst = worst.max((a - b).abs());
                        compared += 1;
                    }
                }
            }
        }
        assert!(compared > 100, "{compared} scores compared");
        assert!(worst < 1e-5, "largest difference {worst:e}");
    }

    #[test]
    fn reading_luma_from_rgb_where_it_is_read_matches_the_converted_eyes() {
        // the pair moved down 2 rows in the right eye, the network one row off (dy -1)
        let p = pair(12.0);
        let mut right = RgbImage::new(200, 80);
        for (x, y, px) in p.right.enumerate_pixels() {
            if y + 2 < 80 {
                right.put_pixel(x, y + 2, *px);
            }
        }
        let shifted = StereoPair {
            left: p.left.clone(),
            right,
        };
        let (full_l, full_r) = (
            Luma::from_rgb(&shifted.left),
            Luma::from_rgb(&shifted.right),
        );
        let (rgb_l, rgb_r) = (RgbLuma::new(&shifted.left), RgbLuma::new(&shifted.right));
        let subsampled = RefineConfig {
            max_samples: 300,
            ..RefineConfig::default()
        };
        // a box well inside, one subsampled, one touching the top edge and one far off (the wide
        // search)
        for (b, dx, cfg) in [
            (
                BBox::new(60.0, 20.0, 140.0, 50.0),
                15.0,
                RefineConfig::default(),
            ),
            (BBox::new(30.0, 5.0, 190.0, 75.0), 14.0, subsampled),
            (
                BBox::new(70.0, 0.0, 120.0, 30.0),
                11.0,
                RefineConfig::default(),
            ),
            (
                BBox::new(60.0, 20.0, 140.0, 50.0),
                40.0,
                RefineConfig::default(),
            ),
        ] {
            let want = refine_disparity(&full_l, &full_r, &b, dx, -1.0, &cfg);
            let got = refine_disparity(&rgb_l, &rgb_r, &b, dx, -1.0, &cfg);
            assert!(want.is_some(), "{b:?}");
            assert_eq!(got, want, "{b:?}");
        }
        let mut d =
            Detection::from_disparity("car", 0.9, BBox::new(60.0, 20.0, 140.0, 50.0), 15.0, -1.0);
        let cfg = RefineConfig::default();
        let want = refine_disparity(&full_l, &full_r, &d.left, 15.0, -1.0, &cfg).expect("a match");
        refine_detections(&shifted, std::slice::from_mut(&mut d), &cfg);
        assert_eq!((d.dx, d.dy), (want.dx, want.dy));
        assert!((d.dy + 2.0).abs() < 0.25, "{d:?}");
    }
}
