// Lightmapped (diffuse) surfaces: the outgoing radiance is the baked atlas's, bilinear, of
// the side the camera sees (the side test is lighting_fs.glsl's two-sided turn).
in vec3 v_pos;
in vec3 v_nrm;
in vec2 v_lm;
out vec4 frag;
uniform vec3 cam_pos;                               // world [m]
layout(binding = 7) uniform sampler2D lm_front;    // seen from the side the normal points to
layout(binding = 8) uniform sampler2D lm_back;     // seen from the other side
void main() {
    bool back = dot(normalize(v_nrm), normalize(cam_pos - v_pos)) < 0.0;
    frag = vec4((back ? texture(lm_back, v_lm) : texture(lm_front, v_lm)).rgb, 1.0);
}
