//! VRM lookAt (VRM 1.0 `VRMC_vrm.lookAt`, VRM 0.x `firstPerson.lookAt*`): a gaze as yaw and
//! pitch (degrees) turned into eye bone rotations or look expression weights through the
//! file's range maps, as the specification's tables say.

use glam::{EulerRot, Mat4, Quat, Vec3};
use serde_json::Value;

use crate::face::{Face, Param};
use crate::model::{Avatar, Format};

/// Degrees of gaze yaw (to the avatar's left) and pitch (down) at kamen's gaze of ±1.
pub const GAZE_YAW_DEGREES: f32 = 30.0;
pub const GAZE_PITCH_DEGREES: f32 = 20.0;

/// `output = outputScale × clamp(input / inputMaxValue, 0, 1)` of an angle's magnitude.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RangeMap {
    pub input_max: f32,
    pub output_scale: f32,
}

impl RangeMap {
    pub fn map(&self, degrees: f32) -> f32 {
        self.output_scale * (degrees / self.input_max).clamp(0.0, 1.0)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum LookAtKind {
    /// The `leftEye` / `rightEye` humanoid bones turn (range maps output degrees).
    Bone,
    /// The `lookLeft/Right/Up/Down` expressions are weighted (range maps output weights).
    Expression,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LookAt {
    pub kind: LookAtKind,
    /// Where the eyes look from, in the head bone's space.
    pub offset_from_head: Vec3,
    pub horizontal_inner: RangeMap,
    pub horizontal_outer: RangeMap,
    pub vertical_down: RangeMap,
    pub vertical_up: RangeMap,
}

/// three-vrm's floor for a range map's input (degrees).
const INPUT_MAX_MINIMUM: f32 = 0.01;

fn number(value: &Value) -> Option<f32> {
    value.as_f64().map(|v| v as f32)
}

/// The lookAt's kind, and the output scale its range maps default to (degrees for eye bones,
/// a weight for expressions).
fn kind_and_scale(expression: bool) -> (LookAtKind, f32) {
    if expression {
        (LookAtKind::Expression, 1.0)
    } else {
        (LookAtKind::Bone, 10.0)
    }
}

impl LookAt {
    /// The lookAt of a VRM 1.0 or 0.x file, if it has one.
    pub(crate) fn parse(json: &Value) -> Option<LookAt> {
        let ext = &json["extensions"];
        if let Some(vrm1) = ext.get("VRMC_vrm") {
            let l = vrm1.get("lookAt")?;
            let (kind, default_scale) = kind_and_scale(l["type"].as_str() == Some("expression"));
            let map = |v: &Value| RangeMap {
                input_max: number(&v["inputMaxValue"])
                    .unwrap_or(90.0)
                    .max(INPUT_MAX_MINIMUM),
                output_scale: number(&v["outputScale"]).unwrap_or(default_scale),
            };
            let offset = l["offsetFromHeadBone"]
                .as_array()
                .filter(|a| a.len() == 3)
                .map(|a| {
                    Vec3::from_array(std::array::from_fn(|i| a[i].as_f64().unwrap_or(0.0) as f32))
                })
                .unwrap_or(Vec3::new(0.0, 0.06, 0.0));
            return Some(LookAt {
                kind,
                offset_from_head: offset,
                horizontal_inner: map(&l["rangeMapHorizontalInner"]),
                horizontal_outer: map(&l["rangeMapHorizontalOuter"]),
                vertical_down: map(&l["rangeMapVerticalDown"]),
                vertical_up: map(&l["rangeMapVerticalUp"]),
            });
        }
        let first_person = ext["VRM"].get("firstPerson")?;
        let (kind, default_scale) =
            kind_and_scale(first_person["lookAtTypeName"].as_str() == Some("BlendShape"));
        // VRM 0.x degree maps: xRange in, yRange out (the curve is ignored, as in three-vrm).
        let map = |v: &Value| RangeMap {
            input_max: number(&v["xRange"]).unwrap_or(90.0).max(INPUT_MAX_MINIMUM),
            output_scale: number(&v["yRange"]).unwrap_or(default_scale),
        };
        let o = &first_person["firstPersonBoneOffset"];
        Some(LookAt {
            kind,
            // Unity's z is mirrored.
            offset_from_head: Vec3::new(
                number(&o["x"]).unwrap_or(0.0),
                number(&o["y"]).unwrap_or(0.06),
                -number(&o["z"]).unwrap_or(0.0),
            ),
            horizontal_inner: map(&first_person["lookAtHorizontalInner"]),
            horizontal_outer: map(&first_person["lookAtHorizontalOuter"]),
            vertical_down: map(&first_person["lookAtVerticalDown"]),
            vertical_up: map(&first_person["lookAtVerticalUp"]),
        })
    }

    /// Eye bone rotations for a gaze of `yaw` (degrees, > 0 to the avatar's left) and `pitch`
    /// (> 0 down): `(left, right)` local rotations of the `leftEye` / `rightEye` nodes.
    ///
    /// As the specification's tables: yaw to the left takes the left eye outwards (outer map)
    /// and the right eye inwards (inner map); pitch down uses the down map, up the up map. The
    /// angles are the eyes' Euler angles (YXZ) in the humanoid's normalized space (the avatar
    /// facing +Z), carried into each eye's own frame through its parent's rest orientation.
    pub fn eye_rotations(
        &self,
        avatar: &Avatar,
        yaw: f32,
        pitch: f32,
    ) -> [Option<(usize, Quat)>; 2] {
        let vertical = if pitch > 0.0 {
            self.vertical_down.map(pitch)
        } else {
            -self.vertical_up.map(-pitch)
        };
        // The rest pose in the file's own space, without kamen's facing turn.
        let rest: Vec<Quat> = avatar.nodes.iter().map(|n| n.rotation).collect();
        let unturned = Mat4::from_quat(avatar.facing.inverse());
        let world = crate::skeleton::world_matrices(avatar, &rest, unturned);
        // VRM 0.x models face −Z: their eye angles turn about the flipped axes.
        let face_front = if avatar.format == Format::Vrm0 {
            Quat::from_rotation_y(std::f32::consts::PI)
        } else {
            Quat::IDENTITY
        };
        let eye = |bone: &str, outward: f32| {
            let node = *avatar.humanoid.get(bone)?;
            let horizontal = if yaw * outward > 0.0 {
                self.horizontal_outer.map(yaw.abs())
            } else {
                self.horizontal_inner.map(yaw.abs())
            } * yaw.signum();
            let turn = Quat::from_euler(
                EulerRot::YXZ,
                horizontal.to_radians(),
                vertical.to_radians(),
                0.0,
            );
            let normalized = face_front * turn * face_front.inverse();
            let parent = avatar.nodes[node].parent.map_or(Quat::IDENTITY, |p| {
                world[p].to_scale_rotation_translation().1.normalize()
            });
            let local = parent.inverse() * normalized * parent * avatar.nodes[node].rotation;
            Some((node, local.normalize()))
        };
        [eye("leftEye", 1.0), eye("rightEye", -1.0)]
    }

    /// Look expression weights `(name, weight)` for a gaze of `yaw` and `pitch` degrees.
    pub fn expression_weights(&self, yaw: f32, pitch: f32) -> [(&'static str, f32); 4] {
        let (left, right) = if yaw > 0.0 {
            (self.horizontal_outer.map(yaw), 0.0)
        } else {
            (0.0, self.horizontal_outer.map(-yaw))
        };
        let (down, up) = if pitch > 0.0 {
            (self.vertical_down.map(pitch), 0.0)
        } else {
            (0.0, self.vertical_up.map(-pitch))
        };
        [
            ("lookLeft", left),
            ("lookRight", right),
            ("lookDown", down),
            ("lookUp", up),
        ]
    }
}

/// Turns the eyes (or weights the look expressions among `weights`, one per expression) for
/// the face's gaze; returns the yaw and pitch (degrees).
pub fn drive(
    avatar: &Avatar,
    look: &LookAt,
    face: &Face,
    weights: &mut [f32],
    rotations: &mut [Quat],
) -> [f32; 2] {
    let mean = |l: Param, r: Param| 0.5 * (face.value(&l) + face.value(&r));
    let (yaw, pitch) = gaze_angles(
        mean(Param::GazeLX, Param::GazeRX),
        mean(Param::GazeLY, Param::GazeRY),
    );
    match look.kind {
        LookAtKind::Bone => {
            for (node, rotation) in look.eye_rotations(avatar, yaw, pitch).into_iter().flatten() {
                rotations[node] = rotation;
            }
        }
        LookAtKind::Expression => {
            for (name, weight) in look.expression_weights(yaw, pitch) {
                if let Some(i) = avatar.expressions.iter().position(|e| e.name == name) {
                    weights[i] = weight;
                }
            }
        }
    }
    [yaw, pitch]
}

/// kamen's gaze (mean of both eyes, x > 0 to the subject's left, y > 0 up) as lookAt yaw and
/// pitch in degrees.
pub fn gaze_angles(gaze_x: f32, gaze_y: f32) -> (f32, f32) {
    (gaze_x * GAZE_YAW_DEGREES, -gaze_y * GAZE_PITCH_DEGREES)
}
