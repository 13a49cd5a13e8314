// Lightmapped (diffuse) surfaces: the outgoing radiance is the baked atlas's, bilinear, of
// the side the camera sees (the side test is lighting_fs.glsl's two-sided turn).
in vec3 v_pos;
in vec3 v_nrm;
in vec2 v_lm;
out vec4 frag;
uniform vec3 cam_pos;                               // world [m]
// rows [0, H): seen from the side the normal points to; rows [H, 2H): from the other side
// (v_lm is in units of one side, so v_lm.y / 2 is exactly the same texel position there)
layout(binding = 7) uniform sampler2D lightmap;
void main() {
    bool back = dot(normalize(v_nrm), normalize(cam_pos - v_pos)) < 0.0;
    frag = vec4(texture(lightmap, vec2(v_lm.x, 0.5 * v_lm.y + (back ? 0.5 : 0.0))).rgb, 1.0);
}
