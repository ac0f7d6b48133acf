//! Backgrounds for the animator (`?background=NAME`): painted procedurally, 1280×720.

use glam::{Vec2, Vec3};

use crate::image::{Image, Rgb, encode_png, mix, rgb};
use crate::shape::{gauss, smoothstep};

pub const WIDTH: u32 = 1280;
pub const HEIGHT: u32 = 720;
const ASPECT: f32 = WIDTH as f32 / HEIGHT as f32;

pub struct Background {
    pub name: &'static str,
    pub png: Vec<u8>,
}

/// A deterministic hash of an integer to 0..1 (for stars and lights).
fn hash(n: u32) -> f32 {
    let mut x = n.wrapping_mul(0x9E37_79B9) ^ 0x85EB_CA6B;
    x ^= x >> 16;
    x = x.wrapping_mul(0x7FEB_352D);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846C_A68B);
    x ^= x >> 16;
    (x >> 8) as f32 / (1u32 << 24) as f32
}

/// Soft neutral studio backdrop: a warm light pool behind the subject and a dim floor line.
fn studio(u: f32, v: f32) -> Rgb {
    let centre = Vec2::new((u - 0.5) * ASPECT, v - 0.42);
    let pool = gauss(centre.length(), 0.55);
    let mut c = mix(rgb(58, 60, 70), rgb(196, 192, 188), pool);
    let floor = smoothstep(0.74, 0.86, v);
    c = mix(c, c * 0.78, floor);
    let vignette = 1.0
        - 0.35
            * smoothstep(
                0.45,
                1.1,
                Vec2::new((u - 0.5) * ASPECT * 0.8, v - 0.5).length(),
            );
    c * vignette
}

/// Sky from deep blue to an orange horizon, a setting sun, stars and two ranges of hills.
fn dusk(u: f32, v: f32) -> Rgb {
    let horizon = 0.70;
    let h = (horizon - v) / horizon;
    let mut c = if h > 0.0 {
        let sky = mix(
            rgb(250, 160, 96),
            rgb(214, 110, 130),
            smoothstep(0.0, 0.25, h),
        );
        let sky = mix(sky, rgb(92, 70, 142), smoothstep(0.2, 0.6, h));
        mix(sky, rgb(24, 28, 72), smoothstep(0.55, 1.0, h))
    } else {
        rgb(60, 40, 70)
    };
    let sun = Vec2::new((u - 0.68) * ASPECT, v - horizon + 0.02);
    c += rgb(255, 190, 120)
        * (0.55 * gauss(sun.length(), 0.09) + 0.6 * smoothstep(0.045, 0.038, sun.length()));
    // Stars: one candidate per grid cell, fading out towards the horizon.
    let cell = Vec2::new(u * 96.0, v * 54.0);
    let id = cell.x as u32 * 131 + cell.y as u32 * 7919;
    let star = Vec2::new(hash(id), hash(id + 1));
    let offset = (cell.fract() - star).length();
    if hash(id + 2) > 0.78 {
        c += Vec3::splat(0.9 * smoothstep(0.09, 0.0, offset) * smoothstep(0.45, 0.85, h));
    }
    let ridge = |x: f32, base: f32, amp: f32, seed: f32| {
        base - amp
            * (0.55 * (x * 5.1 + seed).sin()
                + 0.3 * (x * 11.7 + seed * 2.3).sin()
                + 0.15 * (x * 27.0 + seed).sin())
    };
    let far = ridge(u, 0.66, 0.035, 1.3);
    let near = ridge(u, 0.74, 0.05, 4.1);
    c = mix(c, rgb(96, 66, 112), smoothstep(far - 0.002, far + 0.002, v));
    c = mix(
        c,
        rgb(44, 32, 62),
        smoothstep(near - 0.002, near + 0.002, v),
    );
    c.min(Vec3::ONE)
}

/// Out-of-focus city lights over a deep blue-green gradient.
fn bokeh(u: f32, v: f32) -> Rgb {
    let mut c = mix(rgb(18, 36, 52), rgb(40, 22, 58), u * 0.7 + v * 0.3);
    let p = Vec2::new(u * ASPECT, v);
    let palette = [
        rgb(255, 190, 110),
        rgb(255, 120, 150),
        rgb(120, 200, 255),
        rgb(250, 230, 170),
    ];
    for i in 0..70u32 {
        let centre = Vec2::new(hash(i * 3) * ASPECT, hash(i * 3 + 1));
        let radius = 0.025 + 0.06 * hash(i * 3 + 2).powi(2);
        let d = (p - centre).length() / radius;
        if d < 1.2 {
            let disc = smoothstep(1.0, 0.93, d) * (0.55 + 0.45 * smoothstep(0.6, 0.97, d));
            let colour = palette[(hash(i * 7 + 5) * palette.len() as f32) as usize % palette.len()];
            c += colour * disc * (0.10 + 0.16 * hash(i * 11 + 3));
        }
    }
    c.min(Vec3::ONE)
}

/// A cosy room: warm wall, a bright window on one side, a lamp's glow and the floor.
fn room(u: f32, v: f32) -> Rgb {
    let mut c = mix(rgb(214, 190, 164), rgb(168, 140, 120), v);
    let p = Vec2::new(u * ASPECT, v);
    // Window: sky with a cross frame.
    let window_min = Vec2::new(1.28, 0.12);
    let window_max = Vec2::new(1.70, 0.58);
    let inside = p.cmpge(window_min).all() && p.cmple(window_max).all();
    if inside {
        let sky = mix(rgb(190, 224, 250), rgb(140, 190, 236), (v - 0.12) / 0.46);
        let mid = (window_min + window_max) * 0.5;
        let frame = (p.x - mid.x).abs() < 0.008 || (p.y - mid.y).abs() < 0.008;
        c = if frame { rgb(240, 236, 228) } else { sky };
    } else {
        let frame_distance = (p - p.clamp(window_min, window_max)).length();
        c = mix(
            c,
            rgb(240, 236, 228),
            smoothstep(0.016, 0.012, frame_distance),
        );
        // Light falling from the window onto the wall.
        c += rgb(255, 240, 210) * 0.18 * gauss(frame_distance, 0.25);
    }
    // A lamp glowing on the left.
    c += rgb(255, 190, 120) * 0.30 * gauss((p - Vec2::new(0.22, 0.30)).length(), 0.22);
    // A small framed landscape above it.
    let picture = (p - Vec2::new(0.42, 0.26)).abs();
    if picture.x < 0.13 && picture.y < 0.09 {
        c = if picture.x < 0.115 && picture.y < 0.075 {
            let hill = 0.27 + 0.03 * ((p.x - 0.3) * 18.0).sin();
            if v > hill {
                rgb(120, 150, 96)
            } else {
                mix(rgb(250, 206, 160), rgb(150, 186, 220), (hill - v) / 0.09)
            }
        } else {
            rgb(92, 64, 48)
        };
    }
    // Skirting board and wooden floor.
    let floor_line = 0.80;
    if v > floor_line {
        let plank = ((u * 9.0 + (v * 3.0).floor() * 0.37).fract() < 0.02) as u8 as f32;
        c = mix(rgb(132, 92, 66), rgb(96, 64, 46), (v - floor_line) / 0.2);
        c *= 1.0 - 0.25 * plank;
    } else if v > floor_line - 0.025 {
        c = rgb(236, 230, 220);
    }
    // A potted plant in the corner: leaves as rotated ellipses over a terracotta pot.
    let pot = p - Vec2::new(0.16, 0.86);
    let depth = (pot.y + 0.07) / 0.13;
    if (0.0..1.0).contains(&depth) && pot.x.abs() < 0.068 - 0.018 * depth {
        let rim = if depth < 0.18 { 1.08 } else { 1.0 };
        c = mix(rgb(196, 110, 74), rgb(150, 80, 54), depth) * rim;
    }
    for i in 0..7 {
        let angle = -1.2 + 0.4 * i as f32;
        let base = Vec2::new(0.16, 0.79);
        let dir = Vec2::new(angle.sin(), -angle.cos());
        let local = p - (base + dir * 0.09);
        let along = local.dot(dir);
        let across = local.perp_dot(dir);
        let leaf = (along / 0.09).powi(2) + (across / 0.028).powi(2);
        c = mix(
            c,
            mix(rgb(64, 128, 72), rgb(96, 160, 90), hash(i)),
            smoothstep(1.0, 0.9, leaf),
        );
    }
    c.min(Vec3::ONE)
}

/// Colour of the background at (u, v), both 0..1 with v down.
type Painter = fn(f32, f32) -> Rgb;

pub fn all() -> Vec<Background> {
    let painters: [(&'static str, Painter); 4] = [
        ("studio", studio),
        ("dusk", dusk),
        ("bokeh", bokeh),
        ("room", room),
    ];
    painters
        .into_iter()
        .map(|(name, paint)| {
            let image = Image::from_fn(WIDTH, HEIGHT, paint);
            Background {
                name,
                png: encode_png(WIDTH, HEIGHT, &image.to_rgb8()),
            }
        })
        .collect()
}
