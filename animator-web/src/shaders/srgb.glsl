// sRGB's curve, 1.055 · c^(1/2.4) − 0.055, without pow(): software GL (SwiftShader, in headless
// and GPU-less browsers) evaluates pow() as exp2(5/12 · log2(c)), two long approximations per
// channel and pixel. Here from c^(1/2), c^(1/4), c^(1/8) (three square roots) and c, the weights
// fitted (minimax) over [0.0031308, 1]: at most 0.012/255 from the curve, so an 8-bit target
// holds the same value but where the exact one lies within that of a rounding boundary. Clamped
// to [0, 1] first: an 8-bit target holds anything above 1 as 255 either way.
vec3 srgb_curve(vec3 c) {
    c = clamp(c, 0.0, 1.0);
    vec3 s1 = sqrt(c);
    vec3 s2 = sqrt(s1);
    vec3 s3 = sqrt(s2);
    return 0.64237063 * s1 + 0.71210453 * s2 - 0.33686743 * s3 - 0.017564654 * c;
}
