//! Materials and their base-colour images (PNG, JPEG, WebP), decoded within the file's budget.

use std::collections::HashMap;

use glam::{Mat3, Vec2, Vec3};
use serde_json::Value;

use crate::LoadError;
use crate::budget::Budget;
use crate::load::resolve_uri;
use crate::model::{AlphaMode, Image, Material};
use crate::mtoon::{TextureRef, Wrap};

/// Reads materials, decoding each image they use once.
pub(crate) struct MaterialReader<'a> {
    pub gltf: &'a gltf::Gltf,
    pub json: &'a Value,
    pub buffers: &'a [Vec<u8>],
    pub resources: &'a HashMap<String, Vec<u8>>,
    pub images: Vec<Image>,
    slots: HashMap<usize, usize>,
}

impl<'a> MaterialReader<'a> {
    pub fn new(
        gltf: &'a gltf::Gltf,
        json: &'a Value,
        buffers: &'a [Vec<u8>],
        resources: &'a HashMap<String, Vec<u8>>,
    ) -> Self {
        MaterialReader {
            gltf,
            json,
            buffers,
            resources,
            images: Vec::new(),
            slots: HashMap::new(),
        }
    }

    pub fn material(
        &mut self,
        material: &gltf::Material,
        budget: &mut Budget,
    ) -> Result<Material, LoadError> {
        let pbr = material.pbr_metallic_roughness();
        let (base_color_image, base_color_transform, base_color_uv_set) =
            match pbr.base_color_texture() {
                Some(info) => {
                    let slot = self.texture_image(&info.texture(), budget)?;
                    let transform = info.texture_transform();
                    let uv_set = transform
                        .as_ref()
                        .and_then(|t| t.tex_coord())
                        .unwrap_or(info.tex_coord());
                    let matrix = transform.map_or(Mat3::IDENTITY, |t| uv_transform(&t));
                    (Some(slot), matrix, uv_set)
                }
                None => (None, Mat3::IDENTITY, 0),
            };
        Ok(Material {
            name: material.name().unwrap_or("").to_string(),
            base_color: pbr.base_color_factor(),
            base_color_image,
            base_color_transform,
            base_color_uv_set,
            double_sided: material.double_sided(),
            alpha_mode: match material.alpha_mode() {
                gltf::material::AlphaMode::Opaque => AlphaMode::Opaque,
                gltf::material::AlphaMode::Mask => AlphaMode::Mask,
                gltf::material::AlphaMode::Blend => AlphaMode::Blend,
            },
            alpha_cutoff: material.alpha_cutoff().unwrap_or(0.5),
            unlit: material.unlit(),
            mtoon: None,
        })
    }

    /// A texture info of the JSON (`{"index", "texCoord", "extensions"}`, as VRM extensions
    /// name their textures) with its image, transform and UV set.
    pub fn texture_ref(
        &mut self,
        info: &Value,
        budget: &mut Budget,
    ) -> Result<TextureRef, LoadError> {
        let texture = info["index"]
            .as_u64()
            .and_then(|i| self.gltf.textures().nth(i as usize))
            .ok_or_else(|| {
                LoadError::Invalid(format!("a material names a missing texture: {info}"))
            })?;
        let transform = &info["extensions"]["KHR_texture_transform"];
        let sampler = texture.sampler();
        let wrap = |mode| match mode {
            gltf::texture::WrappingMode::ClampToEdge => Wrap::ClampToEdge,
            gltf::texture::WrappingMode::MirroredRepeat => Wrap::MirroredRepeat,
            gltf::texture::WrappingMode::Repeat => Wrap::Repeat,
        };
        Ok(TextureRef {
            wrap: [wrap(sampler.wrap_s()), wrap(sampler.wrap_t())],
            image: self.texture_image(&texture, budget)?,
            transform: json_uv_transform(transform),
            uv_set: transform["texCoord"]
                .as_u64()
                .or(info["texCoord"].as_u64())
                .unwrap_or(0) as u32,
        })
    }

    /// The slot in [`Self::images`] of a texture's image, decoding it the first time.
    pub fn texture_image(
        &mut self,
        texture: &gltf::Texture,
        budget: &mut Budget,
    ) -> Result<usize, LoadError> {
        let source = texture
            .source()
            .map(|s| s.index())
            .or_else(|| {
                self.json["textures"][texture.index()]["extensions"]["EXT_texture_webp"]["source"]
                    .as_u64()
                    .map(|s| s as usize)
            })
            .ok_or_else(|| {
                LoadError::Invalid(format!("texture {} has no image source", texture.index()))
            })?;
        if let Some(&slot) = self.slots.get(&source) {
            return Ok(slot);
        }
        let image = self.decode_image(source, budget)?;
        self.images.push(image);
        self.slots.insert(source, self.images.len() - 1);
        Ok(self.images.len() - 1)
    }

    fn decode_image(&self, index: usize, budget: &mut Budget) -> Result<Image, LoadError> {
        let image = self
            .gltf
            .images()
            .nth(index)
            .ok_or_else(|| LoadError::Invalid(format!("image {index} does not exist")))?;
        let what = format!("image {index}");
        // Not gltf's `Image::source`: it unwraps a view's `mimeType` and an image's `uri`, which
        // a damaged file may lack (the format is guessed from the bytes anyway).
        let entry = &self.json["images"][image.index()];
        let resolved;
        let bytes: &[u8] = if let Some(view) = entry["bufferView"].as_u64() {
            let view = self
                .gltf
                .views()
                .nth(view as usize)
                .ok_or_else(|| LoadError::Invalid(format!("{what}: no buffer view {view}")))?;
            self.buffers
                .get(view.buffer().index())
                .and_then(|b| b.get(view.offset()..view.offset().checked_add(view.length())?))
                .ok_or_else(|| LoadError::Invalid(format!("{what}: view outside its buffer")))?
        } else if let Some(uri) = entry["uri"].as_str() {
            resolved = resolve_uri(uri, self.resources, &what)?;
            &resolved
        } else {
            return Err(LoadError::Invalid(format!(
                "{what} has neither a buffer view nor a uri"
            )));
        };
        let fail = |e: String| LoadError::Image(format!("{what}: {e}"));
        // The header says how big the pixels are: charged (with the GPU's copy) before any
        // decoding, and the decoder may not allocate more than that.
        let size = imagesize::blob_size(bytes).map_err(|e| fail(e.to_string()))?;
        let (width, height) = (size.width as u64, size.height as u64);
        let pixels = width.saturating_mul(height).saturating_mul(4);
        budget.charge(pixels.saturating_mul(2), || {
            format!("{what} ({width}×{height} pixels, decoded and on the GPU)")
        })?;
        let mut limits = image::Limits::default();
        limits.max_alloc = Some(pixels.saturating_mul(2).max(1 << 20));
        let mut decoder = image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| fail(e.to_string()))?;
        decoder.limits(limits);
        let decoded = decoder
            .decode()
            .map_err(|e| fail(e.to_string()))?
            .to_rgba8();
        Ok(Image {
            width: decoded.width(),
            height: decoded.height(),
            rgba: decoded.into_raw(),
        })
    }
}

/// KHR_texture_transform's matrix: translation · rotation · scale, as its specification's GLSL.
fn uv_transform(t: &gltf::texture::TextureTransform) -> Mat3 {
    transform_matrix(Vec2::from(t.offset()), t.rotation(), Vec2::from(t.scale()))
}

fn transform_matrix(offset: Vec2, rotation: f32, scale: Vec2) -> Mat3 {
    let (sin, cos) = rotation.sin_cos();
    Mat3::from_translation(offset)
        * Mat3::from_cols(Vec3::new(cos, sin, 0.0), Vec3::new(-sin, cos, 0.0), Vec3::Z)
        * Mat3::from_scale(scale)
}

/// The same from the extension's JSON (identity where it is absent).
fn json_uv_transform(t: &Value) -> Mat3 {
    let pair = |key: &str, default: f32| {
        Vec2::new(
            t[key][0].as_f64().map_or(default, |x| x as f32),
            t[key][1].as_f64().map_or(default, |x| x as f32),
        )
    };
    transform_matrix(
        pair("offset", 0.0),
        t["rotation"].as_f64().unwrap_or(0.0) as f32,
        pair("scale", 1.0),
    )
}
