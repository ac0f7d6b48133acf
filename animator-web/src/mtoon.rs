//! MToon on the GPU: a three-d `Material` running shaders/mtoon.frag (three-vrm's MToon in world
//! space) for VRM materials, and its outline pass (an inverted hull drawn with the skinned
//! geometry's `OUTLINE` vertex shader). Colour textures are sRGB textures with mipmaps, sampled
//! without a flip in glTF's UV convention, as three.js samples them.

use std::collections::HashMap;

use glam::{Mat3 as GMat3, Vec3 as GVec3};
use kamen_avatar::expression::MaterialShift;
use kamen_avatar::model::{AlphaMode, Image, Material as AvatarMaterial};
use kamen_avatar::mtoon::{MToon, OutlineWidthMode, TextureRef, Wrap};
use kamen_avatar::vrm::ColorProperty;
use three_d::*;

use crate::geometry::renders_through_three_d;

/// The scene's lights as MToon reads them: linear colour × intensity, directions towards the
/// light (world space).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SceneLights {
    pub ambient: [f32; 3],
    pub directional: Vec<(GVec3, [f32; 3])>,
}

impl SceneLights {
    /// The page's three-d lights as MToon takes them (three-d's colour × intensity, linear).
    pub fn of(ambient: &AmbientLight, directional: &[&DirectionalLight]) -> SceneLights {
        let linear = |c: Srgba, intensity: f32| {
            let l = c.to_linear_srgb();
            [l.x * intensity, l.y * intensity, l.z * intensity]
        };
        SceneLights {
            ambient: linear(ambient.color, ambient.intensity),
            directional: directional
                .iter()
                .map(|d| {
                    let towards = -d.direction.normalize();
                    (
                        GVec3::new(towards.x, towards.y, towards.z),
                        linear(d.color, d.intensity),
                    )
                })
                .collect(),
        }
    }
}

/// A skinned geometry drawn as its own outline: the same buffers through the vertex shader's
/// `OUTLINE` variant (pushed out along the normals), front faces culled.
pub struct Outlined<'a, G: Geometry> {
    pub geometry: &'a G,
    pub context: &'a Context,
}

impl<G: Geometry> Geometry for Outlined<'_, G> {
    fn draw(&self, viewer: &dyn Viewer, program: &Program, render_states: RenderStates) {
        self.geometry.draw(viewer, program, render_states);
    }

    fn vertex_shader_source(&self) -> String {
        format!("#define OUTLINE\n{}", self.geometry.vertex_shader_source())
    }

    fn id(&self) -> GeometryId {
        GeometryId(self.geometry.id().0 | 0x0002)
    }

    renders_through_three_d!();

    fn aabb(&self) -> AxisAlignedBoundingBox {
        AxisAlignedBoundingBox::INFINITE
    }
}

/// At most this many directional lights (the shader's array size).
const MAX_DIRECTIONAL_LIGHTS: usize = 4;

/// Which upload of an image a texture samples: the image, whether sRGB-decoded, its wrapping.
type TextureKey = (usize, bool, [Wrap; 2]);

/// An avatar's images on the GPU as MToon samples them: each image once per colour space and
/// sampler wrapping.
pub struct MToonTextures {
    context: Context,
    textures: HashMap<TextureKey, Texture2D>,
}

impl MToonTextures {
    pub fn new(context: &Context) -> MToonTextures {
        MToonTextures {
            context: context.clone(),
            textures: HashMap::new(),
        }
    }

    /// Uploads `texture`'s image (sRGB-decoded by the GPU when `srgb`), once.
    fn upload(&mut self, images: &[Image], texture: &TextureRef, srgb: bool) {
        let context = &self.context;
        let wrapping = |w: Wrap| match w {
            Wrap::Repeat => Wrapping::Repeat,
            Wrap::ClampToEdge => Wrapping::ClampToEdge,
            Wrap::MirroredRepeat => Wrapping::MirroredRepeat,
        };
        let key = (texture.image, srgb, texture.wrap);
        self.textures.entry(key).or_insert_with(|| {
            let image = &images[texture.image];
            let mipmap = Some(Mipmap {
                filter: Interpolation::Linear,
                max_levels: u32::MAX,
                max_ratio: 1,
            });
            // SAFETY: storage of exactly the image's size is allocated before its pixels are
            // written, in a format matching the RGBA8 bytes given.
            unsafe {
                Texture2D::new_unchecked::<[u8; 4]>(
                    context,
                    image.width,
                    image.height,
                    Interpolation::Linear,
                    Interpolation::Linear,
                    mipmap,
                    wrapping(texture.wrap[0]),
                    wrapping(texture.wrap[1]),
                    |texture| {
                        let levels = texture.number_of_mip_maps() as i32;
                        let format = if srgb {
                            context::SRGB8_ALPHA8
                        } else {
                            context::RGBA8
                        };
                        context.tex_storage_2d(
                            context::TEXTURE_2D,
                            levels,
                            format,
                            image.width as i32,
                            image.height as i32,
                        );
                        // Rows as stored (top first): glTF's v runs down the image.
                        context.tex_sub_image_2d(
                            context::TEXTURE_2D,
                            0,
                            0,
                            0,
                            image.width as i32,
                            image.height as i32,
                            context::RGBA,
                            context::UNSIGNED_BYTE,
                            context::PixelUnpackData::Slice(Some(&image.rgba)),
                        );
                    },
                )
            }
        });
    }

    fn get(&self, texture: &TextureRef, srgb: bool) -> &Texture2D {
        &self.textures[&(texture.image, srgb, texture.wrap)]
    }
}

/// One MToon texture slot: the uniform names it binds, whether it is a colour (sRGB) texture,
/// and its `#define`.
struct Slot {
    sampler: &'static str,
    transform: &'static str,
    srgb: bool,
    define: &'static str,
    bit: u16,
}

const SLOTS: [Slot; 8] = [
    Slot {
        sampler: "map",
        transform: "mapUvTransform",
        srgb: true,
        define: "USE_MAP",
        bit: 1 << 0,
    },
    Slot {
        sampler: "shadeMultiplyTexture",
        transform: "shadeMultiplyTextureUvTransform",
        srgb: true,
        define: "USE_SHADEMULTIPLYTEXTURE",
        bit: 1 << 1,
    },
    // three-vrm reads the shading shift texture as a colour texture too.
    Slot {
        sampler: "shadingShiftTexture",
        transform: "shadingShiftTextureUvTransform",
        srgb: true,
        define: "USE_SHADINGSHIFTTEXTURE",
        bit: 1 << 2,
    },
    Slot {
        sampler: "matcapTexture",
        transform: "matcapTextureUvTransform",
        srgb: true,
        define: "USE_MATCAPTEXTURE",
        bit: 1 << 3,
    },
    Slot {
        sampler: "rimMultiplyTexture",
        transform: "rimMultiplyTextureUvTransform",
        srgb: true,
        define: "USE_RIMMULTIPLYTEXTURE",
        bit: 1 << 4,
    },
    Slot {
        sampler: "normalMap",
        transform: "normalMapUvTransform",
        srgb: false,
        define: "USE_NORMALMAP",
        bit: 1 << 5,
    },
    Slot {
        sampler: "emissiveMap",
        transform: "emissiveMapUvTransform",
        srgb: true,
        define: "USE_EMISSIVEMAP",
        bit: 1 << 6,
    },
    Slot {
        sampler: "uvAnimationMaskTexture",
        transform: "uvAnimationMaskTextureUvTransform",
        srgb: false,
        define: "USE_UVANIMATIONMASKTEXTURE",
        bit: 1 << 7,
    },
];
const ALPHA_CUTOFF_BIT: u16 = 1 << 8;
const DOUBLE_SIDED_BIT: u16 = 1 << 9;
const OPAQUE_BIT: u16 = 1 << 10;
const OUTLINE_BIT: u16 = 1 << 11;
/// MToon's shader ids: in the range three-d leaves to applications, clear of surface.rs's.
const MTOON_ID: u16 = 0x2000;

/// The uniforms of one colour property, at rest and after this frame's expressions.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Colors {
    lit: [f32; 4],
    shade: [f32; 3],
    emissive: [f32; 3],
    matcap: [f32; 3],
    rim: [f32; 3],
    outline: [f32; 3],
}

/// One VRM material drawn with MToon, with its per-frame state (expression shifts, the UV
/// animation's offsets).
pub struct MToonSurface {
    params: MToon,
    alpha_mode: AlphaMode,
    alpha_cutoff: f32,
    double_sided: bool,
    /// Per slot: the image and its transform (glTF UV convention).
    textures: [Option<TextureRef>; 8],
    rest: Colors,
    colors: Colors,
    /// Texture offset and scale per slot after the expressions' texture transform binds.
    transforms: [GMat3; 8],
    /// The outline width texture's, likewise.
    outline_width_transform: GMat3,
    /// Accumulated UV animation: scroll x, scroll y, rotation phase.
    uv_animation: [f32; 3],
}

impl MToonSurface {
    /// The MToon of `material`, if it has one; uploads its textures into `textures`.
    pub fn new(
        material: &AvatarMaterial,
        images: &[Image],
        textures: &mut MToonTextures,
    ) -> Option<MToonSurface> {
        let params = material.mtoon.as_deref()?.clone();
        let slots = [
            params.base_texture,
            params.shade_texture,
            params.shading_shift_texture,
            params.matcap_texture,
            params.rim_texture,
            params.normal_texture,
            params.emissive_texture,
            params.uv_animation_mask_texture,
        ];
        for (slot, texture) in SLOTS.iter().zip(&slots) {
            if let Some(t) = texture {
                textures.upload(images, t, slot.srgb);
            }
        }
        if let Some(t) = &params.outline_width_texture {
            textures.upload(images, t, false);
        }
        let rest = Colors {
            lit: material.base_color,
            shade: params.shade_color,
            emissive: params.emissive,
            matcap: params.matcap_color,
            rim: params.rim_color,
            outline: params.outline_color,
        };
        Some(MToonSurface {
            transforms: slots.map(|t| t.map_or(GMat3::IDENTITY, |t| t.transform)),
            outline_width_transform: params
                .outline_width_texture
                .map_or(GMat3::IDENTITY, |t| t.transform),
            params,
            alpha_mode: material.alpha_mode,
            alpha_cutoff: material.alpha_cutoff,
            double_sided: material.double_sided,
            textures: slots,
            rest,
            colors: rest,
            uv_animation: [0.0; 3],
        })
    }

    pub fn transparent(&self) -> bool {
        self.alpha_mode == AlphaMode::Blend
    }

    /// The UV animation so far: scroll x, scroll y (UV units), rotation phase (radians).
    pub fn uv_animation(&self) -> [f32; 3] {
        self.uv_animation
    }

    pub fn has_outline(&self) -> bool {
        self.params.has_outline()
    }

    /// three-vrm's render order of the material (transparent ones are drawn in this order).
    pub fn render_order(&self) -> i32 {
        self.params.render_order()
    }

    /// This frame's state: the expressions' colour and texture transform binds, and `dt`
    /// seconds more of UV animation.
    pub fn update(&mut self, shift: Option<&MaterialShift>, dt: f32) {
        let p = &self.params;
        for (offset, speed) in
            self.uv_animation
                .iter_mut()
                .zip([p.uv_scroll_x, p.uv_scroll_y, p.uv_rotation])
        {
            *offset += dt * speed;
        }
        let rest_transform = |t: &Option<TextureRef>| t.map_or(GMat3::IDENTITY, |t| t.transform);
        let Some(shift) = shift else {
            self.colors = self.rest;
            for (t, slot) in self.transforms.iter_mut().zip(&self.textures) {
                *t = rest_transform(slot);
            }
            self.outline_width_transform = rest_transform(&p.outline_width_texture);
            return;
        };
        let rgb = |c: [f32; 3]| [c[0], c[1], c[2], 1.0];
        let three = |c: [f32; 4]| [c[0], c[1], c[2]];
        let r = &self.rest;
        self.colors = Colors {
            lit: shift.color(ColorProperty::Color, r.lit),
            shade: three(shift.color(ColorProperty::ShadeColor, rgb(r.shade))),
            emissive: three(shift.color(ColorProperty::EmissionColor, rgb(r.emissive))),
            matcap: three(shift.color(ColorProperty::MatcapColor, rgb(r.matcap))),
            rim: three(shift.color(ColorProperty::RimColor, rgb(r.rim))),
            outline: three(shift.color(ColorProperty::OutlineColor, rgb(r.outline))),
        };
        // A texture transform bind moves the offset and scale (its rotation stays) of every
        // texture the material samples at TEXCOORD_0 — not the MatCap, looked up by normal.
        let shifted = |rest: GMat3| {
            let (scale, rotation, offset) = decompose(rest);
            let (offset, scale) = shift.texture(offset, scale);
            compose(scale, rotation, offset)
        };
        for ((t, slot), info) in self.transforms.iter_mut().zip(&self.textures).zip(&SLOTS) {
            *t = if info.sampler == "matcapTexture" {
                rest_transform(slot)
            } else {
                shifted(rest_transform(slot))
            };
        }
        self.outline_width_transform = shifted(rest_transform(&p.outline_width_texture));
    }

    /// The material for drawing this surface (or its outline) with `lights`.
    pub fn pass<'a>(
        &'a self,
        textures: &'a MToonTextures,
        lights: &'a SceneLights,
        outline: bool,
    ) -> MToonPass<'a> {
        MToonPass {
            surface: self,
            textures,
            lights,
            outline,
            cull: None,
        }
    }

    /// The draws of the surface itself: one, or — blended and double-sided — its back faces
    /// and then its front faces, as three.js draws such a material.
    pub fn surface_passes<'a>(
        &'a self,
        textures: &'a MToonTextures,
        lights: &'a SceneLights,
    ) -> Vec<MToonPass<'a>> {
        let pass = self.pass(textures, lights, false);
        if self.transparent() && self.double_sided {
            vec![
                MToonPass {
                    cull: Some(Cull::Front),
                    ..self.pass(textures, lights, false)
                },
                MToonPass {
                    cull: Some(Cull::Back),
                    ..pass
                },
            ]
        } else {
            vec![pass]
        }
    }
}

/// KHR_texture_transform's `T · R · S` back into (scale, rotation, offset).
fn decompose(m: GMat3) -> ([f32; 2], f32, [f32; 2]) {
    let (x, y) = (m.x_axis.truncate(), m.y_axis.truncate());
    let scale = [x.length(), y.length()];
    (scale, x.y.atan2(x.x), [m.z_axis.x, m.z_axis.y])
}

fn compose(scale: [f32; 2], rotation: f32, offset: [f32; 2]) -> GMat3 {
    let (sin, cos) = rotation.sin_cos();
    GMat3::from_translation(offset.into())
        * GMat3::from_cols(
            GVec3::new(cos, sin, 0.0),
            GVec3::new(-sin, cos, 0.0),
            GVec3::Z,
        )
        * GMat3::from_scale(scale.into())
}

fn m3(m: GMat3) -> Mat3 {
    let c = m.to_cols_array_2d();
    Mat3::from_cols(
        vec3(c[0][0], c[0][1], c[0][2]),
        vec3(c[1][0], c[1][1], c[1][2]),
        vec3(c[2][0], c[2][1], c[2][2]),
    )
}

fn v3(c: [f32; 3]) -> Vec3 {
    vec3(c[0], c[1], c[2])
}

/// One draw of an MToon surface or of its outline.
pub struct MToonPass<'a> {
    surface: &'a MToonSurface,
    textures: &'a MToonTextures,
    lights: &'a SceneLights,
    outline: bool,
    /// The faces culled, when not the material's own choice.
    cull: Option<Cull>,
}

impl MToonPass<'_> {
    fn bits(&self) -> u16 {
        let s = self.surface;
        let mut bits = 0;
        for (slot, texture) in SLOTS.iter().zip(&s.textures) {
            if texture.is_some() {
                bits |= slot.bit;
            }
        }
        if s.alpha_mode == AlphaMode::Mask {
            bits |= ALPHA_CUTOFF_BIT;
        }
        if s.double_sided {
            bits |= DOUBLE_SIDED_BIT;
        }
        if s.alpha_mode == AlphaMode::Opaque {
            bits |= OPAQUE_BIT;
        }
        if self.outline {
            bits |= OUTLINE_BIT;
        }
        bits
    }
}

impl Material for MToonPass<'_> {
    fn fragment_shader_source(&self, _lights: &[&dyn Light]) -> String {
        let bits = self.bits();
        let mut defines = String::new();
        for slot in &SLOTS {
            if bits & slot.bit != 0 {
                defines.push_str(&format!("#define {}\n", slot.define));
            }
        }
        for (bit, define) in [
            (ALPHA_CUTOFF_BIT, "ALPHA_CUTOFF"),
            (DOUBLE_SIDED_BIT, "DOUBLE_SIDED"),
            (OPAQUE_BIT, "OPAQUE"),
            (OUTLINE_BIT, "OUTLINE"),
        ] {
            if bits & bit != 0 {
                defines.push_str(&format!("#define {define}\n"));
            }
        }
        format!(
            "{defines}{}{}",
            crate::surface::SRGB_CURVE,
            include_str!("shaders/mtoon.frag")
        )
    }

    fn id(&self) -> EffectMaterialId {
        EffectMaterialId(MTOON_ID | self.bits())
    }

    fn use_uniforms(&self, program: &Program, viewer: &dyn Viewer, _lights: &[&dyn Light]) {
        let s = self.surface;
        let p = &s.params;
        let c = &s.colors;
        let float = |name: &str, value: f32| program.use_uniform_if_required(name, value);
        let color = |name: &str, value: [f32; 3]| program.use_uniform_if_required(name, v3(value));
        color("litFactor", [c.lit[0], c.lit[1], c.lit[2]]);
        float("opacity", c.lit[3]);
        float("alphaCutoff", s.alpha_cutoff);
        color("shadeColorFactor", c.shade);
        float("shadingShiftFactor", p.shading_shift);
        float("shadingToonyFactor", p.shading_toony);
        float("shadingShiftTextureScale", p.shading_shift_texture_scale);
        color("parametricRimColorFactor", c.rim);
        float("rimLightingMixFactor", p.rim_lighting_mix);
        float("parametricRimFresnelPowerFactor", p.rim_fresnel_power);
        float("parametricRimLiftFactor", p.rim_lift);
        color("matcapFactor", c.matcap);
        color("emissive", c.emissive);
        color("outlineColorFactor", c.outline);
        float("outlineLightingMixFactor", p.outline_lighting_mix);
        float("normalScale", p.normal_scale);
        float("uvAnimationScrollXOffset", s.uv_animation[0]);
        float("uvAnimationScrollYOffset", s.uv_animation[1]);
        float("uvAnimationRotationPhase", s.uv_animation[2]);
        for ((slot, texture), transform) in SLOTS.iter().zip(&s.textures).zip(&s.transforms) {
            program.use_uniform_if_required(slot.transform, m3(*transform));
            if let Some(t) = texture {
                program.use_texture(slot.sampler, self.textures.get(t, slot.srgb));
            }
        }
        let lights = self.lights;
        program.use_uniform_if_required("ambientLightColor", v3(lights.ambient));
        let count = lights.directional.len().min(MAX_DIRECTIONAL_LIGHTS);
        program.use_uniform_if_required("directionalLightCount", count as i32);
        let mut directions = [vec3(0.0, 0.0, 1.0); MAX_DIRECTIONAL_LIGHTS];
        let mut colors = [vec3(0.0, 0.0, 0.0); MAX_DIRECTIONAL_LIGHTS];
        for (i, (d, c)) in lights.directional.iter().take(count).enumerate() {
            directions[i] = vec3(d.x, d.y, d.z);
            colors[i] = v3(*c);
        }
        program.use_uniform_array("directionalLightDirections", &directions);
        program.use_uniform_array("directionalLightColors", &colors);
        program.use_uniform_if_required("cameraPosition", viewer.position());
        program.use_uniform_if_required("viewMatrix", viewer.view());
        if self.outline {
            program.use_uniform_if_required("projectionMatrix", viewer.projection());
            program.use_uniform_if_required("outlineWidthFactor", p.outline_width);
            let mode = match p.outline_width_mode {
                OutlineWidthMode::None => 0,
                OutlineWidthMode::World => 1,
                OutlineWidthMode::Screen => 2,
            };
            program.use_uniform_if_required("outlineWidthMode", mode);
            program.use_uniform_if_required(
                "outlineWidthTextured",
                p.outline_width_texture.is_some() as i32,
            );
            program.use_uniform_if_required(
                "outlineWidthMultiplyTextureUvTransform",
                m3(s.outline_width_transform),
            );
            if let Some(t) = &p.outline_width_texture {
                program.use_texture("outlineWidthMultiplyTexture", self.textures.get(t, false));
            }
        }
    }

    fn render_states(&self) -> RenderStates {
        let s = self.surface;
        let cull = if let Some(cull) = self.cull {
            cull
        } else if self.outline {
            Cull::Front
        } else if s.double_sided {
            Cull::None
        } else {
            Cull::Back
        };
        let transparent = s.transparent();
        RenderStates {
            cull,
            // three.js's normal blending: the canvas's alpha covers what is drawn, so a blended
            // material shows on a transparent page background too.
            blend: if transparent {
                Blend::Enabled {
                    source_rgb_multiplier: BlendMultiplierType::SrcAlpha,
                    source_alpha_multiplier: BlendMultiplierType::One,
                    destination_rgb_multiplier: BlendMultiplierType::OneMinusSrcAlpha,
                    destination_alpha_multiplier: BlendMultiplierType::OneMinusSrcAlpha,
                    rgb_equation: BlendEquationType::Add,
                    alpha_equation: BlendEquationType::Add,
                }
            } else {
                Blend::Disabled
            },
            write_mask: WriteMask {
                red: true,
                green: true,
                blue: true,
                alpha: true,
                depth: !transparent || s.params.transparent_with_z_write,
            },
            depth_test: DepthTest::Less,
        }
    }

    fn material_type(&self) -> MaterialType {
        if self.surface.transparent() {
            MaterialType::Transparent
        } else {
            MaterialType::Opaque
        }
    }
}
