// Lightmapped (diffuse) surfaces: the outgoing radiance is the baked atlas's, bilinear, of
// the side the camera sees (the side test is lighting_fs.glsl's two-sided turn; per
// triangle with SIDE_PER_TRIANGLE, see lightmap_vs.glsl). With TONEMAP the radiance goes
// through display_encode.glsl into the 8-bit display target (the display pass fused into
// this one).
#ifdef SIDE_PER_TRIANGLE
flat in float v_back;
#else
in vec3 v_pos;
in vec3 v_nrm;
uniform vec3 cam_pos;                               // world [m]
#endif
in vec2 v_lm;
out vec4 frag;
// rows [0, H): seen from the side the normal points to; rows [H, 2H): from the other side
// (v_lm is in units of one side, so v_lm.y / 2 is exactly the same texel position there)
layout(binding = 7) uniform sampler2D lightmap;
#ifdef TONEMAP
DISPLAY_ENCODE
#endif
void main() {
#ifdef SIDE_PER_TRIANGLE
    float row = v_back;
#else
    float row = dot(normalize(v_nrm), normalize(cam_pos - v_pos)) < 0.0 ? 0.5 : 0.0;
#endif
    vec3 L = texture(lightmap, vec2(v_lm.x, 0.5 * v_lm.y + row)).rgb;
#ifdef TONEMAP
    frag = vec4(display_encode(L), 1.0);
#else
    frag = vec4(L, 1.0);
#endif
}
