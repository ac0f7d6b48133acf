//! An avatar's glTF materials as three-d materials: three-d's PBR material, or its colour
//! material for `KHR_materials_unlit` (what VRM exporters write for MToon), each with glTF's
//! alpha modes (`MASK` discards below the cutoff) and the base colour texture's
//! `KHR_texture_transform`.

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
        Surface {
            material: Box::new(PhysicalMaterial::new_opaque(context, &cpu)),
            transparent: false,
        }
    }

    pub fn material(&self) -> &dyn Material {
        self.material.as_ref()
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
        let source = self.inner.fragment_shader_source(lights);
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
