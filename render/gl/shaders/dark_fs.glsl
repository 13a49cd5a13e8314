// Surfaces no model's beam reaches (renderer.GLRenderer.dark_triangles) and the models' black
// S rectangles: the lighting shader gives them exactly 0, so the cached pass draws 0.
out vec4 frag;
void main() {
    frag = vec4(0.0, 0.0, 0.0, 1.0);
}
