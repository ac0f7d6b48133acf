//! The VMC protocol (OSC over UDP), so that VSeeFace, Warudo, VNyan and other VMC receivers
//! ("Marionettes") can use kamen as their tracker.
//!
//! One OSC bundle per frame: `/VMC/Ext/OK`, `/VMC/Ext/T`, `/VMC/Ext/Bone/Pos` for `Neck`,
//! `Head`, `LeftEye` and `RightEye`, `/VMC/Ext/Blend/Val` for the VRM 0.x presets, then
//! `/VMC/Ext/Blend/Apply`. VMC speaks Unity's coordinates: left-handed, +X the avatar's right,
//! +Y up, +Z the avatar's forward. kamen's head frame is glTF's (right-handed, +X the subject's
//! left, +Z forward), so a vector maps as (−x, y, z) and a quaternion as (x, −y, −z, w).

use std::net::{SocketAddr, UdpSocket};
use std::time::Instant;

use glam::Quat;
use kamen_protocol::FaceFrame;
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};
use serde::{Deserialize, Serialize};

use crate::error::TrackerError;
use crate::log;

/// The VRM 0.x blend shape presets sent, in order.
pub const BLEND_NAMES: [&str; 11] = [
    "Blink_L", "Blink_R", "A", "I", "U", "E", "O", "Joy", "Angry", "Sorrow", "Fun",
];

/// How face parameters become VMC bones and blend shapes (the `vmc` group of the config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VmcOptions {
    /// Share of the head rotation given to the neck bone (0 = all on the head).
    pub neck_share: f32,
    /// Eye rotation (degrees) at full horizontal gaze (|x| = 1).
    pub eye_yaw_deg: f32,
    /// Eye rotation (degrees) at full vertical gaze (|y| = 1).
    pub eye_pitch_deg: f32,
    /// Drive Joy/Angry/Sorrow/Fun from the shapes (see [`expressions`]); off sends 0 so that a
    /// receiver's own hotkeys own them.
    pub expressions: bool,
    /// Also send every ARKit shape of the frame (all 52 with the Face Landmarker) under
    /// VSeeFace's perfect sync names, for avatars with those 52 clips.
    pub perfect_sync: bool,
    /// Local bone positions sent with the rotations (Unity metres, relative to the parent bone).
    /// Receivers that apply positions (e.g. EVMC4U's bone position sync) want the avatar's own.
    pub bone_positions: BonePositions,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BonePositions {
    pub neck: [f32; 3],
    pub head: [f32; 3],
    pub left_eye: [f32; 3],
    pub right_eye: [f32; 3],
}

impl Default for VmcOptions {
    fn default() -> Self {
        VmcOptions {
            neck_share: 0.3,
            eye_yaw_deg: 12.0,
            eye_pitch_deg: 10.0,
            expressions: true,
            perfect_sync: true,
            bone_positions: BonePositions::default(),
        }
    }
}

impl Default for BonePositions {
    /// Offsets of a typical adult VRM humanoid.
    fn default() -> Self {
        BonePositions {
            neck: [0.0, 0.12, 0.0],
            head: [0.0, 0.06, 0.0],
            left_eye: [-0.03, 0.06, 0.05],
            right_eye: [0.03, 0.06, 0.05],
        }
    }
}

/// kamen (glTF) rotation to Unity's left-handed frame: mirror X.
pub fn to_unity_rotation(q: Quat) -> Quat {
    Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
}

/// The head rotation of a frame, `R = Ry(yaw)·Rx(pitch)·Rz(roll)`, in kamen's frame.
pub fn head_rotation(yaw: f32, pitch: f32, roll: f32) -> Quat {
    Quat::from_rotation_y(yaw) * Quat::from_rotation_x(pitch) * Quat::from_rotation_z(roll)
}

/// Splits a head rotation into (neck, head local) so that `neck · head = total`.
pub fn split_neck(total: Quat, neck_share: f32) -> (Quat, Quat) {
    let neck = Quat::IDENTITY.slerp(total, neck_share.clamp(0.0, 1.0));
    (neck, neck.inverse() * total)
}

/// An eye's rotation for gaze `[x, y]` (x > 0 towards the subject's left, y > 0 up).
pub fn eye_rotation(gaze: [f32; 2], options: &VmcOptions) -> Quat {
    let yaw = gaze[0].clamp(-1.0, 1.0) * options.eye_yaw_deg.to_radians();
    // Positive pitch looks down in kamen's frame.
    let pitch = -gaze[1].clamp(-1.0, 1.0) * options.eye_pitch_deg.to_radians();
    Quat::from_rotation_y(yaw) * Quat::from_rotation_x(pitch)
}

/// The eleven blend shape values for a frame, in [`BLEND_NAMES`] order.
pub fn blend_values(frame: &FaceFrame, options: &VmcOptions) -> [f32; 11] {
    let eyes = frame.eyes.unwrap_or_default();
    let mouth = frame.mouth.unwrap_or_default();
    let v = mouth.visemes;
    let mut values = [
        eyes.blink_l,
        eyes.blink_r,
        v.a,
        v.i,
        v.u,
        v.e,
        v.o,
        0.0,
        0.0,
        0.0,
        0.0,
    ];
    if options.expressions {
        let [joy, angry, sorrow, fun] = expressions(frame);
        values[7..].copy_from_slice(&[joy, angry, sorrow, fun]);
    }
    values.map(|x| {
        if x.is_finite() {
            x.clamp(0.0, 1.0)
        } else {
            0.0
        }
    })
}

/// VRM's Joy, Angry, Sorrow and Fun from the ARKit shapes (read against their rest levels, ~0 on
/// a resting face). Each starts past what speech alone moves it to — on the GRID speakers the
/// lips spread to a smile score of 0.46 and the brows lower to 0.24 while talking, where a real
/// smile scores ~0.9: a smile is Fun, only a broad one Joy (which closes the eyes on most VRM
/// models); lowered brows are Angry, pulled-down mouth corners or brows raised in the middle only
/// are Sorrow — neither while smiling.
pub fn expressions(frame: &FaceFrame) -> [f32; 4] {
    let shape = |name: &str| frame.shapes.get(name).copied().unwrap_or(0.0);
    let pair = |left: &str, right: &str| 0.5 * (shape(left) + shape(right));
    let mouth = frame.mouth.unwrap_or_default();
    let smile = if frame.shapes.contains_key("mouthSmileLeft") {
        pair("mouthSmileLeft", "mouthSmileRight")
    } else {
        0.5 * (mouth.smile_l + mouth.smile_r)
    };
    let not_smiling = (1.0 - smile).clamp(0.0, 1.0);
    let sad_brows = shape("browInnerUp") - pair("browOuterUpLeft", "browOuterUpRight");
    let frown = pair("mouthFrownLeft", "mouthFrownRight");
    // 0 up to `from`, 1 from `full` on.
    let past = |v: f32, from: f32, full: f32| (v - from) / (full - from);
    [
        past(smile, 0.6, 1.0),
        past(pair("browDownLeft", "browDownRight"), 0.3, 0.7) * not_smiling,
        past(frown.max(sad_brows), 0.3, 0.7) * not_smiling,
        past(smile, 0.5, 0.8),
    ]
    .map(|v| {
        if v.is_finite() {
            v.clamp(0.0, 1.0)
        } else {
            0.0
        }
    })
}

/// An ARKit name as VSeeFace's perfect sync clips are named: the first letter capitalized
/// (`eyeBlinkLeft` → `EyeBlinkLeft`; UniVRM matches clip names without regard to case).
pub fn perfect_sync_name(arkit: &str) -> String {
    let mut chars = arkit.chars();
    chars
        .next()
        .map(|c| c.to_ascii_uppercase().to_string() + chars.as_str())
        .unwrap_or_default()
}

fn message(addr: &str, args: Vec<OscType>) -> OscPacket {
    OscPacket::Message(OscMessage {
        addr: addr.to_string(),
        args,
    })
}

fn bone(name: &str, position: [f32; 3], rotation: Quat) -> OscPacket {
    let q = to_unity_rotation(rotation.normalize());
    let args = [name.to_string()]
        .into_iter()
        .map(OscType::String)
        .chain(
            position
                .into_iter()
                .chain([q.x, q.y, q.z, q.w])
                .map(OscType::Float),
        )
        .collect();
    message("/VMC/Ext/Bone/Pos", args)
}

/// The OSC bundle for one frame; `time_s` is the sender's clock for `/VMC/Ext/T`.
pub fn bundle(frame: &FaceFrame, time_s: f32, options: &VmcOptions) -> OscPacket {
    let mut content = vec![
        // loaded, calibration state "calibrated", normal mode, tracking status.
        message(
            "/VMC/Ext/OK",
            vec![
                OscType::Int(1),
                OscType::Int(3),
                OscType::Int(0),
                OscType::Int(i32::from(frame.face)),
            ],
        ),
        message("/VMC/Ext/T", vec![OscType::Float(time_s)]),
    ];
    let positions = &options.bone_positions;
    if let Some(head) = frame.head {
        let (neck, head_local) = split_neck(
            head_rotation(head.yaw, head.pitch, head.roll),
            options.neck_share,
        );
        content.push(bone("Neck", positions.neck, neck));
        content.push(bone("Head", positions.head, head_local));
    }
    if let Some(eyes) = frame.eyes {
        content.push(bone(
            "LeftEye",
            positions.left_eye,
            eye_rotation(eyes.gaze_l, options),
        ));
        content.push(bone(
            "RightEye",
            positions.right_eye,
            eye_rotation(eyes.gaze_r, options),
        ));
    }
    let blend = |name: String, value: f32| {
        message(
            "/VMC/Ext/Blend/Val",
            vec![OscType::String(name), OscType::Float(value)],
        )
    };
    for (name, value) in BLEND_NAMES.iter().zip(blend_values(frame, options)) {
        content.push(blend(name.to_string(), value));
    }
    if options.perfect_sync {
        for (name, &value) in &frame.shapes {
            let value = if value.is_finite() {
                value.clamp(0.0, 1.0)
            } else {
                0.0
            };
            content.push(blend(perfect_sync_name(name), value));
        }
    }
    content.push(message("/VMC/Ext/Blend/Apply", vec![]));
    OscPacket::Bundle(OscBundle {
        timetag: OscTime {
            seconds: 0,
            fractional: 1,
        },
        content,
    })
}

/// Sends one bundle per frame to a VMC receiver.
pub struct VmcSender {
    socket: UdpSocket,
    target: SocketAddr,
    options: VmcOptions,
    start: Instant,
    warned: bool,
}

impl VmcSender {
    pub fn new(target: SocketAddr, options: VmcOptions) -> Result<Self, TrackerError> {
        let bind: SocketAddr = if target.is_ipv6() {
            "[::]:0".parse().expect("address")
        } else {
            "0.0.0.0:0".parse().expect("address")
        };
        let socket = UdpSocket::bind(bind).map_err(|e| TrackerError::Output {
            what: format!("VMC to {target}"),
            reason: e.to_string(),
        })?;
        log::info(&format!("vmc: sending to {target} (OSC over UDP)"));
        Ok(VmcSender {
            socket,
            target,
            options,
            start: Instant::now(),
            warned: false,
        })
    }

    pub fn send(&mut self, frame: &FaceFrame) {
        let packet = bundle(frame, self.start.elapsed().as_secs_f32(), &self.options);
        let bytes = rosc::encoder::encode(&packet).expect("VMC bundles always encode");
        // UDP: a receiver that is not running yet is normal; say so once.
        if let Err(e) = self.socket.send_to(&bytes, self.target)
            && !self.warned
        {
            log::warn(&format!("vmc: cannot send to {}: {e}", self.target));
            self.warned = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;
    use kamen_protocol::{Brows, Eyes, Head, Mouth, Visemes};

    const EPS: f32 = 1e-5;

    fn forward(q: Quat) -> Vec3 {
        q * Vec3::Z
    }

    #[test]
    fn turning_left_turns_the_unity_avatar_to_its_left() {
        // kamen yaw > 0 turns the face towards the subject's left (+X in glTF, −X in Unity).
        let q = to_unity_rotation(head_rotation(0.5, 0.0, 0.0));
        let f = forward(q);
        assert!(f.x < -0.4 && f.z > 0.8, "{f}");
        // Pitch > 0 is chin down in both frames.
        let f = forward(to_unity_rotation(head_rotation(0.0, 0.4, 0.0)));
        assert!(f.y < -0.3, "{f}");
        // Roll > 0 tilts towards the subject's right shoulder: the head's up vector goes to
        // the avatar's right, which is +X in Unity.
        let up = to_unity_rotation(head_rotation(0.0, 0.0, 0.3)) * Vec3::Y;
        assert!(up.x > 0.2, "{up}");
    }

    #[test]
    fn the_unity_rotation_is_the_mirrored_rotation() {
        // For any rotation R, Unity's is M·R·M with M = diag(−1, 1, 1).
        let mirror = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
        let r = head_rotation(0.3, -0.2, 0.25);
        let u = to_unity_rotation(r);
        for v in [Vec3::X, Vec3::Y, Vec3::Z, Vec3::new(0.3, -0.5, 0.8)] {
            let expected = mirror(r * mirror(v));
            assert!((u * v - expected).length() < EPS, "{v}");
        }
    }

    #[test]
    fn the_neck_takes_its_share_and_the_product_is_the_head() {
        let total = head_rotation(0.6, 0.2, -0.1);
        let (neck, head) = split_neck(total, 0.3);
        assert!((neck * head).angle_between(total) < 1e-4);
        assert!(
            (neck.angle_between(Quat::IDENTITY) - 0.3 * total.angle_between(Quat::IDENTITY)).abs()
                < 1e-4
        );
        let (neck, head) = split_neck(total, 0.0);
        assert!(neck.angle_between(Quat::IDENTITY) < EPS);
        assert!(head.angle_between(total) < 1e-4);
    }

    #[test]
    fn gaze_turns_the_eyes() {
        let options = VmcOptions::default();
        let left = forward(to_unity_rotation(eye_rotation([1.0, 0.0], &options)));
        assert!(
            left.x < 0.0,
            "looking to the subject's left is −X in Unity: {left}"
        );
        let angle = eye_rotation([1.0, 0.0], &options).angle_between(Quat::IDENTITY);
        assert!((angle - 12f32.to_radians()).abs() < 1e-4);
        let up = forward(eye_rotation([0.0, 1.0], &options));
        assert!(up.y > 0.0, "{up}");
    }

    fn sample_frame() -> FaceFrame {
        let mut frame = FaceFrame::new(7, 1, "test");
        frame.face = true;
        frame.head = Some(Head {
            yaw: 0.2,
            ..Head::default()
        });
        frame.eyes = Some(Eyes {
            blink_l: 0.9,
            blink_r: 0.1,
            gaze_l: [0.5, 0.0],
            gaze_r: [0.5, 0.0],
        });
        frame.mouth = Some(Mouth {
            open: 0.4,
            smile_l: 0.9,
            smile_r: 0.9,
            visemes: Visemes {
                a: 0.7,
                o: 0.2,
                ..Visemes::default()
            },
            ..Mouth::default()
        });
        frame.brows = Some(Brows {
            up_l: -0.5,
            up_r: -0.5,
        });
        for (name, value) in [
            ("mouthSmileLeft", 0.9),
            ("mouthSmileRight", 0.9),
            ("browDownLeft", 0.5),
            ("browDownRight", 0.5),
            ("mouthFrownLeft", 0.4),
            ("mouthFrownRight", 0.4),
        ] {
            frame.shapes.insert(name.into(), value);
        }
        frame
    }

    #[test]
    fn blend_values_follow_the_face() {
        let frame = sample_frame();
        let v = blend_values(&frame, &VmcOptions::default());
        assert_eq!(&v[..7], &[0.9, 0.1, 0.7, 0.0, 0.0, 0.0, 0.2]);
        assert!((v[7] - 0.75).abs() < EPS, "broad grin is Joy: {}", v[7]);
        assert!(
            (v[8] - 0.05).abs() < EPS,
            "lowered brows, but smiling: {}",
            v[8]
        );
        assert!(
            (v[9] - 0.025).abs() < EPS,
            "frowning, but smiling: {}",
            v[9]
        );
        assert_eq!(v[10], 1.0, "a real smile is Fun");
        let mut stern = frame.clone();
        stern.shapes.insert("mouthSmileLeft".into(), 0.0);
        stern.shapes.insert("mouthSmileRight".into(), 0.0);
        let v = blend_values(&stern, &VmcOptions::default());
        assert_eq!((v[7], v[10]), (0.0, 0.0));
        assert!(
            (v[8] - 0.5).abs() < EPS && (v[9] - 0.25).abs() < EPS,
            "{v:?}"
        );
        // What speech alone does to the lips and brows is no expression.
        let talking = [("mouthSmileLeft", 0.45), ("browDownLeft", 0.25)];
        let mut speech = FaceFrame::new(8, 1, "test");
        for (name, value) in talking {
            speech.shapes.insert(name.into(), value);
            speech.shapes.insert(name.replace("Left", "Right"), value);
        }
        assert_eq!(expressions(&speech), [0.0; 4]);
        assert_eq!(perfect_sync_name("eyeBlinkLeft"), "EyeBlinkLeft");
        let off = VmcOptions {
            expressions: false,
            ..VmcOptions::default()
        };
        assert_eq!(&blend_values(&frame, &off)[7..], &[0.0; 4]);
    }

    #[test]
    fn a_bundle_encodes_bones_then_values_then_apply() {
        let packet = bundle(&sample_frame(), 1.5, &VmcOptions::default());
        let bytes = rosc::encoder::encode(&packet).unwrap();
        let (_, decoded) = rosc::decoder::decode_udp(&bytes).unwrap();
        let OscPacket::Bundle(bundle) = decoded else {
            panic!("not a bundle")
        };
        let addrs: Vec<String> = bundle
            .content
            .iter()
            .map(|p| match p {
                OscPacket::Message(m) => m.addr.clone(),
                OscPacket::Bundle(_) => "bundle".into(),
            })
            .collect();
        assert_eq!(addrs[0], "/VMC/Ext/OK");
        assert_eq!(addrs[1], "/VMC/Ext/T");
        assert_eq!(&addrs[2..6], &["/VMC/Ext/Bone/Pos"; 4]);
        // The 11 presets, then the frame's 6 shapes under their perfect sync names, then Apply.
        assert_eq!(&addrs[6..23], &["/VMC/Ext/Blend/Val"; 17]);
        assert_eq!(addrs[23], "/VMC/Ext/Blend/Apply");
        assert_eq!(addrs.len(), 24);
        let OscPacket::Message(first_shape) = &bundle.content[17] else {
            panic!()
        };
        assert_eq!(first_shape.args[0], OscType::String("BrowDownLeft".into()));
    }

    #[test]
    fn a_frame_without_groups_still_reports_tracking_lost() {
        let frame = FaceFrame::new(0, 0, "x");
        let OscPacket::Bundle(bundle) = bundle(&frame, 0.0, &VmcOptions::default()) else {
            panic!()
        };
        let OscPacket::Message(ok) = &bundle.content[0] else {
            panic!()
        };
        assert_eq!(ok.args[3], OscType::Int(0));
        assert_eq!(
            bundle.content.len(),
            2 + 11 + 1,
            "no bones without head or eyes"
        );
    }
}
