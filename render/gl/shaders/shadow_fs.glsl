// Linear depth: distance along the model's +z from the light position, / shadow_far.
in float g_w;
uniform float shadow_far;
void main() {
    gl_FragDepth = clamp(g_w / shadow_far, 0.0, 1.0);
}
