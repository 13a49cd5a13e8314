// The display encoding of linear radiance (viewer.tonemap() is its numpy twin): × scale
// (2^exposure), clipped to [0, 1] (negative values to 0), sRGB OETF (IEC 61966-2-1). One
// source for the display pass and the passes that write the 8-bit target directly
// (TONEMAP), so that both give the same codes for the same radiance.
uniform float u_scale;          // 2^exposure [1/(W m^-2 sr^-1)]

vec3 srgb_oetf(vec3 x) {
    vec3 lo = 12.92 * x;
    vec3 hi = 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055;
    return mix(lo, hi, greaterThan(x, vec3(0.0031308)));
}

vec3 display_encode(vec3 L) {
    // finite input assumed (the renderer's output is finite)
    return srgb_oetf(clamp(L * u_scale, 0.0, 1.0));
}
