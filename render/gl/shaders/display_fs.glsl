// Display pass (render/gl/viewer.py). Default: the renderer's RGBA32F colour texture through
// display_encode.glsl into the 8-bit display target. With BLIT: the already encoded target,
// scaled to the window (bilinear), unchanged.
uniform sampler2D u_radiance;
in vec2 v_uv;
out vec4 f_color;
DISPLAY_ENCODE

void main() {
#ifdef BLIT
    f_color = vec4(texture(u_radiance, v_uv).rgb, 1.0);
#else
    f_color = vec4(display_encode(texture(u_radiance, v_uv).rgb), 1.0);
#endif
}
