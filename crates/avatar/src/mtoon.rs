//! MToon, the VRM toon material: VRM 1.0's `VRMC_materials_mtoon` and VRM 0.x's `VRM/MToon`
//! (and `VRM/Unlit*`) material properties, converted as three-vrm's v0 compatibility layer
//! converts them, into one description the renderer draws.

use glam::{Mat3, Vec2};
use serde_json::Value;

use crate::LoadError;
use crate::model::{AlphaMode, Material};

/// A texture a material samples: the decoded image, its `KHR_texture_transform` (glTF UV
/// convention) and UV set.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TextureRef {
    /// Index into [`crate::Avatar::images`].
    pub image: usize,
    pub transform: Mat3,
    pub uv_set: u32,
    /// The sampler's wrapping along u and v.
    pub wrap: [Wrap; 2],
}

/// A glTF sampler's wrapping mode.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
pub enum Wrap {
    #[default]
    Repeat,
    ClampToEdge,
    MirroredRepeat,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
pub enum OutlineWidthMode {
    #[default]
    None,
    /// `outline_width` is metres in world space.
    World,
    /// `outline_width` is a fraction of the screen's height.
    Screen,
}

/// Every MToon parameter (VRM 1.0's names and defaults; colours linear).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MToon {
    /// The base colour texture, with its sampler (the material's `base_color_image`).
    pub base_texture: Option<TextureRef>,
    pub shade_color: [f32; 3],
    pub shade_texture: Option<TextureRef>,
    pub shading_shift: f32,
    pub shading_shift_texture: Option<TextureRef>,
    pub shading_shift_texture_scale: f32,
    pub shading_toony: f32,
    pub gi_equalization: f32,
    pub matcap_color: [f32; 3],
    pub matcap_texture: Option<TextureRef>,
    pub rim_color: [f32; 3],
    pub rim_texture: Option<TextureRef>,
    pub rim_lighting_mix: f32,
    pub rim_fresnel_power: f32,
    pub rim_lift: f32,
    pub outline_width_mode: OutlineWidthMode,
    pub outline_width: f32,
    pub outline_width_texture: Option<TextureRef>,
    pub outline_color: [f32; 3],
    pub outline_lighting_mix: f32,
    pub uv_animation_mask_texture: Option<TextureRef>,
    /// UV units (and radians) per second.
    pub uv_scroll_x: f32,
    pub uv_scroll_y: f32,
    pub uv_rotation: f32,
    pub transparent_with_z_write: bool,
    pub render_queue_offset: i32,
    /// glTF's normal map and emission, which MToon uses.
    pub normal_texture: Option<TextureRef>,
    pub normal_scale: f32,
    pub emissive: [f32; 3],
    pub emissive_texture: Option<TextureRef>,
}

impl Default for MToon {
    /// three-vrm's `MToonMaterial` defaults.
    fn default() -> MToon {
        MToon {
            base_texture: None,
            shade_color: [0.0; 3],
            shade_texture: None,
            shading_shift: 0.0,
            shading_shift_texture: None,
            shading_shift_texture_scale: 1.0,
            shading_toony: 0.9,
            gi_equalization: 0.9,
            matcap_color: [1.0; 3],
            matcap_texture: None,
            rim_color: [0.0; 3],
            rim_texture: None,
            rim_lighting_mix: 1.0,
            rim_fresnel_power: 5.0,
            rim_lift: 0.0,
            outline_width_mode: OutlineWidthMode::None,
            outline_width: 0.0,
            outline_width_texture: None,
            outline_color: [0.0; 3],
            outline_lighting_mix: 1.0,
            uv_animation_mask_texture: None,
            uv_scroll_x: 0.0,
            uv_scroll_y: 0.0,
            uv_rotation: 0.0,
            transparent_with_z_write: false,
            render_queue_offset: 0,
            normal_texture: None,
            normal_scale: 1.0,
            emissive: [0.0; 3],
            emissive_texture: None,
        }
    }
}

impl MToon {
    /// Whether an inverted hull is drawn around the mesh.
    pub fn has_outline(&self) -> bool {
        self.outline_width_mode != OutlineWidthMode::None && self.outline_width > 0.0
    }

    /// three-vrm's render order within its queue: transparent without z-write after the rest.
    pub fn render_order(&self) -> i32 {
        (if self.transparent_with_z_write { 0 } else { 19 }) + self.render_queue_offset
    }
}

/// Resolves a glTF texture info (`{"index", "texCoord", "extensions"}`) to a decoded image.
pub(crate) type TextureResolver<'a> = dyn FnMut(&Value) -> Result<TextureRef, LoadError> + 'a;

fn color3(value: &Value) -> Option<[f32; 3]> {
    let a = value.as_array()?;
    (a.len() >= 3).then(|| std::array::from_fn(|i| a[i].as_f64().unwrap_or(0.0) as f32))
}

fn number(value: &Value) -> Option<f32> {
    value.as_f64().map(|v| v as f32)
}

/// VRM 0.x stores colours in gamma space.
fn gamma_to_linear(c: f32) -> f32 {
    c.max(0.0).powf(2.2)
}

/// Reads MToon for every material of a VRM 1.0 or 0.x file into `materials` (VRM 0.x's also
/// replace the glTF material's colour, texture, alpha and culling, as three-vrm does).
pub(crate) fn parse(
    json: &Value,
    materials: &mut [Material],
    texture: &mut TextureResolver,
) -> Result<(), LoadError> {
    let mut optional = |info: &Value| -> Result<Option<TextureRef>, LoadError> {
        if info.get("index").is_some() {
            texture(info).map(Some)
        } else {
            Ok(None)
        }
    };
    let defs = json["materials"].as_array().cloned().unwrap_or_default();
    if let Some(properties) = json["extensions"]["VRM"]["materialProperties"].as_array() {
        let queues = RenderQueues::new(properties);
        for (i, p) in properties.iter().enumerate() {
            let Some(material) = materials.get_mut(i) else {
                continue;
            };
            let shader = p["shader"].as_str().unwrap_or("");
            if shader == "VRM/MToon" || shader.starts_with("VRM/Unlit") {
                let mtoon = vrm0_material(p, shader, material, &queues, &mut optional)?;
                material.unlit = false;
                material.mtoon = Some(Box::new(mtoon));
            }
        }
        return Ok(());
    }
    for (i, def) in defs.iter().enumerate() {
        let Some(ext) = def["extensions"].get("VRMC_materials_mtoon") else {
            continue;
        };
        let Some(material) = materials.get_mut(i) else {
            continue;
        };
        let d = MToon::default();
        let f = |key: &str, default: f32| number(&ext[key]).unwrap_or(default);
        let mtoon = MToon {
            shade_color: color3(&ext["shadeColorFactor"]).unwrap_or(d.shade_color),
            base_texture: optional(&def["pbrMetallicRoughness"]["baseColorTexture"])?,
            shade_texture: optional(&ext["shadeMultiplyTexture"])?,
            shading_shift: f("shadingShiftFactor", d.shading_shift),
            shading_shift_texture: optional(&ext["shadingShiftTexture"])?,
            shading_shift_texture_scale: number(&ext["shadingShiftTexture"]["scale"])
                .unwrap_or(d.shading_shift_texture_scale),
            shading_toony: f("shadingToonyFactor", d.shading_toony),
            gi_equalization: f("giEqualizationFactor", d.gi_equalization),
            matcap_color: color3(&ext["matcapFactor"]).unwrap_or(d.matcap_color),
            matcap_texture: optional(&ext["matcapTexture"])?,
            rim_color: color3(&ext["parametricRimColorFactor"]).unwrap_or(d.rim_color),
            rim_texture: optional(&ext["rimMultiplyTexture"])?,
            rim_lighting_mix: f("rimLightingMixFactor", d.rim_lighting_mix),
            rim_fresnel_power: f("parametricRimFresnelPowerFactor", d.rim_fresnel_power),
            rim_lift: f("parametricRimLiftFactor", d.rim_lift),
            outline_width_mode: match ext["outlineWidthMode"].as_str() {
                Some("worldCoordinates") => OutlineWidthMode::World,
                Some("screenCoordinates") => OutlineWidthMode::Screen,
                _ => OutlineWidthMode::None,
            },
            outline_width: f("outlineWidthFactor", d.outline_width),
            outline_width_texture: optional(&ext["outlineWidthMultiplyTexture"])?,
            outline_color: color3(&ext["outlineColorFactor"]).unwrap_or(d.outline_color),
            outline_lighting_mix: f("outlineLightingMixFactor", d.outline_lighting_mix),
            uv_animation_mask_texture: optional(&ext["uvAnimationMaskTexture"])?,
            uv_scroll_x: f("uvAnimationScrollXSpeedFactor", d.uv_scroll_x),
            uv_scroll_y: f("uvAnimationScrollYSpeedFactor", d.uv_scroll_y),
            uv_rotation: f("uvAnimationRotationSpeedFactor", d.uv_rotation),
            transparent_with_z_write: ext["transparentWithZWrite"].as_bool().unwrap_or(false),
            render_queue_offset: ext["renderQueueOffsetNumber"].as_i64().unwrap_or(0) as i32,
            normal_texture: optional(&def["normalTexture"])?,
            normal_scale: number(&def["normalTexture"]["scale"]).unwrap_or(1.0),
            // KHR_materials_emissive_strength scales it (three.js's emissiveIntensity).
            emissive: color3(&def["emissiveFactor"]).unwrap_or([0.0; 3]).map(|c| {
                c * number(
                    &def["extensions"]["KHR_materials_emissive_strength"]["emissiveStrength"],
                )
                .unwrap_or(1.0)
            }),
            emissive_texture: optional(&def["emissiveTexture"])?,
        };
        // MToon replaces KHR_materials_unlit (exporters add it as a fallback).
        material.unlit = false;
        material.mtoon = Some(Box::new(mtoon));
    }
    Ok(())
}

/// A VRM 0.x material's alpha mode: blended, else cut out at `cutoff`, else opaque.
fn set_alpha(material: &mut Material, transparent: bool, cutout: bool, cutoff: f32) {
    material.alpha_mode = if transparent {
        AlphaMode::Blend
    } else if cutout {
        AlphaMode::Mask
    } else {
        AlphaMode::Opaque
    };
    material.alpha_cutoff = if cutout { cutoff } else { 0.5 };
}

/// VRM 0.x's transparent render queues mapped onto VRM 1.0's offsets (three-vrm's
/// `_populateRenderQueueMap`): the queues in use, in order, onto −9…0 (without z-write) and
/// 0…9 (with).
struct RenderQueues {
    transparent: Vec<i64>,
    transparent_z_write: Vec<i64>,
}

fn vrm0_transparency(p: &Value) -> (bool, bool) {
    let shader = p["shader"].as_str().unwrap_or("");
    let z_write_shader = shader == "VRM/UnlitTransparentZWrite";
    let transparent = p["keywordMap"].get("_ALPHABLEND_ON").is_some()
        || shader == "VRM/UnlitTransparent"
        || z_write_shader;
    let z_write = p["floatProperties"]["_ZWrite"].as_f64() == Some(1.0) || z_write_shader;
    (transparent, z_write)
}

impl RenderQueues {
    fn new(properties: &[Value]) -> RenderQueues {
        let mut queues = RenderQueues {
            transparent: Vec::new(),
            transparent_z_write: Vec::new(),
        };
        for p in properties {
            let (transparent, z_write) = vrm0_transparency(p);
            if let (true, Some(queue)) = (transparent, p["renderQueue"].as_i64()) {
                let list = if z_write {
                    &mut queues.transparent_z_write
                } else {
                    &mut queues.transparent
                };
                if !list.contains(&queue) {
                    list.push(queue);
                }
            }
        }
        queues.transparent.sort_unstable();
        queues.transparent_z_write.sort_unstable();
        queues
    }

    fn offset(&self, p: &Value) -> i32 {
        let (transparent, z_write) = vrm0_transparency(p);
        let Some(queue) = p["renderQueue"].as_i64().filter(|_| transparent) else {
            return 0;
        };
        if z_write {
            let i = self
                .transparent_z_write
                .iter()
                .position(|&q| q == queue)
                .unwrap_or(0);
            i.min(9) as i32
        } else {
            let n = self.transparent.len() as i32;
            let i = self
                .transparent
                .iter()
                .position(|&q| q == queue)
                .unwrap_or(0) as i32;
            (i - n + 1).clamp(-9, 0)
        }
    }
}

/// One VRM 0.x material's properties as MToon, updating the glTF material as three-vrm's
/// `VRMMaterialsV0CompatPlugin` rewrites it.
fn vrm0_material(
    p: &Value,
    shader: &str,
    material: &mut Material,
    queues: &RenderQueues,
    optional: &mut dyn FnMut(&Value) -> Result<Option<TextureRef>, LoadError>,
) -> Result<MToon, LoadError> {
    let floats = &p["floatProperties"];
    let vectors = &p["vectorProperties"];
    let textures = &p["textureProperties"];
    let float = |key: &str, default: f32| number(&floats[key]).unwrap_or(default);
    let vector = |key: &str, default: [f32; 4]| -> [f32; 4] {
        vectors[key]
            .as_array()
            .filter(|a| a.len() >= 4)
            .map(|a| std::array::from_fn(|i| a[i].as_f64().unwrap_or(0.0) as f32))
            .unwrap_or(default)
    };
    let linear = |c: [f32; 4]| {
        [
            gamma_to_linear(c[0]),
            gamma_to_linear(c[1]),
            gamma_to_linear(c[2]),
        ]
    };
    // Every texture takes the main texture's scale and offset (Unity's `_MainTex_ST`).
    let st = vector("_MainTex", [0.0, 0.0, 1.0, 1.0]);
    let (offset, scale) = (
        Vec2::new(st[0], 1.0 - st[3] - st[1]),
        Vec2::new(st[2], st[3]),
    );
    let transform = Mat3::from_translation(offset) * Mat3::from_scale(scale);
    let mut texture = |key: &str| -> Result<Option<TextureRef>, LoadError> {
        match textures[key].as_u64() {
            Some(index) => Ok(optional(&serde_json::json!({ "index": index }))?
                .map(|t| TextureRef { transform, ..t })),
            None => Ok(None),
        }
    };

    let (transparent, z_write) = vrm0_transparency(p);
    let main = texture("_MainTex")?;
    let color = vector("_Color", [1.0, 1.0, 1.0, 1.0]);
    let lit = linear(color);
    // Alpha is stored linear for MToon; three-vrm converts an unlit material's as a colour.
    let alpha = if shader.starts_with("VRM/Unlit") {
        gamma_to_linear(color[3])
    } else {
        color[3]
    };
    material.base_color = [lit[0], lit[1], lit[2], alpha];
    material.base_color_image = main.map(|t| t.image);
    material.base_color_transform = main.map_or(Mat3::IDENTITY, |t| t.transform);
    material.base_color_uv_set = 0;
    let render_queue_offset = queues.offset(p);
    if shader.starts_with("VRM/Unlit") {
        set_alpha(
            material,
            transparent,
            shader == "VRM/UnlitCutout",
            float("_Cutoff", 0.5),
        );
        // An unlit material is MToon shaded entirely by its own colour.
        return Ok(MToon {
            shade_color: lit,
            base_texture: main,
            shade_texture: main,
            transparent_with_z_write: shader == "VRM/UnlitTransparentZWrite",
            render_queue_offset,
            ..MToon::default()
        });
    }
    // MToon's own blend switch is the keyword's value (the render queue's test above, as in
    // three-vrm, only its presence).
    let transparent = p["keywordMap"]["_ALPHABLEND_ON"].as_bool().unwrap_or(false);
    let cutout = p["keywordMap"]["_ALPHATEST_ON"].as_bool().unwrap_or(false);
    set_alpha(material, transparent, cutout, float("_Cutoff", 0.5));
    material.double_sided = float("_CullMode", 2.0) == 0.0;

    let shift = float("_ShadeShift", 0.0);
    let toony = float("_ShadeToony", 0.9);
    let toony = toony + (1.0 - toony) * (0.5 + 0.5 * shift);
    let gi = float("_IndirectLightIntensity", 0.1);
    let matcap = texture("_SphereAdd")?;
    let outline_mode = match float("_OutlineWidthMode", 0.0) as i64 {
        1 => OutlineWidthMode::World,
        2 => OutlineWidthMode::Screen,
        _ => OutlineWidthMode::None,
    };
    Ok(MToon {
        base_texture: main,
        shade_color: linear(vector("_ShadeColor", [0.97, 0.81, 0.86, 1.0])),
        shade_texture: texture("_ShadeTexture")?,
        shading_shift: -shift - (1.0 - toony),
        shading_toony: toony,
        // VRM 0.x has no shading shift texture.
        shading_shift_texture: None,
        shading_shift_texture_scale: 1.0,
        gi_equalization: if gi != 0.0 {
            1.0 - gi
        } else {
            MToon::default().gi_equalization
        },
        matcap_color: if matcap.is_some() {
            [1.0; 3]
        } else {
            MToon::default().matcap_color
        },
        matcap_texture: matcap.map(|t| TextureRef {
            transform: Mat3::IDENTITY,
            ..t
        }),
        rim_color: linear(vector("_RimColor", [0.0, 0.0, 0.0, 1.0])),
        rim_texture: texture("_RimTexture")?,
        rim_lighting_mix: float("_RimLightingMix", 0.0),
        rim_fresnel_power: float("_RimFresnelPower", 1.0),
        rim_lift: float("_RimLift", 0.0),
        outline_width_mode: outline_mode,
        outline_width: 0.01 * float("_OutlineWidth", 0.0),
        outline_width_texture: texture("_OutlineWidthTexture")?,
        outline_color: linear(vector("_OutlineColor", [0.0, 0.0, 0.0, 1.0])),
        outline_lighting_mix: if float("_OutlineColorMode", 0.0) == 1.0 {
            float("_OutlineLightingMix", 1.0)
        } else {
            0.0
        },
        uv_animation_mask_texture: texture("_UvAnimMaskTexture")?,
        uv_scroll_x: float("_UvAnimScrollX", 0.0),
        uv_scroll_y: -float("_UvAnimScrollY", 0.0),
        uv_rotation: float("_UvAnimRotation", 0.0),
        transparent_with_z_write: z_write && transparent,
        render_queue_offset,
        normal_texture: texture("_BumpMap")?,
        normal_scale: float("_BumpScale", 1.0),
        emissive: linear(vector("_EmissionColor", [0.0, 0.0, 0.0, 1.0])),
        emissive_texture: texture("_EmissionMap")?,
    })
}
