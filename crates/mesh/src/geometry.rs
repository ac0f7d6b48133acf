//! The facial transformation matrix: MediaPipe's face geometry pipeline
//! (`geometry_pipeline.cc`, `procrustes_solver.cc`) with the Face Landmarker's environment
//! (`face_geometry_from_landmarks_graph.cc`: origin at the top-left corner, a perspective camera
//! with a 63° vertical field of view, near plane at 1 cm).
//!
//! The 468 mesh landmarks are put on the near plane, unprojected with a depth scale estimated
//! in two Procrustes rounds, and the canonical face (centimetres) is fitted to them by weighted
//! orthogonal Procrustes with scale (Akca 2003). The matrix maps the canonical face into the
//! camera's space (right-handed, y up, the face in front of the camera at negative z).

use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use serde::Deserialize;

use crate::MeshError;
use crate::models::{self, ModelFile};

/// The mesh landmarks the geometry uses (the irises are left out).
const MESH_POINTS: usize = 468;
const VERTICAL_FOV_DEGREES: f32 = 63.0;
const NEAR: f32 = 1.0;
/// The solver's guard against degenerate inputs (`kAbsoluteErrorEps`).
const EPS: f32 = 1e-9;
/// Faces whose landmarks all lie this close to their mean (normalized units) are skipped.
const TOO_COMPACT: f32 = 1e-3;

/// A row-major 4x4 matrix: `m[row][col]`, translation in the last column.
pub type Matrix4 = [[f32; 4]; 4];

/// face_geometry.json, written by models/convert.py from the bundle's
/// geometry_pipeline_metadata_landmarks.binarypb.
#[derive(Deserialize)]
struct Metadata {
    canonical_landmarks: Vec<[f32; 3]>,
    procrustes_weights: Vec<(usize, f32)>,
}

/// The canonical face and the Procrustes basis.
pub(crate) struct FaceGeometry {
    canonical: Vec<[f32; 3]>,
    /// (landmark, square root of its weight) for the landmarks of nonzero weight: the others
    /// add nothing to any of the solver's sums.
    basis: Vec<(usize, f32)>,
}

impl FaceGeometry {
    pub(crate) fn load(dir: &Path, file: &ModelFile) -> Result<Self, MeshError> {
        let bytes = models::read_model(dir, file)?;
        let bad = |reason: String| MeshError::Model {
            path: dir.join(file.name),
            reason,
        };
        let metadata: Metadata = serde_json::from_slice(&bytes).map_err(|e| bad(e.to_string()))?;
        if metadata.canonical_landmarks.len() != MESH_POINTS {
            return Err(bad(format!(
                "{} canonical landmarks, expected {MESH_POINTS}",
                metadata.canonical_landmarks.len()
            )));
        }
        let basis = metadata
            .procrustes_weights
            .iter()
            .filter(|&&(_, w)| w > 0.0)
            .map(|&(i, w)| (i, w.sqrt()))
            .collect::<Vec<_>>();
        if basis.is_empty() || basis.iter().any(|&(i, _)| i >= MESH_POINTS) {
            return Err(bad("the Procrustes weights name no mesh landmark".into()));
        }
        Ok(FaceGeometry {
            canonical: metadata.canonical_landmarks,
            basis,
        })
    }

    /// The facial transformation matrix of a face's landmarks (normalized to a `width` x
    /// `height` image, z scaled like x); `None` for a degenerate face, as MediaPipe skips it.
    pub(crate) fn transformation_matrix(
        &self,
        landmarks: &[[f32; 3]],
        width: u32,
        height: u32,
    ) -> Option<Matrix4> {
        let screen = &landmarks[..MESH_POINTS];
        if too_compact(screen) {
            return None;
        }
        let frustum = Frustum::new(width, height);
        // ProjectXY on every point (the depth offset is their mean); the solver needs only
        // the weighted ones.
        let projected: Vec<[f32; 3]> = screen.iter().map(|p| frustum.project_xy(p)).collect();
        let depth_offset = projected.iter().map(|p| p[2]).sum::<f32>() / MESH_POINTS as f32;
        let basis_points = |scale: Option<f32>| -> Vec<[f32; 3]> {
            self.basis
                .iter()
                .map(|&(i, _)| {
                    let [x, y, z] = projected[i];
                    match scale {
                        // First round: the projected points as they are, handedness changed.
                        None => [x, y, -z],
                        // MoveAndRescaleZ, UnprojectXY, ChangeHandedness.
                        Some(s) => {
                            let z = (z - depth_offset + NEAR) / s;
                            [x * z / NEAR, y * z / NEAR, -z]
                        }
                    }
                })
                .collect()
        };
        let first_scale = self.solve(&basis_points(None))?.scale;
        let second_scale = self.solve(&basis_points(Some(first_scale)))?.scale;
        let pose = self.solve(&basis_points(Some(first_scale * second_scale)))?;
        let mut m = [[0f32; 4]; 4];
        for (r, row) in m.iter_mut().take(3).enumerate() {
            for (c, v) in row.iter_mut().take(3).enumerate() {
                *v = pose.rotation_and_scale[(r, c)];
            }
            row[3] = pose.translation[r];
        }
        m[3][3] = 1.0;
        Some(m)
    }

    /// Weighted orthogonal Procrustes with scale from the canonical basis points to `targets`
    /// (one per basis landmark); `None` where MediaPipe's solver reports a failure.
    fn solve(&self, targets: &[[f32; 3]]) -> Option<Similarity> {
        let v = |p: &[f32; 3]| Vector3::new(p[0], p[1], p[2]);
        let sources: Vec<Vector3<f32>> = self
            .basis
            .iter()
            .map(|&(i, w)| v(&self.canonical[i]) * w)
            .collect();
        let targets: Vec<Vector3<f32>> = self
            .basis
            .iter()
            .zip(targets)
            .map(|(&(_, w), t)| v(t) * w)
            .collect();
        let weights = self.basis.iter().map(|&(_, w)| w);
        let total_weight: f32 = weights.clone().map(|w| w * w).sum();
        let center = sources
            .iter()
            .zip(weights.clone())
            .map(|(s, w)| s * w)
            .sum::<Vector3<f32>>()
            / total_weight;
        let centered: Vec<Vector3<f32>> = sources
            .iter()
            .zip(weights.clone())
            .map(|(s, w)| s - center * w)
            .collect();
        let design: Matrix3<f32> = targets
            .iter()
            .zip(&centered)
            .map(|(t, c)| t * c.transpose())
            .sum();
        if design.norm() <= EPS {
            return None;
        }
        let svd = design.svd(true, true);
        let (mut u, v_t) = (svd.u?, svd.v_t?);
        // No reflections: flip the axis of the least singular value.
        if u.determinant() * v_t.determinant() < 0.0 {
            u.column_mut(2).neg_mut();
        }
        let rotation = u * v_t;
        let numerator: f32 = centered
            .iter()
            .zip(&targets)
            .map(|(c, t)| (rotation * c).dot(t))
            .sum();
        let denominator: f32 = centered.iter().zip(&sources).map(|(c, s)| c.dot(s)).sum();
        if denominator <= EPS || numerator / denominator <= EPS {
            return None;
        }
        let scale = numerator / denominator;
        let rotation_and_scale = rotation * scale;
        let translation = targets
            .iter()
            .zip(&sources)
            .zip(weights)
            .map(|((t, s), w)| (t - rotation_and_scale * s) * w)
            .sum::<Vector3<f32>>()
            / total_weight;
        Some(Similarity {
            rotation_and_scale,
            scale,
            translation,
        })
    }
}

/// `scale * rotation` and the translation of a fitted similarity transform.
struct Similarity {
    rotation_and_scale: Matrix3<f32>,
    scale: f32,
    translation: Vector3<f32>,
}

/// `PerspectiveCameraFrustum`: the near plane's extent for the image's aspect ratio.
struct Frustum {
    left: f32,
    bottom: f32,
    width: f32,
    height: f32,
}

impl Frustum {
    fn new(frame_width: u32, frame_height: u32) -> Self {
        let degrees_to_radians = std::f32::consts::PI / 180.0;
        let height = 2.0 * NEAR * (0.5 * degrees_to_radians * VERTICAL_FOV_DEGREES).tan();
        let width = frame_width as f32 * height / frame_height as f32;
        let (left, right, bottom, top) = (-0.5 * width, 0.5 * width, -0.5 * height, 0.5 * height);
        Frustum {
            left,
            bottom,
            // right - left and top - bottom, as MediaPipe scales.
            width: right - left,
            height: top - bottom,
        }
    }

    /// `ProjectXY` with the origin at the top-left corner: y flipped up, x and y onto the near
    /// plane, z scaled like x.
    fn project_xy(&self, p: &[f32; 3]) -> [f32; 3] {
        [
            p[0] * self.width + self.left,
            (1.0 - p[1]) * self.height + self.bottom,
            p[2] * self.width,
        ]
    }
}

/// `IsScreenLandmarkListTooCompact`: every point within 1e-3 of the (running) mean.
fn too_compact(landmarks: &[[f32; 3]]) -> bool {
    let (mut mean_x, mut mean_y) = (0f32, 0f32);
    for (i, p) in landmarks.iter().enumerate() {
        mean_x += (p[0] - mean_x) / (i + 1) as f32;
        mean_y += (p[1] - mean_y) / (i + 1) as f32;
    }
    let max_sq = landmarks
        .iter()
        .map(|p| (p[0] - mean_x).powi(2) + (p[1] - mean_y).powi(2))
        .fold(0f32, f32::max);
    max_sq.sqrt() <= TOO_COMPACT
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> FaceGeometry {
        FaceGeometry::load(&models::default_models_dir(), &models::GEOMETRY)
            .expect("face_geometry.json")
    }

    /// The canonical face seen through the pipeline's camera after `rotation` and `translation`
    /// (centimetres), as normalized screen landmarks with MediaPipe's relative depth.
    fn screen(
        g: &FaceGeometry,
        rotation: Matrix3<f32>,
        translation: Vector3<f32>,
        w: u32,
        h: u32,
    ) -> Vec<[f32; 3]> {
        let f = Frustum::new(w, h);
        let points: Vec<Vector3<f32>> = g
            .canonical
            .iter()
            .map(|p| rotation * Vector3::new(p[0], p[1], p[2]) + translation)
            .collect();
        let mean_depth = points.iter().map(|p| -p.z).sum::<f32>() / points.len() as f32;
        points
            .iter()
            .map(|p| {
                let depth = -p.z;
                let (x_near, y_near) = (p.x * NEAR / depth, p.y * NEAR / depth);
                let x = (x_near - f.left) / f.width;
                let y = 1.0 - (y_near - f.bottom) / f.height;
                // Weak perspective depth, relative to the face, scaled like x.
                let z = (mean_depth - depth) * NEAR / mean_depth / f.width;
                [x, y, -z]
            })
            .collect()
    }

    #[test]
    fn a_face_turned_and_moved_gives_back_its_rotation_and_translation() {
        let g = geometry();
        let rotation = *nalgebra::Rotation3::from_euler_angles(0.1, -0.3, 0.05).matrix();
        let translation = Vector3::new(2.0, -1.0, -40.0);
        let landmarks = screen(&g, rotation, translation, 640, 480);
        let m = g
            .transformation_matrix(&landmarks, 640, 480)
            .expect("a matrix");
        let got = Matrix3::from_fn(|r, c| m[r][c]);
        let scale = got.column(0).norm();
        let cos = ((got / scale * rotation.transpose()).trace() - 1.0) / 2.0;
        let angle = cos.clamp(-1.0, 1.0).acos();
        assert!(
            angle.to_degrees() < 1.0,
            "rotation off by {}°",
            angle.to_degrees()
        );
        assert!((scale - 1.0).abs() < 0.05, "scale {scale}");
        for k in 0..3 {
            assert!(
                (m[k][3] - translation[k]).abs() < 0.05 * 40.0,
                "translation {:?}",
                m
            );
        }
        assert_eq!(m[3], [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn a_collapsed_face_has_no_matrix() {
        let g = geometry();
        let landmarks = vec![[0.5, 0.5, 0.0]; 478];
        assert!(g.transformation_matrix(&landmarks, 640, 480).is_none());
    }

    #[test]
    fn the_committed_metadata_has_the_canonical_face_and_its_basis() {
        let g = geometry();
        assert_eq!(g.canonical.len(), MESH_POINTS);
        assert!(g.basis.len() >= 10);
        // The nose tip (landmark 4) is in the basis and in front of the face.
        assert!(g.basis.iter().any(|&(i, _)| i == 4));
        assert!(g.canonical[4][2] > g.canonical[234][2]);
    }
}
