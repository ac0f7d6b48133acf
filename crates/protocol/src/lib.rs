//! kamen's wire format, version 1.
//!
//! Everything that travels between the tracker, the relay and the animator is defined here:
//! the JSON [`FaceFrame`], the relay's [`Control`] messages, the thesis's flat message
//! ([`Legacy`]) and the tracker's JSONL recording line ([`RecordedFrame`]). The crate does no
//! I/O and builds for `wasm32-unknown-unknown`, so the relay validates with exactly the code the
//! animator parses with.
//!
//! # Coordinates and signs
//! The subject's head frame is the glTF avatar frame: **+X is the subject's left** (the right of a
//! non-mirrored camera image), **+Y is up**, **+Z points out of the face towards the camera**;
//! right-handed. Angles are radians, right-handed about those axes, composed as
//! `R = Ry(yaw) · Rx(pitch) · Rz(roll)`:
//! - `yaw` > 0: the face turns towards the subject's left;
//! - `pitch` > 0: the face tilts down (chin towards the chest);
//! - `roll` > 0: the head tilts towards the subject's right shoulder.
//!
//! `head.x/y/z` are metres (approximate: average face size, focal length = image width) relative
//! to the neutral position, in the same frame. Gaze `x` > 0 looks towards the subject's left,
//! `y` > 0 up. `blink_*` is 1 when the eye is closed.

mod check;
mod recording;

use std::collections::BTreeMap;
use std::f32::consts::PI;

use serde::{Deserialize, Serialize};

pub use check::{MAX_DEPTH, MAX_ENTRIES};
pub use recording::{Blendshapes, ClockNote, RecordedFrame};

/// The wire format version this crate speaks.
pub const VERSION: u32 = 1;
/// Largest message (in bytes) a relay accepts from a publisher.
pub const MAX_MESSAGE_BYTES: usize = 16 * 1024;
/// Longest `source` (tracker id) and channel name, in bytes.
pub const MAX_NAME_LEN: usize = 64;
/// Most entries in `shapes`.
pub const MAX_SHAPES: usize = 128;
/// Bound on `head.x/y/z` (metres): anything larger is a broken tracker.
pub const MAX_HEAD_OFFSET: f32 = 100.0;
/// Bound on the thesis's ratios (`blink*`, `eye_*`): they divide by a lid gap that can be ~0.
pub const MAX_LEGACY_RATIO: f32 = 1000.0;

/// The 52 ARKit blendshape names (Apple's `ARFaceAnchor.BlendShapeLocation`, in its order): the
/// keys of [`FaceFrame::shapes`]. kamen's tracker sends a subset of them; avatars with morph
/// targets of these names follow them without a config.
pub const ARKIT_BLENDSHAPES: [&str; 52] = [
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawRight",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthLeft",
    "mouthRight",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
];

/// One tracked video frame: what the tracker saw, as face parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaceFrame {
    /// Wire format version, always [`VERSION`].
    pub v: u32,
    /// Frame counter of the source, increasing by one per captured frame.
    pub seq: u64,
    /// Capture time, microseconds since the Unix epoch.
    pub t_us: u64,
    /// Tracker id (free text, at most [`MAX_NAME_LEN`] bytes).
    pub source: String,
    /// Whether a face was found in this frame; without one the groups hold the last pose.
    pub face: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head: Option<Head>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eyes: Option<Eyes>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mouth: Option<Mouth>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub brows: Option<Brows>,
    /// ARKit blendshape name → weight 0..1.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub shapes: BTreeMap<String, f32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub legacy: Option<Legacy>,
}

/// Head rotation (radians) and position (metres); see the crate docs for the axes.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Head {
    pub yaw: f32,
    pub pitch: f32,
    pub roll: f32,
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

/// Eyelids (1 = closed) and gaze per eye (`[x, y]`, −1..1).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Eyes {
    pub blink_l: f32,
    pub blink_r: f32,
    pub gaze_l: [f32; 2],
    pub gaze_r: [f32; 2],
}

/// Mouth shape, all 0..1.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Mouth {
    pub open: f32,
    pub wide: f32,
    pub smile_l: f32,
    pub smile_r: f32,
    pub visemes: Visemes,
}

/// Vowel mouth shapes, 0..1 (at most two are non-zero in kamen's own frames).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Visemes {
    pub a: f32,
    pub i: f32,
    pub u: f32,
    pub e: f32,
    pub o: f32,
}

/// Brow raise per side: −1 (down) .. 1 (up).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Brows {
    pub up_l: f32,
    pub up_r: f32,
}

/// The 2022 thesis's ten values, computed the way its tracker did on MediaPipe's normalized
/// landmarks. This is also, field for field, the thesis's own flat websocket message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Legacy {
    /// Inner-lip gap, distance(13, 14).
    pub gap: f32,
    /// `x[10] − x[152]`: head roll as a horizontal offset.
    pub rot: f32,
    /// First Euler angle (degrees) of the PnP head pose.
    pub nod: f32,
    /// Second Euler angle (degrees) of the PnP head pose.
    pub turn: f32,
    #[serde(rename = "blinkL")]
    pub blink_l: f32,
    #[serde(rename = "blinkR")]
    pub blink_r: f32,
    #[serde(rename = "eye_L_H")]
    pub eye_l_h: f32,
    #[serde(rename = "eye_R_H")]
    pub eye_r_h: f32,
    #[serde(rename = "eye_L_V")]
    pub eye_l_v: f32,
    #[serde(rename = "eye_R_V")]
    pub eye_r_v: f32,
}

impl Legacy {
    /// The thesis's animator treats an eye as closed below this ratio.
    pub const BLINK_THRESHOLD: f32 = 0.27;
}

/// What the relay tells a subscriber about its channel.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Control {
    /// First message on every subscription.
    Welcome { channel: String, publisher: bool },
    /// The channel's publisher disconnected; the last frame stays the last pose.
    PublisherGone { channel: String },
    /// A publisher (re)connected to the channel.
    PublisherBack { channel: String },
}

/// Anything a subscriber can receive.
#[derive(Debug, Clone, PartialEq)]
pub enum Incoming {
    Frame(Box<FaceFrame>),
    Control(Control),
    /// A flat message from the thesis's tracker (through the relay's legacy mode).
    Thesis(Legacy),
}

/// A message that is not a valid version-1 frame.
#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("message of {0} bytes is larger than the {MAX_MESSAGE_BYTES}-byte limit")]
    TooLarge(usize),
    #[error("not valid JSON: {0}")]
    Json(serde_json::Error),
    #[error("does not match the schema: {0}")]
    Schema(serde_json::Error),
    /// A key repeated in one object (at any depth): parsers disagree on which value counts.
    #[error("duplicate key `{0}`")]
    DuplicateKey(String),
    /// A frame with a top-level `type`, which only the relay's control messages carry.
    #[error(
        "a frame must not have a top-level `type`: it is reserved for the relay's control messages"
    )]
    ReservedType,
    /// Nested deeper than [`MAX_DEPTH`] or more than [`MAX_ENTRIES`] entries in one place.
    #[error("too complex: {0}")]
    TooComplex(ValidationError),
    #[error("{0}")]
    Invalid(#[from] ValidationError),
}

impl ProtocolError {
    /// Websocket close code for a publisher that sent this: 1007 for a payload that is not
    /// a frame, 1008 (policy) for size and version.
    pub fn close_code(&self) -> u16 {
        match self {
            ProtocolError::TooLarge(_) | ProtocolError::ReservedType => 1008,
            ProtocolError::Invalid(e) if e.field == "v" => 1008,
            _ => 1007,
        }
    }

    /// Short label for metrics; [`ProtocolError::REASONS`] lists them all.
    pub fn reason(&self) -> &'static str {
        match self {
            ProtocolError::TooLarge(_) => "too_large",
            ProtocolError::Json(_) => "json",
            ProtocolError::Schema(_) => "schema",
            ProtocolError::DuplicateKey(_) => "duplicate_key",
            ProtocolError::ReservedType => "reserved_type",
            ProtocolError::TooComplex(_) => "structure",
            ProtocolError::Invalid(e) if e.field == "v" => "version",
            ProtocolError::Invalid(_) => "range",
        }
    }
}

impl ProtocolError {
    /// Every [`ProtocolError::reason`], for metrics that list each series from the start.
    pub const REASONS: [&'static str; 8] = [
        "too_large",
        "json",
        "schema",
        "duplicate_key",
        "reserved_type",
        "structure",
        "version",
        "range",
    ];
}

impl From<serde_json::Error> for ProtocolError {
    fn from(e: serde_json::Error) -> Self {
        match e.classify() {
            serde_json::error::Category::Data => ProtocolError::Schema(e),
            _ => ProtocolError::Json(e),
        }
    }
}

/// A field with a value outside what version 1 allows.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: {problem}")]
pub struct ValidationError {
    /// Dotted path of the field, e.g. `eyes.blink_l` or `shapes.jawOpen`.
    pub field: String,
    pub problem: String,
}

impl FaceFrame {
    /// An empty frame (no face) with the current version.
    pub fn new(seq: u64, t_us: u64, source: impl Into<String>) -> Self {
        FaceFrame {
            v: VERSION,
            seq,
            t_us,
            source: source.into(),
            face: false,
            head: None,
            eyes: None,
            mouth: None,
            brows: None,
            shapes: BTreeMap::new(),
            legacy: None,
        }
    }

    /// Checks version, string sizes and that every number is finite and in its range.
    pub fn validate(&self) -> Result<(), ValidationError> {
        if self.v != VERSION {
            return Err(invalid(
                "v",
                format!("unsupported version {}, expected {VERSION}", self.v),
            ));
        }
        check_name("source", &self.source)?;
        if let Some(h) = &self.head {
            for (name, value) in [("yaw", h.yaw), ("pitch", h.pitch), ("roll", h.roll)] {
                check_range("head", name, value, -PI, PI)?;
            }
            for (name, value) in [("x", h.x), ("y", h.y), ("z", h.z)] {
                check_range("head", name, value, -MAX_HEAD_OFFSET, MAX_HEAD_OFFSET)?;
            }
        }
        if let Some(e) = &self.eyes {
            check_range("eyes", "blink_l", e.blink_l, 0.0, 1.0)?;
            check_range("eyes", "blink_r", e.blink_r, 0.0, 1.0)?;
            for (name, gaze) in [("gaze_l", e.gaze_l), ("gaze_r", e.gaze_r)] {
                check_range("eyes", &format!("{name}[0]"), gaze[0], -1.0, 1.0)?;
                check_range("eyes", &format!("{name}[1]"), gaze[1], -1.0, 1.0)?;
            }
        }
        if let Some(m) = &self.mouth {
            let v = &m.visemes;
            for (name, value) in [
                ("open", m.open),
                ("wide", m.wide),
                ("smile_l", m.smile_l),
                ("smile_r", m.smile_r),
                ("visemes.a", v.a),
                ("visemes.i", v.i),
                ("visemes.u", v.u),
                ("visemes.e", v.e),
                ("visemes.o", v.o),
            ] {
                check_range("mouth", name, value, 0.0, 1.0)?;
            }
        }
        if let Some(b) = &self.brows {
            check_range("brows", "up_l", b.up_l, -1.0, 1.0)?;
            check_range("brows", "up_r", b.up_r, -1.0, 1.0)?;
        }
        if self.shapes.len() > MAX_SHAPES {
            return Err(invalid(
                "shapes",
                format!(
                    "{} entries, at most {MAX_SHAPES} allowed",
                    self.shapes.len()
                ),
            ));
        }
        for (name, &value) in &self.shapes {
            check_name(&format!("shapes.{name}"), name)?;
            if name.is_empty() {
                return Err(invalid("shapes", "empty blendshape name"));
            }
            check_range("shapes", name, value, 0.0, 1.0)?;
        }
        if let Some(l) = &self.legacy {
            l.validate()?;
        }
        Ok(())
    }

    /// Serializes to the compact JSON that goes on the wire.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a face frame always serializes")
    }
}

impl Legacy {
    /// The thesis's values are unbounded ratios and angles; reject only what no tracker produces.
    pub fn validate(&self) -> Result<(), ValidationError> {
        check_range("legacy", "gap", self.gap, 0.0, 2.0)?;
        check_range("legacy", "rot", self.rot, -2.0, 2.0)?;
        check_range("legacy", "nod", self.nod, -360.0, 360.0)?;
        check_range("legacy", "turn", self.turn, -360.0, 360.0)?;
        for (name, value) in [
            ("blinkL", self.blink_l),
            ("blinkR", self.blink_r),
            ("eye_L_H", self.eye_l_h),
            ("eye_R_H", self.eye_r_h),
            ("eye_L_V", self.eye_l_v),
            ("eye_R_V", self.eye_r_v),
        ] {
            check_range("legacy", name, value, 0.0, MAX_LEGACY_RATIO)?;
        }
        Ok(())
    }
}

fn invalid(field: impl Into<String>, problem: impl Into<String>) -> ValidationError {
    ValidationError {
        field: field.into(),
        problem: problem.into(),
    }
}

fn check_range(
    group: &str,
    name: &str,
    value: f32,
    min: f32,
    max: f32,
) -> Result<(), ValidationError> {
    if !value.is_finite() {
        return Err(invalid(format!("{group}.{name}"), "not a finite number"));
    }
    if value < min || value > max {
        return Err(invalid(
            format!("{group}.{name}"),
            format!("{value} is outside {min}..{max}"),
        ));
    }
    Ok(())
}

fn check_name(field: &str, value: &str) -> Result<(), ValidationError> {
    if value.len() > MAX_NAME_LEN {
        return Err(invalid(
            field,
            format!("{} bytes, at most {MAX_NAME_LEN} allowed", value.len()),
        ));
    }
    if value.chars().any(char::is_control) {
        return Err(invalid(field, "contains control characters"));
    }
    Ok(())
}

/// Whether a relay channel name is acceptable: 1 to [`MAX_NAME_LEN`] of `A-Z a-z 0-9 _ - .`
/// (safe in a URL path without escaping).
pub fn valid_channel_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= MAX_NAME_LEN
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'_' | b'-' | b'.'))
}

/// Parses and validates a publisher's message: size, JSON, the rules of the whole message (no
/// duplicate keys, bounded strings, numbers and nesting, no top-level `type`: see
/// [`MAX_DEPTH`]), schema, version and ranges. What passes is safe to forward byte for byte.
pub fn parse_frame(text: &str) -> Result<FaceFrame, ProtocolError> {
    check_size(text)?;
    let top = check::check(text)?;
    frame_after_check(text, top)
}

fn check_size(text: &str) -> Result<(), ProtocolError> {
    if text.len() > MAX_MESSAGE_BYTES {
        return Err(ProtocolError::TooLarge(text.len()));
    }
    Ok(())
}

fn frame_after_check(text: &str, top: check::TopLevel) -> Result<FaceFrame, ProtocolError> {
    if top.has_type {
        return Err(ProtocolError::ReservedType);
    }
    let frame: FaceFrame = serde_json::from_str(text)?;
    frame.validate()?;
    Ok(frame)
}

/// Parses a thesis-format flat message (the ten [`Legacy`] values, all required), under the same
/// whole-message rules as [`parse_frame`].
pub fn parse_thesis(text: &str) -> Result<Legacy, ProtocolError> {
    check_size(text)?;
    check::check(text)?;
    thesis_after_check(text)
}

fn thesis_after_check(text: &str) -> Result<Legacy, ProtocolError> {
    let legacy: Legacy = serde_json::from_str(text)?;
    legacy.validate()?;
    Ok(legacy)
}

/// Parses anything a subscriber may receive: a frame (has `v`), a control message (has
/// `type`) or a thesis message (neither).
pub fn parse_incoming(text: &str) -> Result<Incoming, ProtocolError> {
    check_size(text)?;
    let top = check::check(text)?;
    if top.has_version {
        frame_after_check(text, top).map(|f| Incoming::Frame(Box::new(f)))
    } else if top.has_type {
        Ok(Incoming::Control(serde_json::from_str(text)?))
    } else {
        thesis_after_check(text).map(Incoming::Thesis)
    }
}

impl Control {
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a control message always serializes")
    }
}
