//! VRM expressions evaluated as the VRM 1.0 specification (and three-vrm's
//! `VRMExpressionManager`) do: `isBinary`, the override rules of blink, lookAt and mouth
//! expressions, then every bind — morph target weights, material colours and texture
//! transforms.

use crate::model::Avatar;
use crate::vrm::{
    BLINK_EXPRESSIONS, ColorProperty, LOOK_AT_EXPRESSIONS, MOUTH_EXPRESSIONS, Override,
};

/// What expressions do to one material this frame: colour properties moved towards their
/// targets and texture coordinates towards their binds'.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MaterialShift {
    /// Per colour property (in [`ColorProperty`] order): the sum of bind weights and the sum
    /// of weight × target (linear RGBA). A property's value is
    /// `initial × (1 − weight) + weighted`.
    pub colors: [(f32, [f32; 4]); 6],
    /// The sum of texture transform bind weights and of weight × offset and weight × scale:
    /// a texture's offset becomes `initial × (1 − weight) + offset` (scale likewise).
    pub texture_weight: f32,
    pub texture_offset: [f32; 2],
    pub texture_scale: [f32; 2],
}

impl MaterialShift {
    fn is_empty(&self) -> bool {
        self.texture_weight == 0.0 && self.colors.iter().all(|(w, _)| *w == 0.0)
    }

    /// A colour property after the expressions, from its value at rest.
    pub fn color(&self, property: ColorProperty, initial: [f32; 4]) -> [f32; 4] {
        let (weight, weighted) = self.colors[property as usize];
        std::array::from_fn(|i| initial[i] * (1.0 - weight) + weighted[i])
    }

    /// A texture's offset and scale after the expressions, from its own at rest.
    pub fn texture(&self, offset: [f32; 2], scale: [f32; 2]) -> ([f32; 2], [f32; 2]) {
        let w = self.texture_weight;
        (
            std::array::from_fn(|i| offset[i] * (1.0 - w) + self.texture_offset[i]),
            std::array::from_fn(|i| scale[i] * (1.0 - w) + self.texture_scale[i]),
        )
    }
}

/// The expressions' effect on an avatar this frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Expressions {
    /// Each expression's applied weight, after `isBinary` and the overrides.
    pub applied: Vec<f32>,
    /// Per material; `None` where no expression moves it.
    pub materials: Vec<Option<MaterialShift>>,
    /// The lookAt's yaw and pitch (degrees) this frame, when the avatar has a lookAt.
    pub gaze: Option<[f32; 2]>,
}

fn override_amount(rule: Override, weight: f32) -> f32 {
    match rule {
        Override::None => 0.0,
        Override::Block if weight > 0.0 => 1.0,
        Override::Block => 0.0,
        Override::Blend => weight,
    }
}

/// Evaluates the expressions for the weights `weights` (one per expression of the avatar, as
/// the mapping or lookAt set them) and adds their morph binds to `morphs` (the pose's weights
/// per mesh, the bound targets first reset to 0).
pub fn evaluate(avatar: &Avatar, weights: &[f32], morphs: &mut [Vec<f32>]) -> Expressions {
    let expressions = &avatar.expressions;
    let output = |i: usize| {
        let w = weights.get(i).copied().unwrap_or(0.0).clamp(0.0, 1.0);
        if expressions[i].binary {
            if w > 0.5 { 1.0 } else { 0.0 }
        } else {
            w
        }
    };
    let (mut blink, mut look_at, mut mouth) = (1.0_f32, 1.0_f32, 1.0_f32);
    for (i, e) in expressions.iter().enumerate() {
        let w = output(i);
        blink -= override_amount(e.override_blink, w);
        look_at -= override_amount(e.override_look_at, w);
        mouth -= override_amount(e.override_mouth, w);
    }
    let (blink, look_at, mouth) = (blink.max(0.0), look_at.max(0.0), mouth.max(0.0));

    for e in expressions {
        for &(mesh, target, _) in &e.binds {
            morphs[mesh][target] = 0.0;
        }
    }
    let mut result = Expressions {
        applied: vec![0.0; expressions.len()],
        materials: vec![None; avatar.materials.len()],
        gaze: None,
    };
    for (i, e) in expressions.iter().enumerate() {
        let name = e.name.as_str();
        let mut multiplier = 1.0;
        if BLINK_EXPRESSIONS.contains(&name) {
            multiplier *= blink;
        }
        if LOOK_AT_EXPRESSIONS.contains(&name) {
            multiplier *= look_at;
        }
        if MOUTH_EXPRESSIONS.contains(&name) {
            multiplier *= mouth;
        }
        let mut w = output(i) * multiplier;
        // A binary expression partly overridden is off.
        if e.binary && w < 1.0 {
            w = 0.0;
        }
        result.applied[i] = w;
        if w == 0.0 {
            continue;
        }
        for &(mesh, target, weight) in &e.binds {
            morphs[mesh][target] += weight * w;
        }
        for bind in &e.colors {
            let shift = result.materials[bind.material].get_or_insert_with(Default::default);
            let (sum, weighted) = &mut shift.colors[bind.property as usize];
            *sum += w;
            for (v, t) in weighted.iter_mut().zip(bind.target) {
                *v += w * t;
            }
        }
        for bind in &e.texture_transforms {
            let shift = result.materials[bind.material].get_or_insert_with(Default::default);
            shift.texture_weight += w;
            for k in 0..2 {
                shift.texture_offset[k] += w * bind.offset[k];
                shift.texture_scale[k] += w * bind.scale[k];
            }
        }
    }
    for slot in &mut result.materials {
        if slot.as_ref().is_some_and(MaterialShift::is_empty) {
            *slot = None;
        }
    }
    result
}
