#version 330 core
// Display pass (render/gl/viewer.py). Default: linear radiance (the renderer's RGBA32F
// colour texture) × 2^exposure, clipped to [0, 1] (negative values to 0), sRGB OETF
// (IEC 61966-2-1), written to the 8-bit display target; viewer.tonemap() is its numpy twin.
// With "#define BLIT 1" (inserted by the viewer after the #version line): the already
// encoded target, scaled to the window (bilinear), unchanged.
uniform sampler2D u_radiance;
uniform float u_scale;          // 2^exposure [1/(W m^-2 sr^-1)]
in vec2 v_uv;
out vec4 f_color;

vec3 srgb_oetf(vec3 x) {
    vec3 lo = 12.92 * x;
    vec3 hi = 1.055 * pow(x, vec3(1.0 / 2.4)) - 0.055;
    return mix(lo, hi, greaterThan(x, vec3(0.0031308)));
}

void main() {
#ifdef BLIT
    f_color = vec4(texture(u_radiance, v_uv).rgb, 1.0);
#else
    vec3 L = texture(u_radiance, v_uv).rgb * u_scale;
    L = clamp(L, 0.0, 1.0);     // finite input assumed (the renderer's output is finite)
    f_color = vec4(srgb_oetf(L), 1.0);
#endif
}
