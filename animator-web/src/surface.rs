//! An avatar's glTF materials as three-d materials: three-d's PBR material, or its colour
//! material for `KHR_materials_unlit` (what VRM exporters write for MToon), each with glTF's
//! alpha modes (`MASK` discards below the cutoff) and the base colour texture's
//! `KHR_texture_transform`, their shaders specialised to the page's one lighting model and
//! tone mapping (see [`specialized`]).

use kamen_avatar::model::{AlphaMode, Image, Material as AvatarMaterial};
use three_d::*;

/// A material and whether it is drawn after the opaque ones (blended).
pub struct Surface {
    material: Box<dyn Material>,
    pub transparent: bool,
}

impl Surface {
    pub fn new(context: &Context, m: &AvatarMaterial, images: &[Image]) -> Surface {
        let [r, g, b, a] = m.base_color;
        let cpu = CpuMaterial {
            name: m.name.clone(),
            albedo: Srgba::new(
                srgb_u8(r),
                srgb_u8(g),
                srgb_u8(b),
                (a * 255.0).round() as u8,
            ),
            albedo_texture: m.base_color_image.map(|i| cpu_texture(&images[i])),
            metallic: 0.0,
            roughness: 0.6,
            ..Default::default()
        };
        let transparent = m.alpha_mode == AlphaMode::Blend;
        let cull = if m.double_sided {
            Cull::None
        } else {
            Cull::Back
        };
        let transformation = texture_transformation(m);
        let cutoff = (m.alpha_mode == AlphaMode::Mask).then_some(m.alpha_cutoff);
        let material: Box<dyn Material> = if m.unlit {
            let mut unlit = if transparent {
                ColorMaterial::new_transparent(context, &cpu)
            } else {
                ColorMaterial::new_opaque(context, &cpu)
            };
            unlit.render_states.cull = cull;
            if let Some(t) = &mut unlit.texture {
                t.transformation = transformation;
            }
            Box::new(Cutout {
                inner: unlit,
                cutoff,
                id: UNLIT_ID,
            })
        } else {
            let mut pbr = if transparent {
                PhysicalMaterial::new_transparent(context, &cpu)
            } else {
                PhysicalMaterial::new_opaque(context, &cpu)
            };
            pbr.render_states.cull = cull;
            pbr.lighting_model = LIGHTING_MODEL;
            if let Some(t) = &mut pbr.albedo_texture {
                t.transformation = transformation;
            }
            Box::new(Cutout {
                inner: pbr,
                cutoff,
                id: PHYSICAL_ID,
            })
        };
        Surface {
            material,
            transparent,
        }
    }

    /// For primitives without a material: light grey PBR.
    pub fn fallback(context: &Context) -> Surface {
        let cpu = CpuMaterial {
            albedo: Srgba::new(200, 200, 200, 255),
            roughness: 0.6,
            metallic: 0.0,
            ..Default::default()
        };
        let mut pbr = PhysicalMaterial::new_opaque(context, &cpu);
        pbr.lighting_model = LIGHTING_MODEL;
        Surface {
            material: Box::new(Cutout {
                inner: pbr,
                cutoff: None,
                id: PHYSICAL_ID,
            }),
            transparent: false,
        }
    }

    pub fn material(&self) -> &dyn Material {
        self.material.as_ref()
    }

    /// Which shader program draws it (draws are sorted by it).
    pub fn kind(&self) -> u16 {
        self.material.id().0
    }
}

fn cpu_texture(image: &Image) -> CpuTexture {
    CpuTexture {
        data: TextureData::RgbaU8(
            image
                .rgba
                .chunks_exact(4)
                .map(|c| [c[0], c[1], c[2], c[3]])
                .collect(),
        ),
        width: image.width,
        height: image.height,
        ..Default::default()
    }
}

/// The base colour texture's transform for the shader's UVs, which are glTF's with v flipped
/// (`F: (u, v) ↦ (u, 1 − v)`, see `SkinnedGeometry`): F · M · F.
fn texture_transformation(m: &AvatarMaterial) -> Mat3 {
    let flip = glam::Mat3::from_cols(
        glam::Vec3::X,
        -glam::Vec3::Y,
        glam::Vec3::new(0.0, 1.0, 1.0),
    );
    let c = (flip * m.base_color_transform * flip).to_cols_array_2d();
    Mat3::from_cols(
        vec3(c[0][0], c[0][1], c[0][2]),
        vec3(c[1][0], c[1][1], c[1][2]),
        vec3(c[2][0], c[2][1], c[2][2]),
    )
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

/// three-d 0.19's material shaders choose the lighting model, the tone mapping and the colour
/// mapping with `if`s on uniforms. A GPU skips the branches not taken; SwiftShader, the software
/// GL of headless and GPU-less browsers, runs every branch for every pixel under a mask — all
/// five specular models and three tone curves. The page uses one of each, so they become
/// constants here, which the shader compiler folds away; "none" (what three-d asks for when
/// drawing into an intermediate target) stays a test of the uniform. On the low-poly bench
/// avatar alone in SwiftShader: 28 → 49 frames/s. The text matched is three-d 0.19.0's (pinned
/// in Cargo.toml); if it changes, the shader is left as it is and the page says so once.
fn specialized(source: String) -> String {
    let lighting = format!("const uint lightingModel = {LIGHTING_MODEL_ID}u;");
    let tone = format!(
        "uniform uint toneMappingType;\nconst uint toneMappingBuiltIn = {}u;",
        TONE_MAPPING as u32
    );
    let switches: [(&str, &str); 9] = [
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
    ];
    if unspecialized.iter().any(|s| out.contains(s)) {
        warn_unspecialized();
    }
    out
}

fn warn_unspecialized() {
    static WARNED: std::sync::Once = std::sync::Once::new();
    WARNED.call_once(|| {
        web_sys::console::warn_1(
            &"kamen: three-d's material shaders changed: their lighting and tone-mapping \
              switches are not specialised (slower on software GL)"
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
