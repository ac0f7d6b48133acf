//! Perspective-n-Point and the RQ decomposition, as OpenCV's `cv2.solvePnP` (default
//! `SOLVEPNP_ITERATIVE`) and `cv2.RQDecomp3x3` compute them — what the thesis's tracker used.
//!
//! `solve_pnp` starts like OpenCV (a homography for flat point sets, a DLT otherwise) and then
//! minimises the reprojection error with Levenberg–Marquardt until it converges, so it lands on
//! the same minimum OpenCV's LM does.

use nalgebra::{DMatrix, Matrix3, Rotation3, SMatrix, SVector, Vector3};

use crate::geometry::Point;

/// Pinhole intrinsics, pixels, no distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// Object → camera transform: `x_cam = R(rvec) · x + tvec`, `rvec` a Rodrigues vector.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpPose {
    pub rvec: Vector3<f64>,
    pub tvec: Vector3<f64>,
}

impl PnpPose {
    pub fn rotation(&self) -> Rotation3<f64> {
        Rotation3::from_scaled_axis(self.rvec)
    }
}

/// The pose that best projects `object` points onto `image` points (≥ 4 points; ≥ 6 when they
/// are not coplanar). `None` for degenerate input.
pub fn solve_pnp(object: &[Point], image: &[[f64; 2]], k: &Intrinsics) -> Option<PnpPose> {
    if object.len() != image.len() || object.len() < 4 {
        return None;
    }
    let normalized: Vec<[f64; 2]> = image
        .iter()
        .map(|p| [(p[0] - k.cx) / k.fx, (p[1] - k.cy) / k.fy])
        .collect();
    let (rotation, translation) = initial_pose(object, &normalized)?;
    let pose = refine(object, &normalized, rotation, translation);
    let pose = PnpPose {
        rvec: pose.0.scaled_axis(),
        tvec: pose.1,
    };
    (pose
        .rvec
        .iter()
        .chain(pose.tvec.iter())
        .all(|v| v.is_finite()))
    .then_some(pose)
}

fn initial_pose(object: &[Point], image: &[[f64; 2]]) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    let n = object.len() as f64;
    let mean = object.iter().sum::<Point>() / n;
    let mut covariance = Matrix3::zeros();
    for p in object {
        covariance += (p - mean) * (p - mean).transpose();
    }
    let svd = covariance.svd(false, true);
    let mut order: Vec<usize> = (0..3).collect();
    order.sort_by(|&a, &b| svd.singular_values[b].total_cmp(&svd.singular_values[a]));
    let w = |i: usize| svd.singular_values[order[i]];
    // OpenCV's planarity test.
    if w(2) / w(1) < 1e-3 {
        let v_t = svd.v_t?;
        let mut plane =
            Matrix3::from_rows(&[v_t.row(order[0]), v_t.row(order[1]), v_t.row(order[2])]);
        if plane.determinant() < 0.0 {
            plane.row_mut(2).neg_mut();
        }
        planar_pose(object, image, &plane, &mean)
    } else if object.len() >= 6 {
        dlt_pose(object, image)
    } else {
        None
    }
}

/// Nearest rotation to `m` (SVD), and the factor `m` was scaled by.
fn orthonormalize(m: &Matrix3<f64>) -> (Rotation3<f64>, f64) {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        r = -r;
    }
    (
        Rotation3::from_matrix_unchecked(r),
        svd.singular_values.mean(),
    )
}

fn planar_pose(
    object: &[Point],
    image: &[[f64; 2]],
    plane: &Matrix3<f64>,
    mean: &Point,
) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    let flat: Vec<Point> = object.iter().map(|p| plane * (p - mean)).collect();
    // DLT homography flat (x, y) → normalized image points.
    let mut a = DMatrix::zeros(2 * flat.len(), 9);
    for (i, (p, m)) in flat.iter().zip(image).enumerate() {
        let (x, y, u, v) = (p.x, p.y, m[0], m[1]);
        let rows = [
            [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, -u],
            [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, -v],
        ];
        for (r, row) in rows.iter().enumerate() {
            for (c, value) in row.iter().enumerate() {
                a[(2 * i + r, c)] = *value;
            }
        }
    }
    let h = smallest_right_singular_vector(&a)?;
    let mut hm = Matrix3::from_row_slice(h.as_slice());
    let h1 = hm.column(0).into_owned();
    let h2 = hm.column(1).into_owned();
    let scale = 2.0 / (h1.norm() + h2.norm());
    if hm[(2, 2)] * scale < 0.0 {
        hm = -hm; // the plane must lie in front of the camera
    }
    let (c1, c2) = (hm.column(0).normalize(), hm.column(1).normalize());
    let t = hm.column(2) * scale;
    let (rotation, _) = orthonormalize(&Matrix3::from_columns(&[c1, c2, c1.cross(&c2)]));
    let plane = Rotation3::from_matrix_unchecked(*plane);
    let total = rotation * plane;
    Some((total, t - total * mean))
}

fn dlt_pose(object: &[Point], image: &[[f64; 2]]) -> Option<(Rotation3<f64>, Vector3<f64>)> {
    let mut a = DMatrix::zeros(2 * object.len(), 12);
    for (i, (p, m)) in object.iter().zip(image).enumerate() {
        let x = [p.x, p.y, p.z, 1.0];
        for c in 0..4 {
            a[(2 * i, c)] = x[c];
            a[(2 * i, 8 + c)] = -m[0] * x[c];
            a[(2 * i + 1, 4 + c)] = x[c];
            a[(2 * i + 1, 8 + c)] = -m[1] * x[c];
        }
    }
    let p = smallest_right_singular_vector(&a)?;
    let mut m = Matrix3::new(p[0], p[1], p[2], p[4], p[5], p[6], p[8], p[9], p[10]);
    let mut t = Vector3::new(p[3], p[7], p[11]);
    if m.determinant() < 0.0 {
        m = -m;
        t = -t;
    }
    let (rotation, scale) = orthonormalize(&m);
    Some((rotation, t / scale))
}

fn smallest_right_singular_vector(a: &DMatrix<f64>) -> Option<Vec<f64>> {
    // Eigenvector of AᵀA with the smallest eigenvalue (A has more rows than columns).
    let ata = a.transpose() * a;
    let eigen = ata.symmetric_eigen();
    let (index, _) = eigen
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    Some(eigen.eigenvectors.column(index).iter().copied().collect())
}

/// Levenberg–Marquardt on the reprojection error (in normalized image units, which only rescales
/// OpenCV's pixel error by the focal length).
fn refine(
    object: &[Point],
    image: &[[f64; 2]],
    mut rotation: Rotation3<f64>,
    mut translation: Vector3<f64>,
) -> (Rotation3<f64>, Vector3<f64>) {
    let cost = |r: &Rotation3<f64>, t: &Vector3<f64>| -> f64 {
        object
            .iter()
            .zip(image)
            .map(|(p, m)| {
                let c = r * p + t;
                (c.x / c.z - m[0]).powi(2) + (c.y / c.z - m[1]).powi(2)
            })
            .sum()
    };
    let mut lambda = 1e-3;
    let mut current = cost(&rotation, &translation);
    for _ in 0..200 {
        let mut jtj = SMatrix::<f64, 6, 6>::zeros();
        let mut jtr = SVector::<f64, 6>::zeros();
        for (p, m) in object.iter().zip(image) {
            let rp = rotation * p;
            let c = rp + translation;
            let (iz, x, y) = (1.0 / c.z, c.x / c.z, c.y / c.z);
            // d(projection)/d(camera point), then chain to a left rotation increment and t.
            let dproj = SMatrix::<f64, 2, 3>::new(iz, 0.0, -x * iz, 0.0, iz, -y * iz);
            let skew = -rp.cross_matrix();
            let mut j = SMatrix::<f64, 2, 6>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&(dproj * skew));
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&dproj);
            let r = nalgebra::Vector2::new(x - m[0], y - m[1]);
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let mut accepted = false;
        for _ in 0..20 {
            let mut damped = jtj;
            for i in 0..6 {
                damped[(i, i)] *= 1.0 + lambda;
            }
            let Some(step) = damped.lu().solve(&(-jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let r = Rotation3::from_scaled_axis(step.fixed_rows::<3>(0).into_owned()) * rotation;
            let t = translation + step.fixed_rows::<3>(3);
            let next = cost(&r, &t);
            if next <= current {
                let converged = step.norm() < 1e-15 * (1.0 + translation.norm())
                    || current - next <= 1e-20 * current.max(1e-300);
                rotation = r;
                translation = t;
                current = next;
                lambda = (lambda / 10.0).max(1e-12);
                accepted = true;
                if converged {
                    return (rotation, translation);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    (rotation, translation)
}

/// `cv2.RQDecomp3x3`'s Euler angles (degrees): the Givens rotations about x, y and z that reduce
/// `m` to upper-triangular form, with OpenCV's sign conventions.
pub fn rq_decomp3x3_angles(m: &Matrix3<f64>) -> [f64; 3] {
    let givens = |c: f64, s: f64| {
        let norm = c.hypot(s);
        if norm > 0.0 {
            (c / norm, s / norm)
        } else {
            (1.0, 0.0)
        }
    };
    // Qx = [1 0 0; 0 c s; 0 -s c]
    let (c, s) = givens(m[(2, 2)], m[(2, 1)]);
    let mut qx = Matrix3::new(1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c);
    let r = m * qx;
    // Qy = [c 0 -s; 0 1 0; s 0 c]
    let (c, s) = givens(r[(2, 2)], -r[(2, 0)]);
    let mut qy = Matrix3::new(c, 0.0, -s, 0.0, 1.0, 0.0, s, 0.0, c);
    let r2 = r * qy;
    // Qz = [c s 0; -s c 0; 0 0 1]
    let (c, s) = givens(r2[(1, 1)], r2[(1, 0)]);
    let mut qz = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
    let upper = r2 * qz;
    // OpenCV's disambiguation: the first two diagonal entries of R positive.
    if upper[(0, 0)] < 0.0 {
        if upper[(1, 1)] < 0.0 {
            for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                qz[(i, j)] *= -1.0;
            }
        } else {
            qz.transpose_mut();
            for (i, j) in [(0, 0), (0, 2), (2, 0), (2, 2)] {
                qy[(i, j)] *= -1.0;
            }
        }
    } else if upper[(1, 1)] < 0.0 {
        qz.transpose_mut();
        qy.transpose_mut();
        for (i, j) in [(1, 1), (1, 2), (2, 1), (2, 2)] {
            qx[(i, j)] *= -1.0;
        }
    }
    let angle = |cos: f64, sign_of: f64| {
        cos.clamp(-1.0, 1.0).acos().to_degrees() * if sign_of >= 0.0 { 1.0 } else { -1.0 }
    };
    [
        angle(qx[(1, 1)], qx[(1, 2)]),
        angle(qy[(0, 0)], qy[(2, 0)]),
        angle(qz[(0, 0)], qz[(0, 1)]),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::from_euler;

    #[test]
    fn recovers_a_known_pose() {
        let k = Intrinsics {
            fx: 640.0,
            fy: 640.0,
            cx: 320.0,
            cy: 240.0,
        };
        let object = vec![
            Point::new(-45.0, -30.0, -20.0),
            Point::new(45.0, -30.0, -20.0),
            Point::new(0.0, 0.0, 10.0),
            Point::new(-25.0, 35.0, -10.0),
            Point::new(25.0, 35.0, -10.0),
            Point::new(0.0, 65.0, -15.0),
        ];
        let truth = from_euler(0.3, -0.2, 0.1);
        let t = Vector3::new(10.0, -5.0, 500.0);
        let image: Vec<[f64; 2]> = object
            .iter()
            .map(|p| {
                let c = truth * p + t;
                [k.fx * c.x / c.z + k.cx, k.fy * c.y / c.z + k.cy]
            })
            .collect();
        let pose = solve_pnp(&object, &image, &k).expect("pose");
        assert!((pose.rotation().matrix() - truth.matrix()).norm() < 1e-9);
        assert!((pose.tvec - t).norm() < 1e-6);
    }

    #[test]
    fn rq_angles_of_elementary_rotations() {
        let rx = Rotation3::from_axis_angle(&Vector3::x_axis(), 0.3);
        let [x, y, z] = rq_decomp3x3_angles(rx.matrix());
        assert!((x - 0.3f64.to_degrees()).abs() < 1e-9 && y.abs() < 1e-9 && z.abs() < 1e-9);
        let ry = Rotation3::from_axis_angle(&Vector3::y_axis(), -0.4);
        let [x, y, _] = rq_decomp3x3_angles(ry.matrix());
        assert!(
            x.abs() < 1e-9 && (y + 0.4f64.to_degrees()).abs() < 1e-9,
            "{x} {y}"
        );
        // cv2.RQDecomp3x3(cv2.Rodrigues((0.3, -0.5, 0.2))) = (15.5807…, −29.8672…, 7.6151…).
        let r = Rotation3::from_scaled_axis(Vector3::new(0.3, -0.5, 0.2));
        let got = rq_decomp3x3_angles(r.matrix());
        let want = [15.580708767458876, -29.8672098807891, 7.615105196509773];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-9, "{got:?}");
        }
    }
}
