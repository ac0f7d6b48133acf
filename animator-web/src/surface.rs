//! An avatar's glTF materials as three-d materials: three-d's PBR material, or its colour
//! material for `KHR_materials_unlit` (what VRM exporters write for MToon), each with glTF's
//! alpha modes (`MASK` discards below the cutoff) and the base colour texture's
//! `KHR_texture_transform`, their shaders specialised to the page's one lighting model and
//! tone mapping (see [`specialized`]).

use kamen_avatar::model::{AlphaMode, Image, Material as AvatarMaterial};
use three_d::*;

use crate::gl::{GlState, GlTexture};
use crate::mtoon::SceneLights;
use crate::program::{GlProgram, Value};

/// A material and whether it is drawn after the opaque ones (blended).
pub struct Surface {
    /// three-d's material: its shader text, id and render states (its base colour texture is
    /// a shared placeholder, there only so that three-d writes the textured variant).
    material: Box<dyn Material>,
    pub transparent: bool,
    /// The values three-d's material would send, for kamen's program.
    shading: Shading,
    texture: Option<(GlTexture, [f32; 9])>,
    cutoff: Option<f32>,
}

enum Shading {
    Physical {
        albedo: [f32; 4],
        metallic: f32,
        roughness: f32,
        emissive: [f32; 4],
    },
    Unlit {
        color: [f32; 4],
    },
}

impl Surface {
    /// `placeholder` is any texture (see [`Surface::material`]).
    pub fn new(
        context: &Context,
        m: &AvatarMaterial,
        images: &[Image],
        placeholder: &Texture2DRef,
    ) -> Result<Surface, String> {
        let [r, g, b, a] = m.base_color;
        let cpu = CpuMaterial {
            name: m.name.clone(),
            albedo: Srgba::new(
                srgb_u8(r),
                srgb_u8(g),
                srgb_u8(b),
                (a * 255.0).round() as u8,
            ),
            metallic: 0.0,
            roughness: 0.6,
            ..Default::default()
        };
        let texture = match m.base_color_image.map(|i| &images[i]) {
            Some(image) => Some((
                GlTexture::color(context, image.width, image.height, &image.rgba)?,
                texture_transformation(m).to_cols_array(),
            )),
            None => None,
        };
        let placeholder = texture.as_ref().map(|_| placeholder.clone());
        let transparent = m.alpha_mode == AlphaMode::Blend;
        let cull = if m.double_sided {
            Cull::None
        } else {
            Cull::Back
        };
        let cutoff = (m.alpha_mode == AlphaMode::Mask).then_some(m.alpha_cutoff);
        let (material, shading): (Box<dyn Material>, Shading) = if m.unlit {
            let mut unlit = if transparent {
                ColorMaterial::new_transparent(context, &cpu)
            } else {
                ColorMaterial::new_opaque(context, &cpu)
            };
            unlit.render_states.cull = cull;
            unlit.texture = placeholder;
            let color = unlit.color.to_linear_srgb().into();
            let material = Cutout {
                inner: unlit,
                cutoff,
                id: UNLIT_ID,
            };
            (Box::new(material), Shading::Unlit { color })
        } else {
            let mut pbr = if transparent {
                PhysicalMaterial::new_transparent(context, &cpu)
            } else {
                PhysicalMaterial::new_opaque(context, &cpu)
            };
            pbr.render_states.cull = cull;
            pbr.lighting_model = LIGHTING_MODEL;
            pbr.albedo_texture = placeholder;
            let shading = Shading::Physical {
                albedo: pbr.albedo.to_linear_srgb().into(),
                metallic: pbr.metallic,
                roughness: pbr.roughness,
                emissive: pbr.emissive.to_linear_srgb().into(),
            };
            let material = Cutout {
                inner: pbr,
                cutoff,
                id: PHYSICAL_ID,
            };
            (Box::new(material), shading)
        };
        Ok(Surface {
            material,
            transparent,
            shading,
            texture,
            cutoff,
        })
    }

    /// For primitives without a material: light grey PBR.
    pub fn fallback(context: &Context, placeholder: &Texture2DRef) -> Surface {
        let grey = Srgba::new(200, 200, 200, 255).to_linear_srgb();
        let material = AvatarMaterial {
            name: "kamen fallback".into(),
            base_color: [grey.x, grey.y, grey.z, 1.0],
            base_color_image: None,
            base_color_transform: glam::Mat3::IDENTITY,
            base_color_uv_set: 0,
            double_sided: true,
            alpha_mode: AlphaMode::Opaque,
            alpha_cutoff: 0.5,
            unlit: false,
            mtoon: None,
        };
        Surface::new(context, &material, &[], placeholder).expect("a material without textures")
    }

    /// three-d's material, for its shader text, id and render states.
    pub fn material(&self) -> &dyn Material {
        self.material.as_ref()
    }

    /// Which shader program draws it (draws are sorted by it).
    pub fn kind(&self) -> u16 {
        self.material.id().0
    }

    /// Whether it can be lit per vertex (skinned.vert's `VERTEX_LIGHTING`): a physical
    /// non-metal surface.
    pub fn lights_per_vertex(&self) -> bool {
        matches!(self.shading, Shading::Physical { metallic, .. } if metallic == 0.0)
    }

    /// The fragment shader that draws it lit per vertex (shaders/vertex_lit.frag).
    pub fn vertex_lit_fragment_source(&self) -> String {
        let texture = if self.texture.is_some() {
            "#define USE_ALBEDO_TEXTURE\n"
        } else {
            ""
        };
        let cut = if self.cutoff.is_some() {
            "#define ALPHACUT\n"
        } else {
            ""
        };
        let sides = if self.two_sided() {
            "#define TWO_SIDED\n"
        } else {
            ""
        };
        format!(
            "{texture}{cut}{sides}{SRGB_CURVE}\n{}",
            include_str!("shaders/vertex_lit.frag")
        )
    }

    /// Whether its back faces are drawn (glTF's `doubleSided`).
    pub fn two_sided(&self) -> bool {
        self.material.render_states().cull == Cull::None
    }

    /// Gives `program` (in use) what three-d's material and lights would: the camera's
    /// mappings and position, the lights (`lights.directional[k]` is the page's light k + 1:
    /// three-d numbers them after the ambient one), the colours and the texture.
    pub fn use_uniforms(
        &self,
        program: &GlProgram,
        state: &GlState,
        camera: &Camera,
        lights: &SceneLights,
    ) {
        const COLORS: [&str; 4] = ["color1", "color2", "color3", "color4"];
        const DIRECTIONS: [&str; 4] = ["direction1", "direction2", "direction3", "direction4"];
        program.set("ColorMappingType", Value::U32(camera.color_mapping as u32));
        let sampler = match self.shading {
            Shading::Physical {
                albedo,
                metallic,
                roughness,
                emissive,
            } => {
                let eye = camera.position();
                program.set("toneMappingType", Value::U32(camera.tone_mapping as u32));
                program.set("cameraPosition", Value::Vec3([eye.x, eye.y, eye.z]));
                program.set("ambientColor", Value::Vec3(lights.ambient));
                for (k, (towards, color)) in lights.directional.iter().enumerate().take(4) {
                    program.set(COLORS[k], Value::Vec3(*color));
                    program.set(DIRECTIONS[k], Value::Vec3((-*towards).to_array()));
                }
                program.set("metallic", Value::F32(metallic));
                program.set("roughness", Value::F32(roughness));
                program.set("albedo", Value::Vec4(albedo));
                program.set("emissive", Value::Vec4(emissive));
                ("albedoTexture", "albedoTexTransform")
            }
            Shading::Unlit { color } => {
                program.set("surfaceColor", Value::Vec4(color));
                ("tex", "textureTransformation")
            }
        };
        if let Some((texture, transform)) = &self.texture {
            program.set(sampler.1, Value::Mat3(*transform));
            state.bind_texture(program.unit(sampler.0), texture.id);
        }
        if let Some(cutoff) = self.cutoff {
            program.set("acut", Value::F32(cutoff));
        }
    }
}

/// The base colour texture's transform for the shader's UVs, which are glTF's with v flipped
/// (`F: (u, v) ↦ (u, 1 − v)`, see `SkinnedGeometry`): F · M · F.
fn texture_transformation(m: &AvatarMaterial) -> glam::Mat3 {
    let flip = glam::Mat3::from_cols(
        glam::Vec3::X,
        -glam::Vec3::Y,
        glam::Vec3::new(0.0, 1.0, 1.0),
    );
    flip * m.base_color_transform * flip
}

fn srgb_u8(linear: f32) -> u8 {
    let l = linear.clamp(0.0, 1.0);
    let s = if l <= 0.003_130_8 {
        12.92 * l
    } else {
        1.055 * l.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round() as u8
}

/// The lighting model of every PBR material: three-d's default, Cook-Torrance with GGX, which
/// three-d's shaders number 5 (`lighting_model_to_id`).
const LIGHTING_MODEL: LightingModel = LightingModel::Cook(
    NormalDistributionFunction::TrowbridgeReitzGGX,
    GeometryFunction::SmithSchlickGGX,
);
const LIGHTING_MODEL_ID: u32 = 5;

/// The tone mapping of every camera of the page (three-d's default), built into the shaders.
pub const TONE_MAPPING: ToneMapping = ToneMapping::Aces;
// shaders/vertex_lit.frag has ACES's curve written out.
const _: () = assert!(TONE_MAPPING as u32 == ToneMapping::Aces as u32);

/// three-d 0.19's material shaders choose the lighting model, the tone mapping and the colour
/// mapping with `if`s on uniforms. A GPU skips the branches not taken; SwiftShader, the software
/// GL of headless and GPU-less browsers, runs every branch for every pixel under a mask — all
/// five specular models and three tone curves. The page uses one of each, so they become
/// constants here, which the shader compiler folds away; "none" (what three-d asks for when
/// drawing into an intermediate target) stays a test of the uniform. On the low-poly bench
/// avatar alone in SwiftShader: 28 → 49 frames/s. The same pixels pay for sRGB's `pow()`: its
/// curve becomes square roots (shaders/srgb.glsl). The text matched is three-d 0.19.0's (pinned
/// in Cargo.toml); if it changes, the shader is left as it is and the page says so once.
fn specialized(source: String) -> String {
    let lighting = format!("const uint lightingModel = {LIGHTING_MODEL_ID}u;");
    let tone = format!(
        "uniform uint toneMappingType;\nconst uint toneMappingBuiltIn = {}u;",
        TONE_MAPPING as u32
    );
    let srgb = format!("{SRGB_CURVE}\nvec3 color_mapping(vec3 color) {{");
    let switches: [(&str, &str); 11] = [
        ("uniform uint lightingModel;", &lighting),
        ("uniform uint toneMappingType;", &tone),
        (
            "if (toneMappingType == 1u) {",
            "if (toneMappingType == 0u) return color;\n            if (toneMappingBuiltIn == 1u) {",
        ),
        ("if(toneMappingType == 2u)", "if(toneMappingBuiltIn == 2u)"),
        ("if(toneMappingType == 3u)", "if(toneMappingBuiltIn == 3u)"),
        (
            "if (ColorMappingType == 1u) {",
            "if (ColorMappingType == 0u) return color;\n            {",
        ),
        // Schlick's (1 − cos θ)⁵ as multiplications (in both Fresnel functions): software GL
        // evaluates pow() as exp2(5 · log2(x)), two long approximations per pixel and light.
        (
            "vec3 fresnel_schlick(",
            "float pow5(float x) { float x2 = x * x; return x2 * x2 * x; }\nvec3 fresnel_schlick(",
        ),
        (
            "pow(saturate(1.0 - cosTheta), 5.0)",
            "pow5(saturate(1.0 - cosTheta))",
        ),
        // kamen's vertex shader writes no vertex colours (always white): one varying less to
        // interpolate per pixel.
        ("in vec4 col;", "const vec4 col = vec4(1.0);"),
        // sRGB's curve without pow() (see shaders/srgb.glsl).
        ("vec3 color_mapping(vec3 color) {", &srgb),
        (
            "vec3 hi = ap1 * pow(color, ginv) - a;",
            "vec3 hi = srgb_curve(color);",
        ),
    ];
    let mut out = source;
    for (from, to) in switches {
        out = if from.starts_with("pow(") {
            out.replace(from, to)
        } else {
            out.replacen(from, to, 1)
        };
    }
    let unspecialized = [
        "uniform uint lightingModel",
        "toneMappingType == 1u",
        "ColorMappingType == 1u",
        "pow(color, ginv)",
    ];
    if unspecialized.iter().any(|s| out.contains(s)) {
        warn_unspecialized();
    }
    out
}

/// sRGB's encoding curve, shared by the materials' shaders and MToon's.
pub const SRGB_CURVE: &str = include_str!("shaders/srgb.glsl");

fn warn_unspecialized() {
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| {
        web_sys::console::warn_1(
            &"kamen: three-d's material shaders changed: their lighting, tone-mapping and \
              sRGB code is not specialised (slower on software GL)"
                .into(),
        );
    });
}

// Shader ids of the wrapped materials, in the range three-d leaves to applications (below
// 0x5000); the low bits keep the inner material's variant (which textures it samples) and
// whether it cuts out.
const PHYSICAL_ID: u16 = 0x4000;
const UNLIT_ID: u16 = 0x4100;
const CUTOUT_BIT: u16 = 0x80;

/// glTF's `MASK` on a three-d material: fragments whose alpha is below `cutoff` are discarded.
/// Without a cutoff it is the inner material as it is.
struct Cutout<M: Material> {
    inner: M,
    cutoff: Option<f32>,
    id: u16,
}

/// Where the discard goes in three-d 0.19's colour material shader (its physical material has
/// the `ALPHACUT` switch built in).
const COLOR_MAPPING_LINE: &str = "outColor.rgb = color_mapping(outColor.rgb);";

impl<M: Material> Material for Cutout<M> {
    fn fragment_shader_source(&self, lights: &[&dyn Light]) -> String {
        let source = specialized(self.inner.fragment_shader_source(lights));
        if self.cutoff.is_none() {
            return source;
        }
        let source = if self.id == UNLIT_ID {
            source.replacen(
                COLOR_MAPPING_LINE,
                &format!("if (outColor.a < acut) discard;\n    {COLOR_MAPPING_LINE}"),
                1,
            )
        } else {
            source
        };
        format!("#define ALPHACUT\nuniform float acut;\n{source}")
    }

    fn id(&self) -> EffectMaterialId {
        let variant = self.inner.id().0 & 0x3F;
        let cut = if self.cutoff.is_some() { CUTOUT_BIT } else { 0 };
        EffectMaterialId(self.id | cut | variant)
    }

    fn use_uniforms(&self, program: &Program, viewer: &dyn Viewer, lights: &[&dyn Light]) {
        self.inner.use_uniforms(program, viewer, lights);
        if let Some(cutoff) = self.cutoff {
            program.use_uniform_if_required("acut", cutoff);
        }
    }

    fn render_states(&self) -> RenderStates {
        self.inner.render_states()
    }

    fn material_type(&self) -> MaterialType {
        self.inner.material_type()
    }
}
