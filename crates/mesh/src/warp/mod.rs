//! The crop MediaPipe's CPU `ImageToTensorCalculator` makes, reproduced bit for bit.
//!
//! MediaPipe (`image_to_tensor_converter_opencv.cc`) maps the corners of the rotated ROI onto
//! the output with `cv::getPerspectiveTransform`, samples with
//! `cv::warpPerspective(INTER_LINEAR)` (replicated or zero border) on 8-bit RGB and then
//! converts to float with `convertTo(scale, offset)`. OpenCV's 8-bit bilinear path is fixed
//! point: source positions in 1/32 pixel (`INTER_BITS = 5`), weights in 1/32768
//! (`INTER_REMAP_COEF_BITS = 15`), computed per 16-row block in double precision. Every step
//! below follows OpenCV 4.10's code (the version inside mediapipe 0.10.21) in the same order
//! and precision, so the model sees exactly the pixels MediaPipe gives it.

mod sampling;

use std::sync::OnceLock;

use sampling::{blend, blend_row, fixed_positions};

const INTER_BITS: u32 = 5;
const INTER_TAB_SIZE: i32 = 1 << INTER_BITS;
const COEF_BITS: u32 = 15;
const COEF_SCALE: i32 = 1 << COEF_BITS;

/// A rotated rectangle in pixels; `rotation` in radians, clockwise in image coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct RotatedRect {
    pub center_x: f32,
    pub center_y: f32,
    pub width: f32,
    pub height: f32,
    pub rotation: f32,
}

/// What lies outside the source image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Border {
    /// The nearest edge pixel (`cv::BORDER_REPLICATE`).
    Replicate,
    /// Black (`cv::BORDER_CONSTANT` with 0).
    Zero,
}

/// Packed RGB source pixels.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Rgb<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [u8],
}

/// `cv::RotatedRect(center, size, degrees).points()` as `cv::boxPoints` returns them.
fn box_points(roi: &RotatedRect) -> [[f32; 2]; 4] {
    // MediaPipe passes `roi.rotation * 180.f / M_PI` (float times float, then double) to a
    // float parameter; points() goes back to radians in double.
    let degrees = ((roi.rotation * 180.0f32) as f64 / std::f64::consts::PI) as f32;
    let radians = degrees as f64 * std::f64::consts::PI / 180.0;
    let b = radians.cos() as f32 * 0.5f32;
    let a = radians.sin() as f32 * 0.5f32;
    let (cx, cy, w, h) = (roi.center_x, roi.center_y, roi.width, roi.height);
    let p0 = [cx - a * h - b * w, cy + b * h - a * w];
    let p1 = [cx + a * h - b * w, cy - b * h - a * w];
    [
        p0,
        p1,
        [2.0 * cx - p0[0], 2.0 * cy - p0[1]],
        [2.0 * cx - p1[0], 2.0 * cy - p1[1]],
    ]
}

/// `cv::getPerspectiveTransform(src, dst, DECOMP_LU)`: the 3x3 matrix mapping src to dst.
fn perspective_transform(src: &[[f32; 2]; 4], dst: &[[f32; 2]; 4]) -> [f64; 9] {
    let mut a = [[0f64; 8]; 8];
    let mut b = [0f64; 8];
    for i in 0..4 {
        let (sx, sy) = (src[i][0], src[i][1]);
        let (dx, dy) = (dst[i][0], dst[i][1]);
        a[i][0] = sx as f64;
        a[i + 4][3] = sx as f64;
        a[i][1] = sy as f64;
        a[i + 4][4] = sy as f64;
        a[i][2] = 1.0;
        a[i + 4][5] = 1.0;
        // Products of two floats, rounded to float before widening (as in OpenCV).
        a[i][6] = (-sx * dx) as f64;
        a[i][7] = (-sy * dx) as f64;
        a[i + 4][6] = (-sx * dy) as f64;
        a[i + 4][7] = (-sy * dy) as f64;
        b[i] = dx as f64;
        b[i + 4] = dy as f64;
    }
    lu_solve(&mut a, &mut b);
    [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7], 1.0]
}

/// OpenCV 4.10's `hal::LU64f` (Gaussian elimination with partial pivoting, back substitution
/// dividing by the pivots) solving `a x = b` in place. The ROI corners are never degenerate (MediaPipe rejects empty ROIs), so the
/// singular case only leaves `b` as far as elimination got.
fn lu_solve(a: &mut [[f64; 8]; 8], b: &mut [f64; 8]) {
    const N: usize = 8;
    for i in 0..N {
        let mut k = i;
        for j in i + 1..N {
            if a[j][i].abs() > a[k][i].abs() {
                k = j;
            }
        }
        if a[k][i].abs() < f64::EPSILON * 100.0 {
            return;
        }
        if k != i {
            a.swap(i, k);
            b.swap(i, k);
        }
        let d = -1.0 / a[i][i];
        let pivot = a[i];
        for j in i + 1..N {
            let alpha = a[j][i] * d;
            for (x, p) in a[j][i + 1..].iter_mut().zip(&pivot[i + 1..]) {
                *x += alpha * p;
            }
            b[j] += alpha * b[i];
        }
    }
    for i in (0..N).rev() {
        let mut s = b[i];
        for k in i + 1..N {
            s -= a[i][k] * b[k];
        }
        b[i] = s / a[i][i];
    }
}

/// `cv::invert(m, DECOMP_LU)` for a 3x3 double matrix (cofactors over the determinant).
fn invert3(m: &[f64; 9]) -> [f64; 9] {
    let s = |r: usize, c: usize| m[r * 3 + c];
    let det = s(0, 0) * (s(1, 1) * s(2, 2) - s(1, 2) * s(2, 1))
        - s(0, 1) * (s(1, 0) * s(2, 2) - s(1, 2) * s(2, 0))
        + s(0, 2) * (s(1, 0) * s(2, 1) - s(1, 1) * s(2, 0));
    if det == 0.0 {
        return [0.0; 9];
    }
    let d = 1.0 / det;
    [
        (s(1, 1) * s(2, 2) - s(1, 2) * s(2, 1)) * d,
        (s(0, 2) * s(2, 1) - s(0, 1) * s(2, 2)) * d,
        (s(0, 1) * s(1, 2) - s(0, 2) * s(1, 1)) * d,
        (s(1, 2) * s(2, 0) - s(1, 0) * s(2, 2)) * d,
        (s(0, 0) * s(2, 2) - s(0, 2) * s(2, 0)) * d,
        (s(0, 2) * s(1, 0) - s(0, 0) * s(1, 2)) * d,
        (s(1, 0) * s(2, 1) - s(1, 1) * s(2, 0)) * d,
        (s(0, 1) * s(2, 0) - s(0, 0) * s(2, 1)) * d,
        (s(0, 0) * s(1, 1) - s(0, 1) * s(1, 0)) * d,
    ]
}

/// OpenCV's fixed-point bilinear weights (`BilinearTab_i`), indexed by
/// `(y fraction) * 32 + (x fraction)`: top-left, top-right, bottom-left, bottom-right.
fn bilinear_table() -> &'static [[i32; 4]; 1024] {
    static TABLE: OnceLock<[[i32; 4]; 1024]> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut table = [[0i32; 4]; 1024];
        for fy in 0..INTER_TAB_SIZE {
            for fx in 0..INTER_TAB_SIZE {
                // (1 - y)(1 - x) * 32768 etc. are exact multiples of 32 here.
                let (iy, ix) = (INTER_TAB_SIZE - fy, INTER_TAB_SIZE - fx);
                let scale = COEF_SCALE / (INTER_TAB_SIZE * INTER_TAB_SIZE);
                let w = [
                    iy * ix * scale,
                    iy * fx * scale,
                    fy * ix * scale,
                    fy * fx * scale,
                ];
                // Weights are stored as i16: 32768 saturates to 32767, and OpenCV's sum
                // correction then adds the missing 1/32768 to the bottom-right weight.
                table[(fy * INTER_TAB_SIZE + fx) as usize] = if w[0] == COEF_SCALE {
                    [COEF_SCALE - 1, 0, 0, 1]
                } else {
                    w
                };
            }
        }
        table
    })
}

/// OpenCV's `clip` for `BORDER_REPLICATE`.
fn clip(v: i32, len: i32) -> i32 {
    if v >= 0 {
        if v < len { v } else { len - 1 }
    } else {
        0
    }
}

/// One output pixel whose 2x2 source block leaves the image (OpenCV's border branch).
#[cold]
fn sample_border(src: &Rgb<'_>, sx: i32, sy: i32, w: &[i32; 4], border: Border, out: &mut [u8]) {
    let (width, height) = (src.width as i32, src.height as i32);
    let stride = src.width * 3;
    match border {
        Border::Zero => {
            if sx >= width || sx + 1 < 0 || sy >= height || sy + 1 < 0 {
                out[..3].fill(0);
                return;
            }
            let at = |x: i32, y: i32, c: usize| -> i32 {
                if x >= 0 && x < width && y >= 0 && y < height {
                    src.data[y as usize * stride + x as usize * 3 + c] as i32
                } else {
                    0
                }
            };
            for (c, o) in out.iter_mut().take(3).enumerate() {
                let p = [
                    at(sx, sy, c),
                    at(sx + 1, sy, c),
                    at(sx, sy + 1, c),
                    at(sx + 1, sy + 1, c),
                ];
                *o = blend(p, w);
            }
        }
        Border::Replicate => {
            let (x0, x1) = (clip(sx, width) as usize, clip(sx + 1, width) as usize);
            let (y0, y1) = (clip(sy, height) as usize, clip(sy + 1, height) as usize);
            let at = |x: usize, y: usize, c: usize| src.data[y * stride + x * 3 + c] as i32;
            for (c, o) in out.iter_mut().take(3).enumerate() {
                *o = blend(
                    [at(x0, y0, c), at(x1, y0, c), at(x0, y1, c), at(x1, y1, c)],
                    w,
                );
            }
        }
    }
}

/// The `out_w` x `out_h` RGB crop of `roi`, its bottom-left corner at the output's
/// bottom-left (MediaPipe's corner order), into `dst` (packed RGB).
pub(crate) fn crop(
    src: &Rgb<'_>,
    roi: &RotatedRect,
    out_w: usize,
    out_h: usize,
    border: Border,
    dst: &mut [u8],
) {
    assert_eq!(dst.len(), out_w * out_h * 3);
    assert_eq!(src.data.len(), src.width * src.height * 3);
    let (fw, fh) = (out_w as f32, out_h as f32);
    let corners = [[0.0, fh], [0.0, 0.0], [fw, 0.0], [fw, fh]];
    let m = invert3(&perspective_transform(&box_points(roi), &corners));
    let table = bilinear_table();
    let (width, height) = (src.width as i32, src.height as i32);
    // WarpPerspectiveInvoker: blocks of up to 16 rows and 1024 pixels, one stripe; each row
    // of a block starts from its own (X0, Y0, W0) and adds the column offsets.
    let bh0 = 16.min(out_h);
    let bw0 = (1024 / bh0).min(out_w);
    let bh0 = (1024 / bw0).min(out_h);
    let mut positions = vec![[0i32; 2]; bw0];
    for y in (0..out_h).step_by(bh0) {
        for x in (0..out_w).step_by(bw0) {
            let bw = bw0.min(out_w - x);
            let bh = bh0.min(out_h - y);
            for y1 in 0..bh {
                let (xf, yf) = (x as f64, (y + y1) as f64);
                let x0 = m[0] * xf + m[1] * yf + m[2];
                let y0 = m[3] * xf + m[4] * yf + m[5];
                let w0 = m[6] * xf + m[7] * yf + m[8];
                // First the fixed-point source positions of the row (OpenCV's XY and A
                // buffers), then the sampling, so the two loops pipeline well.
                fixed_positions(&m, [x0, y0, w0], &mut positions[..bw]);
                let row = &mut dst[((y + y1) * out_w + x) * 3..((y + y1) * out_w + x + bw) * 3];
                blend_row(
                    src.data,
                    (width, height),
                    &positions[..bw],
                    table,
                    row,
                    |sx, sy, wt, out| sample_border(src, sx, sy, wt, border, out),
                );
            }
        }
    }
}

/// `cv::Mat::convertTo(CV_32F, scale, offset)` from 0..255 to `[min, max]`, as a table.
///
/// MediaPipe's `GetValueRangeTransformation` gives `scale = (max - min) / 255` and
/// `offset = min`; OpenCV's AVX2 path computes `fma(v, scale, offset)` in float.
pub(crate) fn value_table(min: f32, max: f32) -> [f32; 256] {
    let scale = (max - min) / 255.0f32;
    let offset = min - 0.0f32 * scale;
    std::array::from_fn(|v| (v as f32).mul_add(scale, offset))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sha2::Digest;

    fn gradient(w: usize, h: usize) -> Vec<u8> {
        (0..w * h * 3)
            .map(|i| ((i * 7 + i / (w * 3) * 13) % 256) as u8)
            .collect()
    }

    #[test]
    fn weights_sum_to_one_in_fixed_point() {
        for (i, w) in bilinear_table().iter().enumerate() {
            assert_eq!(w.iter().sum::<i32>(), COEF_SCALE, "entry {i}");
        }
        assert_eq!(bilinear_table()[0], [32767, 0, 0, 1]);
        // Half a pixel right and down: four equal weights.
        assert_eq!(bilinear_table()[16 * 32 + 16], [8192; 4]);
    }

    /// A 40x30 test image and its 16x10 crop around (20, 15), turned by `rotation`.
    fn gradient_crop(rotation: f32) -> (Vec<u8>, Vec<u8>) {
        let (w, h) = (40, 30);
        let data = gradient(w, h);
        let src = Rgb {
            width: w,
            height: h,
            data: &data,
        };
        // The ROI's centre sits between pixels, so pixel centres map onto pixel centres.
        let roi = RotatedRect {
            center_x: 20.0,
            center_y: 15.0,
            width: 16.0,
            height: 10.0,
            rotation,
        };
        let mut out = vec![0; 16 * 10 * 3];
        crop(&src, &roi, 16, 10, Border::Zero, &mut out);
        (data, out)
    }

    #[test]
    fn unrotated_roi_of_the_output_size_copies_pixels() {
        let (data, out) = gradient_crop(0.0);
        for y in 0..10 {
            for x in 0..16 {
                let s = ((y + 10) * 40 + x + 12) * 3;
                assert_eq!(
                    &out[(y * 16 + x) * 3..][..3],
                    &data[s..s + 3],
                    "pixel {x},{y}"
                );
            }
        }
    }

    #[test]
    fn a_half_turn_samples_the_roi_backwards() {
        let (data, out) = gradient_crop(std::f32::consts::PI);
        // Output pixel (x, y) samples source (28 - x, 20 - y); sin(pi) is not exactly 0 in
        // float, so a rare pixel may round to a neighbour's blend.
        let mut mismatched = 0;
        for y in 0..10 {
            for x in 0..16 {
                let s = ((20 - y) * 40 + 28 - x) * 3;
                mismatched += usize::from(out[(y * 16 + x) * 3..][..3] != data[s..s + 3]);
            }
        }
        assert!(mismatched <= 2, "{mismatched} pixels differ");
    }

    #[test]
    fn borders_replicate_or_go_black() {
        let (w, h) = (8, 8);
        let data = vec![200u8; w * h * 3];
        let src = Rgb {
            width: w,
            height: h,
            data: &data,
        };
        // Twice the image: the outer ring of the crop lies outside.
        let roi = RotatedRect {
            center_x: 4.0,
            center_y: 4.0,
            width: 16.0,
            height: 16.0,
            rotation: 0.0,
        };
        let mut out = vec![0; 16 * 16 * 3];
        crop(&src, &roi, 16, 16, Border::Replicate, &mut out);
        assert!(out.iter().all(|&v| v == 200));
        crop(&src, &roi, 16, 16, Border::Zero, &mut out);
        assert_eq!(&out[..3], &[0, 0, 0]);
        assert_eq!(&out[(8 * 16 + 8) * 3..][..3], &[200, 200, 200]);
    }

    #[test]
    fn value_range_tables_match_mediapipe_ranges() {
        let unit = value_table(0.0, 1.0);
        assert_eq!(unit[0], 0.0);
        assert_eq!(unit[255], 1.0);
        let signed = value_table(-1.0, 1.0);
        assert_eq!(signed[0], -1.0);
        assert!((signed[255] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn perspective_solution_maps_corners() {
        let roi = RotatedRect {
            center_x: 100.5,
            center_y: 80.25,
            width: 60.0,
            height: 50.0,
            rotation: 0.3,
        };
        let src = box_points(&roi);
        let dst = [[0.0, 192.0], [0.0, 0.0], [192.0, 0.0], [192.0, 192.0]];
        let m = perspective_transform(&src, &dst);
        for (s, d) in src.iter().zip(dst) {
            let (x, y) = (s[0] as f64, s[1] as f64);
            let w = m[6] * x + m[7] * y + m[8];
            assert!(((m[0] * x + m[1] * y + m[2]) / w - d[0] as f64).abs() < 1e-6);
            assert!(((m[3] * x + m[4] * y + m[5]) / w - d[1] as f64).abs() < 1e-6);
        }
        let inv = invert3(&m);
        let mut id = [0f64; 9];
        for r in 0..3 {
            for c in 0..3 {
                id[r * 3 + c] = (0..3).map(|k| m[r * 3 + k] * inv[k * 3 + c]).sum();
            }
        }
        for (i, v) in id.iter().enumerate() {
            assert!((v - if i % 4 == 0 { 1.0 } else { 0.0 }).abs() < 1e-9);
        }
    }

    /// Crops against OpenCV itself: bench/mediapipe_reference.py stores the sha256 of
    /// MediaPipe's call sequence through cv2 for random rotated ROIs, in and out of the image.
    #[test]
    fn crops_match_opencv_bit_for_bit() {
        let path = std::env::var_os("KAMEN_DEPS")
            .map(std::path::PathBuf::from)
            .unwrap_or_else(|| kamen_testdata::workspace_root().join(".deps"))
            .join("reference/face_mesh.json");
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
            panic!(
                "{}: {e}. Run bench/mediapipe_reference.py (scripts/test.sh does)",
                path.display()
            )
        });
        let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
        let crops = reference["crops"].as_array().expect("reference has crops");
        let load = |name: &str| {
            let path = if name.ends_with(".mpg") {
                kamen_testdata::media_dir().join("video/grid").join(name)
            } else {
                kamen_testdata::photo_path(name)
            };
            kamen_testdata::decode_video(&path).remove(0)
        };
        let mut sources = std::collections::HashMap::new();
        for (i, c) in crops.iter().enumerate() {
            let name = c["source"].as_str().unwrap();
            let image = sources
                .entry(name.to_string())
                .or_insert_with(|| load(name));
            let r: Vec<f32> = c["roi"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap() as f32)
                .collect();
            let roi = RotatedRect {
                center_x: r[0],
                center_y: r[1],
                width: r[2],
                height: r[3],
                rotation: r[4],
            };
            let size = c["size"].as_u64().unwrap() as usize;
            let border = if c["border"] == "zero" {
                Border::Zero
            } else {
                Border::Replicate
            };
            let src = Rgb {
                width: image.width as usize,
                height: image.height as usize,
                data: &image.data,
            };
            let mut out = vec![0; size * size * 3];
            crop(&src, &roi, size, size, border, &mut out);
            let digest: String = sha2::Sha256::digest(&out)
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect();
            assert_eq!(
                digest,
                c["sha256"].as_str().unwrap(),
                "crop {i} ({name}, {roi:?}, {size}, {border:?})"
            );
        }
        assert!(crops.len() >= 40);
    }
}
