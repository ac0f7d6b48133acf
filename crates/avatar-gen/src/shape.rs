//! Implicit-surface building blocks: the avatar's skin, hair cap and body are modelled as smooth
//! blends of ellipsoids and capsules, then sampled by casting rays from a centre point.

use glam::Vec3;

pub fn smoothstep(edge0: f32, edge1: f32, x: f32) -> f32 {
    let t = ((x - edge0) / (edge1 - edge0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

pub fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// exp(−(d/radius)²): the falloff every localised deformation uses.
pub fn gauss(distance: f32, radius: f32) -> f32 {
    let x = distance / radius;
    (-x * x).exp()
}

/// Polynomial smooth minimum: a union whose seam is rounded over about `k` metres.
pub fn smin(a: f32, b: f32, k: f32) -> f32 {
    let h = (k - (a - b).abs()).max(0.0) / k;
    a.min(b) - h * h * k * 0.25
}

/// Smooth maximum (rounded intersection / subtraction).
pub fn smax(a: f32, b: f32, k: f32) -> f32 {
    -smin(-a, -b, k)
}

/// Approximate signed distance to an axis-aligned ellipsoid (exact on the surface).
pub fn ellipsoid(p: Vec3, centre: Vec3, radii: Vec3) -> f32 {
    let q = p - centre;
    let k0 = (q / radii).length();
    let k1 = (q / (radii * radii)).length();
    if k1 < 1e-12 {
        return -radii.min_element();
    }
    k0 * (k0 - 1.0) / k1
}

/// Signed distance to a capsule (segment `a`–`b` swept by a sphere whose radius varies linearly
/// from `ra` to `rb`; a cheap approximation of a rounded cone).
pub fn capsule(p: Vec3, a: Vec3, b: Vec3, ra: f32, rb: f32) -> f32 {
    let ab = b - a;
    let t = ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0);
    (p - (a + ab * t)).length() - lerp(ra, rb, t)
}

/// Unit outward normal of the level set of `field` at `p` (central differences).
pub fn gradient_normal(field: &impl Fn(Vec3) -> f32, p: Vec3) -> Vec3 {
    const H: f32 = 2e-4;
    let g = Vec3::new(
        field(p + Vec3::X * H) - field(p - Vec3::X * H),
        field(p + Vec3::Y * H) - field(p - Vec3::Y * H),
        field(p + Vec3::Z * H) - field(p - Vec3::Z * H),
    );
    g.normalize_or(Vec3::Y)
}

/// The outermost point where the ray `origin + t·dir` (t in 0..=reach) crosses the surface
/// `field = 0`: marching in from outside means a star-shaped sampling never picks an inner wall.
pub fn outer_crossing(field: &impl Fn(Vec3) -> f32, origin: Vec3, dir: Vec3, reach: f32) -> Vec3 {
    // The fields are approximate distances (blends and tapers stretch them by up to about 2),
    // so stepping a third of the value never jumps over a thin feature such as a lip.
    const MIN_STEP: f32 = 0.0004;
    let mut outside = reach;
    let mut t = reach;
    while t > 0.0 {
        let d = field(origin + dir * t);
        if d < 0.0 {
            let (mut inside, mut out) = (t, outside);
            for _ in 0..24 {
                let mid = 0.5 * (inside + out);
                if field(origin + dir * mid) < 0.0 {
                    inside = mid;
                } else {
                    out = mid;
                }
            }
            return origin + dir * (0.5 * (inside + out));
        }
        outside = t;
        t -= (d * 0.35).max(MIN_STEP);
    }
    origin
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outer_crossing_finds_the_outside_of_a_sphere() {
        let sphere = |p: Vec3| p.length() - 0.1;
        let hit = outer_crossing(&sphere, Vec3::ZERO, Vec3::X, 0.3);
        assert!((hit.x - 0.1).abs() < 1e-5, "{hit}");
        let n = gradient_normal(&sphere, hit);
        assert!((n - Vec3::X).length() < 1e-3);
    }

    #[test]
    fn ellipsoid_is_zero_on_its_surface() {
        let r = Vec3::new(0.1, 0.2, 0.3);
        for p in [Vec3::X * 0.1, Vec3::Y * 0.2, Vec3::Z * 0.3] {
            assert!(ellipsoid(p, Vec3::ZERO, r).abs() < 1e-6);
        }
        assert!(ellipsoid(Vec3::ZERO, Vec3::ZERO, r) < 0.0);
    }
}
