// Shadow pass. LAYERED: one instanced draw fills every layer of the depth texture array
// (instance = layer, the geometry shader writes gl_Layer). Otherwise (the seed baseline)
// one draw per 2D depth texture with the matrix of layer `layer`.
layout(location = 0) in vec3 in_pos;      // world position [m]
layout(binding = 2) uniform sampler2D shadow_mats;   // 4 texels per layer: columns of P·V
#ifdef LAYERED
out vec3 v_pos;
flat out int v_layer;
void main() {
    v_pos = in_pos;
    v_layer = gl_InstanceID;
}
#else
uniform int layer;
out float g_w;
void main() {
    mat4 M = mat4(texelFetch(shadow_mats, ivec2(0, layer), 0), texelFetch(shadow_mats, ivec2(1, layer), 0),
                  texelFetch(shadow_mats, ivec2(2, layer), 0), texelFetch(shadow_mats, ivec2(3, layer), 0));
    vec4 c = M * vec4(in_pos, 1.0);
    g_w = c.w;
    gl_Position = c;
}
#endif
