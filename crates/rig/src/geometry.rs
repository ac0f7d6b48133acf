//! Camera model, rigid fitting and Euler angles.
//!
//! # Frames
//! Landmarks arrive as MediaPipe gives them: `x`, `y` in image pixels, `z` the depth relative to
//! the face in the same scale as `x` (negative = towards the camera). [`back_project`] turns them
//! into 3-D points in the **head axes** of the wire format (+X the subject's left = image right,
//! +Y up, +Z towards the camera) with a pinhole camera whose focal length is the image width and
//! whose principal point is the image centre.
//!
//! MediaPipe's landmark model sees a crop around the face and predicts its depth along the line
//! of sight to the face. So each landmark is placed on its own pixel ray, at the distance of the
//! face centre plus its relative depth. A face at the edge of the picture that looks straight
//! ahead (parallel to the optical axis) then gets yaw 0, not the angle at which the camera sees it.
//! Units are pixels at the face's distance; the rigid fit's scale turns them into metres.

use nalgebra::{Matrix3, Rotation3, Vector3};

/// A 3-D point, f64 for the fits.
pub type Point = Vector3<f64>;

/// Focal length and principal point for an image (focal length = image width, as the thesis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub focal: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Camera {
    pub fn for_image(width: u32, height: u32) -> Self {
        Camera {
            focal: width as f64,
            cx: width as f64 / 2.0,
            cy: height as f64 / 2.0,
        }
    }

    /// Distance (in pixels) from the camera to the face centre, seen at pixel `(u, v)`.
    fn distance_to(&self, u: f64, v: f64) -> f64 {
        Vector3::new(u - self.cx, v - self.cy, self.focal).norm()
    }
}

/// Mean image position of the `centre` landmarks: the face centre the depths are relative to.
fn image_centre(landmarks: &[[f32; 3]], centre: &[usize]) -> (f64, f64) {
    let n = centre.len() as f64;
    let (u, v) = centre.iter().fold((0.0, 0.0), |(u, v), &i| {
        (u + landmarks[i][0] as f64, v + landmarks[i][1] as f64)
    });
    (u / n, v / n)
}

/// Landmarks (pixels, relative depth) → 3-D points in head axes (see the module docs).
pub fn back_project(landmarks: &[[f32; 3]], camera: &Camera, centre: &[usize]) -> Vec<Point> {
    let (uc, vc) = image_centre(landmarks, centre);
    let distance = camera.distance_to(uc, vc);
    landmarks
        .iter()
        .map(|&[u, v, z]| {
            let ray =
                Vector3::new(u as f64 - camera.cx, v as f64 - camera.cy, camera.focal).normalize();
            let p = ray * (distance + z as f64);
            // Camera axes (x right, y down, z forward) → head axes (x right, y up, z backward).
            Point::new(p.x, -p.y, -p.z)
        })
        .collect()
}

/// The inverse of [`back_project`]: 3-D points in head axes → landmarks in MediaPipe's format.
/// Used to synthesise faces at known poses.
pub fn project(points: &[Point], camera: &Camera, centre: &[usize]) -> Vec<[f32; 3]> {
    let camera_frame: Vec<Point> = points.iter().map(|p| Point::new(p.x, -p.y, -p.z)).collect();
    let mut landmarks: Vec<[f32; 3]> = camera_frame
        .iter()
        .map(|p| {
            [
                (camera.focal * p.x / p.z + camera.cx) as f32,
                (camera.focal * p.y / p.z + camera.cy) as f32,
                0.0,
            ]
        })
        .collect();
    let (uc, vc) = image_centre(&landmarks, centre);
    let distance = camera.distance_to(uc, vc);
    for (l, p) in landmarks.iter_mut().zip(&camera_frame) {
        l[2] = (p.norm() - distance) as f32;
    }
    landmarks
}

/// `target ≈ scale · rotation · source + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    pub scale: f64,
    pub rotation: Rotation3<f64>,
    pub translation: Point,
}

impl Similarity {
    pub fn apply(&self, p: &Point) -> Point {
        self.scale * (self.rotation * p) + self.translation
    }

    /// Maps a target-side point back into the source's frame.
    pub fn invert(&self, p: &Point) -> Point {
        self.rotation.inverse() * (p - self.translation) / self.scale
    }
}

/// Weighted least-squares similarity (Umeyama 1991, via SVD): the scale, rotation and
/// translation that map `source` onto `target`.
pub fn umeyama(source: &[Point], target: &[Point], weights: &[f64]) -> Similarity {
    let total: f64 = weights.iter().sum();
    let mean = |points: &[Point]| {
        points
            .iter()
            .zip(weights)
            .fold(Point::zeros(), |acc, (p, w)| acc + p * *w)
            / total
    };
    let (ms, mt) = (mean(source), mean(target));
    let mut covariance = Matrix3::zeros();
    let mut source_variance = 0.0;
    for ((s, t), w) in source.iter().zip(target).zip(weights) {
        let (ds, dt) = (s - ms, t - mt);
        covariance += *w * dt * ds.transpose();
        source_variance += *w * ds.norm_squared();
    }
    let svd = covariance.svd(true, true);
    let (u, v_t) = (svd.u.expect("u"), svd.v_t.expect("v_t"));
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let rotation = u * d * v_t;
    let trace: f64 = (0..3).map(|i| svd.singular_values[i] * d[(i, i)]).sum();
    let scale = trace / source_variance;
    let rotation = Rotation3::from_matrix_unchecked(rotation);
    Similarity {
        scale,
        translation: mt - scale * (rotation * ms),
        rotation,
    }
}

/// [`umeyama`] made robust by iteratively reweighting: points that fit worse than the typical
/// point (a hand over the nose, a wrinkled forehead) get less weight (Cauchy weights).
pub fn robust_fit(source: &[Point], target: &[Point]) -> Similarity {
    let mut weights = vec![1.0; source.len()];
    let mut fit = umeyama(source, target, &weights);
    for _ in 0..3 {
        let residuals: Vec<f64> = source
            .iter()
            .zip(target)
            .map(|(s, t)| (fit.apply(s) - t).norm())
            .collect();
        let mut sorted = residuals.clone();
        sorted.sort_by(f64::total_cmp);
        let sigma = (1.5 * sorted[sorted.len() / 2]).max(1e-9);
        for (w, r) in weights.iter_mut().zip(&residuals) {
            *w = 1.0 / (1.0 + (r / sigma).powi(2));
        }
        fit = umeyama(source, target, &weights);
    }
    fit
}

/// Yaw, pitch, roll (radians) with `R = Ry(yaw) · Rx(pitch) · Rz(roll)`.
pub fn euler(rotation: &Rotation3<f64>) -> [f64; 3] {
    let m = rotation.matrix();
    let yaw = m[(0, 2)].atan2(m[(2, 2)]);
    let pitch = (-m[(1, 2)]).clamp(-1.0, 1.0).asin();
    let roll = m[(1, 0)].atan2(m[(1, 1)]);
    [yaw, pitch, roll]
}

/// The rotation `Ry(yaw) · Rx(pitch) · Rz(roll)`.
pub fn from_euler(yaw: f64, pitch: f64, roll: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), yaw)
        * Rotation3::from_axis_angle(&Vector3::x_axis(), pitch)
        * Rotation3::from_axis_angle(&Vector3::z_axis(), roll)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trips_and_signs_follow_the_protocol() {
        for &(y, p, r) in &[(0.3, -0.2, 0.1), (-0.7, 0.5, -0.6), (1.2, -1.0, 2.0)] {
            let [y2, p2, r2] = euler(&from_euler(y, p, r));
            assert!((y - y2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (r - r2).abs() < 1e-12);
        }
        // yaw > 0: the face normal (+Z) turns towards +X, the subject's left.
        assert!((from_euler(0.3, 0.0, 0.0) * Vector3::z()).x > 0.0);
        // pitch > 0: the face normal points down.
        assert!((from_euler(0.0, 0.3, 0.0) * Vector3::z()).y < 0.0);
        // roll > 0: the top of the head goes to −X, the subject's right shoulder.
        assert!((from_euler(0.0, 0.0, 0.3) * Vector3::y()).x < 0.0);
    }

    #[test]
    fn projection_inverts_back_projection() {
        let camera = Camera::for_image(640, 480);
        let landmarks = vec![
            [100.0, 120.0, -5.0],
            [400.0, 300.0, 12.0],
            [250.0, 200.0, 0.5],
        ];
        let points = back_project(&landmarks, &camera, &[0, 1, 2]);
        let again = project(&points, &camera, &[0, 1, 2]);
        for (a, b) in landmarks.iter().zip(&again) {
            for k in 0..3 {
                assert!((a[k] - b[k]).abs() < 1e-3, "{a:?} vs {b:?}");
            }
        }
    }

    #[test]
    fn umeyama_recovers_a_similarity() {
        let source: Vec<Point> = (0..10)
            .map(|i| {
                let t = i as f64;
                Point::new(t.sin(), (2.0 * t).cos(), 0.1 * t)
            })
            .collect();
        let truth = Similarity {
            scale: 2.5,
            rotation: from_euler(0.4, -0.3, 0.2),
            translation: Point::new(1.0, -2.0, 3.0),
        };
        let target: Vec<Point> = source.iter().map(|p| truth.apply(p)).collect();
        let fit = robust_fit(&source, &target);
        assert!((fit.scale - 2.5).abs() < 1e-9);
        assert!((fit.rotation.matrix() - truth.rotation.matrix()).norm() < 1e-9);
        assert!((fit.translation - truth.translation).norm() < 1e-9);
    }
}
