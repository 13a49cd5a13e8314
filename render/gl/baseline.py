"""The seed's multi-pass renderer (Goesele et al. 2003, "Interactive Visualization of Complex
Real-World Light Sources"), reproduced to measure the one-pass renderer against it.

Pass structure of the seed, on the same shaders and scene data as :class:`GLRenderer`:

* one shadow pass **per measure**, each into its own 2D depth texture (N draws of the
  scene, N framebuffer switches);
* a depth pre-pass, then lighting passes that each accumulate **three** measures into a
  float frame buffer with additive blending (⌈N/3⌉ draws of the scene; the seed's GPU
  could bind three projective textures and three shadow maps per pass);
* measure images in **8-bit sRGBE**, decoded in the shader, **nearest** lookup at the
  measure centre (the shift-invariant point-light approximation), one depth test
  (hard shadows).

Options other than ``shadow_size`` and ``supersample`` are fixed to that configuration
(``lookup=centre, filtering=nearest, storage=srgbe, shadows=hard``, no lightmap cache); the
image equals the one-pass renderer's with those options up to float summation order.
"""
from __future__ import annotations

from dataclasses import replace


from .renderer import GLOptions, GLRenderer, compose_shader

__all__ = ["SeedBaselineRenderer", "SEED_OPTIONS"]

#: the options the seed's algorithm corresponds to
SEED_OPTIONS = dict(lookup="centre", filtering="nearest", storage="srgbe", shadows="hard", cache="none")


class SeedBaselineRenderer(GLRenderer):
    """Same API as :class:`GLRenderer`; see the module docstring for the pass structure."""

    MEASURES_PER_PASS = 3
    _uses_onepass_shadows = False     # its shadow pass draws with b_shadow_prog

    def __init__(self, ctx, scene, models, poses=None, options: GLOptions = GLOptions()):
        super().__init__(ctx, scene, models, poses, replace(options, **SEED_OPTIONS), shadow_draws="per_layer")

    def set_options(self, options: GLOptions) -> None:
        super().set_options(replace(options, **SEED_OPTIONS))

    # -- shadows: one 2D depth texture + framebuffer per measure ----------------------------
    def _alloc_shadows(self):
        for key in ("b_shadow_fbos", "b_shadow_texs"):
            for obj in self._res.pop(key, []):
                obj.release()
        self._lights = self._shadow_lights()
        self._shadow_layers = len(self._lights)
        self._shadow_size = int(self._options.shadow_size)
        s = self._shadow_size
        texs, fbos = [], []
        for _ in range(self._shadow_layers):
            t = self.ctx.depth_texture((s, s))
            t.compare_func = "<="
            t.filter = (self._nearest(), self._nearest())
            t.repeat_x = t.repeat_y = False
            texs.append(t)
            fbos.append(self.ctx.framebuffer(depth_attachment=t))
        self._res["b_shadow_texs"] = texs
        self._res["b_shadow_fbos"] = fbos

    def _compile(self):
        ctx = self.ctx
        self._release_resources("b_vaos", "b_shadow_vao", "b_progs", "b_shadow_prog")
        super()._compile()
        from .renderer import vertex_attributes
        progs = {}
        for mat in self._batches:
            d = self._lighting_defines(mat)
            d["BASELINE"] = "1"
            progs[mat] = ctx.program(vertex_shader=compose_shader("scene_vs.glsl", {}),
                                     fragment_shader=compose_shader("lighting_fs.glsl", d))
        self._res["b_progs"] = progs
        sp = ctx.program(vertex_shader=compose_shader("shadow_vs.glsl", {}),
                         fragment_shader=compose_shader("shadow_fs.glsl", {}))
        self._res["b_shadow_prog"] = sp
        self._res["b_shadow_vao"] = ctx.vertex_array(sp, [(self._res_geo["caster_vbo"], "3f", "in_pos")])
        self._b_attribs = vertex_attributes
        self._make_vaos()

    def _make_vaos(self):
        super()._make_vaos()
        if "b_progs" not in self._res:
            return
        ctx = self.ctx
        for v in (self._res.pop("b_vaos", None) or {}).values():
            v.release()
        self._res["b_vaos"] = {m: ctx.vertex_array(p, [self._b_attribs(p, self._scene_vbos[m])])
                               for m, p in self._res["b_progs"].items()}

    def _shadow_pass(self):
        import moderngl
        ctx = self.ctx
        self._res["shadow_mats"].use(2)
        ctx.enable(moderngl.DEPTH_TEST)
        ctx.disable(moderngl.BLEND | moderngl.CULL_FACE)
        ctx.depth_func = "<"
        self._draw_shadow_layers(self._res["b_shadow_prog"], self._res["b_shadow_vao"],
                                 self._res["b_shadow_fbos"])

    def _lighting_pass(self):
        import moderngl
        ctx = self.ctx
        # depth pre-pass first: additive passes must only touch the visible surface
        fbo = self._begin_lighting()
        ctx.enable(moderngl.BLEND)
        ctx.blend_func = moderngl.ONE, moderngl.ONE
        ctx.blend_equation = moderngl.FUNC_ADD
        texs = self._res["b_shadow_texs"]
        n = self.MEASURES_PER_PASS
        for vao in self._res["b_vaos"].values():
            self._common_uniforms(vao.program)
        for first in range(0, self.n_layers, n):
            for k in range(n):
                texs[min(first + k, len(texs) - 1)].use(3 + k)
            for vao in self._res["b_vaos"].values():
                prog = vao.program
                self._set(prog, "first_layer", first)
                self._set(prog, "pass_count", min(n, self.n_layers - first))
                vao.render(moderngl.TRIANGLES)
        ctx.disable(moderngl.BLEND)
        self._end_lighting(fbo)

    def release(self) -> None:
        for key in ("b_shadow_fbos", "b_shadow_texs"):
            for obj in self._res.pop(key, []):
                obj.release()
        super().release()
