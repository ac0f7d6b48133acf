//! The two inner loops of the crop, per output row: OpenCV's fixed-point source positions and
//! the bilinear blend of the pixels inside the image. Each has a plain version and faster ones
//! for x86-64 CPUs (SSE2 is always there; AVX and SSSE3 are detected at run time) that compute
//! exactly the same numbers: the same IEEE double operations per lane for the positions, and
//! the same integer sums for the blend (integer addition is exact in any order).

use super::{COEF_BITS, COEF_SCALE, INTER_BITS, INTER_TAB_SIZE};

/// C++ `std::max(INT_MIN, std::min(INT_MAX, v))` then `saturate_cast<int>` (round half to
/// even, the SSE conversion OpenCV uses). NaN becomes `INT_MAX` on both sides.
#[inline(always)]
fn to_fixed(v: f64) -> i32 {
    let clamped = v.min(i32::MAX as f64).max(i32::MIN as f64);
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_cvtsd_si32, _mm_set_sd};
        // cvtsd2si rounds half to even in the default rounding mode.
        // SAFETY: SSE2 is part of the x86_64 baseline, so these instructions always exist.
        unsafe { _mm_cvtsd_si32(_mm_set_sd(clamped)) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        clamped.round_ties_even() as i32
    }
}

/// The fixed-point position (x, y in 1/32 pixel) of output column `x1` from the row start
/// `(X0, Y0, W0)`: `(X0 + M0 x) * 32 / (W0 + M6 x)`, OpenCV's formula.
#[inline(always)]
fn position(m: &[f64; 9], [x0, y0, w0]: [f64; 3], x1: usize) -> [i32; 2] {
    let xo = x1 as f64;
    let w = w0 + m[6] * xo;
    let w = if w != 0.0 {
        INTER_TAB_SIZE as f64 / w
    } else {
        0.0
    };
    [
        to_fixed((x0 + m[0] * xo) * w),
        to_fixed((y0 + m[3] * xo) * w),
    ]
}

/// Fixed-point source positions of consecutive output pixels from the row start.
#[inline]
pub(super) fn fixed_positions(m: &[f64; 9], start: [f64; 3], out: &mut [[i32; 2]]) {
    #[cfg(target_arch = "x86_64")]
    {
        let done = if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above).
            unsafe { x86::positions_avx(m, start, out) }
        } else {
            // SAFETY: SSE2 is part of the x86_64 baseline.
            unsafe { x86::positions_sse2(m, start, out) }
        };
        for (x1, pos) in out.iter_mut().enumerate().skip(done) {
            *pos = position(m, start, x1);
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    for (x1, pos) in out.iter_mut().enumerate() {
        *pos = position(m, start, x1);
    }
}

/// `(v + 0.5) >> 15` saturated to a byte: OpenCV's `FixedPtCast<int, uchar, 15>`.
#[inline(always)]
pub(super) fn blend(p: [i32; 4], w: &[i32; 4]) -> u8 {
    let v = p[0] * w[0] + p[1] * w[1] + p[2] * w[2] + p[3] * w[3];
    ((v + (COEF_SCALE >> 1)) >> COEF_BITS).clamp(0, 255) as u8
}

/// Blends one output pixel whose 2x2 source block starts at byte `i0` of `data` and lies
/// inside the image (`stride` bytes per row, packed RGB), with the weights `w`.
#[inline(always)]
fn blend_inside(data: &[u8], i0: usize, stride: usize, w: &[i32; 4], out: &mut [u8]) {
    let top = &data[i0..i0 + 6];
    let bottom = &data[i0 + stride..i0 + stride + 6];
    for c in 0..3 {
        let p = [top[c], top[c + 3], bottom[c], bottom[c + 3]].map(i32::from);
        out[c] = blend(p, w);
    }
}

/// The source block of each output pixel, in fixed point: its top-left pixel and the index of
/// its weights in the bilinear table.
#[inline(always)]
pub(super) fn block(fx: i32, fy: i32) -> (i32, i32, usize) {
    let sx = (fx >> INTER_BITS).clamp(i16::MIN as i32, i16::MAX as i32);
    let sy = (fy >> INTER_BITS).clamp(i16::MIN as i32, i16::MAX as i32);
    let mask = INTER_TAB_SIZE - 1;
    (
        sx,
        sy,
        ((fy & mask) * INTER_TAB_SIZE + (fx & mask)) as usize,
    )
}

/// One output row: every pixel whose block lies inside the `width` x `height` image is
/// blended here; `border` gets the others (their position, weights and output pixel).
pub(super) fn blend_row(
    data: &[u8],
    (width, height): (i32, i32),
    positions: &[[i32; 2]],
    table: &[[i32; 4]; 1024],
    row: &mut [u8],
    mut border: impl FnMut(i32, i32, &[i32; 4], &mut [u8]),
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("ssse3") {
        // SAFETY: the CPU has SSSE3 (checked just above).
        unsafe { x86::blend_row_ssse3(data, (width, height), positions, table, row, border) };
        return;
    }
    let stride = width as usize * 3;
    for (out, &[fx, fy]) in row.chunks_exact_mut(3).zip(positions) {
        let (sx, sy, k) = block(fx, fy);
        if sx >= 0 && sx + 1 < width && sy >= 0 && sy + 1 < height {
            let i0 = sy as usize * stride + sx as usize * 3;
            blend_inside(data, i0, stride, &table[k], out);
        } else {
            border(sx, sy, &table[k], out);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;

    use super::{blend_inside, block};

    /// Two pixels at a time (OpenCV's own SSE path does the same); returns how many were done.
    #[target_feature(enable = "sse2")]
    pub(super) unsafe fn positions_sse2(
        m: &[f64; 9],
        [x0, y0, w0]: [f64; 3],
        out: &mut [[i32; 2]],
    ) -> usize {
        let pairs = out.len() / 2;
        let (m0, m3, m6) = (_mm_set1_pd(m[0]), _mm_set1_pd(m[3]), _mm_set1_pd(m[6]));
        let (vx0, vy0, vw0) = (_mm_set1_pd(x0), _mm_set1_pd(y0), _mm_set1_pd(w0));
        let (tab, zero) = (_mm_set1_pd(super::INTER_TAB_SIZE as f64), _mm_setzero_pd());
        let (lo, hi) = (_mm_set1_pd(i32::MIN as f64), _mm_set1_pd(i32::MAX as f64));
        for k in 0..pairs {
            let xo = _mm_set_pd((2 * k + 1) as f64, (2 * k) as f64);
            let w = _mm_add_pd(vw0, _mm_mul_pd(m6, xo));
            let w = _mm_andnot_pd(_mm_cmpeq_pd(w, zero), _mm_div_pd(tab, w));
            let fx = _mm_mul_pd(_mm_add_pd(vx0, _mm_mul_pd(m0, xo)), w);
            let fy = _mm_mul_pd(_mm_add_pd(vy0, _mm_mul_pd(m3, xo)), w);
            // min(v, MAX) keeps MAX for NaN like std::min(INT_MAX, v).
            let ix = _mm_cvtpd_epi32(_mm_max_pd(_mm_min_pd(fx, hi), lo));
            let iy = _mm_cvtpd_epi32(_mm_max_pd(_mm_min_pd(fy, hi), lo));
            let mut lanes = [0i32; 8];
            // SAFETY: `lanes` holds the 2 x 4 lanes stored.
            unsafe {
                _mm_storeu_si128(lanes.as_mut_ptr().cast(), ix);
                _mm_storeu_si128(lanes[4..].as_mut_ptr().cast(), iy);
            }
            out[2 * k] = [lanes[0], lanes[4]];
            out[2 * k + 1] = [lanes[1], lanes[5]];
        }
        2 * pairs
    }

    /// Four pixels at a time, the same operations per lane as the SSE2 version.
    #[target_feature(enable = "avx")]
    pub(super) unsafe fn positions_avx(
        m: &[f64; 9],
        [x0, y0, w0]: [f64; 3],
        out: &mut [[i32; 2]],
    ) -> usize {
        let quads = out.len() / 4;
        let (m0, m3, m6) = (
            _mm256_set1_pd(m[0]),
            _mm256_set1_pd(m[3]),
            _mm256_set1_pd(m[6]),
        );
        let (vx0, vy0, vw0) = (_mm256_set1_pd(x0), _mm256_set1_pd(y0), _mm256_set1_pd(w0));
        let (tab, zero) = (
            _mm256_set1_pd(super::INTER_TAB_SIZE as f64),
            _mm256_setzero_pd(),
        );
        let (lo, hi) = (
            _mm256_set1_pd(i32::MIN as f64),
            _mm256_set1_pd(i32::MAX as f64),
        );
        for k in 0..quads {
            let b = (4 * k) as f64;
            let xo = _mm256_set_pd(b + 3.0, b + 2.0, b + 1.0, b);
            let w = _mm256_add_pd(vw0, _mm256_mul_pd(m6, xo));
            let w = _mm256_andnot_pd(_mm256_cmp_pd::<_CMP_EQ_OQ>(w, zero), _mm256_div_pd(tab, w));
            let fx = _mm256_mul_pd(_mm256_add_pd(vx0, _mm256_mul_pd(m0, xo)), w);
            let fy = _mm256_mul_pd(_mm256_add_pd(vy0, _mm256_mul_pd(m3, xo)), w);
            let ix = _mm256_cvtpd_epi32(_mm256_max_pd(_mm256_min_pd(fx, hi), lo));
            let iy = _mm256_cvtpd_epi32(_mm256_max_pd(_mm256_min_pd(fy, hi), lo));
            let mut lanes = [0i32; 8];
            // SAFETY: `lanes` holds the 2 x 4 lanes stored.
            unsafe {
                _mm_storeu_si128(lanes.as_mut_ptr().cast(), ix);
                _mm_storeu_si128(lanes[4..].as_mut_ptr().cast(), iy);
            }
            for j in 0..4 {
                out[4 * k + j] = [lanes[j], lanes[4 + j]];
            }
        }
        4 * quads
    }

    /// The blend of [`super::blend_row`] with 16-bit multiply-adds: each row of the 2x2 block
    /// is rearranged to (R0, R1, G0, G1, B0, B1) and `pmaddwd` with the weight pair gives the
    /// channel sums, which `packs`/`packus` round like the scalar code (they are never
    /// negative nor above 255 << 15).
    #[target_feature(enable = "ssse3")]
    pub(super) unsafe fn blend_row_ssse3(
        data: &[u8],
        (width, height): (i32, i32),
        positions: &[[i32; 2]],
        table: &[[i32; 4]; 1024],
        row: &mut [u8],
        mut border: impl FnMut(i32, i32, &[i32; 4], &mut [u8]),
    ) {
        let stride = width as usize * 3;
        let pairs = _mm_setr_epi8(0, -1, 3, -1, 1, -1, 4, -1, 2, -1, 5, -1, -1, -1, -1, -1);
        let half = _mm_set1_epi32(super::COEF_SCALE >> 1);
        for (out, &[fx, fy]) in row.chunks_exact_mut(3).zip(positions) {
            let (sx, sy, k) = block(fx, fy);
            let w = &table[k];
            if !(sx >= 0 && sx + 1 < width && sy >= 0 && sy + 1 < height) {
                border(sx, sy, w, out);
                continue;
            }
            let i0 = sy as usize * stride + sx as usize * 3;
            // Eight bytes are read per row of the block (six are used): near the end of the
            // image, the plain code.
            if i0 + stride + 8 > data.len() {
                blend_inside(data, i0, stride, w, out);
                continue;
            }
            // SAFETY: i0 + stride + 8 <= data.len(), so both 8-byte loads are in bounds.
            let (top, bottom) = unsafe {
                (
                    _mm_loadl_epi64(data.as_ptr().add(i0).cast()),
                    _mm_loadl_epi64(data.as_ptr().add(i0 + stride).cast()),
                )
            };
            let pair = |a: i32, b: i32| _mm_set1_epi32((a & 0xffff) | (b << 16));
            let sum = _mm_add_epi32(
                _mm_madd_epi16(_mm_shuffle_epi8(top, pairs), pair(w[0], w[1])),
                _mm_madd_epi16(_mm_shuffle_epi8(bottom, pairs), pair(w[2], w[3])),
            );
            let v = _mm_srai_epi32::<{ super::COEF_BITS as i32 }>(_mm_add_epi32(sum, half));
            let words = _mm_packs_epi32(v, v);
            let bytes = _mm_cvtsi128_si32(_mm_packus_epi16(words, words));
            out.copy_from_slice(&bytes.to_le_bytes()[..3]);
        }
    }
}
