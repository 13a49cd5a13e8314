#version 330 core
// Dear ImGui vertices (render/gl/imgui_adapter.py): position in display pixels (y down),
// font-atlas / image uv, colour as 4 normalised bytes (sRGB-encoded, straight alpha).
uniform mat4 u_projection;
in vec2 in_pos;
in vec2 in_uv;
in vec4 in_color;
out vec2 v_uv;
out vec4 v_color;
void main() {
    v_uv = in_uv;
    v_color = in_color;
    gl_Position = u_projection * vec4(in_pos, 0.0, 1.0);
}
