//! Object disparity, exactly as section 2 of the paper defines it.
//!
//! Given an object's left box `[lx0, ly0, lx1, ly1]` and right box `[rx0, ry0, rx1, ry1]`, both in
//! per-eye coordinates (the right box is *not* offset by the stacked image's top half):
//!
//! ```text
//! if lx0 touches 0 or rx0 touches 0:        dx = lx1 - rx1   (left edge cuts the object: use its right side)
//! elif lx1 touches W or rx1 touches W:      dx = lx0 - rx0   (right edge cuts it: use its left side)
//! else:                                     dx = (lx0 + lx1)/2 - (rx0 + rx1)/2
//! ```
//! and the same for `dy` with the top (0) and bottom (H) edges. "Touches" means within
//! [`EdgeTolerance`] pixels of the edge (default 0.5 px), because annotated and predicted boxes are
//! rarely exactly on the edge. A left pixel `(x, y)` with disparity `(dx, dy)` matches the right pixel
//! `(x - dx, y - dy)`.

use crate::geometry::BBox;
use serde::{Deserialize, Serialize};

/// How close (in pixels) a box side must be to an image edge to count as touching it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EdgeTolerance(pub f32);

impl Default for EdgeTolerance {
    fn default() -> Self {
        EdgeTolerance(0.5)
    }
}

/// Which branch of the definition produced a component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Rule {
    /// A box touches the left (or top) edge: the far sides (`x1`/`y1`) were compared.
    NearEdge,
    /// A box touches the right (or bottom) edge: the near sides (`x0`/`y0`) were compared.
    FarEdge,
    /// No box touches the edge: the centres were compared.
    Centre,
}

/// The result of [`object_disparity`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObjectDisparity {
    pub dx: f32,
    pub dy: f32,
    pub x_rule: Rule,
    pub y_rule: Rule,
}

fn axis(l0: f32, l1: f32, r0: f32, r1: f32, size: f32, tol: f32) -> (f32, Rule) {
    if l0 <= tol || r0 <= tol {
        (l1 - r1, Rule::NearEdge)
    } else if l1 >= size - tol || r1 >= size - tol {
        (l0 - r0, Rule::FarEdge)
    } else {
        ((l0 + l1) / 2.0 - (r0 + r1) / 2.0, Rule::Centre)
    }
}

/// The object disparity of a left/right box pair in an eye of `eye_w x eye_h` pixels.
pub fn object_disparity(
    left: &BBox,
    right: &BBox,
    eye_w: f32,
    eye_h: f32,
    tol: EdgeTolerance,
) -> ObjectDisparity {
    let (dx, x_rule) = axis(left.x0, left.x1, right.x0, right.x1, eye_w, tol.0);
    let (dy, y_rule) = axis(left.y0, left.y1, right.y0, right.y1, eye_h, tol.0);
    ObjectDisparity {
        dx,
        dy,
        x_rule,
        y_rule,
    }
}

/// The right box implied by a left box and a disparity when no edge rule applies
/// (`right = left - (dx, dy)`), as the detector's decoder and the proposer use it.
pub fn right_box_from_disparity(left: &BBox, dx: f32, dy: f32) -> BBox {
    left.translate(-dx, -dy)
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: f32 = 100.0;
    const H: f32 = 50.0;

    fn od(l: [f32; 4], r: [f32; 4]) -> ObjectDisparity {
        object_disparity(&l.into(), &r.into(), W, H, EdgeTolerance::default())
    }

    #[test]
    fn centre_rule_both_axes() {
        // left centre (30, 20), right centre (22, 19)
        let d = od([20.0, 10.0, 40.0, 30.0], [12.0, 9.0, 32.0, 29.0]);
        assert_eq!((d.dx, d.dy), (8.0, 1.0));
        assert_eq!((d.x_rule, d.y_rule), (Rule::Centre, Rule::Centre));
        // unequal widths: centres (30) vs (24.5)
        let d = od([20.0, 10.0, 40.0, 30.0], [15.0, 10.0, 34.0, 30.0]);
        assert_eq!(d.dx, 5.5);
    }

    #[test]
    fn left_box_touching_left_edge_uses_right_sides() {
        // truncated by the left edge in the left eye: its right side moved from 25 to 15
        let d = od([0.0, 10.0, 25.0, 30.0], [0.0, 10.0, 15.0, 30.0]);
        assert_eq!(d.dx, 10.0);
        assert_eq!(d.x_rule, Rule::NearEdge);
        // within tolerance counts as touching
        let d = od([0.4, 10.0, 25.0, 30.0], [3.0, 10.0, 15.0, 30.0]);
        assert_eq!((d.dx, d.x_rule), (10.0, Rule::NearEdge));
        // just outside the tolerance does not
        let d = od([0.6, 10.0, 25.0, 30.0], [3.0, 10.0, 15.0, 30.0]);
        assert_eq!(d.x_rule, Rule::Centre);
        assert!((d.dx - (12.8 - 9.0)).abs() < 1e-5);
    }

    #[test]
    fn right_box_touching_left_edge_uses_right_sides() {
        let d = od([5.0, 10.0, 25.0, 30.0], [0.0, 10.0, 17.0, 30.0]);
        assert_eq!((d.dx, d.x_rule), (8.0, Rule::NearEdge));
    }

    #[test]
    fn right_edge_uses_left_sides() {
        // left box cut by the right edge
        let d = od([80.0, 10.0, 100.0, 30.0], [70.0, 10.0, 95.0, 30.0]);
        assert_eq!((d.dx, d.x_rule), (10.0, Rule::FarEdge));
        // right box touching the right edge (within tolerance)
        let d = od([80.0, 10.0, 96.0, 30.0], [74.0, 10.0, 99.7, 30.0]);
        assert_eq!((d.dx, d.x_rule), (6.0, Rule::FarEdge));
    }

    #[test]
    fn left_edge_has_priority_over_right_edge() {
        // a box spanning the whole width: the first branch of the definition wins
        let d = od([0.0, 10.0, 100.0, 30.0], [0.0, 10.0, 90.0, 30.0]);
        assert_eq!((d.dx, d.x_rule), (10.0, Rule::NearEdge));
    }

    #[test]
    fn vertical_edge_rules() {
        // top edge: compare bottoms
        let d = od([20.0, 0.0, 40.0, 20.0], [12.0, 0.0, 32.0, 18.0]);
        assert_eq!((d.dy, d.y_rule), (2.0, Rule::NearEdge));
        // right box touching the top edge
        let d = od([20.0, 3.0, 40.0, 20.0], [12.0, 0.2, 32.0, 21.0]);
        assert_eq!((d.dy, d.y_rule), (-1.0, Rule::NearEdge));
        // bottom edge: compare tops
        let d = od([20.0, 30.0, 40.0, 50.0], [12.0, 29.0, 32.0, 50.0]);
        assert_eq!((d.dy, d.y_rule), (1.0, Rule::FarEdge));
        // right box touching the bottom
        let d = od([20.0, 30.0, 40.0, 48.0], [12.0, 32.0, 32.0, 49.6]);
        assert_eq!((d.dy, d.y_rule), (-2.0, Rule::FarEdge));
    }

    #[test]
    fn configurable_tolerance() {
        let l: BBox = [2.0, 10.0, 25.0, 30.0].into();
        let r: BBox = [0.0, 10.0, 15.0, 30.0].into();
        let tight = object_disparity(&l, &r, W, H, EdgeTolerance(0.0));
        assert_eq!(tight.x_rule, Rule::NearEdge); // r touches exactly
        let l2: BBox = [2.0, 10.0, 25.0, 30.0].into();
        let r2: BBox = [1.5, 10.0, 15.0, 30.0].into();
        assert_eq!(
            object_disparity(&l2, &r2, W, H, EdgeTolerance(0.0)).x_rule,
            Rule::Centre
        );
        assert_eq!(
            object_disparity(&l2, &r2, W, H, EdgeTolerance(2.0)).x_rule,
            Rule::NearEdge
        );
    }

    #[test]
    fn right_box_from_disparity_inverts_centre_rule() {
        let l: BBox = [20.0, 10.0, 40.0, 30.0].into();
        let r = right_box_from_disparity(&l, 7.25, -1.0);
        let d = object_disparity(&l, &r, W, H, EdgeTolerance::default());
        assert_eq!((d.dx, d.dy), (7.25, -1.0));
    }
}
