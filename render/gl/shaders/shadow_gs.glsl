// Layered shadow pass: route each triangle of instance k to layer k of the array.
layout(triangles) in;
layout(triangle_strip, max_vertices = 3) out;
layout(binding = 2) uniform sampler2D shadow_mats;
in vec3 v_pos[];
flat in int v_layer[];
out float g_w;
void main() {
    int k = v_layer[0];
    mat4 M = mat4(texelFetch(shadow_mats, ivec2(0, k), 0), texelFetch(shadow_mats, ivec2(1, k), 0),
                  texelFetch(shadow_mats, ivec2(2, k), 0), texelFetch(shadow_mats, ivec2(3, k), 0));
    for (int i = 0; i < 3; ++i) {
        vec4 c = M * vec4(v_pos[i], 1.0);
        g_w = c.w;
        gl_Layer = k;
        gl_Position = c;
        EmitVertex();
    }
    EndPrimitive();
}
