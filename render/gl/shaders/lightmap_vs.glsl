// Lightmapped surfaces through the camera (render/gl/lightmap.py): world position and
// normal as in scene_vs.glsl, plus the point's atlas coordinates.
layout(location = 0) in vec3 in_pos;      // world position [m]
layout(location = 1) in vec3 in_nrm;      // world normal (unit)
layout(location = 2) in vec2 in_lm;       // atlas texture coordinates [0, 1]²
uniform mat4 view_proj;
out vec3 v_pos;
out vec3 v_nrm;
out vec2 v_lm;
invariant gl_Position;
void main() {
    v_pos = in_pos;
    v_nrm = in_nrm;
    v_lm = in_lm;
    gl_Position = view_proj * vec4(in_pos, 1.0);
}
