// Lighting pass (and the baseline's depth pre-pass): world-space triangles through the
// camera (Mitsuba's perspective sensor, see renderer.camera_matrices).
layout(location = 0) in vec3 in_pos;      // world position [m]
layout(location = 1) in vec3 in_nrm;      // world normal (unit)
layout(location = 2) in vec3 in_rgb;      // material reflectance
layout(location = 3) in vec4 in_par;      // (GGX alpha, specular weight, interior ior, table row)
uniform mat4 view_proj;
out vec3 v_pos;
out vec3 v_nrm;
flat out vec3 v_rgb;
flat out vec4 v_par;
invariant gl_Position;
void main() {
    v_pos = in_pos;
    v_nrm = in_nrm;
    v_rgb = in_rgb;
    v_par = in_par;
    gl_Position = view_proj * vec4(in_pos, 1.0);
}
