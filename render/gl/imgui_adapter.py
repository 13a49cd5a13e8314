"""A small Dear ImGui renderer + input adapter for moderngl (imgui-bundle ≥ 1.92).

imgui-bundle 1.93 breaks moderngl-window's bundled imgui integration (DESIGN §11) and its
own Python back ends need PyOpenGL, so this module draws ImGui's output with moderngl alone:

* textures follow ImGui ≥ 1.92's protocol (``BackendFlags_.renderer_has_textures``): the
  font atlas and any glyph pages ImGui adds are created, updated (sub-rectangles) and
  destroyed from ``platform_io.textures`` every frame;
* user images (:meth:`ImguiAdapter.register_texture`) are any moderngl 2-D texture; the
  returned :class:`imgui.ImTextureRef` goes to ``imgui.image``;
* per frame, each draw list's vertices / indices are streamed into one growing vertex and
  index buffer and each command is drawn with its texture and scissor rectangle, with
  straight-alpha blending, into whatever framebuffer is bound;
* input: glfw-style events (:meth:`mouse_pos`, :meth:`mouse_button`, :meth:`scroll`,
  :meth:`key`, :meth:`char`) are forwarded to ImGui's IO queue; ``want_capture_mouse`` /
  ``want_capture_keyboard`` / ``want_text_input`` tell the application whether ImGui took them.

Units: display pixels (origin top left, y down), as glfw reports window coordinates;
``framebuffer_scale`` maps them to framebuffer pixels (HiDPI).
"""
from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from .context import import_glfw

__all__ = ["ImguiAdapter", "glfw_key_map"]

SHADERS = Path(__file__).resolve().parent / "shaders"


def glfw_key_map() -> dict[int, object]:
    """glfw key code → ``imgui.Key`` for the keys a GUI panel needs (navigation, editing,
    letters, digits, modifiers)."""
    glfw = import_glfw()
    from imgui_bundle import imgui
    K = imgui.Key
    m = {glfw.KEY_TAB: K.tab, glfw.KEY_LEFT: K.left_arrow, glfw.KEY_RIGHT: K.right_arrow,
         glfw.KEY_UP: K.up_arrow, glfw.KEY_DOWN: K.down_arrow, glfw.KEY_PAGE_UP: K.page_up,
         glfw.KEY_PAGE_DOWN: K.page_down, glfw.KEY_HOME: K.home, glfw.KEY_END: K.end,
         glfw.KEY_INSERT: K.insert, glfw.KEY_DELETE: K.delete, glfw.KEY_BACKSPACE: K.backspace,
         glfw.KEY_SPACE: K.space, glfw.KEY_ENTER: K.enter, glfw.KEY_ESCAPE: K.escape,
         glfw.KEY_KP_ENTER: K.keypad_enter, glfw.KEY_MINUS: K.minus, glfw.KEY_PERIOD: K.period,
         glfw.KEY_COMMA: K.comma, glfw.KEY_LEFT_CONTROL: K.left_ctrl, glfw.KEY_RIGHT_CONTROL: K.right_ctrl,
         glfw.KEY_LEFT_SHIFT: K.left_shift, glfw.KEY_RIGHT_SHIFT: K.right_shift,
         glfw.KEY_LEFT_ALT: K.left_alt, glfw.KEY_RIGHT_ALT: K.right_alt,
         glfw.KEY_LEFT_SUPER: K.left_super, glfw.KEY_RIGHT_SUPER: K.right_super}
    for n in range(26):
        m[glfw.KEY_A + n] = getattr(K, chr(ord("a") + n))
    for n in range(10):
        m[glfw.KEY_0 + n] = getattr(K, f"_{n}")
    return m


class ImguiAdapter:
    """Owns an ImGui context and draws it with moderngl ``ctx``.

    Per frame: forward input, :meth:`new_frame`, build widgets with ``imgui.*``, then
    :meth:`render` (draws into the bound framebuffer). :meth:`release` frees everything.
    """

    def __init__(self, ctx, display_size=(640, 480), framebuffer_scale=(1.0, 1.0)):
        import moderngl
        from imgui_bundle import imgui
        self._imgui = imgui
        self.ctx = ctx
        self._previous = imgui.get_current_context()
        self.context = imgui.create_context()
        imgui.set_current_context(self.context)
        io = imgui.get_io()
        io.set_ini_filename("")          # no imgui.ini beside the user's files
        io.backend_flags |= imgui.BackendFlags_.renderer_has_textures
        pio = imgui.get_platform_io()
        size = int(ctx.info.get("GL_MAX_TEXTURE_SIZE", 4096))
        pio.renderer_texture_max_width = size
        pio.renderer_texture_max_height = size
        self.display_size = tuple(float(x) for x in display_size)
        self.framebuffer_scale = tuple(float(x) for x in framebuffer_scale)
        self.program = ctx.program(vertex_shader=(SHADERS / "imgui_vs.glsl").read_text(),
                                   fragment_shader=(SHADERS / "imgui_fs.glsl").read_text())
        self.program["u_texture"].value = 0
        self._vbo = ctx.buffer(reserve=64 * 1024, dynamic=True)
        self._ibo = ctx.buffer(reserve=32 * 1024, dynamic=True)
        assert imgui.VERTEX_SIZE == 20 and imgui.VERTEX_BUFFER_UV_OFFSET == 8 \
            and imgui.VERTEX_BUFFER_COL_OFFSET == 16, "unexpected ImDrawVert layout"
        self._vao = ctx.vertex_array(self.program, [(self._vbo, "2f 2f 4f1", "in_pos", "in_uv", "in_color")],
                                     self._ibo, index_element_size=imgui.INDEX_SIZE)
        self._textures: dict[int, object] = {}     # GL name → moderngl.Texture
        self._owned: set[int] = set()              # the ones ImGui asked us to create
        self._key_map: dict[int, object] | None = None
        self._moderngl = moderngl
        self.draw_calls = 0                        # of the last render() (tests, stats)

    # -- context switching ---------------------------------------------------------

    def _current(self):
        self._imgui.set_current_context(self.context)
        return self._imgui.get_io()

    # -- input (glfw conventions) --------------------------------------------------

    def mouse_pos(self, x: float, y: float) -> None:
        self._current().add_mouse_pos_event(float(x), float(y))

    def mouse_button(self, button: int, pressed: bool) -> None:
        if 0 <= int(button) < 5:
            self._current().add_mouse_button_event(int(button), bool(pressed))

    def scroll(self, dx: float, dy: float) -> None:
        self._current().add_mouse_wheel_event(float(dx), float(dy))

    def key(self, glfw_key: int, pressed: bool, mods: int = 0) -> None:
        """A glfw key press / release (keys a panel does not use are ignored)."""
        imgui = self._imgui
        io = self._current()
        if self._key_map is None:
            self._key_map = glfw_key_map()
        glfw = import_glfw()
        io.add_key_event(imgui.Key.mod_ctrl, bool(mods & glfw.MOD_CONTROL))
        io.add_key_event(imgui.Key.mod_shift, bool(mods & glfw.MOD_SHIFT))
        io.add_key_event(imgui.Key.mod_alt, bool(mods & glfw.MOD_ALT))
        io.add_key_event(imgui.Key.mod_super, bool(mods & glfw.MOD_SUPER))
        k = self._key_map.get(int(glfw_key))
        if k is not None:
            io.add_key_event(k, bool(pressed))

    def char(self, codepoint: int) -> None:
        if 0 < int(codepoint) < 0x10000:
            self._current().add_input_character(int(codepoint))

    @property
    def want_capture_mouse(self) -> bool:
        return bool(self._current().want_capture_mouse)

    @property
    def want_capture_keyboard(self) -> bool:
        return bool(self._current().want_capture_keyboard)

    @property
    def want_text_input(self) -> bool:
        """A text field is being edited (the application should leave keys alone)."""
        return bool(self._current().want_text_input)

    # -- frame ---------------------------------------------------------------------

    def new_frame(self, delta_time: float, display_size=None, framebuffer_scale=None) -> None:
        """Start a GUI frame ``delta_time`` [s] after the previous one."""
        io = self._current()
        if display_size is not None:
            self.display_size = tuple(float(x) for x in display_size)
        if framebuffer_scale is not None:
            self.framebuffer_scale = tuple(float(x) for x in framebuffer_scale)
        io.display_size = self.display_size
        io.display_framebuffer_scale = self.framebuffer_scale
        io.delta_time = max(float(delta_time), 1e-4)
        self._imgui.new_frame()

    def register_texture(self, texture):
        """An ``imgui.ImTextureRef`` for a moderngl 2-D texture (e.g. a measure image);
        ImGui's uv (0, 0) is the texture's first row."""
        self._textures[texture.glo] = texture
        return self._imgui.ImTextureRef(texture.glo)

    def unregister_texture(self, texture) -> None:
        self._textures.pop(texture.glo, None)

    def _update_textures(self) -> None:
        imgui = self._imgui
        S = imgui.ImTextureStatus
        for tex in imgui.get_platform_io().textures:
            st = tex.status
            if st == S.want_create:
                if tex.format != imgui.ImTextureFormat.rgba32:
                    raise RuntimeError("ImGui texture format not RGBA32")
                t = self.ctx.texture((tex.width, tex.height), 4, tex.get_pixels_array().tobytes())
                t.filter = (self._moderngl.LINEAR, self._moderngl.LINEAR)
                t.repeat_x = t.repeat_y = False
                self._textures[t.glo] = t
                self._owned.add(t.glo)
                tex.set_tex_id(t.glo)
                tex.set_status(S.ok)
            elif st == S.want_updates:
                t = self._textures[tex.tex_id]
                full = tex.get_pixels_array().reshape(tex.height, tex.width, 4)
                for r in tex.updates:
                    block = np.ascontiguousarray(full[r.y:r.y + r.h, r.x:r.x + r.w])
                    t.write(block.tobytes(), viewport=(r.x, r.y, r.w, r.h))
                tex.set_status(S.ok)
            elif st == S.want_destroy and tex.unused_frames > 0:
                t = self._textures.pop(tex.tex_id, None)
                if t is not None:
                    t.release()
                    self._owned.discard(tex.tex_id)
                tex.set_tex_id(0)
                tex.set_status(S.destroyed)

    def render(self) -> None:
        """End the GUI frame and draw it into the bound framebuffer (blend over it)."""
        imgui, mgl, ctx = self._imgui, self._moderngl, self.ctx
        self._current()
        imgui.render()
        dd = imgui.get_draw_data()
        self._update_textures()
        W, H = self.display_size
        sx, sy = self.framebuffer_scale
        fb_w, fb_h = int(W * sx), int(H * sy)
        self.draw_calls = 0
        if fb_w <= 0 or fb_h <= 0 or len(dd.cmd_lists) == 0:
            return
        ox, oy = dd.display_pos.x, dd.display_pos.y
        L, R, T, B = ox, ox + W, oy, oy + H
        proj = np.array([[2 / (R - L), 0, 0, 0], [0, 2 / (T - B), 0, 0], [0, 0, -1, 0],
                         [(R + L) / (L - R), (T + B) / (B - T), 0, 1]], np.float32)   # column-major
        self.program["u_projection"].write(proj.tobytes())
        ctx.viewport = (0, 0, fb_w, fb_h)
        ctx.disable(mgl.DEPTH_TEST | mgl.CULL_FACE)
        ctx.enable(mgl.BLEND)
        ctx.blend_equation = mgl.FUNC_ADD
        ctx.blend_func = (mgl.SRC_ALPHA, mgl.ONE_MINUS_SRC_ALPHA, mgl.ONE, mgl.ONE_MINUS_SRC_ALPHA)
        try:
            for cl in dd.cmd_lists:
                nv = cl.vtx_buffer.size() * imgui.VERTEX_SIZE
                ni = cl.idx_buffer.size() * imgui.INDEX_SIZE
                if nv > self._vbo.size:
                    self._vbo.orphan(max(nv, 2 * self._vbo.size))
                if ni > self._ibo.size:
                    self._ibo.orphan(max(ni, 2 * self._ibo.size))
                self._vbo.write(ctypes.string_at(cl.vtx_buffer.data_address(), nv))
                self._ibo.write(ctypes.string_at(cl.idx_buffer.data_address(), ni))
                for cmd in cl.cmd_buffer:
                    if cmd.elem_count == 0:
                        continue
                    c = cmd.clip_rect
                    x0, y0 = (c.x - ox) * sx, (c.y - oy) * sy
                    x1, y1 = (c.z - ox) * sx, (c.w - oy) * sy
                    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, fb_w), min(y1, fb_h)
                    if x1 <= x0 or y1 <= y0:
                        continue
                    tex = self._textures.get(cmd.tex_ref.get_tex_id())
                    if tex is None:
                        continue
                    tex.use(0)
                    ctx.scissor = (int(x0), int(fb_h - y1), int(x1 - x0), int(y1 - y0))
                    # vtx_offset is 0: renderer_has_vtx_offset is not set, so ImGui splits lists
                    self._vao.render(mgl.TRIANGLES, vertices=cmd.elem_count, first=cmd.idx_offset)
                    self.draw_calls += 1
        finally:
            ctx.scissor = None
            ctx.disable(mgl.BLEND)

    def release(self) -> None:
        """Free the GL objects and the ImGui context (restores the previous context)."""
        for glo in list(self._owned):
            t = self._textures.pop(glo, None)
            if t is not None:
                t.release()
        self._owned.clear()
        self._textures.clear()
        for o in (self._vao, self._vbo, self._ibo, self.program):
            o.release()
        imgui = self._imgui
        imgui.destroy_context(self.context)
        if self._previous is not None:
            imgui.set_current_context(self._previous)
