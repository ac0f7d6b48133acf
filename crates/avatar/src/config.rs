//! Avatar configuration files: kamen's own format (`"kamen_config": 1`) and the 2022 thesis's
//! format, accepted unchanged.

use serde::Deserialize;
use serde_json::Value;

use crate::face::Param;

/// A parsed configuration file.
#[derive(Debug, Clone, PartialEq)]
pub enum Config {
    Kamen(KamenConfig),
    Thesis(Box<ThesisConfig>),
}

#[derive(Debug, thiserror::Error)]
#[error("bad avatar config: {0}")]
pub struct ConfigError(pub String);

/// Rotation axis of a bone entry, in the bone's local frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Axis {
    X,
    Y,
    Z,
    NegX,
    NegY,
    NegZ,
}

impl Axis {
    pub fn vector(self) -> glam::Vec3 {
        use glam::Vec3;
        match self {
            Axis::X => Vec3::X,
            Axis::Y => Vec3::Y,
            Axis::Z => Vec3::Z,
            Axis::NegX => Vec3::NEG_X,
            Axis::NegY => Vec3::NEG_Y,
            Axis::NegZ => Vec3::NEG_Z,
        }
    }

    fn parse(s: &str) -> Result<Axis, String> {
        Ok(match s {
            "x" => Axis::X,
            "y" => Axis::Y,
            "z" => Axis::Z,
            "-x" => Axis::NegX,
            "-y" => Axis::NegY,
            "-z" => Axis::NegZ,
            other => return Err(format!("unknown axis `{other}` (x|y|z|-x|-y|-z)")),
        })
    }
}

/// Response curve of a morph entry, applied to `offset + gain·value`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Curve {
    Linear,
    Smoothstep,
    Pow(f32),
}

impl Curve {
    pub fn apply(self, x: f32) -> f32 {
        match self {
            Curve::Linear => x,
            Curve::Smoothstep => {
                let x = x.clamp(0.0, 1.0);
                x * x * (3.0 - 2.0 * x)
            }
            Curve::Pow(p) => x.max(0.0).powf(p),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    pub position: [f32; 3],
    pub target: [f32; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct BoneEntry {
    pub node: String,
    pub from: Param,
    pub axis: Axis,
    pub gain: f32,
    pub offset: f32,
    pub min: Option<f32>,
    pub max: Option<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MorphEntry {
    pub target: String,
    pub from: Param,
    pub gain: f32,
    pub offset: f32,
    pub curve: Curve,
    /// Restricts the entry to a mesh (mesh or node name).
    pub mesh: Option<String>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct KamenConfig {
    pub camera: Option<CameraConfig>,
    pub scale: Option<f32>,
    pub bones: Vec<BoneEntry>,
    pub morphs: Vec<MorphEntry>,
}

/// The thesis's per-value numbers (`bones.multipliers`, `bones.offsets`); missing ones are 0.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(default)]
pub struct ThesisNumbers {
    pub jaw: f32,
    pub head_rot: f32,
    pub head_nod: f32,
    pub head_turn: f32,
    #[serde(rename = "eye_L_V")]
    pub eye_l_v: f32,
    #[serde(rename = "eye_L_H")]
    pub eye_l_h: f32,
    #[serde(rename = "eye_R_V")]
    pub eye_r_v: f32,
    #[serde(rename = "eye_R_H")]
    pub eye_r_h: f32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ThesisAxis {
    #[serde(rename = "eye_H", default = "default_eye_h")]
    pub eye_h: String,
    #[serde(rename = "eye_V", default = "default_eye_v")]
    pub eye_v: String,
}

fn default_eye_h() -> String {
    "y".into()
}
fn default_eye_v() -> String {
    "x".into()
}

/// The eyelids' closed `rotation.x` (radians). The thesis hard-coded 3.7 (left) and 0.5
/// (right) for its own model; kamen keeps those as defaults and reads an optional
/// `bones.eyelid_closed` `{ "L": .., "R": .. }` so other avatars can be configured.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EyelidClosed {
    #[serde(rename = "L", default = "default_lid_l")]
    pub left: f32,
    #[serde(rename = "R", default = "default_lid_r")]
    pub right: f32,
}

fn default_lid_l() -> f32 {
    3.7
}
fn default_lid_r() -> f32 {
    0.5
}

impl Default for EyelidClosed {
    fn default() -> Self {
        EyelidClosed {
            left: default_lid_l(),
            right: default_lid_r(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ThesisBones {
    pub bone_jaw: Option<String>,
    pub bone_head: Option<String>,
    #[serde(rename = "bone_eye_L")]
    pub bone_eye_l: Option<String>,
    #[serde(rename = "bone_eye_R")]
    pub bone_eye_r: Option<String>,
    #[serde(rename = "bone_eyelid_L")]
    pub bone_eyelid_l: Option<String>,
    #[serde(rename = "bone_eyelid_R")]
    pub bone_eyelid_r: Option<String>,
    #[serde(default)]
    pub multipliers: ThesisNumbers,
    #[serde(default)]
    pub offsets: ThesisNumbers,
    pub axis: Option<ThesisAxis>,
    #[serde(default)]
    pub eyelid_closed: EyelidClosed,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct ThesisVec3 {
    pub x: f32,
    pub y: f32,
    pub z: f32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct ThesisConfig {
    pub bones: ThesisBones,
    pub scale_factor: Option<f32>,
    pub camera_position: Option<ThesisVec3>,
    #[serde(rename = "camera_offsetY")]
    pub camera_offset_y: Option<f32>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawKamen {
    kamen_config: u32,
    camera: Option<RawCamera>,
    scale: Option<f32>,
    #[serde(default)]
    bones: Vec<RawBone>,
    #[serde(default)]
    morphs: Vec<RawMorph>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCamera {
    position: [f32; 3],
    target: [f32; 3],
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBone {
    node: String,
    from: String,
    axis: String,
    #[serde(default = "one")]
    gain: f32,
    #[serde(default)]
    offset: f32,
    min: Option<f32>,
    max: Option<f32>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMorph {
    target: String,
    from: String,
    #[serde(default = "one")]
    gain: f32,
    #[serde(default)]
    offset: f32,
    #[serde(default)]
    curve: Option<Value>,
    mesh: Option<String>,
}

fn one() -> f32 {
    1.0
}

fn parse_curve(value: Option<&Value>) -> Result<Curve, String> {
    match value {
        None => Ok(Curve::Linear),
        Some(Value::String(s)) if s == "linear" => Ok(Curve::Linear),
        Some(Value::String(s)) if s == "smoothstep" => Ok(Curve::Smoothstep),
        Some(Value::Object(o)) if o.len() == 1 && o.get("pow").is_some_and(Value::is_number) => {
            let p = o["pow"].as_f64().unwrap_or(1.0) as f32;
            if p > 0.0 {
                Ok(Curve::Pow(p))
            } else {
                Err(format!("curve pow must be > 0, got {p}"))
            }
        }
        Some(other) => Err(format!(
            "unknown curve {other} (linear|smoothstep|{{\"pow\": p}})"
        )),
    }
}

fn finite(what: &str, values: &[f32]) -> Result<(), String> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(format!("{what}: numbers must be finite"))
    }
}

impl Config {
    /// Parses either format; the kamen format is recognized by its `kamen_config` key.
    pub fn parse(text: &str) -> Result<Config, ConfigError> {
        let value: Value =
            serde_json::from_str(text).map_err(|e| ConfigError(format!("not JSON: {e}")))?;
        if value.get("kamen_config").is_some() {
            Self::parse_kamen(value)
                .map(Config::Kamen)
                .map_err(ConfigError)
        } else if value.get("bones").is_some_and(Value::is_object) {
            let thesis: ThesisConfig = serde_json::from_value(value)
                .map_err(|e| ConfigError(format!("thesis format: {e}")))?;
            if let Some(s) = thesis.scale_factor
                && !(s.is_finite() && s > 0.0)
            {
                return Err(ConfigError(format!(
                    "thesis format: scale_factor must be a positive number, got {s}"
                )));
            }
            Ok(Config::Thesis(Box::new(thesis)))
        } else {
            Err(ConfigError(
                "neither kamen format (`kamen_config`) nor thesis format (`bones` object)".into(),
            ))
        }
    }

    fn parse_kamen(value: Value) -> Result<KamenConfig, String> {
        let raw: RawKamen = serde_json::from_value(value).map_err(|e| e.to_string())?;
        if raw.kamen_config != 1 {
            return Err(format!(
                "kamen_config {} is not supported (this animator reads version 1)",
                raw.kamen_config
            ));
        }
        let bones = raw
            .bones
            .into_iter()
            .enumerate()
            .map(|(i, b)| {
                let at = |e: String| format!("bones[{i}] ({}): {e}", b.node);
                finite(&format!("bones[{i}]"), &[b.gain, b.offset])?;
                if let (Some(min), Some(max)) = (b.min, b.max)
                    && min > max
                {
                    return Err(at(format!("min {min} is above max {max}")));
                }
                Ok(BoneEntry {
                    from: b.from.parse().map_err(at)?,
                    axis: Axis::parse(&b.axis).map_err(at)?,
                    gain: b.gain,
                    offset: b.offset,
                    min: b.min,
                    max: b.max,
                    node: b.node,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        let morphs = raw
            .morphs
            .into_iter()
            .enumerate()
            .map(|(i, m)| {
                let at = |e: String| format!("morphs[{i}] ({}): {e}", m.target);
                finite(&format!("morphs[{i}]"), &[m.gain, m.offset])?;
                Ok(MorphEntry {
                    from: m.from.parse().map_err(at)?,
                    curve: parse_curve(m.curve.as_ref()).map_err(at)?,
                    gain: m.gain,
                    offset: m.offset,
                    mesh: m.mesh,
                    target: m.target,
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        if let Some(s) = raw.scale
            && !(s.is_finite() && s > 0.0)
        {
            return Err(format!("scale must be a positive number, got {s}"));
        }
        Ok(KamenConfig {
            camera: raw.camera.map(|c| CameraConfig {
                position: c.position,
                target: c.target,
            }),
            scale: raw.scale,
            bones,
            morphs,
        })
    }
}

impl ThesisConfig {
    /// The eye axes (`bones.axis.eye_H` ∈ y|z, `eye_V`, default y and x).
    pub fn eye_axes(&self) -> Result<(usize, usize), ConfigError> {
        let axis = |s: &str, what: &str| match s {
            "x" => Ok(0),
            "y" => Ok(1),
            "z" => Ok(2),
            other => Err(ConfigError(format!(
                "thesis format: bones.axis.{what} must be x, y or z, got `{other}`"
            ))),
        };
        match &self.bones.axis {
            Some(a) => Ok((axis(&a.eye_h, "eye_H")?, axis(&a.eye_v, "eye_V")?)),
            None => Ok((1, 0)),
        }
    }
}
