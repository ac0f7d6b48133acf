//! The small base-colour textures: skin (blush and lips over the mouth chart), eyes (iris,
//! pupil and highlights in the eyeball's polar map) and hair (a gradient with a shine band).

use glam::Vec2;

use crate::anatomy::{Anatomy, MouthChart, Side};
use crate::eyes::EYE_SPAN;
use crate::hair::{HAIR_BOTTOM, HAIR_TOP};
use crate::image::{Image, mix, rgb};
use crate::model::{Texture, TextureKind};
use crate::shape::{gauss, smoothstep};

pub const SKIN_BASE: [u8; 3] = [255, 226, 208];

fn texture(kind: TextureKind, image: Image) -> Texture {
    Texture {
        kind,
        width: image.width,
        height: image.height,
        rgb: image.to_rgb8(),
    }
}

/// The skin texture is addressed by mouth-chart coordinates (`MouthChart::uv`).
pub fn skin(anatomy: &Anatomy) -> Texture {
    let chart = &anatomy.chart;
    let base = rgb(SKIN_BASE[0], SKIN_BASE[1], SKIN_BASE[2]);
    let blush = rgb(255, 160, 160);
    let lips = rgb(238, 150, 150);
    let cheeks = anatomy.cheeks.map(|c| chart.project(c));
    let nose = chart.project(anatomy.mouth + glam::Vec3::new(0.0, 0.032, 0.012));
    let image = Image::from_fn(256, 256, |u, v| {
        let q = MouthChart::from_uv(Vec2::new(u, v));
        let mut c = base;
        for side in Side::BOTH {
            let d = (q - cheeks[side.index()] - Vec2::new(side.sign() * 0.02, 0.03))
                * Vec2::new(0.8, 1.5);
            c = mix(c, blush, 0.42 * gauss(d.length(), 0.13));
        }
        // Lips: a soft tint within the elliptic rings nearest the slit.
        let lip_d = Vec2::new((q.x.abs() - chart.focus * 0.75).max(0.0) * 2.0, q.y);
        c = mix(c, lips, 0.55 * gauss(lip_d.length(), 0.045));
        c = mix(c, blush, 0.25 * gauss((q - nose).length(), 0.035));
        c
    });
    texture(TextureKind::Skin, image)
}

/// Eye texture: texture radius ρ maps to the angle ψ = EYE_SPAN·(2ρ)² from the pupil.
pub fn eye() -> Texture {
    let sclera = rgb(252, 251, 250);
    let sclera_shade = rgb(214, 216, 228);
    let iris_top = rgb(112, 52, 22);
    let iris_mid = rgb(226, 132, 38);
    let iris_low = rgb(255, 212, 112);
    let rim = rgb(70, 30, 16);
    let pupil = rgb(36, 16, 12);
    let white = rgb(255, 255, 255);
    let deg = |d: f32| d.to_radians();
    let image = Image::from_fn(256, 256, |u, v| {
        let d = Vec2::new(u - 0.5, 0.5 - v);
        let rho = d.length();
        let psi = EYE_SPAN * (2.0 * rho).powi(2);
        let dir = if rho > 1e-6 { d / rho } else { Vec2::X };
        // Angular position on the eye: horizontal and vertical angle from the pupil.
        let a = dir * psi;
        let iris = Vec2::new(a.x / deg(29.0), a.y / deg(33.0)).length();
        if iris > 1.0 {
            let shade = smoothstep(deg(10.0), deg(50.0), a.y) * 0.6;
            return mix(
                sclera,
                sclera_shade,
                shade + 0.25 * smoothstep(1.0, 1.25, 2.0 - iris),
            );
        }
        let height = (a.y / deg(33.0)).clamp(-1.0, 1.0);
        let mut c = if height > 0.0 {
            mix(iris_mid, iris_top, height.powf(0.8))
        } else {
            mix(iris_mid, iris_low, (-height).powf(0.9))
        };
        // Fine radial fibres.
        let angle = a.y.atan2(a.x);
        let fibres = 0.5 + 0.5 * (angle * 23.0).sin() * (angle * 7.0 + 1.3).cos();
        c = mix(c, c * 0.78, 0.35 * fibres * smoothstep(0.35, 0.9, iris));
        c = mix(c, rim, smoothstep(0.80, 0.97, iris));
        let pupil_d = Vec2::new(a.x / deg(11.0), (a.y + deg(1.0)) / deg(14.0)).length();
        c = mix(c, pupil, smoothstep(1.0, 0.85, pupil_d));
        // Catch-lights: one large above-left of the pupil, one small below-right.
        let big = Vec2::new((a.x + deg(10.0)) / deg(7.5), (a.y - deg(13.0)) / deg(9.5)).length();
        c = mix(c, white, smoothstep(1.0, 0.8, big));
        let small = Vec2::new((a.x - deg(11.0)) / deg(3.2), (a.y + deg(14.0)) / deg(3.2)).length();
        mix(c, white, 0.9 * smoothstep(1.0, 0.7, small))
    });
    texture(TextureKind::Eye, image)
}

/// Hair texture: v runs down the hair by height (`hair::height_v`), u across each lock.
pub fn hair() -> Texture {
    let top = rgb(74, 72, 140);
    let body = rgb(52, 52, 112);
    let tips = rgb(120, 112, 196);
    let shine = rgb(170, 170, 232);
    let shine_centre = (HAIR_TOP - 1.695) / (HAIR_TOP - HAIR_BOTTOM);
    let image = Image::from_fn(32, 256, |u, v| {
        let mut c = mix(top, body, smoothstep(0.0, 0.35, v));
        c = mix(c, tips, smoothstep(0.45, 1.0, v));
        // A band of shine around the crown (the anime "angel ring"), broken up across locks.
        let across = (u - 0.5).abs() * 2.0;
        let band = gauss(v - shine_centre, 0.018) * (1.0 - 0.6 * across);
        c = mix(c, shine, 0.75 * band);
        // Edges of each lock a little darker, so the locks read as separate clumps.
        mix(c, c * 0.72, smoothstep(0.55, 1.0, across))
    });
    texture(TextureKind::Hair, image)
}

/// The fox mask's face, in the mask's own (u, v) domain (see `mask::build`): white lacquer,
/// red markings over the eyes and brow, red ear insides and a black nose on the muzzle.
pub fn mask() -> Texture {
    let white = rgb(250, 248, 244);
    let red = rgb(214, 48, 44);
    let black = rgb(34, 26, 30);
    let gold = rgb(236, 184, 72);
    let image = Image::from_fn(256, 256, |u, v| {
        // Back to the mask's domain: x right, y up, about −1..1.
        let d = Vec2::new((u - 0.5) / 0.35, (0.5 - v) / 0.35);
        let m = Vec2::new(d.x.abs(), d.y);
        let mut c = white;
        // Ear insides.
        let ear = Vec2::new(0.72, 1.05);
        c = mix(
            c,
            red,
            smoothstep(
                0.26,
                0.2,
                (m - ear).length() + 0.25 * (m.y - ear.y).max(0.0),
            ),
        );
        // Slanted eyes: red almond shapes lined in black.
        let eye = m - Vec2::new(0.38, 0.18);
        let slant = Vec2::new(eye.x * 0.92 + eye.y * 0.4, -eye.x * 0.4 + eye.y * 0.92);
        let almond = Vec2::new(slant.x / 0.26, slant.y / 0.075).length();
        c = mix(c, red, smoothstep(1.25, 1.05, almond));
        c = mix(c, black, smoothstep(0.85, 0.7, almond));
        // A flame on the forehead and whisker strokes on the cheeks.
        let flame = Vec2::new(
            d.x / (0.09 * (1.0 - (d.y - 0.35) * 1.2).max(0.0) + 1e-3),
            d.y - 0.5,
        )
        .length();
        c = mix(
            c,
            red,
            smoothstep(1.1, 0.9, flame) * smoothstep(0.2, 0.3, d.y) * smoothstep(0.85, 0.75, d.y),
        );
        for k in 0..3 {
            let y = -0.22 - 0.11 * k as f32 + 0.18 * (m.x - 0.45);
            let stroke = (m.y - y).abs() / 0.022
                + smoothstep(0.55, 0.8, m.x) * 2.0
                + smoothstep(0.5, 0.4, m.x) * 2.0;
            c = mix(c, red, smoothstep(1.0, 0.7, stroke));
        }
        // Nose on the tip of the muzzle, a gold dot between the eyes.
        c = mix(
            c,
            black,
            smoothstep(
                0.12,
                0.09,
                ((d - Vec2::new(0.0, -0.52)) * Vec2::new(1.0, 1.5)).length(),
            ),
        );
        mix(
            c,
            gold,
            smoothstep(0.07, 0.05, (d - Vec2::new(0.0, 0.22)).length()),
        )
    });
    texture(TextureKind::Mask, image)
}

pub fn all(anatomy: &Anatomy) -> Vec<Texture> {
    vec![skin(anatomy), eye(), hair(), mask()]
}
