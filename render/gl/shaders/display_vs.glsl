// Full-screen triangle for the display pass (render/gl/viewer.py); no vertex buffer:
// the three corners come from gl_VertexID. v_uv is (0, 0) at the bottom-left of the view,
// matching the GL orientation of the renderer's colour texture.
out vec2 v_uv;
void main() {
    vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));   // (0,0) (2,0) (0,2)
    v_uv = p;
    gl_Position = vec4(2.0 * p - 1.0, 0.0, 1.0);
}
