"""The lighting shader's skip of fragments no measure reaches (lighting_fs.glsl: the beam hull
``in_beam`` and the per-layer ``reaches``) is exact: the image equals, bit for bit, the one of
the same shader with both tests always true, for every lookup mode, with the light tilted so
that the beam meets the walls obliquely and its edges cross the frame."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def _model():
    """3×3 exact bell measures of 16² smooth cells on a moving pixel mapping (each image
    shifts with its measure, so every layer's beam edge lies elsewhere)."""
    from nearfield.geometry import Grid, PixelMapping, TwoPlaneGeometry
    from nearfield.model import LightFieldModel
    g = Grid.centred(3, 3, 0.01)
    px = PixelMapping.moving(g, 16, 16, 0.4 / 16)
    k = np.linspace(-1, 1, 16)
    base = np.exp(-(k[None, :] ** 2 + k[:, None] ** 2))
    c = np.broadcast_to(base[None, None, :, :, None], (3, 3, 16, 16, 3)) * np.linspace(0.5, 1.5, 9).reshape(3, 3, 1, 1, 1)
    return LightFieldModel(TwoPlaneGeometry(0.02, 0.88, g, px), "bell", np.ascontiguousarray(c, np.float32), "exact")


def _tilted(scene):
    """The scene's light turned 20° about x and 15° about y (rigid)."""
    a, b = np.radians(20.0), np.radians(15.0)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    M = np.asarray(scene.light, np.float64).copy()
    M[:3, :3] = M[:3, :3] @ rx @ ry
    return M


@pytest.mark.gl
@pytest.mark.parametrize("opts", [dict(lookup="centre"), dict(lookup="footprint"),
                                  dict(lookup="samples", samples=4),
                                  dict(lookup="samples", samples=4, filtering="nearest", storage="srgbe")],
                         ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()))
def test_beam_skip_is_exact(gl_context, monkeypatch, opts):
    import nearfield.render.gl.renderer as R
    from nearfield.render.scene import load_scene
    scene = load_scene(ROOT / "configs" / "scenes" / "room.toml").with_camera(width=48, height=36)
    model, pose = _model(), _tilted(scene)
    src = R.shader_source("lighting_fs.glsl")
    open_src = src.replace("bool in_beam(int m, vec2 xy, float alpha, vec2 h, float r_h) {",
                           "bool in_beam(int m, vec2 xy, float alpha, vec2 h, float r_h) {\n    return true;", 1)
    open_src = open_src.replace("bool reaches(int L, vec2 xy, float alpha, vec2 h, float r_h, float r_t) {",
                                "bool reaches(int L, vec2 xy, float alpha, vec2 h, float r_h, float r_t) {\n"
                                "    return true;", 1)
    assert open_src.count("return true;") == 2
    images = []
    for text in (src, open_src):
        orig = R.shader_source
        monkeypatch.setattr(R, "shader_source", lambda n, t=text, o=orig: t if n == "lighting_fs.glsl" else o(n))
        r = R.GLRenderer(gl_context, scene, [model], poses=[pose], options=R.GLOptions(supersample=1, **opts))
        try:
            r.render()
            images.append(r.image())
        finally:
            r.release()
        monkeypatch.setattr(R, "shader_source", orig)
    lit = images[1].max(axis=-1) > 0
    assert 0.02 < lit.mean() < 0.98, f"beam covers {lit.mean():.1%} of the frame: its edges are not tested"
    np.testing.assert_array_equal(images[0], images[1])
