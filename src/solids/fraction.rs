//! Fractions of segments and squares inside a level set, from the values at their ends / corners
//! (linear along edges), as in Bridson's book.

/// Fraction of the segment from `a` to `b` where φ < 0.
#[inline]
pub fn fraction_inside_segment(a: f32, b: f32) -> f32 {
    match (a < 0.0, b < 0.0) {
        (true, true) => 1.0,
        (true, false) => a / (a - b),
        (false, true) => b / (b - a),
        (false, false) => 0.0,
    }
}

/// Fraction of a square where φ < 0, from its corners in cyclic order.
pub fn fraction_inside_quad(c0: f32, c1: f32, c2: f32, c3: f32) -> f32 {
    let mut c = [c0, c1, c2, c3];
    let inside = c.iter().filter(|&&v| v < 0.0).count();
    let seg = fraction_inside_segment;
    match inside {
        0 => 0.0,
        4 => 1.0,
        1 => {
            while c[0] >= 0.0 {
                c.rotate_left(1);
            }
            0.5 * seg(c[0], c[1]) * seg(c[0], c[3])
        }
        3 => {
            while c[0] < 0.0 {
                c.rotate_left(1);
            }
            1.0 - 0.5 * (1.0 - seg(c[0], c[1])) * (1.0 - seg(c[0], c[3]))
        }
        _ => {
            while c[0] >= 0.0 || c[3] < 0.0 {
                c.rotate_left(1);
            }
            if c[1] < 0.0 {
                // Two adjacent corners inside: a trapezoid.
                0.5 * (seg(c[0], c[3]) + seg(c[1], c[2]))
            } else {
                // Opposite corners inside: decide the saddle by the centre value.
                let centre = 0.25 * (c[0] + c[1] + c[2] + c[3]);
                let corners = 0.5 * seg(c[0], c[1]) * seg(c[0], c[3])
                    + 0.5 * seg(c[2], c[1]) * seg(c[2], c[3]);
                if centre < 0.0 {
                    let outside = 0.5 * (1.0 - seg(c[1], c[0])) * (1.0 - seg(c[1], c[2]))
                        + 0.5 * (1.0 - seg(c[3], c[0])) * (1.0 - seg(c[3], c[2]));
                    1.0 - outside
                } else {
                    corners
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planar_cuts_give_exact_areas() {
        // φ = x - 0.3 on the unit square: 30 % inside.
        let f = |x: f32, _y: f32| x - 0.3;
        let q = fraction_inside_quad(f(0., 0.), f(1., 0.), f(1., 1.), f(0., 1.));
        assert!((q - 0.3).abs() < 1e-6);
        // φ = x + y - 0.5: a corner triangle of area 1/8.
        let g = |x: f32, y: f32| x + y - 0.5;
        let q = fraction_inside_quad(g(0., 0.), g(1., 0.), g(1., 1.), g(0., 1.));
        assert!((q - 0.125).abs() < 1e-6);
        // φ = x + y - 1.5: all but a corner triangle of area 1/8.
        let k = |x: f32, y: f32| x + y - 1.5;
        let q = fraction_inside_quad(k(0., 0.), k(1., 0.), k(1., 1.), k(0., 1.));
        assert!((q - 0.875).abs() < 1e-6);
        assert_eq!(fraction_inside_quad(-1., -1., -1., -1.), 1.0);
        assert_eq!(fraction_inside_quad(1., 1., 1., 1.), 0.0);
        assert!((fraction_inside_segment(-1.0, 3.0) - 0.25).abs() < 1e-7);
    }
}
