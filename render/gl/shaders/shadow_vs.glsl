// Shadow pass. LAYERED: one instanced draw fills every layer of the depth texture array
// (instance k = layer k). With VS_LAYER (GL_ARB_shader_viewport_layer_array) the vertex
// shader writes gl_Layer itself; otherwise the geometry shader (shadow_gs.glsl) does.
// Without LAYERED (the seed baseline): one draw per 2D depth texture, matrix of `layer`.
#ifdef VS_LAYER
#extension GL_ARB_shader_viewport_layer_array : require
#endif
layout(location = 0) in vec3 in_pos;      // world position [m]
layout(binding = 2) uniform sampler2D shadow_mats;   // 4 texels per layer: columns of P·V
mat4 shadow_matrix(int k) {
    return mat4(texelFetch(shadow_mats, ivec2(0, k), 0), texelFetch(shadow_mats, ivec2(1, k), 0),
                texelFetch(shadow_mats, ivec2(2, k), 0), texelFetch(shadow_mats, ivec2(3, k), 0));
}
#if defined(LAYERED) && !defined(VS_LAYER)
out vec3 v_pos;
flat out int v_layer;
void main() {
    v_pos = in_pos;
    v_layer = gl_InstanceID;
}
#else
#ifdef LAYERED
#define LAYER gl_InstanceID
#else
uniform int layer;
#define LAYER layer
#endif
out float g_w;
void main() {
    vec4 c = shadow_matrix(LAYER) * vec4(in_pos, 1.0);
    g_w = c.w;
#ifdef LAYERED
    gl_Layer = LAYER;
#endif
    gl_Position = c;
}
#endif
