//! Where avatars stand and where the camera looks: one avatar framed on its head, several in a
//! grid of equal-sized heads, or the camera a config asks for.

use glam::{Mat4, Vec3};
use kamen_avatar::mapping::CameraHint;
use kamen_avatar::skeleton::Bounds;

/// Head height avatars are normalized to when shown without a config scale, metres.
pub const HEAD_SIZE: f32 = 0.25;
const SLOT_X: f32 = 0.42;
const SLOT_Y: f32 = 0.5;
const ROW_DEPTH: f32 = 0.3;
const CENTER_Y: f32 = 1.5;
const FOV_DEG: f32 = 35.0;
/// The thesis's camera.
const THESIS_FOV_DEG: f32 = 75.0;

/// What the layout needs to know of one avatar.
#[derive(Debug, Clone)]
pub struct Subject {
    /// Head bounds at rest with no placement.
    pub head: Bounds,
    /// World position of the head bone at rest with no placement.
    pub head_bone: Option<Vec3>,
    pub scale: Option<f32>,
    pub camera: Option<CameraHint>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Framing {
    pub placements: Vec<Mat4>,
    pub eye: Vec3,
    pub target: Vec3,
    pub fov_deg: f32,
}

/// Frames `subjects` for a view of the given aspect ratio (width / height).
pub fn frame(subjects: &[Subject], aspect: f32) -> Framing {
    let aspect = aspect.max(0.1);
    if let [one] = subjects
        && let Some(camera) = &one.camera
    {
        let scale = one.scale.unwrap_or(1.0);
        let placement = Mat4::from_scale(Vec3::splat(scale));
        let (eye, target, fov_deg) = match camera {
            CameraHint::LookAt { position, target } => (*position, *target, FOV_DEG),
            CameraHint::Thesis { position, offset_y } => {
                let head = one.head_bone.unwrap_or(one.head.center()) * scale;
                (*position, head + Vec3::Y * *offset_y, THESIS_FOV_DEG)
            }
        };
        return Framing {
            placements: vec![placement],
            eye,
            target,
            fov_deg,
        };
    }
    let n = subjects.len().max(1);
    let cols = if n <= 4 { n } else { n.div_ceil(2) };
    let rows = n.div_ceil(cols);
    let placements = subjects
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let size = s.head.size();
            let scale = s
                .scale
                .unwrap_or_else(|| HEAD_SIZE / size.x.max(size.y).max(1e-6));
            let (col, row) = ((i % cols) as f32, (i / cols) as f32);
            // Lower rows stand closer, like a group photo: their heads are in front of the
            // upper row's shoulders.
            let slot = Vec3::new(
                (col - (cols as f32 - 1.0) / 2.0) * SLOT_X,
                CENTER_Y + ((rows as f32 - 1.0) / 2.0 - row) * SLOT_Y,
                row * ROW_DEPTH,
            );
            Mat4::from_translation(slot)
                * Mat4::from_scale(Vec3::splat(scale))
                * Mat4::from_translation(-s.head.center())
        })
        .collect();
    let half_height = (rows as f32 * SLOT_Y / 2.0).max(cols as f32 * SLOT_X / 2.0 / aspect) + 0.05;
    let distance = half_height / (FOV_DEG.to_radians() / 2.0).tan();
    let target = Vec3::new(0.0, CENTER_Y, 0.0);
    Framing {
        placements,
        eye: target + Vec3::Z * distance,
        target,
        fov_deg: FOV_DEG,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn subject(min: Vec3, max: Vec3) -> Subject {
        Subject {
            head: Bounds { min, max },
            head_bone: None,
            scale: None,
            camera: None,
        }
    }

    #[test]
    fn one_head_is_centred_and_normalized() {
        let s = subject(Vec3::new(-1.0, 10.0, -1.0), Vec3::new(1.0, 12.0, 1.0));
        let f = frame(&[s], 1.5);
        let centre = f.placements[0].transform_point3(Vec3::new(0.0, 11.0, 0.0));
        assert!(centre.abs_diff_eq(Vec3::new(0.0, CENTER_Y, 0.0), 1e-5));
        let top = f.placements[0].transform_point3(Vec3::new(0.0, 12.0, 0.0));
        assert!((top.y - centre.y - HEAD_SIZE / 2.0).abs() < 1e-5);
        assert!(f.eye.z > 0.5 && f.eye.z < 2.0, "{}", f.eye);
    }

    #[test]
    fn eight_heads_in_a_four_by_two_grid_that_fits() {
        let s = subject(Vec3::splat(-0.1), Vec3::splat(0.1));
        let f = frame(&vec![s; 8], 16.0 / 9.0);
        let centres: Vec<Vec3> = f
            .placements
            .iter()
            .map(|p| p.transform_point3(Vec3::ZERO))
            .collect();
        assert!((centres[0].y - centres[3].y).abs() < 1e-6 && centres[4].y < centres[0].y);
        assert!(centres[3].x > centres[0].x);
        // Every head is inside the vertical field of view.
        let half = (f.fov_deg.to_radians() / 2.0).tan() * (f.eye.z - 0.0);
        assert!(
            centres
                .iter()
                .all(|c| (c.y - f.target.y).abs() + HEAD_SIZE / 2.0 < half)
        );
    }

    #[test]
    fn a_thesis_camera_looks_at_the_head_bone() {
        let mut s = subject(Vec3::ZERO, Vec3::ONE);
        s.scale = Some(2.0);
        s.head_bone = Some(Vec3::new(0.0, 0.8, 0.0));
        s.camera = Some(CameraHint::Thesis {
            position: Vec3::new(0.0, 1.6, 1.0),
            offset_y: 0.1,
        });
        let f = frame(&[s], 1.0);
        assert_eq!(f.target, Vec3::new(0.0, 1.7, 0.0));
        assert_eq!(f.fov_deg, THESIS_FOV_DEG);
        assert_eq!(f.placements[0], Mat4::from_scale(Vec3::splat(2.0)));
    }
}
