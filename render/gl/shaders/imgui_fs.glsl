#version 330 core
// One ImGui draw command: vertex colour times the bound texture (font atlas or an image).
uniform sampler2D u_texture;
in vec2 v_uv;
in vec4 v_color;
out vec4 f_color;
void main() {
    f_color = v_color * texture(u_texture, v_uv);
}
