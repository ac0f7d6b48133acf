//! Small RGB images: colour helpers and deterministic PNG encoding.

use glam::Vec3;

/// An sRGB colour as floats in 0..1.
pub type Rgb = Vec3;

pub fn rgb(r: u8, g: u8, b: u8) -> Rgb {
    Vec3::new(r as f32, g as f32, b as f32) / 255.0
}

pub struct Image {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<Rgb>,
}

impl Image {
    /// Evaluates `colour(x, y)` at every pixel centre, with x and y in 0..1 (y down).
    pub fn from_fn(width: u32, height: u32, colour: impl Fn(f32, f32) -> Rgb) -> Self {
        let mut pixels = Vec::with_capacity((width * height) as usize);
        for y in 0..height {
            for x in 0..width {
                pixels.push(colour(
                    (x as f32 + 0.5) / width as f32,
                    (y as f32 + 0.5) / height as f32,
                ));
            }
        }
        Image {
            width,
            height,
            pixels,
        }
    }

    /// 8-bit RGB with an ordered dither, so smooth gradients do not band.
    pub fn to_rgb8(&self) -> Vec<u8> {
        const BAYER: [[f32; 4]; 4] = [
            [0.0, 8.0, 2.0, 10.0],
            [12.0, 4.0, 14.0, 6.0],
            [3.0, 11.0, 1.0, 9.0],
            [15.0, 7.0, 13.0, 5.0],
        ];
        let mut out = Vec::with_capacity(self.pixels.len() * 3);
        for (i, c) in self.pixels.iter().enumerate() {
            let x = i % self.width as usize;
            let y = i / self.width as usize;
            let dither = (BAYER[y % 4][x % 4] + 0.5) / 16.0 - 0.5;
            for v in c.to_array() {
                out.push((v * 255.0 + dither).round().clamp(0.0, 255.0) as u8);
            }
        }
        out
    }
}

/// Encodes 8-bit RGB as PNG with fixed settings (the bytes depend only on the pixels).
pub fn encode_png(width: u32, height: u32, rgb8: &[u8]) -> Vec<u8> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, width, height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Balanced);
    encoder.set_filter(png::Filter::Adaptive);
    let mut writer = encoder.write_header().expect("PNG header to memory");
    writer.write_image_data(rgb8).expect("PNG data to memory");
    writer.finish().expect("PNG end to memory");
    bytes
}

/// Decodes an 8-bit RGB PNG written by `encode_png` (used by the preview's texture sampling
/// and by tests).
pub fn decode_png(bytes: &[u8]) -> anyhow::Result<(u32, u32, Vec<u8>)> {
    let decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    let mut reader = decoder.read_info()?;
    let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
    let info = reader.next_frame(&mut buf)?;
    anyhow::ensure!(
        info.color_type == png::ColorType::Rgb && info.bit_depth == png::BitDepth::Eight,
        "expected 8-bit RGB PNG"
    );
    buf.truncate(info.buffer_size());
    Ok((info.width, info.height, buf))
}

pub fn srgb_to_linear(v: f32) -> f32 {
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

pub fn linear_to_srgb(v: f32) -> f32 {
    let v = v.clamp(0.0, 1.0);
    if v <= 0.003_130_8 {
        v * 12.92
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    }
}

pub fn mix(a: Rgb, b: Rgb, t: f32) -> Rgb {
    a + (b - a) * t.clamp(0.0, 1.0)
}
