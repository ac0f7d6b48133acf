//! The mapping layer: face parameters → bone rotations and morph weights, built from a kamen
//! config, a thesis config, or (without one) from VRM metadata and common bone/morph names.

use glam::{EulerRot, Quat, Vec3};

use crate::config::{Config, ConfigError, Curve, KamenConfig, ThesisConfig};
use crate::face::{Face, LegacyField, Param};
use crate::model::{Avatar, Format};
use crate::morph_names::{
    default_morph_input, is_mouth_open, normalize_morph_name, vrm_expression_input,
};
use crate::skeleton::{Pose, world_matrices};
use kamen_protocol::{ARKIT_BLENDSHAPES, Legacy};

/// The value that drives a bone or morph: an ARKit shape when the frame carries it, else a
/// weighted sum of face parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Input {
    pub shape: Option<String>,
    pub terms: Vec<(Param, f32)>,
}

impl Input {
    pub fn param(p: Param) -> Input {
        Input {
            shape: None,
            terms: vec![(p, 1.0)],
        }
    }

    pub(crate) fn shape_or(shape: &str, terms: &[(Param, f32)]) -> Input {
        Input {
            shape: Some(shape.to_string()),
            terms: terms.to_vec(),
        }
    }

    pub fn value(&self, face: &Face) -> f32 {
        if let Some(s) = &self.shape
            && let Some(v) = face.shapes.get(s)
        {
            return *v;
        }
        self.terms.iter().map(|(p, g)| g * face.value(p)).sum()
    }

    /// Whether both read some same value: the same `shapes` entry or a common face parameter.
    fn shares_value(&self, other: &Input) -> bool {
        self.shape.is_some() && self.shape == other.shape
            || self
                .terms
                .iter()
                .any(|(p, _)| other.terms.iter().any(|(q, _)| p == q))
    }

    fn describe(&self) -> String {
        let terms: Vec<String> = self
            .terms
            .iter()
            .map(|(p, g)| {
                if *g == 1.0 {
                    p.to_string()
                } else {
                    format!("{g}·{p}")
                }
            })
            .collect();
        match &self.shape {
            Some(s) if terms.is_empty() => format!("shapes.{s}"),
            Some(s) => format!("shapes.{s} or {}", terms.join(" + ")),
            None => terms.join(" + "),
        }
    }
}

/// One thesis Euler component: `base + value × multiplier + offset`.
#[derive(Debug, Clone, PartialEq)]
pub struct EulerTerm {
    pub input: LegacyField,
    pub multiplier: f32,
    pub offset: f32,
    pub base: f32,
}

#[derive(Debug, Clone, PartialEq)]
pub enum BoneAction {
    /// kamen format: `local = local · axis_angle(axis, clamp(offset + gain·value, min, max))`.
    Local {
        axis: Vec3,
        input: Input,
        gain: f32,
        offset: f32,
        min: f32,
        max: f32,
    },
    /// Rotations about the avatar's own axes (+X its left, +Y up, +Z forward), applied in
    /// order and carried into the bone's local frame through its rest world rotation.
    Model {
        terms: Vec<(Vec3, Input, f32)>,
        rest_world: Quat,
    },
    /// The thesis: three.js Euler (XYZ) components set from legacy values.
    ThesisEuler { terms: [Option<EulerTerm>; 3] },
    /// The thesis: `rotation.x` jumps to `closed` while the blink ratio is below 0.27.
    ThesisEyelid { input: LegacyField, closed: f32 },
}

#[derive(Debug, Clone, PartialEq)]
pub struct BoneDriver {
    pub node: usize,
    pub action: BoneAction,
}

#[derive(Debug, Clone, PartialEq)]
pub struct MorphDriver {
    /// `(mesh, target, scale)`.
    pub binds: Vec<(usize, usize, f32)>,
    pub input: Input,
    pub gain: f32,
    pub offset: f32,
    pub curve: Curve,
    pub label: String,
}

impl MorphDriver {
    /// `input` as it is (gain 1, no offset, linear) onto `binds`.
    fn linear(label: String, binds: Vec<(usize, usize, f32)>, input: Input) -> MorphDriver {
        MorphDriver {
            binds,
            input,
            gain: 1.0,
            offset: 0.0,
            curve: Curve::Linear,
            label,
        }
    }
}

/// Drives a VRM expression's weight; expressions are evaluated with their overrides and
/// binds after every driver (see [`crate::expression`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ExpressionDriver {
    /// Index into the avatar's expressions.
    pub expression: usize,
    pub input: Input,
}

/// Where the config puts the camera.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraHint {
    /// kamen format, avatar coordinates (after `scale`).
    LookAt { position: Vec3, target: Vec3 },
    /// Thesis format: camera position; the target is the head bone raised by `offset_y`.
    Thesis { position: Vec3, offset_y: f32 },
}

/// An avatar's resolved mapping.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub bones: Vec<BoneDriver>,
    pub morphs: Vec<MorphDriver>,
    pub expressions: Vec<ExpressionDriver>,
    /// Whether the avatar's VRM expressions and lookAt are evaluated (the mapping without a
    /// config, on a VRM).
    pub vrm: bool,
    /// `(mesh, target)` pairs some driver writes (reset to 0 each frame before adding).
    driven: Vec<(usize, usize)>,
    pub scale: Option<f32>,
    pub camera: Option<CameraHint>,
    /// The head bone, for framing.
    pub head: Option<usize>,
    /// Human-readable `target ← source` lines.
    pub summary: Vec<String>,
}

/// Bone roles the default mapping looks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Head,
    Neck,
    Jaw,
    LeftEye,
    RightEye,
    LeftEyelid,
    RightEyelid,
}

impl Role {
    const ALL: [Role; 7] = [
        Role::Head,
        Role::Neck,
        Role::Jaw,
        Role::LeftEye,
        Role::RightEye,
        Role::LeftEyelid,
        Role::RightEyelid,
    ];

    fn vrm_name(self) -> Option<&'static str> {
        Some(match self {
            Role::Head => "head",
            Role::Neck => "neck",
            Role::Jaw => "jaw",
            Role::LeftEye => "leftEye",
            Role::RightEye => "rightEye",
            _ => return None,
        })
    }

    fn names(self) -> &'static [&'static str] {
        match self {
            Role::Head => &["head"],
            Role::Neck => &["neck"],
            Role::Jaw => &["jaw", "lowerjaw", "jawbone", "jawroot", "mandible"],
            Role::LeftEye => &[
                "lefteye",
                "eyeleft",
                "eyel",
                "leye",
                "eyeball_l",
                "eyeballl",
                "lefteyeball",
                "faceeyel",
                "adjlfaceeye",
                "jadjlfaceeye",
            ],
            Role::RightEye => &[
                "righteye",
                "eyeright",
                "eyer",
                "reye",
                "eyeball_r",
                "eyeballr",
                "righteyeball",
                "faceeyer",
                "adjrfaceeye",
                "jadjrfaceeye",
            ],
            Role::LeftEyelid => &[
                "lefteyelid",
                "eyelidl",
                "eyelidleft",
                "eyelidupl",
                "eyelidupperl",
                "uppereyelidl",
                "lefteyelidupper",
                "lefteyelidup",
                "lupperlid",
                "leyelid",
            ],
            Role::RightEyelid => &[
                "righteyelid",
                "eyelidr",
                "eyelidright",
                "eyelidupr",
                "eyelidupperr",
                "uppereyelidr",
                "righteyelidupper",
                "righteyelidup",
                "rupperlid",
                "reyelid",
            ],
        }
    }
}

/// Bone name without rig prefixes, lower case, letters and digits only:
/// `mixamorig:Head`, `Bip001 Head`, `J_Bip_C_Head` → `head`.
pub fn normalize_bone_name(name: &str) -> String {
    let mut out = String::new();
    normalize_bone_name_into(name, &mut out);
    out
}

/// [`normalize_bone_name`] into a reused buffer.
fn normalize_bone_name_into(name: &str, out: &mut String) {
    out.clear();
    let tail = name.rsplit([':', '|']).next().unwrap_or(name);
    out.extend(
        tail.chars()
            .filter(char::is_ascii_alphanumeric)
            .map(|c| c.to_ascii_lowercase()),
    );
    for prefix in ["mixamorig", "bip001", "bip01", "jbipc", "cc_base_", "def"] {
        if out.len() > prefix.len() && out.starts_with(prefix) {
            out.drain(..prefix.len());
        }
    }
}

/// The node a role names: VRM humanoid first, then common bone names (skin joints preferred).
pub fn find_bone(avatar: &Avatar, role: Role) -> Option<usize> {
    BoneFinder::new(avatar).find(avatar, role)
}

/// The nodes whose names match each [`Role`], found in one pass over the names: a file may
/// hold 100 000 nodes, and each is normalized once, not once per role.
pub struct BoneFinder {
    matches: [Vec<usize>; Role::ALL.len()],
    is_joint: Vec<bool>,
}

impl BoneFinder {
    pub fn new(avatar: &Avatar) -> BoneFinder {
        let mut matches: [Vec<usize>; Role::ALL.len()] = Default::default();
        let mut name = String::new();
        for (n, node) in avatar.nodes.iter().enumerate() {
            normalize_bone_name_into(&node.name, &mut name);
            for (found, role) in matches.iter_mut().zip(Role::ALL) {
                if role.names().contains(&name.as_str()) {
                    found.push(n);
                }
            }
        }
        let mut is_joint = vec![false; avatar.nodes.len()];
        for &j in avatar.skins.iter().flat_map(|s| &s.joints) {
            is_joint[j] = true;
        }
        BoneFinder { matches, is_joint }
    }

    pub fn find(&self, avatar: &Avatar, role: Role) -> Option<usize> {
        if let Some(vrm) = role.vrm_name()
            && let Some(&n) = avatar.humanoid.get(vrm)
        {
            return Some(n);
        }
        let matches = &self.matches[role as usize];
        matches
            .iter()
            .copied()
            .find(|&n| self.is_joint[n])
            .or(matches.first().copied())
    }
}

/// three.js's `PropertyBinding.sanitizeNodeName`, which the thesis's configs were written
/// against: whitespace → `_`, `[ ] . : /` removed.
fn sanitize_three_name(name: &str) -> String {
    name.chars()
        .filter(|c| !matches!(c, '[' | ']' | '.' | ':' | '/'))
        .map(|c| if c.is_whitespace() { '_' } else { c })
        .collect()
}

fn node_named(avatar: &Avatar, name: &str) -> Option<usize> {
    avatar.node_by_name(name).or_else(|| {
        let wanted = sanitize_three_name(name);
        (0..avatar.nodes.len()).find(|&n| sanitize_three_name(&avatar.nodes[n].name) == wanted)
    })
}

impl Rig {
    /// The mapping for an avatar: from its config, or the defaults when `config` is `None`.
    pub fn new(avatar: &Avatar, config: Option<&Config>) -> Result<Rig, ConfigError> {
        let bones = BoneFinder::new(avatar);
        let mut rig = match config {
            Some(Config::Kamen(k)) => Self::from_kamen(avatar, k)?,
            Some(Config::Thesis(t)) => Self::from_thesis(avatar, t)?,
            None => Self::defaults(avatar, &bones),
        };
        rig.head = rig.head.or_else(|| bones.find(avatar, Role::Head));
        let mut driven: Vec<(usize, usize)> = rig
            .morphs
            .iter()
            .flat_map(|m| m.binds.iter().map(|&(mesh, t, _)| (mesh, t)))
            .collect();
        driven.sort_unstable();
        driven.dedup();
        rig.driven = driven;
        Ok(rig)
    }

    fn empty() -> Rig {
        Rig {
            bones: Vec::new(),
            morphs: Vec::new(),
            expressions: Vec::new(),
            vrm: false,
            driven: Vec::new(),
            scale: None,
            camera: None,
            head: None,
            summary: Vec::new(),
        }
    }

    fn from_kamen(avatar: &Avatar, config: &KamenConfig) -> Result<Rig, ConfigError> {
        let mut rig = Rig::empty();
        rig.scale = config.scale;
        rig.camera = config.camera.as_ref().map(|c| CameraHint::LookAt {
            position: Vec3::from(c.position),
            target: Vec3::from(c.target),
        });
        for entry in &config.bones {
            let node = node_named(avatar, &entry.node).ok_or_else(|| {
                ConfigError(format!(
                    "bone `{}` is not a node of this avatar",
                    entry.node
                ))
            })?;
            rig.summary
                .push(format!("bone {} ← {}", avatar.nodes[node].name, entry.from));
            rig.bones.push(BoneDriver {
                node,
                action: BoneAction::Local {
                    axis: entry.axis.vector(),
                    input: Input::param(entry.from.clone()),
                    gain: entry.gain,
                    offset: entry.offset,
                    min: entry.min.unwrap_or(f32::NEG_INFINITY),
                    max: entry.max.unwrap_or(f32::INFINITY),
                },
            });
        }
        for entry in &config.morphs {
            let mut binds = Vec::new();
            for (mi, mesh) in avatar.meshes.iter().enumerate() {
                if let Some(only) = &entry.mesh {
                    let node_match = avatar
                        .nodes
                        .iter()
                        .any(|n| n.mesh == Some(mi) && &n.name == only);
                    if &mesh.name != only && !node_match {
                        continue;
                    }
                }
                for (ti, name) in mesh.target_names.iter().enumerate() {
                    if name == &entry.target {
                        binds.push((mi, ti, 1.0));
                    }
                }
            }
            if binds.is_empty() {
                return Err(ConfigError(format!(
                    "morph target `{}` is not in this avatar{}",
                    entry.target,
                    entry
                        .mesh
                        .as_ref()
                        .map(|m| format!(" (mesh `{m}`)"))
                        .unwrap_or_default()
                )));
            }
            rig.summary
                .push(format!("morph {} ← {}", entry.target, entry.from));
            rig.morphs.push(MorphDriver {
                binds,
                input: Input::param(entry.from.clone()),
                gain: entry.gain,
                offset: entry.offset,
                curve: entry.curve,
                label: entry.target.clone(),
            });
        }
        Ok(rig)
    }

    fn from_thesis(avatar: &Avatar, config: &ThesisConfig) -> Result<Rig, ConfigError> {
        let b = &config.bones;
        let (m, o) = (&b.multipliers, &b.offsets);
        let mut rig = Rig::empty();
        rig.scale = config.scale_factor;
        rig.camera = config.camera_position.map(|p| CameraHint::Thesis {
            position: Vec3::new(p.x, p.y, p.z),
            offset_y: config.camera_offset_y.unwrap_or(0.0),
        });
        let resolve = |key: &str, name: &Option<String>| -> Result<Option<usize>, ConfigError> {
            match name {
                None => Ok(None),
                Some(name) => node_named(avatar, name).map(Some).ok_or_else(|| {
                    ConfigError(format!(
                        "thesis format: bones.{key} `{name}` is not a node of this avatar"
                    ))
                }),
            }
        };
        let rest_euler = |n: usize| -> [f32; 3] {
            let (x, y, z) = avatar.nodes[n].rotation.to_euler(EulerRot::XYZ);
            [x, y, z]
        };
        let term = |input, multiplier, offset, base| {
            Some(EulerTerm {
                input,
                multiplier,
                offset,
                base,
            })
        };
        use LegacyField as L;
        if let Some(jaw) = resolve("bone_jaw", &b.bone_jaw)? {
            let base = rest_euler(jaw);
            let mut terms = [None, None, None];
            terms[0] = term(L::Gap, m.jaw, o.jaw, base[0]);
            rig.bones.push(BoneDriver {
                node: jaw,
                action: BoneAction::ThesisEuler { terms },
            });
            rig.summary
                .push(format!("bone {} ← legacy.gap", avatar.nodes[jaw].name));
        }
        if let Some(head) = resolve("bone_head", &b.bone_head)? {
            rig.head = Some(head);
            let terms = [
                term(L::Nod, m.head_nod, o.head_nod, 0.0),
                term(L::Turn, m.head_turn, o.head_turn, 0.0),
                term(L::Rot, m.head_rot, o.head_rot, 0.0),
            ];
            rig.bones.push(BoneDriver {
                node: head,
                action: BoneAction::ThesisEuler { terms },
            });
            rig.summary.push(format!(
                "bone {} ← legacy.nod, legacy.turn, legacy.rot",
                avatar.nodes[head].name
            ));
        }
        let (h, v) = config.eye_axes()?;
        let eyes = [
            (
                "bone_eye_L",
                &b.bone_eye_l,
                (L::EyeLH, m.eye_l_h, o.eye_l_h),
                (L::EyeLV, m.eye_l_v, o.eye_l_v),
            ),
            (
                "bone_eye_R",
                &b.bone_eye_r,
                (L::EyeRH, m.eye_r_h, o.eye_r_h),
                (L::EyeRV, m.eye_r_v, o.eye_r_v),
            ),
        ];
        for (key, name, hor, ver) in eyes {
            if let Some(eye) = resolve(key, name)? {
                let mut terms = [None, None, None];
                terms[v] = term(ver.0, ver.1, ver.2, 0.0);
                terms[h] = term(hor.0, hor.1, hor.2, 0.0);
                rig.bones.push(BoneDriver {
                    node: eye,
                    action: BoneAction::ThesisEuler { terms },
                });
                rig.summary.push(format!(
                    "bone {} ← legacy eye values",
                    avatar.nodes[eye].name
                ));
            }
        }
        let lids = [
            (
                "bone_eyelid_L",
                &b.bone_eyelid_l,
                L::BlinkL,
                b.eyelid_closed.left,
            ),
            (
                "bone_eyelid_R",
                &b.bone_eyelid_r,
                L::BlinkR,
                b.eyelid_closed.right,
            ),
        ];
        for (key, name, input, closed) in lids {
            if let Some(lid) = resolve(key, name)? {
                rig.bones.push(BoneDriver {
                    node: lid,
                    action: BoneAction::ThesisEyelid { input, closed },
                });
                rig.summary.push(format!(
                    "bone {} closed while blink < {}",
                    avatar.nodes[lid].name,
                    Legacy::BLINK_THRESHOLD
                ));
            }
        }
        Ok(rig)
    }

    /// The mapping without a config: head and neck bones share the head rotation, eye bones
    /// follow the gaze, morphs follow VRM expressions or known target names. Per face feature
    /// (mouth opening, each eyelid, a VRM's gaze) the morph targets win: the jaw, eyelid and
    /// eye bones are driven only when no morph follows the same value.
    fn defaults(avatar: &Avatar, bones: &BoneFinder) -> Rig {
        use Param::*;
        let mut rig = Rig::empty();
        let rest = Pose::rest(avatar);
        let world = world_matrices(avatar, &rest.rotations, glam::Mat4::IDENTITY);
        let rest_world = |n: usize| world[n].to_scale_rotation_translation().1.normalize();
        let model = |rig: &mut Rig, node: usize, terms: Vec<(Vec3, Input, f32)>| {
            let what: Vec<String> = terms.iter().map(|(_, i, _)| i.describe()).collect();
            rig.summary.push(format!(
                "bone {} ← {}",
                avatar.nodes[node].name,
                what.join(", ")
            ));
            rig.bones.push(BoneDriver {
                node,
                action: BoneAction::Model {
                    terms,
                    rest_world: rest_world(node),
                },
            });
        };
        let head = bones.find(avatar, Role::Head);
        let neck = bones.find(avatar, Role::Neck).filter(|&n| Some(n) != head);
        let head_turn = |share: f32| {
            vec![
                (Vec3::Y, Input::param(HeadYaw), share),
                (Vec3::X, Input::param(HeadPitch), share),
                (Vec3::Z, Input::param(HeadRoll), share),
            ]
        };
        match (neck, head) {
            (Some(n), Some(h)) => {
                model(&mut rig, n, head_turn(0.35));
                model(&mut rig, h, head_turn(0.65));
            }
            (None, Some(n)) | (Some(n), None) => model(&mut rig, n, head_turn(1.0)),
            (None, None) => {}
        }

        // Morphs: VRM expressions when the avatar has them, else target names.
        let vrm_expressions = avatar.format != Format::Gltf && !avatar.expressions.is_empty();
        let jaw = bones.find(avatar, Role::Jaw);
        let has_open = jaw.is_some()
            || avatar.expressions.is_empty()
                && avatar
                    .meshes
                    .iter()
                    .flat_map(|m| &m.target_names)
                    .any(|n| is_mouth_open(&normalize_morph_name(n)));
        let mut morphs: Vec<MorphDriver> = Vec::new();
        let mut expressions: Vec<ExpressionDriver> = Vec::new();
        rig.vrm = avatar.format != Format::Gltf;
        if vrm_expressions {
            let has = |name: &str| avatar.expressions.iter().any(|e| e.name == name);
            let split_blink = has("blinkLeft") && has("blinkRight");
            // "Perfect sync": a VRM with (most of) the ARKit shapes as its own expressions is
            // driven by them alone; its presets would show the same smile, blink or vowel twice.
            let perfect_sync = ARKIT_BLENDSHAPES.iter().filter(|n| has(n)).count() >= 26;
            for (i, e) in avatar.expressions.iter().enumerate() {
                // With a lookAt, the look expressions follow the gaze through its range maps.
                let looked_at = avatar.look_at.is_some()
                    && crate::vrm::LOOK_AT_EXPRESSIONS.contains(&e.name.as_str());
                let preset = crate::vrm::PRESETS.contains(&e.name.as_str());
                if !e.binds_anything()
                    || (e.name == "blink" && split_blink)
                    || looked_at
                    || (perfect_sync && preset)
                {
                    continue;
                }
                if let Some(input) = vrm_expression_input(&e.name, !has_open) {
                    expressions.push(ExpressionDriver {
                        expression: i,
                        input,
                    });
                }
            }
        } else {
            for (mi, mesh) in avatar.meshes.iter().enumerate() {
                for (ti, name) in mesh.target_names.iter().enumerate() {
                    if let Some(input) = default_morph_input(name, !has_open) {
                        morphs.push(MorphDriver::linear(
                            name.clone(),
                            vec![(mi, ti, 1.0)],
                            input,
                        ));
                    }
                }
            }
        }

        // Eyes: the bones, unless VRM look expressions move them, or the VRM's lookAt does.
        // ARKit `eyeLook*` targets do not count: on such rigs they shape the lids around
        // eyeballs that the bones still turn.
        let follows = |input: &Input| {
            morphs.iter().any(|m| m.input.shares_value(input))
                || expressions.iter().any(|e| e.input.shares_value(input))
        };
        let eyes = [
            (Role::LeftEye, GazeLX, GazeLY),
            (Role::RightEye, GazeRX, GazeRY),
        ];
        for (role, x, y) in eyes {
            let gaze = Input {
                shape: None,
                terms: vec![(x.clone(), 1.0), (y.clone(), 1.0)],
            };
            if let Some(e) = bones.find(avatar, role)
                && avatar.look_at.is_none()
                && !(vrm_expressions && follows(&gaze))
            {
                model(
                    &mut rig,
                    e,
                    vec![
                        (Vec3::Y, Input::param(x), 0.35),
                        (Vec3::X, Input::param(y), -0.3),
                    ],
                );
            }
        }

        // Jaw and eyelids: the artist's morph targets when some follow the same value, the
        // bone otherwise — never both, which would open the mouth or close the lids twice.
        let features = [
            (jaw, Input::shape_or("jawOpen", &[(MouthOpen, 1.0)]), 0.3),
            (
                bones.find(avatar, Role::LeftEyelid),
                Input::shape_or("eyeBlinkLeft", &[(BlinkL, 1.0)]),
                0.6,
            ),
            (
                bones.find(avatar, Role::RightEyelid),
                Input::shape_or("eyeBlinkRight", &[(BlinkR, 1.0)]),
                0.6,
            ),
        ];
        for (bone, input, gain) in features {
            if let Some(node) = bone
                && !follows(&input)
            {
                model(&mut rig, node, vec![(Vec3::X, input, gain)]);
            }
        }
        for driver in expressions {
            rig.summary.push(format!(
                "expression {} ← {}",
                avatar.expressions[driver.expression].name,
                driver.input.describe()
            ));
            rig.expressions.push(driver);
        }
        if let Some(look) = &avatar.look_at {
            rig.summary.push(format!(
                "lookAt ({}) ← eyes.gaze, ±{} ° yaw, ±{} ° pitch",
                match look.kind {
                    crate::look_at::LookAtKind::Bone => "eye bones",
                    crate::look_at::LookAtKind::Expression => "look expressions",
                },
                crate::look_at::GAZE_YAW_DEGREES,
                crate::look_at::GAZE_PITCH_DEGREES
            ));
        }
        for morph in morphs {
            rig.summary.push(format!(
                "morph {} ← {}",
                morph.label,
                morph.input.describe()
            ));
            rig.morphs.push(morph);
        }
        rig
    }

    /// Poses the avatar for a face: rest rotations and default weights, then every driver.
    pub fn apply(&self, avatar: &Avatar, face: &Face, pose: &mut Pose) {
        for (n, node) in avatar.nodes.iter().enumerate() {
            pose.rotations[n] = node.rotation;
        }
        for (mi, mesh) in avatar.meshes.iter().enumerate() {
            pose.weights[mi].copy_from_slice(&mesh.default_weights);
        }
        for driver in &self.bones {
            let r = &mut pose.rotations[driver.node];
            match &driver.action {
                BoneAction::Local {
                    axis,
                    input,
                    gain,
                    offset,
                    min,
                    max,
                } => {
                    let angle = (offset + gain * input.value(face)).clamp(*min, *max);
                    *r = (*r * Quat::from_axis_angle(*axis, angle)).normalize();
                }
                BoneAction::Model { terms, rest_world } => {
                    let turn = terms.iter().fold(Quat::IDENTITY, |q, (axis, input, gain)| {
                        q * Quat::from_axis_angle(*axis, gain * input.value(face))
                    });
                    *r = (*r * rest_world.inverse() * turn * *rest_world).normalize();
                }
                BoneAction::ThesisEuler { terms } => {
                    if !face.has_legacy {
                        continue;
                    }
                    let (x, y, z) = r.to_euler(EulerRot::XYZ);
                    let mut e = [x, y, z];
                    for (c, term) in terms.iter().enumerate() {
                        if let Some(t) = term {
                            e[c] = t.base + t.input.of(&face.legacy) * t.multiplier + t.offset;
                        }
                    }
                    *r = Quat::from_euler(EulerRot::XYZ, e[0], e[1], e[2]);
                }
                BoneAction::ThesisEyelid { input, closed } => {
                    if !face.has_legacy {
                        continue;
                    }
                    if input.of(&face.legacy) < Legacy::BLINK_THRESHOLD {
                        let (_, y, z) = r.to_euler(EulerRot::XYZ);
                        *r = Quat::from_euler(EulerRot::XYZ, *closed, y, z);
                    }
                }
            }
        }
        for &(mesh, target) in &self.driven {
            pose.weights[mesh][target] = 0.0;
        }
        for driver in &self.morphs {
            let x = driver.offset + driver.gain * driver.input.value(face);
            let w = driver.curve.apply(x).clamp(0.0, 1.0);
            for &(mesh, target, scale) in &driver.binds {
                pose.weights[mesh][target] += w * scale;
            }
        }
        for &(mesh, target) in &self.driven {
            let w = &mut pose.weights[mesh][target];
            *w = w.clamp(0.0, 1.0);
        }
        if self.vrm {
            let mut weights = vec![0.0; avatar.expressions.len()];
            for driver in &self.expressions {
                weights[driver.expression] = driver.input.value(face).clamp(0.0, 1.0);
            }
            let gaze = avatar.look_at.as_ref().map(|look| {
                crate::look_at::drive(avatar, look, face, &mut weights, &mut pose.rotations)
            });
            pose.expressions = crate::expression::evaluate(avatar, &weights, &mut pose.weights);
            pose.expressions.gaze = gaze;
        }
        crate::constraint::apply(avatar, &mut pose.rotations);
    }
}
