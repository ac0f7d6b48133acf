//! The user's calibration: their neutral face and pose, captured over a few seconds.

use serde::{Deserialize, Serialize};

use crate::features::{self, Measurements};
use crate::geometry::{self, Camera, Point, back_project, robust_fit};
use crate::landmarks::{self, STABLE};
use crate::reference::{reference, to_array, to_point};

/// Profile format version.
pub const PROFILE_VERSION: u32 = 1;

/// Distance from the camera assumed for the neutral head position until a calibration measures
/// it (metres; a laptop webcam).
pub const DEFAULT_DISTANCE: f32 = 0.6;

/// Eye opening (fraction of the open eye) taken as fully closed until the user's blinks show
/// their own.
pub const DEFAULT_EYE_CLOSED: f32 = 0.3;

/// A calibration, saved as a small JSON file by the tracker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Profile {
    pub version: u32,
    /// Head rotation of the neutral pose relative to the camera, radians `[yaw, pitch, roll]`:
    /// subtracted (as a rotation) from every measured pose.
    pub head_offset: [f32; 3],
    /// Neutral head position relative to the camera, metres, head axes.
    pub neutral_position: [f32; 3],
    /// The user's neutral face: the stable landmarks ([`landmarks::STABLE`], in that order) in
    /// head axes, metres. Empty: the shipped reference face.
    pub neutral_face: Vec<[f32; 3]>,
    /// The neutral face's measurements (eyes open, mouth closed, brows relaxed, gaze ahead).
    pub neutral: Measurements,
    /// Opening of each eye (`[left, right]`, fraction of open) taken as fully closed.
    pub eye_closed: [f32; 2],
    /// The face model's 52 blendshape scores on the neutral face (`ARKIT_BLENDSHAPES` order),
    /// their rest levels. Empty: learnt on the fly.
    pub shape_rest: Vec<f32>,
}

impl Default for Profile {
    fn default() -> Self {
        let face = reference().points();
        Profile {
            version: PROFILE_VERSION,
            head_offset: [0.0; 3],
            neutral_position: [0.0, 0.0, -DEFAULT_DISTANCE],
            neutral_face: Vec::new(),
            neutral: features::measure(&face, corner_distance(&face)),
            eye_closed: [DEFAULT_EYE_CLOSED; 2],
            shape_rest: Vec::new(),
        }
    }
}

/// Outer eye-corner distance: the unit of the measurements.
pub(crate) fn corner_distance(face: &[Point]) -> f64 {
    (face[landmarks::LEFT_EYE.corner_image_right] - face[landmarks::RIGHT_EYE.corner_image_left])
        .norm()
}

impl Profile {
    /// Parses a saved profile.
    pub fn from_json(text: &str) -> Result<Profile, serde_json::Error> {
        let profile: Profile = serde_json::from_str(text)?;
        let invalid = |why: String| Err(serde::de::Error::custom(why));
        if profile.version != PROFILE_VERSION {
            return invalid(format!(
                "version {} (this tracker reads version {PROFILE_VERSION}: calibrate again)",
                profile.version
            ));
        }
        if !profile.neutral_face.is_empty() && profile.neutral_face.len() != STABLE.len() {
            return invalid(format!(
                "neutral_face has {} points, expected {}",
                profile.neutral_face.len(),
                STABLE.len()
            ));
        }
        let numbers = profile
            .head_offset
            .iter()
            .chain(&profile.neutral_position)
            .chain(&profile.eye_closed)
            .chain(profile.neutral_face.iter().flatten());
        if numbers.copied().any(|v| !v.is_finite()) {
            return invalid("a value is not a finite number".into());
        }
        let shapes = kamen_protocol::ARKIT_BLENDSHAPES.len();
        if !profile.shape_rest.is_empty()
            && (profile.shape_rest.len() != shapes
                || profile.shape_rest.iter().any(|v| !(0.0..=1.0).contains(v)))
        {
            return invalid(format!(
                "shape_rest must be {shapes} scores from 0 to 1, or empty"
            ));
        }
        // All points in one place would make every later face scale 0.
        if let Some(first) = profile.neutral_face.first()
            && profile.neutral_face.iter().all(|p| p == first)
        {
            return invalid("neutral_face is a single point".into());
        }
        Ok(profile)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).expect("a profile always serializes")
    }

    /// The stable points the head pose is fitted to, and the measurement unit.
    pub(crate) fn target(&self) -> (Vec<Point>, f64) {
        if self.neutral_face.is_empty() {
            let face = reference().points();
            (
                STABLE.iter().map(|&i| face[i]).collect(),
                corner_distance(&face),
            )
        } else {
            let points: Vec<Point> = self.neutral_face.iter().map(|p| to_point(*p)).collect();
            let at =
                |index: usize| points[STABLE.iter().position(|&i| i == index).expect("corner")];
            let unit = (at(landmarks::LEFT_EYE.corner_image_right)
                - at(landmarks::RIGHT_EYE.corner_image_left))
            .norm();
            (points, unit)
        }
    }
}

/// A face fitted to a target: its pose and its landmarks in the head frame.
pub(crate) struct Fitted {
    pub pose: geometry::Similarity,
    pub head_frame: Vec<Point>,
}

pub(crate) fn fit(landmarks: &[[f32; 3]], width: u32, height: u32, target: &[Point]) -> Fitted {
    let points = back_project(landmarks, &Camera::for_image(width, height), &STABLE);
    let observed: Vec<Point> = STABLE.iter().map(|&i| points[i]).collect();
    let pose = robust_fit(target, &observed);
    Fitted {
        head_frame: points.iter().map(|p| pose.invert(p)).collect(),
        pose,
    }
}

/// Captures a neutral face over `frames` frames: look into the camera, face relaxed, mouth
/// closed.
pub struct Calibrator {
    frames: usize,
    rotations: Vec<nalgebra::Rotation3<f64>>,
    positions: Vec<Point>,
    faces: Vec<Vec<Point>>,
    samples: Vec<Measurements>,
    /// The face model's scores, when it gives them.
    shapes: Vec<crate::learned::Scores>,
}

impl Calibrator {
    pub fn new(frames: usize) -> Self {
        Calibrator {
            frames: frames.max(1),
            rotations: Vec::new(),
            positions: Vec::new(),
            faces: Vec::new(),
            samples: Vec::new(),
            shapes: Vec::new(),
        }
    }

    /// Adds one frame's face; returns the progress 0..1 (1 = enough frames, call
    /// [`Calibrator::finish`]). Frames beyond the requested count are ignored.
    pub fn push(&mut self, face: crate::FaceInput<'_>, width: u32, height: u32) -> f32 {
        let landmarks = face.landmarks;
        if self.samples.len() < self.frames && landmarks.len() >= landmarks::COUNT {
            if let Some(scores) = face.shapes {
                self.shapes.push(*scores);
            }
            let face = reference().points();
            let target: Vec<Point> = STABLE.iter().map(|&i| face[i]).collect();
            let fitted = fit(landmarks, width, height, &target);
            self.rotations.push(fitted.pose.rotation);
            self.positions
                .push(fitted.pose.translation / fitted.pose.scale);
            self.faces
                .push(STABLE.iter().map(|&i| fitted.head_frame[i]).collect());
            // The unit is this face's own corner distance, as it will be for the neutral face.
            let unit = corner_distance(&fitted.head_frame);
            self.samples
                .push(features::measure(&fitted.head_frame, unit));
        }
        self.progress()
    }

    pub fn progress(&self) -> f32 {
        self.samples.len() as f32 / self.frames as f32
    }

    /// The profile from the frames pushed so far; `None` if there were none.
    pub fn finish(self) -> Option<Profile> {
        let n = self.samples.len();
        if n == 0 {
            return None;
        }
        let mean_matrix = self
            .rotations
            .iter()
            .fold(nalgebra::Matrix3::zeros(), |acc, r| acc + r.matrix())
            / n as f64;
        let rotation = nalgebra::Rotation3::from_matrix(&mean_matrix);
        let [yaw, pitch, roll] = geometry::euler(&rotation);
        let position = self.positions.iter().sum::<Point>() / n as f64;
        let neutral_face: Vec<[f32; 3]> = (0..STABLE.len())
            .map(|k| to_array(&(self.faces.iter().map(|f| f[k]).sum::<Point>() / n as f64)))
            .collect();
        let neutral = features::median(&self.samples);
        // Blinks during the capture show how far this user's lids close.
        let eye_closed = [0, 1].map(|side| {
            let open = neutral.eye_opening[side].max(1e-6);
            let lowest = self
                .samples
                .iter()
                .map(|m| m.eye_opening[side] / open)
                .fold(f32::INFINITY, f32::min);
            if lowest < 0.5 {
                lowest.clamp(0.05, DEFAULT_EYE_CLOSED)
            } else {
                DEFAULT_EYE_CLOSED
            }
        });
        // The model's neutral scores: their medians over the capture (every frame had them, or
        // none did).
        let shape_rest = if self.shapes.len() == n {
            (0..kamen_protocol::ARKIT_BLENDSHAPES.len())
                .map(|k| {
                    let mut v: Vec<f32> = self.shapes.iter().map(|s| s[k]).collect();
                    let mid = v.len() / 2;
                    *v.select_nth_unstable_by(mid, f32::total_cmp).1
                })
                .collect()
        } else {
            Vec::new()
        };
        Some(Profile {
            version: PROFILE_VERSION,
            head_offset: [yaw as f32, pitch as f32, roll as f32],
            neutral_position: to_array(&position),
            neutral_face,
            neutral,
            eye_closed,
            shape_rest,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_profile_of_another_version_or_shape_is_refused() {
        let good = Profile::default().to_json();
        assert_eq!(Profile::from_json(&good).unwrap(), Profile::default());
        let edited = |edit: &dyn Fn(&mut serde_json::Value)| {
            let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
            edit(&mut v);
            Profile::from_json(&v.to_string()).unwrap_err().to_string()
        };
        let e = edited(&|v| v["version"] = 2.into());
        assert!(e.contains("version 2"), "{e}");
        let e = edited(&|v| v["neutral_pos"] = serde_json::json!([0, 0, -1]));
        assert!(e.contains("unknown field `neutral_pos`"), "{e}");
        let e =
            edited(&|v| v["neutral_face"] = serde_json::json!(vec![[0.0, 0.0, 0.0]; STABLE.len()]));
        assert!(e.contains("neutral_face is a single point"), "{e}");
        let e = edited(&|v| v["eye_closed"] = serde_json::json!([0.3, 1e39]));
        assert!(
            e.contains("not a finite number") || e.contains("out of range"),
            "{e}"
        );
    }
}
