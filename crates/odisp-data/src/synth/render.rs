//! Rendering a [`Scene`] into both eyes, the exact dense disparity of the left eye, and the
//! annotation of every visible object.
//!
//! Every surface is defined in left-eye coordinates. The left eye samples a surface at `(x, y)`;
//! the right eye's pixel `(x, y)` sees the surface point `(x + d, y + dy_rig)`, where `d` is that
//! surface's disparity. So the right view of each surface is its left view shifted by exactly its
//! disparity, and the dense map holds the disparity of the front-most surface at each left pixel.

use super::scene::{PhotoMap, Scene, SceneKind, SceneObject, Sensor, Shape};
use super::texture::{fbm, grain, photo_sample, photos, value_noise};
use image::RgbImage;
use odisp_core::disparity::{object_disparity, EdgeTolerance};
use odisp_core::dispmap::DispMap;
use odisp_core::BBox;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Parts of a silhouette, for colouring.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Part {
    Body,
    Window,
    Wheel,
    Light,
    Plate,
    Skin,
    Shirt,
    Legs,
    Frame,
    /// A distractor's second colour (and a bumper's).
    Accent,
    /// A vehicle's front lamp.
    Headlight,
    /// A radiator grille: dark horizontal slats.
    Grille,
    Hair,
}

fn in_circle(u: f32, v: f32, cu: f32, cv: f32, r: f32, aspect: f32) -> bool {
    let du = (u - cu) * aspect;
    let dv = v - cv;
    du * du + dv * dv < r * r
}

/// Whether `(u, v)` lies within `half_width` (in box heights) of the segment from `a` to `b`
/// (normalised box coordinates); `aspect` is the box's width / height.
fn near_segment(
    u: f32,
    v: f32,
    a: (f32, f32),
    b: (f32, f32),
    half_width: f32,
    aspect: f32,
) -> bool {
    let (px, py) = (u * aspect, v);
    let (ax, ay, bx, by) = (a.0 * aspect, a.1, b.0 * aspect, b.1);
    let (dx, dy) = (bx - ax, by - ay);
    let t = (((px - ax) * dx + (py - ay) * dy) / (dx * dx + dy * dy).max(1e-12)).clamp(0.0, 1.0);
    let (ex, ey) = (px - ax - t * dx, py - ay - t * dy);
    ex * ex + ey * ey < half_width * half_width
}

/// Whether `u` lies in `lo..hi` or in its mirror image `1 - hi..1 - lo` (a pair of lamps, wheels).
fn pair(u: f32, lo: f32, hi: f32) -> bool {
    (lo..hi).contains(&u) || (1.0 - hi..1.0 - lo).contains(&u)
}

/// A car's wheel at centre `(cu, cv)`: the tyre, its rim inside.
fn wheel(u: f32, v: f32, cu: f32, cv: f32, r: f32, aspect: f32) -> Option<Part> {
    in_circle(u, v, cu, cv, r, aspect).then(|| {
        if in_circle(u, v, cu, cv, r * 0.45, aspect) {
            Part::Frame
        } else {
            Part::Wheel
        }
    })
}

/// The part of `shape` at normalised box coordinates `(u, v)` (0..1 each), if any.
/// `aspect` is the box's width / height, so circles stay round.
fn silhouette(shape: Shape, u: f32, v: f32, aspect: f32) -> Option<Part> {
    match shape {
        Shape::CarSide => {
            let r = 0.2;
            for cu in [r / aspect + 0.1, 1.0 - r / aspect - 0.1] {
                if let Some(p) = wheel(u, v, cu, 0.8, r, aspect) {
                    return Some(p);
                }
            }
            if (0.4..0.86).contains(&v) {
                if u < 0.035 && (0.45..0.55).contains(&v) {
                    return Some(Part::Light);
                }
                return Some(Part::Body);
            }
            if v < 0.42 {
                let t = 1.0 - v / 0.42;
                let (l, r) = (0.2 + 0.12 * t, 0.78 - 0.08 * t);
                if u >= l && u <= r {
                    let inner = u > l + 0.03 && u < r - 0.03 && v > 0.07 && (u - 0.5).abs() > 0.012;
                    return Some(if inner { Part::Window } else { Part::Body });
                }
            }
            None
        }
        Shape::CarRear => {
            if v >= 0.86 {
                if pair(u, 0.04, 0.2) {
                    return Some(Part::Wheel);
                }
                return None;
            }
            if v >= 0.4 {
                if (0.5..0.6).contains(&v) && pair(u, 0.05, 0.22) {
                    return Some(Part::Light);
                }
                if (0.66..0.76).contains(&v) && (0.38..0.62).contains(&u) {
                    return Some(Part::Plate);
                }
                return Some(Part::Body);
            }
            let t = 1.0 - v / 0.4;
            let (l, r) = (0.1 + 0.08 * t, 0.9 - 0.08 * t);
            if u >= l && u <= r {
                let inner = u > l + 0.04 && u < r - 0.04 && v > 0.08;
                return Some(if inner { Part::Window } else { Part::Body });
            }
            None
        }
        Shape::TruckSide => {
            let r = 0.14;
            for cu in [0.14, 0.3, 0.88] {
                if in_circle(u, v, cu, 1.0 - r, r, aspect) {
                    return Some(Part::Wheel);
                }
            }
            if u < 0.72 && v < 0.86 {
                return Some(Part::Body);
            }
            if u >= 0.74 && (0.3..0.86).contains(&v) {
                if (0.79..0.97).contains(&u) && (0.36..0.56).contains(&v) {
                    return Some(Part::Window);
                }
                return Some(Part::Shirt); // the cab, in the second colour
            }
            if (0.72..0.74).contains(&u) && (0.7..0.8).contains(&v) {
                return Some(Part::Frame);
            }
            None
        }
        Shape::TruckRear => {
            if v >= 0.9 {
                if pair(u, 0.05, 0.28) {
                    return Some(Part::Wheel);
                }
                return None;
            }
            if v > 0.8 && pair(u, 0.03, 0.15) {
                return Some(Part::Light);
            }
            if (u - 0.5).abs() < 0.01 && v < 0.8 {
                return Some(Part::Frame);
            }
            Some(Part::Body)
        }
        Shape::BusSide => {
            // two axles, a row of side windows under the roof, a door near the front
            let r = 0.11;
            for cu in [0.14, 0.8] {
                if in_circle(u, v, cu, 1.0 - r, r, aspect) {
                    return Some(Part::Wheel);
                }
            }
            if v >= 0.9 {
                return None;
            }
            if (0.12..0.45).contains(&v) && (0.03..0.97).contains(&u) {
                let k = (u * 9.0).fract();
                return Some(if k > 0.08 { Part::Window } else { Part::Body });
            }
            if (0.9..0.97).contains(&u) && (0.45..0.88).contains(&v) {
                return Some(Part::Frame); // the door
            }
            if (0.5..0.58).contains(&v) {
                return Some(Part::Shirt); // a band in the second colour
            }
            Some(Part::Body)
        }
        Shape::BusRear => {
            if v >= 0.92 {
                if pair(u, 0.06, 0.26) {
                    return Some(Part::Wheel);
                }
                return None;
            }
            if (0.08..0.42).contains(&v) && (0.08..0.92).contains(&u) {
                return Some(Part::Window);
            }
            if (0.74..0.84).contains(&v) && pair(u, 0.05, 0.17) {
                return Some(Part::Light);
            }
            if (0.62..0.7).contains(&v) && (0.38..0.62).contains(&u) {
                return Some(Part::Plate);
            }
            Some(Part::Body)
        }
        Shape::Pedestrian => {
            if in_circle(u, v, 0.5, 0.075, 0.075, aspect) {
                return Some(Part::Skin);
            }
            if (0.14..0.56).contains(&v) && (0.16..0.84).contains(&u) {
                return Some(Part::Shirt);
            }
            if (0.16..0.5).contains(&v) && (u < 0.15 || u > 0.85) {
                return Some(if v > 0.44 { Part::Skin } else { Part::Shirt });
            }
            if v >= 0.56 && ((0.2..0.46).contains(&u) || (0.54..0.8).contains(&u)) {
                return Some(Part::Legs);
            }
            None
        }
        Shape::Cyclist => {
            let r = 0.22;
            let (c1, c2) = (r / aspect, 1.0 - r / aspect);
            for cu in [c1, c2] {
                if in_circle(u, v, cu, 1.0 - r, r, aspect)
                    && !in_circle(u, v, cu, 1.0 - r, r - 0.035, aspect)
                {
                    return Some(Part::Wheel);
                }
            }
            if in_circle(u, v, 0.55, 0.07, 0.07, aspect) {
                return Some(Part::Skin);
            }
            if (0.15..0.5).contains(&v) && (0.42..0.66).contains(&u) {
                return Some(Part::Shirt);
            }
            if (0.5..0.78).contains(&v) && (0.46..0.58).contains(&u) {
                return Some(Part::Legs);
            }
            if (0.6..0.66).contains(&v) && u > c1 && u < c2 {
                return Some(Part::Frame);
            }
            if (0.3..0.36).contains(&v) && (0.62..0.8).contains(&u) {
                return Some(Part::Shirt); // arms to the handlebar
            }
            None
        }
        Shape::CarFront => {
            if v >= 0.88 {
                return pair(u, 0.05, 0.2).then_some(Part::Wheel);
            }
            if v >= 0.42 {
                if (0.5..0.6).contains(&v) && pair(u, 0.05, 0.24) {
                    return Some(Part::Headlight);
                }
                if (0.52..0.68).contains(&v) && (0.3..0.7).contains(&u) {
                    return Some(Part::Grille);
                }
                if (0.71..0.78).contains(&v) && (0.4..0.6).contains(&u) {
                    return Some(Part::Plate);
                }
                return Some(if v >= 0.8 { Part::Accent } else { Part::Body });
            }
            let t = 1.0 - v / 0.42;
            let (l, r) = (0.08 + 0.1 * t, 0.92 - 0.1 * t);
            if u >= l && u <= r {
                let inner = u > l + 0.04 && u < r - 0.04 && (0.08..0.38).contains(&v);
                return Some(if inner { Part::Window } else { Part::Body });
            }
            // the door mirrors
            ((0.3..0.38).contains(&v) && ((l - 0.07..l).contains(&u) || (r..r + 0.07).contains(&u)))
                .then_some(Part::Body)
        }
        Shape::CarOblique => {
            // the rear face on the first third of the box, the side on the rest
            let k = 0.32;
            if (k - 0.006..k + 0.006).contains(&u) && (0.4..0.86).contains(&v) {
                return Some(Part::Frame); // the corner between the two faces
            }
            if u < k {
                let uf = u / k;
                if v >= 0.86 {
                    return (0.06..0.24).contains(&uf).then_some(Part::Wheel);
                }
                if v >= 0.4 {
                    if (0.5..0.6).contains(&v) && (0.06..0.26).contains(&uf) {
                        return Some(Part::Light);
                    }
                    if (0.66..0.76).contains(&v) && (0.38..0.62).contains(&uf) {
                        return Some(Part::Plate);
                    }
                    return Some(Part::Body);
                }
                let t = 1.0 - v / 0.4;
                let l = 0.1 + 0.1 * t;
                if uf >= l {
                    let inner = uf > l + 0.05 && uf < 0.95 && v > 0.08;
                    return Some(if inner { Part::Window } else { Part::Body });
                }
                return None;
            }
            let us = (u - k) / (1.0 - k);
            let side_aspect = aspect * (1.0 - k);
            let r = 0.19;
            for cu in [r / side_aspect + 0.05, 1.0 - r / side_aspect - 0.1] {
                if let Some(p) = wheel(us, v, cu, 0.81, r, side_aspect) {
                    return Some(p);
                }
            }
            if (0.4..0.86).contains(&v) {
                if us > 0.965 && (0.45..0.55).contains(&v) {
                    return Some(Part::Headlight);
                }
                return Some(Part::Body);
            }
            let t = 1.0 - v / 0.42;
            let r = 0.74 - 0.12 * t;
            if us <= r {
                let inner = us > 0.02 && us < r - 0.03 && v > 0.07 && (us - 0.4).abs() > 0.012;
                return Some(if inner { Part::Window } else { Part::Body });
            }
            None
        }
        Shape::Van => {
            let r = 0.16;
            for cu in [r / aspect + 0.08, 1.0 - r / aspect - 0.1] {
                if let Some(p) = wheel(u, v, cu, 1.0 - r, r, aspect) {
                    return Some(p);
                }
            }
            if !(0.04..0.88).contains(&v) || (v < 0.1 && !(0.03..0.97).contains(&u)) {
                return None; // under the body, and the roof's rounded corners
            }
            if (0.12..0.42).contains(&v) && (0.04..0.96).contains(&u) {
                let k = (u * 4.0).fract();
                return Some(if k > 0.06 { Part::Window } else { Part::Body });
            }
            if (0.45..0.84).contains(&v) && (u - 0.55).abs() < 0.004 {
                return Some(Part::Frame); // the sliding door's seam
            }
            if u < 0.03 && (0.5..0.6).contains(&v) {
                return Some(Part::Light);
            }
            Some(Part::Body)
        }
        Shape::TruckFront => {
            if v >= 0.9 {
                return pair(u, 0.04, 0.22).then_some(Part::Wheel);
            }
            if v < 0.06 {
                // a roof fairing in the second colour, narrower than the cab
                return (0.1..0.9).contains(&u).then_some(Part::Shirt);
            }
            if (0.1..0.42).contains(&v) && (0.07..0.93).contains(&u) {
                return Some(if (u - 0.5).abs() < 0.012 {
                    Part::Body
                } else {
                    Part::Window
                });
            }
            if (0.64..0.74).contains(&v) && pair(u, 0.05, 0.18) {
                return Some(Part::Headlight);
            }
            if (0.5..0.76).contains(&v) && (0.22..0.78).contains(&u) {
                return Some(Part::Grille);
            }
            Some(if v >= 0.8 { Part::Accent } else { Part::Body })
        }
        Shape::Walker => {
            if in_circle(u, v, 0.5, 0.075, 0.075, aspect) {
                return Some(if v < 0.055 { Part::Hair } else { Part::Skin });
            }
            let hip = (0.5, 0.53);
            for foot in [(0.2, 0.965), (0.8, 0.965)] {
                if near_segment(u, v, hip, foot, 0.045, aspect) {
                    return Some(if v > 0.95 { Part::Wheel } else { Part::Legs });
                    // shoes
                }
            }
            if (0.15..0.55).contains(&v) && (0.33..0.67).contains(&u) {
                return Some(Part::Shirt);
            }
            let shoulder = (0.5, 0.19);
            for hand in [(0.84, 0.47), (0.18, 0.45)] {
                if near_segment(u, v, shoulder, hand, 0.035, aspect) {
                    let at_hand = near_segment(u, v, hand, hand, 0.04, aspect);
                    return Some(if at_hand { Part::Skin } else { Part::Shirt });
                }
            }
            None
        }
        Shape::Block => Some(if v < 0.16 {
            Part::Accent
        } else if (0.7..0.72).contains(&u) {
            Part::Frame
        } else {
            Part::Body
        }),
        Shape::Pole => (0.3..0.7).contains(&u).then_some(Part::Body),
        Shape::Panel => Some(Part::Body),
        Shape::Sofa => {
            // a rounded back over the seat, an arm on each side, cushions, short legs
            if v >= 0.92 {
                return pair(u, 0.04, 0.1).then_some(Part::Frame);
            }
            let arm = 0.17;
            let (du, dv) = ((u - 0.5) / 0.4, (v - 0.3) / 0.3);
            let back = (0.1..0.9).contains(&u) && v < 0.6 && (v >= 0.3 || du * du + dv * dv < 1.0);
            let side = u < arm || u > 1.0 - arm;
            let cu = if u < 0.5 { arm / 2.0 } else { 1.0 - arm / 2.0 };
            let arms = side
                && (0.32..0.92).contains(&v)
                && (v >= 0.4 || in_circle(u, v, cu, 0.4, arm * aspect / 2.0, aspect));
            if (0.55..0.72).contains(&v) && !side {
                // one seat cushion per 1.1 widths of height, up to three
                let n = (aspect / 1.1).round().clamp(1.0, 3.0);
                let k = ((u - arm) / (1.0 - 2.0 * arm) * n).fract();
                return Some(if k < 0.015 { Part::Frame } else { Part::Accent });
            }
            (back || arms || (0.6..0.92).contains(&v)).then_some(Part::Body)
        }
        Shape::FramedPicture => {
            // a border of even width (7 % of the height) around the photograph
            let (bu, bv) = (0.07 / aspect.max(0.2), 0.07);
            let border = u < bu || u > 1.0 - bu || v < bv || v > 1.0 - bv;
            Some(if border { Part::Frame } else { Part::Body })
        }
        Shape::Sign => {
            if v < 0.4 {
                // a round or square plate with a border
                let (du, dv) = ((u - 0.5) * aspect / 0.4, (v - 0.2) / 0.2);
                let r = du.abs().max(dv.abs());
                return (r < 1.0).then_some(if r < 0.8 { Part::Plate } else { Part::Body });
            }
            (0.45..0.55).contains(&u).then_some(Part::Frame)
        }
        Shape::Fence => {
            let rail = (0.1..0.18).contains(&v) || (0.55..0.63).contains(&v);
            let slat = (u * 14.0).fract() < 0.4;
            (rail || slat).then_some(if rail { Part::Accent } else { Part::Body })
        }
        Shape::Blob => {
            let (du, dv) = (u - 0.5, v - 0.5);
            (du * du + dv * dv < 0.25).then_some(Part::Body)
        }
        Shape::LoneWheel => {
            if in_circle(u, v, 0.5, 0.5, 0.5, aspect) {
                Some(if in_circle(u, v, 0.5, 0.5, 0.22, aspect) {
                    Part::Frame
                } else {
                    Part::Wheel
                })
            } else {
                None
            }
        }
        Shape::WindowRow => {
            let k = (u * 4.0).fract();
            Some(if k < 0.12 || !(0.1..0.9).contains(&v) {
                Part::Body
            } else {
                Part::Window
            })
        }
        Shape::Table => {
            if v < 0.15 {
                Some(Part::Body)
            } else if u < 0.08 || u > 0.92 {
                Some(Part::Accent)
            } else {
                None
            }
        }
    }
}

/// Object-local point `(x, y)` in left-eye pixels: its part and normalised coordinates.
fn object_hit(o: &SceneObject, x: f32, y: f32) -> Option<(Part, f32, f32)> {
    let b = &o.amodal;
    if x < b.x0 || x >= b.x1 || y < b.y0 || y >= b.y1 {
        return None;
    }
    let mut u = (x - b.x0) / b.width();
    let v = (y - b.y0) / b.height();
    if o.mirror {
        u = 1.0 - u;
    }
    silhouette(o.shape, u, v, b.width() / b.height()).map(|p| (p, u, v))
}

fn object_colour(o: &SceneObject, part: Part, u: f32, v: f32) -> [f32; 3] {
    if let (Shape::Panel, Some((pi, ox, oy, scale))) = (o.shape, o.photo) {
        return photo_sample(&photos()[pi], ox + u * scale, oy + v * scale * 0.6);
    }
    if let (Shape::FramedPicture, Some((pi, ox, oy, scale))) = (o.shape, o.photo) {
        return match part {
            Part::Frame => o.colour2,
            _ => photo_sample(&photos()[pi], ox + u * scale, oy + v * scale),
        };
    }
    let n = fbm(u * 9.0, v * 9.0, o.tex_seed);
    let shade = 0.8 + 0.4 * n;
    let base = match part {
        Part::Body => {
            if let Some((pi, ox, oy, scale)) = o.photo {
                let p = photo_sample(&photos()[pi], ox + u * scale, oy + v * scale * 0.6);
                return [0, 1, 2].map(|i| 0.5 * p[i] + 0.5 * o.colour[i] * shade);
            }
            o.colour.map(|c| c * (0.95 - 0.25 * v))
        }
        Part::Window => {
            let g = 40.0 + 60.0 * (1.0 - v) + 40.0 * value_noise(u * 3.0, v * 3.0, o.tex_seed ^ 3);
            [g * 0.8, g * 0.9, g * 1.1]
        }
        Part::Wheel => [22.0, 22.0, 24.0],
        Part::Frame => [150.0, 150.0, 150.0],
        Part::Light => [250.0, 60.0 + 150.0 * (o.tex_seed % 2) as f32, 40.0],
        Part::Plate => [235.0, 235.0, 220.0],
        Part::Skin => {
            [205.0, 160.0, 130.0].map(|c| c * (0.6 + 0.4 * (o.tex_seed % 3) as f32 / 2.0))
        }
        Part::Shirt | Part::Accent => o.colour2,
        Part::Legs => [40.0, 45.0, 70.0].map(|c| c * (0.7 + 0.6 * n)),
        Part::Headlight => [240.0, 238.0, 220.0],
        Part::Grille => {
            let slat = (v * 60.0).fract() < 0.5;
            [if slat { 28.0 } else { 70.0 }; 3]
        }
        Part::Hair => [45.0, 32.0, 24.0].map(|c| c * (0.5 + (o.tex_seed % 5) as f32 * 0.35)),
    };
    let c = base.map(|c| (c * shade).clamp(0.0, 255.0));
    if o.light == 0.0 {
        return c;
    }
    // side lighting: a ramp across the width, and a highlight along the upper body
    let lit = 1.0 + o.light * (2.0 * u - 1.0);
    let highlight = if matches!(part, Part::Body) && (0.44..0.5).contains(&v) {
        30.0 * o.light.abs() / 0.35
    } else {
        0.0
    };
    c.map(|c| (c * lit + highlight).clamp(0.0, 255.0))
}

/// The ground's colour `c` at left-eye column `x` and disparity `d`, darkened under the objects
/// that cast a shadow ([`SceneObject::shadow`]): from 0.6 m nearer than the object to 1.5 m behind
/// it, across its width, with edges softened over 0.25 m. In ground metres, so both eyes agree.
fn ground_shadow(c: [f32; 3], x: f32, d: f32, sc: &Scene) -> [f32; 3] {
    let half = sc.width as f32 / 2.0;
    let b = sc.baseline;
    let (wx, wz) = ((x - half) * b / d, sc.focal * b / d);
    let mut keep = 1.0f32;
    for o in sc.objects.iter().filter(|o| o.shadow > 0.0) {
        let (x0, x1) = (
            (o.amodal.x0 - half) * b / o.d,
            (o.amodal.x1 - half) * b / o.d,
        );
        let z = sc.focal * b / o.d;
        let across = ((wx - x0).min(x1 - wx) / 0.25).clamp(0.0, 1.0);
        let along = ((wz - (z - 0.6)).min(z + 1.5 - wz) / 0.25).clamp(0.0, 1.0);
        keep *= 1.0 - o.shadow * across * along;
    }
    if keep == 1.0 {
        c
    } else {
        c.map(|v| v * keep)
    }
}

/// What a sample point sees.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Surface {
    Sky,
    Wall,
    Ground,
    Object(usize),
}

fn sky_colour(x: f32, y: f32, sc: &Scene) -> [f32; 3] {
    let t = (y / sc.horizon.max(1.0)).clamp(0.0, 1.0);
    let cloud = fbm(x / 60.0, y / 25.0, sc.seed ^ 0x5c);
    let c = [90.0 + 110.0 * t, 140.0 + 80.0 * t, 220.0 + 25.0 * t];
    c.map(|v| v + (cloud - 0.5).max(0.0) * 120.0)
}

fn building_colour(x: f32, y: f32, sc: &Scene) -> Option<[f32; 3]> {
    let bw = sc.building_width;
    let k = ((x + sc.building_offset) / bw).floor();
    let hb = value_noise(k * 0.71, 0.5, sc.seed ^ 0xb0);
    let top = sc.wall_bottom() - sc.building_max * (0.25 + 0.75 * hb);
    if y < top {
        return None;
    }
    let kx = (x + sc.building_offset) - k * bw;
    let hue = value_noise(k * 1.37, 2.5, sc.seed ^ 0xb1);
    let s = sc.width as f32 / 640.0;
    let (wx, wy) = (9.0 * s, 12.0 * s);
    let window = (kx % wx) < wx * 0.55
        && ((y - top) % wy) < wy * 0.55
        && kx > wx * 0.5
        && kx < bw - wx * 0.5;
    if hue > 0.55 {
        let p = photo_sample(
            &photos()[(k as i64).rem_euclid(2) as usize],
            x * 1.3 + k * 77.0,
            y * 1.3,
        );
        let m = if window { 0.45 } else { 1.0 };
        return Some(p.map(|c| c * m));
    }
    let base = [
        120.0 + 100.0 * hue,
        100.0 + 60.0 * hue,
        80.0 + 40.0 * (1.0 - hue),
    ];
    let n = fbm(x / 8.0, y / 8.0, sc.seed ^ 0xb2);
    Some(if window {
        [50.0, 60.0, 75.0].map(|c| c + 50.0 * n)
    } else {
        base.map(|c| c * (0.75 + 0.4 * n))
    })
}

fn map_photo(m: &PhotoMap, x: f32, y: f32) -> [f32; 3] {
    photo_sample(
        &photos()[m.index],
        m.offset.0 + x * m.scale,
        m.offset.1 + y * m.scale,
    )
}

fn ground_colour(x: f32, d: f32, sc: &Scene) -> [f32; 3] {
    let wx = (x - sc.width as f32 / 2.0) * sc.baseline / d; // metres across
    let wz = sc.focal * sc.baseline / d + sc.ground_shift; // metres ahead of the first frame
    if let Some(floor) = &sc.floor {
        return map_photo(floor, wx, wz);
    }
    if sc.kind == SceneKind::ParkingLot {
        return lot_colour(wx, wz, sc);
    }
    let ax = wx.abs();
    let g = grain(wx * 20.0, wz * 8.0, sc.seed ^ 0x9a);
    let n = fbm(wx * 0.8, wz * 0.3, sc.seed ^ 0x9b);
    if ax < sc.road_half_width {
        let marking =
            (ax < 0.08 && (wz % 6.0) < 3.0) || ((ax - (sc.road_half_width - 0.3)).abs() < 0.1);
        if marking {
            return [225.0, 225.0, 215.0].map(|c| c * (0.9 + 0.1 * g));
        }
        let v = 75.0 + 40.0 * n + 18.0 * (g - 0.5);
        [v, v, v * 1.03]
    } else if ax < sc.road_half_width + 2.5 {
        let joint = (wz % 1.5) < 0.08 || ((ax - sc.road_half_width) % 1.5) < 0.08;
        let v = if joint { 90.0 } else { 150.0 + 40.0 * n };
        [v, v * 0.97, v * 0.92]
    } else {
        [60.0 + 50.0 * n, 110.0 + 60.0 * n, 40.0 + 30.0 * g]
    }
}

/// Plain asphalt with parking-bay lines, in ground metres.
fn lot_colour(wx: f32, wz: f32, sc: &Scene) -> [f32; 3] {
    let g = grain(wx * 20.0, wz * 8.0, sc.seed ^ 0x9c);
    let n = fbm(wx * 0.5, wz * 0.25, sc.seed ^ 0x9d);
    let bay = wx.rem_euclid(2.6) < 0.12 && wz.rem_euclid(11.0) < 5.0;
    let aisle = (wz.rem_euclid(11.0) - 5.0).abs() < 0.08;
    if bay || aisle {
        return [215.0, 215.0, 200.0].map(|c| c * (0.85 + 0.15 * g));
    }
    let v = 85.0 + 45.0 * n + 16.0 * (g - 0.5);
    [v, v * 0.99, v * 0.97]
}

/// Shade a sample of one eye. `right` selects the eye; `(x, y)` is the sample in that eye's pixels.
fn shade(sc: &Scene, right: bool, x: f32, y: f32) -> ([f32; 3], Surface, f32) {
    let yy = if right { y + sc.dy_rig } else { y };
    for (i, o) in sc.objects.iter().enumerate() {
        let xx = if right { x + o.d } else { x };
        if let Some((part, u, v)) = object_hit(o, xx, yy) {
            return (object_colour(o, part, u, v), Surface::Object(i), o.d);
        }
    }
    let dg = sc.ground_d(yy);
    if dg >= sc.d_wall {
        let xx = if right { x + dg } else { x };
        let c = ground_shadow(ground_colour(xx, dg, sc), xx, dg, sc);
        return (c, Surface::Ground, dg);
    }
    let xx = if right { x + sc.d_wall } else { x };
    if let Some(backdrop) = &sc.backdrop {
        return (map_photo(backdrop, xx, yy), Surface::Wall, sc.d_wall);
    }
    match building_colour(xx, yy, sc) {
        Some(c) => (c, Surface::Wall, sc.d_wall),
        None => (sky_colour(x, yy, sc), Surface::Sky, 0.0),
    }
}

/// The rendered scene before annotation.
pub struct Rendered {
    pub left: RgbImage,
    pub right: RgbImage,
    pub dense: DispMap,
    /// Per left pixel: index of the visible object, or -1.
    pub left_ids: Vec<i32>,
    /// Per right pixel: index of the visible object, or -1.
    pub right_ids: Vec<i32>,
    /// Per object: left pixels covered by its silhouette, occluded or not.
    pub amodal_pixels: Vec<usize>,
}

fn box_blur(img: &mut [[f32; 3]], w: usize, h: usize) {
    let src = img.to_vec();
    for y in 0..h {
        for x in 0..w {
            let mut acc = [0.0; 3];
            let mut n = 0.0;
            for yy in y.saturating_sub(1)..(y + 2).min(h) {
                for xx in x.saturating_sub(1)..(x + 2).min(w) {
                    let p = src[yy * w + xx];
                    acc[0] += p[0];
                    acc[1] += p[1];
                    acc[2] += p[2];
                    n += 1.0;
                }
            }
            img[y * w + x] = acc.map(|a| a / n);
        }
    }
}

/// Brightness factor of pixel `(x, y)` under the sensor's vignetting (1 at the centre).
fn vignette(sensor: &Sensor, x: usize, y: usize, w: usize, h: usize) -> f32 {
    if sensor.vignette <= 0.0 {
        return 1.0;
    }
    let u = (x as f32 + 0.5) / w as f32 * 2.0 - 1.0;
    let v = (y as f32 + 0.5) / h as f32 * 2.0 - 1.0;
    1.0 - sensor.vignette * (u * u + v * v) / 2.0
}

/// Greyscale and JPEG compression of one finished eye.
fn apply_sensor(img: &mut RgbImage, sensor: &Sensor, eye: usize) {
    if sensor.greyscale {
        for p in img.pixels_mut() {
            let l = (0.299 * p[0] as f32 + 0.587 * p[1] as f32 + 0.114 * p[2] as f32).round();
            let l = l.clamp(0.0, 255.0) as u8;
            *p = image::Rgb([l, l, l]);
        }
    }
    if let Some(q) = sensor.jpeg[eye] {
        let mut bytes = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, q);
        if img.write_with_encoder(enc).is_ok() {
            if let Ok(back) = image::load_from_memory_with_format(&bytes, image::ImageFormat::Jpeg)
            {
                let back = back.to_rgb8();
                if back.dimensions() == img.dimensions() {
                    *img = back;
                }
            }
        }
    }
}

/// Render both eyes with `ss x ss` supersampling, then the per-eye photometric differences.
pub fn render(sc: &Scene, ss: u32, rng: &mut ChaCha8Rng) -> Rendered {
    let (w, h) = (sc.width as usize, sc.height as usize);
    let mut dense = DispMap::new(sc.width, sc.height);
    let mut left_ids = vec![-1i32; w * h];
    let mut right_ids = vec![-1i32; w * h];
    let mut amodal_pixels = vec![0usize; sc.objects.len()];
    let ss = ss.max(1);
    let offs: Vec<f32> = (0..ss).map(|i| (i as f32 + 0.5) / ss as f32).collect();
    let mut eyes = [vec![[0f32; 3]; w * h], vec![[0f32; 3]; w * h]];
    for (e, buf) in eyes.iter_mut().enumerate() {
        let right = e == 1;
        for y in 0..h {
            for x in 0..w {
                let mut acc = [0f32; 3];
                // with an odd supersampling factor one sample is the pixel centre: keep what it saw
                let mut centre = None;
                for &oy in &offs {
                    for &ox in &offs {
                        let (c, surf, d) = shade(sc, right, x as f32 + ox, y as f32 + oy);
                        if ox == 0.5 && oy == 0.5 {
                            centre = Some((surf, d));
                        }
                        acc[0] += c[0];
                        acc[1] += c[1];
                        acc[2] += c[2];
                    }
                }
                let n = (ss * ss) as f32;
                buf[y * w + x] = acc.map(|a| a / n);
                if right {
                    let surf = centre.map_or_else(
                        || shade(sc, true, x as f32 + 0.5, y as f32 + 0.5).1,
                        |c| c.0,
                    );
                    if let Surface::Object(i) = surf {
                        right_ids[y * w + x] = i as i32;
                    }
                } else {
                    let (cx, cy) = (x as f32 + 0.5, y as f32 + 0.5);
                    let (surf, d) = centre.unwrap_or_else(|| {
                        let (_, surf, d) = shade(sc, false, cx, cy);
                        (surf, d)
                    });
                    dense.set(x as u32, y as u32, d);
                    if let Surface::Object(i) = surf {
                        left_ids[y * w + x] = i as i32;
                    }
                    for (i, o) in sc.objects.iter().enumerate() {
                        if object_hit(o, cx, cy).is_some() {
                            amodal_pixels[i] += 1;
                        }
                    }
                }
            }
        }
    }
    let ph = &sc.photometric;
    let mut out = Vec::with_capacity(2);
    for (e, mut buf) in eyes.into_iter().enumerate() {
        if ph.blur[e] {
            box_blur(&mut buf, w, h);
        }
        let mut img = RgbImage::new(sc.width, sc.height);
        for (i, p) in img.pixels_mut().enumerate() {
            let c = buf[i];
            let falloff = vignette(&sc.sensor, i % w, i / w, w, h);
            for k in 0..3 {
                // Box-Muller-free cheap gaussian: sum of uniforms
                let g: f32 = (0..3).map(|_| rng.gen::<f32>()).sum::<f32>() - 1.5;
                let v = c[k] * falloff * ph.gain[e] * ph.white_balance[e][k]
                    + ph.bias[e]
                    + g * 2.0 * ph.noise_sigma[e];
                p[k] = v.round().clamp(0.0, 255.0) as u8;
            }
        }
        apply_sensor(&mut img, &sc.sensor, e);
        out.push(img);
    }
    let right = out.pop().expect("two eyes");
    let left = out.pop().expect("two eyes");
    Rendered {
        left,
        right,
        dense,
        left_ids,
        right_ids,
        amodal_pixels,
    }
}

/// One annotated object of a rendered scene (per-eye coordinates).
#[derive(Debug, Clone)]
pub struct SynthObject {
    pub class: String,
    pub left: BBox,
    pub right: Option<BBox>,
    pub truncated: bool,
    pub difficult: bool,
    /// The object's true disparity (constant over its surface).
    pub d: f32,
    pub visible_pixels: usize,
    /// Visible share of the object's silhouette inside the left eye.
    pub visible_fraction: f32,
    /// Index of the object in the scene (the value of its pixels in `Rendered::left_ids`).
    pub index: usize,
}

/// Smallest number of visible left pixels for an object to be annotated.
pub const MIN_VISIBLE_PIXELS: usize = 12;

/// Smallest share of an object's visible left pixels whose match `(x - d, y - dy)` lies in the
/// right image that the right eye must see there too (not a nearer object) for the object to get a
/// right box. Below it (an object hidden in the right eye behind a nearer one) the right box would
/// frame the occluder, and the object's disparity cannot be read from the pair.
pub const MIN_RIGHT_VISIBLE_SHARE: f32 = 0.3;

/// How far (pixels) the paper's definition may give an object's disparity from its true one
/// before the object gets no right box (see [`annotate`]).
const DEFINITION_TOLERANCE: f32 = 0.5;

/// Annotate every visible object.
///
/// The left box is the visible part's extent in the left eye: where a side is the object's own
/// outline (or the image edge) it keeps the exact outline coordinate, where an occluder cuts it
/// it is the pixel boundary. The right box is where that same visible part lies in the right eye:
/// the left box shifted by the object's disparity, except that a side cut by an image edge in the
/// left eye takes the object's outline as the right eye sees it (the right eye sees more of an
/// object cut by the edge), clipped to the image. With these boxes the paper's definition gives the
/// object's true disparity, including its edge rules, except for an object cut by both sides (the
/// left eye's right edge and the right eye's left edge: the definition then compares two clipped
/// sides). Such an object, and one that the right eye sees less than [`MIN_RIGHT_VISIBLE_SHARE`]
/// of, gets no right box: it is annotated for detection, without a disparity.
pub fn annotate(sc: &Scene, r: &Rendered) -> Vec<SynthObject> {
    let (w, h) = (sc.width as usize, sc.height as usize);
    let (wf, hf) = (w as f32, h as f32);
    let n = sc.objects.len();
    // Per object: visible left pixels whose match lies in the right image, and those of them
    // that the right eye sees (not hidden there behind a nearer object).
    let mut matchable = vec![(0usize, 0usize); n];
    let mut pix = vec![(usize::MAX, usize::MAX, 0usize, 0usize, 0usize); n];
    for y in 0..h {
        for x in 0..w {
            let id = r.left_ids[y * w + x];
            if id >= 0 {
                let p = &mut pix[id as usize];
                p.0 = p.0.min(x);
                p.1 = p.1.min(y);
                p.2 = p.2.max(x + 1);
                p.3 = p.3.max(y + 1);
                p.4 += 1;
                let o = &sc.objects[id as usize];
                let xr = (x as f32 + 0.5 - o.d).floor();
                let yr = (y as f32 + 0.5 - sc.dy_rig).floor();
                if (0.0..wf).contains(&xr) && (0.0..hf).contains(&yr) {
                    let m = &mut matchable[id as usize];
                    m.0 += 1;
                    if r.right_ids[yr as usize * w + xr as usize] == id {
                        m.1 += 1;
                    }
                }
            }
        }
    }
    let mut out = Vec::new();
    for (i, o) in sc.objects.iter().enumerate() {
        let (px0, py0, px1, py1, count) = pix[i];
        if !o.labelled || count < MIN_VISIBLE_PIXELS {
            continue;
        }
        let a = o.amodal.clip(wf, hf);
        let pick = |p: f32, amodal: f32| if (p - amodal).abs() <= 1.5 { amodal } else { p };
        let left = BBox::new(
            pick(px0 as f32, a.x0),
            pick(py0 as f32, a.y0),
            pick(px1 as f32, a.x1),
            pick(py1 as f32, a.y1),
        );
        let tol = 0.5;
        let mut right = left.translate(-o.d, -sc.dy_rig);
        if left.x0 <= tol {
            right.x0 = o.amodal.x0 - o.d;
        }
        if left.x1 >= wf - tol {
            right.x1 = o.amodal.x1 - o.d;
        }
        if left.y0 <= tol {
            right.y0 = o.amodal.y0 - sc.dy_rig;
        }
        if left.y1 >= hf - tol {
            right.y1 = o.amodal.y1 - sc.dy_rig;
        }
        let right = right.clip(wf, hf);
        let seen_right = matchable[i].1 as f32 >= MIN_RIGHT_VISIBLE_SHARE * matchable[i].0 as f32;
        let defined = || {
            let od = object_disparity(&left, &right, wf, hf, EdgeTolerance::default());
            (od.dx - o.d).abs() <= DEFINITION_TOLERANCE
                && (od.dy - sc.dy_rig).abs() <= DEFINITION_TOLERANCE
        };
        let right = (right.width() >= 1.0 && right.height() >= 1.0 && seen_right && defined())
            .then_some(right);
        let truncated = o.amodal.x0 < -0.5
            || o.amodal.y0 < -0.5
            || o.amodal.x1 > wf + 0.5
            || o.amodal.y1 > hf + 0.5;
        let visible_fraction = count as f32 / r.amodal_pixels[i].max(1) as f32;
        out.push(SynthObject {
            class: o.class.clone(),
            left,
            right,
            truncated,
            difficult: visible_fraction < 0.3 || left.height() < 4.0,
            d: o.d,
            visible_pixels: count,
            visible_fraction,
            index: i,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::{sample_scene, SceneConfig, Shape};
    use crate::synth::SynthStyle;
    use rand::SeedableRng;

    /// A street scene with one car that casts a shadow, and nothing else in the way.
    fn scene_with_shadow(shadow: f32) -> Scene {
        let mut st = SynthStyle::street();
        st.shadows = 1.0;
        let cfg = SceneConfig {
            width: 320,
            height: 160,
            classes: vec!["car".into()],
            max_objects: 2,
            dy_max: 0.0,
            d_min: 8.0,
            d_max: 12.0,
            min_height: 6.0,
            style: st,
        };
        let mut sc = sample_scene(&cfg, &mut ChaCha8Rng::seed_from_u64(3));
        sc.objects.truncate(1);
        let o = &mut sc.objects[0];
        o.shape = Shape::CarRear;
        o.shadow = shadow;
        let (w, h) = (o.amodal.width(), o.amodal.height());
        let bottom = sc.horizon + sc.cam_h * o.d / sc.baseline;
        o.amodal = odisp_core::BBox::new(160.0 - w / 2.0, bottom - h, 160.0 + w / 2.0, bottom);
        sc
    }

    #[test]
    fn a_shadow_darkens_the_ground_in_front_of_its_object_and_both_eyes_see_it_alike() {
        let lit = scene_with_shadow(0.0);
        let sc = scene_with_shadow(0.5);
        let o = &sc.objects[0];
        let (cx, bottom) = (o.amodal.cx(), o.amodal.y1);
        // the ground 0.3 m nearer than the car, just under it: darker by half with the shadow,
        // the same colour in the right eye at the ground's disparity
        let z = sc.focal * sc.baseline / o.d;
        let y = sc.horizon + sc.cam_h * (sc.focal / (z - 0.3));
        assert!(
            y > bottom && y < 160.0,
            "row {y}, the car's bottom {bottom}"
        );
        let (left, surf, d) = shade(&sc, false, cx, y);
        assert_eq!(surf, Surface::Ground);
        let (plain, _, _) = shade(&lit, false, cx, y);
        for k in 0..3 {
            assert!(
                (left[k] - 0.5 * plain[k]).abs() < 1e-3,
                "{left:?} vs {plain:?}"
            );
        }
        let (right, surf_r, _) = shade(&sc, true, cx - d, y);
        assert_eq!(surf_r, Surface::Ground);
        assert_eq!(left, right);
        // far to the side of the car and far nearer than it, the ground is as lit
        for (x, y) in [(cx + 2.0 * o.amodal.width(), y), (cx, 159.5)] {
            assert_eq!(shade(&sc, false, x, y).0, shade(&lit, false, x, y).0);
        }
        // the object itself is drawn as before
        let yo = (o.amodal.y0 + o.amodal.y1) / 2.0;
        assert_eq!(shade(&sc, false, cx, yo).0, shade(&lit, false, cx, yo).0);
    }

    #[test]
    fn side_light_ramps_across_the_object() {
        let mut sc = scene_with_shadow(0.0);
        let flat = sc.objects[0].clone();
        sc.objects[0].light = 0.3;
        let o = &sc.objects[0];
        let at = |o: &SceneObject, u: f32| object_colour(o, Part::Body, u, 0.6);
        // brighter on the lit side, darker on the other, unchanged in the middle
        let (l, r, m) = (at(o, 0.05), at(o, 0.95), at(o, 0.5));
        let (fl, fr, fm) = (at(&flat, 0.05), at(&flat, 0.95), at(&flat, 0.5));
        assert!(
            l[0] < fl[0] && r[0] > fr[0].min(254.0),
            "{l:?} {r:?} vs {fl:?} {fr:?}"
        );
        assert_eq!(m, fm);
    }
}
