// Lightmap bake (render/gl/lightmap.py): each chart's block of atlas texels as two triangles
// in atlas clip coordinates; the chart coordinates (u, v) are linear across the block (they
// run past the chart's domain over its guard texels, where the lighting shader clamps them).
layout(location = 0) in vec2 in_uv;       // chart coordinates at this block corner
layout(location = 1) in vec2 in_xy;       // atlas clip coordinates [-1, 1]
layout(location = 2) in vec3 in_p0;       // world point at (u, v) = (0, 0) [m]
layout(location = 3) in vec3 in_e1;       // world step of u from 0 to 1 [m]
layout(location = 4) in vec3 in_e2;       // world step of v from 0 to 1 [m]
layout(location = 5) in vec3 in_n0;       // vertex normals at (0, 0), (1, 0), (0, 1)
layout(location = 6) in vec3 in_n1;
layout(location = 7) in vec3 in_n2;
layout(location = 8) in float in_kind;    // 0: square domain, 1: triangle
layout(location = 9) in vec3 in_rgb;      // material reflectance
layout(location = 10) in vec4 in_par;     // (GGX alpha, specular weight, interior ior, table row)
out vec2 v_uv;
flat out vec3 v_p0;
flat out vec3 v_e1;
flat out vec3 v_e2;
flat out vec3 v_n0;
flat out vec3 v_n1;
flat out vec3 v_n2;
flat out float v_kind;
flat out vec3 v_rgb;
flat out vec4 v_par;
void main() {
    v_uv = in_uv;
    v_p0 = in_p0;
    v_e1 = in_e1;
    v_e2 = in_e2;
    v_n0 = in_n0;
    v_n1 = in_n1;
    v_n2 = in_n2;
    v_kind = in_kind;
    v_rgb = in_rgb;
    v_par = in_par;
    gl_Position = vec4(in_xy, 0.0, 1.0);
}
