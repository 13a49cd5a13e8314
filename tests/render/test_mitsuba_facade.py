"""nearfield.mitsuba, the facade for Mitsuba users: registration in every variant (and one
line in the variants the plugin cannot run in), the rectangle check, XML scenes (the
fragment, load_scene, ``nearfield render --scene FILE.xml``) against the dict path.

Renders are 16×16 px at a few spp. Two renders of one scene with different seeds differ
by noise only: the mean over pixels of their difference has the standard error
σ_d/√N_pix (pixels independent), so it must lie within 4 standard errors of 0
(:func:`_same_mean`); the same seed and scene give the same samples, so the same image
to float32 round-off of the film sums."""
from __future__ import annotations

import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from click.testing import CliRunner

from conftest import random_model
from nearfield.app.cli import main
from nearfield.errors import ConfigError
from nearfield.modelfile import save_model

SENSOR = """<sensor type="perspective">
    <transform name="to_world"><lookat origin="0.06,0.0,0.02" target="0,0,0.3" up="0,1,0"/></transform>
    <film type="hdrfilm"><integer name="width" value="16"/><integer name="height" value="16"/>
      <rfilter type="box"/></film></sensor>"""
WALL = """<shape type="rectangle" id="wall"><boolean name="flip_normals" value="true"/>
    <transform name="to_world"><scale value="0.2"/><translate value="0,0,0.3"/></transform></shape>"""


def _xml(*body: str, integrator: str = "path") -> str:
    return "\n".join([f'<scene version="3.0.0"><integrator type="{integrator}"/>', SENSOR, WALL, *body, "</scene>"])


def _dict_scene(mi, nfm, path, to_world=None):
    T = mi.ScalarTransform4f
    return {"type": "scene", "integrator": {"type": "path"},
            "sensor": {"type": "perspective",
                       "to_world": T().look_at(origin=[0.06, 0, 0.02], target=[0, 0, 0.3], up=[0, 1, 0]),
                       "film": {"type": "hdrfilm", "width": 16, "height": 16, "rfilter": {"type": "box"}}},
            "wall": {"type": "rectangle", "flip_normals": True,
                     "to_world": T().translate([0, 0, 0.3]).scale(0.2)},
            "lamp": {**nfm.emitter_dict(path, to_world),
                     "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0, 0, 0]}}}}


def _same_mean(a, b):
    """|mean(a − b)| within 4 standard errors (σ_d/√N) of zero, and the image lit (its mean
    more than 10 standard errors away from 0)."""
    d = (np.asarray(a, np.float64) - np.asarray(b, np.float64)).ravel()
    se = d.std() / np.sqrt(d.size)
    assert abs(d.mean()) <= 4 * se, (d.mean(), se)
    assert abs(np.mean(b)) > 10 * se


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    return save_model(random_model("B", channels=("R", "G", "B")), tmp_path_factory.mktemp("facade") / "m.exr")


def test_import_registers_in_every_variant_and_refuses_the_others_in_one_line(model_file):
    """A fresh interpreter: ``import nearfield`` loads no Mitsuba; ``import nearfield.mitsuba``
    before any variant, then the user's set_variant: the plugin loads; scalar_rgb and
    llvm_ad_spectral give one line naming the supported variants and the current one, from
    load_scene as the error itself and from plain mi.load_dict / XML as the last line of
    Mitsuba's error; llvm_ad_mono renders the luminance of the RGB render."""
    code = textwrap.dedent(f"""
        import sys
        import nearfield
        assert "mitsuba" not in sys.modules
        import mitsuba as mi
        import nearfield.mitsuba as nfm
        from nearfield.errors import ConfigError
        import numpy as np
        path = {str(model_file)!r}
        mi.set_variant("llvm_ad_rgb")
        shape = mi.load_dict({{"type": "rectangle", "emitter": {{"type": "nearfield_lightfield", "model": path}}}})
        print("rgb", type(shape.emitter()).__name__)
        xml = '<scene version="3.0.0">' + nfm.xml_fragment(path) + '</scene>'
        for v in ("scalar_rgb", "llvm_ad_spectral"):
            mi.set_variant(v)
            try:
                nfm.load_scene(xml)
            except ConfigError as e:
                print(v, "load_scene", str(e))
            for how in ("dict", "xml"):
                try:
                    if how == "dict":
                        mi.load_dict({{"type": "rectangle", "emitter": {{"type": "nearfield_lightfield", "model": path}}}})
                    else:
                        mi.load_string(xml)
                except RuntimeError as e:
                    print(v, how, str(e).splitlines()[-1])
        scenes = {{}}
        for v in ("llvm_ad_rgb", "llvm_ad_mono"):
            mi.set_variant(v)
            scene = nfm.load_scene(xml.replace("</scene>", {(SENSOR + WALL)!r} + "</scene>"),
                                   integrator={{"type": "path", "max_depth": 2}})
            scenes[v] = np.array(mi.render(scene, spp=4, seed=3), np.float64).reshape(16, 16, -1)
        from nearfield.render.emitter import MONO_WEIGHTS
        Y = scenes["llvm_ad_rgb"] @ np.array(MONO_WEIGHTS)
        err = np.abs(scenes["llvm_ad_mono"][..., 0] - Y).max() / np.abs(Y).max()
        print("mono", err)
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    # Mitsuba's log lines (the mono film's warning) share stdout, ending in an ANSI reset
    printed = [line.split("\x1b[0m")[-1] for line in out.stdout.splitlines()]
    lines = dict(line.split(" ", 1) for line in printed if " " in line)
    assert lines["rgb"] == "LightFieldEmitter"
    got = [line for line in printed if line.startswith(("scalar_rgb", "llvm_ad_spectral"))]
    assert len(got) == 6, out.stdout
    for line in got:
        v = line.split()[0]
        assert "nearfield_lightfield runs in the Mitsuba variants llvm_ad_rgb, llvm_ad_mono" in line, line
        assert f"the current variant is {v}" in line, line
    # mono = Mitsuba's luminance of the same samples: float32 round-off of the film sums
    assert float(lines["mono"]) < 1e-5, out.stdout


def test_xml_fragment_renders_as_the_dict_path(mi, model_file):
    import nearfield.mitsuba as nfm
    P = np.eye(4)
    P[:3, 3] = [0.003, -0.002, 0.01]
    frag = nfm.xml_fragment(model_file, P, id="lamp")
    shape = ET.fromstring(frag.split("-->", 1)[1])
    rect = np.array(shape.find("transform/matrix").get("value").split(), float).reshape(4, 4)
    want = np.array(nfm.emitter_dict(model_file, P)["to_world"].matrix, float).reshape(4, 4)
    np.testing.assert_allclose(rect, want, rtol=0, atol=1e-7)     # float32 of the dict's matrix
    a = nfm.load_scene(_xml(frag))
    b = nfm.load_scene(_dict_scene(mi, nfm, model_file, P))
    img = [np.array(mi.render(s, spp=8, seed=k), np.float64) for s, k in ((a, 1), (b, 2), (b, 1))]
    _same_mean(img[0], img[1])
    np.testing.assert_allclose(img[0], img[2], rtol=0, atol=1e-5 * np.abs(img[2]).max())


@pytest.mark.parametrize("scale, problem", [(1.0 + 1e-7, None), (1.01, "larger than the light"),
                                            (0.99, "light outside the rectangle is lost")])
def test_a_rectangle_not_the_support_is_one_line_with_both_extents(mi, model_file, scale, problem):
    """1e-7 is float32 rounding of the rectangle (accepted); 1 % too large or small is not."""
    import nearfield.mitsuba as nfm
    d = _dict_scene(mi, nfm, model_file)
    M = np.array(d["lamp"]["to_world"].matrix, float).reshape(4, 4) @ np.diag([scale, scale, 1.0, 1.0])
    d["lamp"]["to_world"] = mi.ScalarTransform4f(M.tolist())
    if problem is None:
        nfm.load_scene(d)
        return
    with pytest.raises(ConfigError) as e:
        nfm.load_scene(d)
    msg = str(e.value)
    assert "\n" not in msg and problem in msg and "[-0.02, 0.02] × [-0.015, 0.015]" in msg, msg
    assert f"[{-0.02 * scale:.7g}, {0.02 * scale:.7g}]" in msg, msg


def test_check_scene_finds_a_wrong_rectangle_loaded_by_plain_mitsuba(mi, model_file):
    """Loaded with mi.load_dict / mi.load_string (no check), check_scene finds it; a shape
    that is no rectangle and the fragment's own rectangle are judged too."""
    import nearfield.mitsuba as nfm
    d = _dict_scene(mi, nfm, model_file)
    M = np.array(d["lamp"]["to_world"].matrix, float).reshape(4, 4) @ np.diag([1.05, 1.0, 1.0, 1.0])
    d["lamp"]["to_world"] = mi.ScalarTransform4f(M.tolist())
    with pytest.raises(ConfigError, match=r"u × v = \[-0.021, 0.021\] × \[-0.015, 0.015\] m; it needs"):
        nfm.check_scene(mi.load_dict(d))
    nfm.check_scene(mi.load_string(_xml(nfm.xml_fragment(model_file))))
    disk = nfm.xml_fragment(model_file).replace('shape type="rectangle"', 'shape type="disk"')
    with pytest.raises(ConfigError, match="is attached to a Disk; it needs a rectangle"):
        nfm.check_scene(mi.load_string(_xml(disk)))


def test_cli_renders_an_xml_scene_with_the_model_in_place_of_a_spot(mi, model_file, tmp_path):
    """The spot's frame is the model's pose; the render equals the dict path's in the mean."""
    import nearfield.mitsuba as nfm
    from nearfield.io import read_image
    spot = '<emitter type="spot" id="spot"><transform name="to_world"><lookat origin="0.002,0,0.001" ' \
           'target="0.002,0,1" up="0,1,0"/></transform></emitter>'
    scene = tmp_path / "s.xml"
    scene.write_text(_xml(spot))
    out = tmp_path / "x.exr"
    r = CliRunner().invoke(main, ["render", str(model_file), "--scene", str(scene), "--emitter-id", "spot",
                                  "--spp", "8", "--max-depth", "2", "--seed", "5", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "Mitsuba XML, the model replaces 'spot'" in r.output and out.with_suffix(".png").is_file()
    P = np.eye(4)
    P[:3, 3] = [0.002, 0, 0.001]
    ref = nfm.load_scene(_dict_scene(mi, nfm, model_file, P), integrator={"type": "path", "max_depth": 2})
    _same_mean(np.asarray(read_image(out), np.float64)[..., :3],
               np.array(mi.render(ref, spp=8, seed=6), np.float64))


@pytest.mark.parametrize("args, expected", [
    (["--emitter-id", "nope"], "no emitter with id 'nope' (emitter ids there: spot)"),
    ([], "the model is added to the scene: give its pose"),
    (["--backend", "gl"], "renders with --backend mitsuba only"),
    (["--position", "0,0,0"], "--position and --look-at place the model together"),
    (["--to-world", "1 0 0 0"], "--to-world '1 0 0 0': expected 16 finite numbers, got 4"),
    (["--to-world", " ".join(["2", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1", "0", "0", "0", "0", "1"])],
     "must be a rigid 4×4 transform"),
])
def test_cli_xml_scene_errors_are_one_line(model_file, tmp_path, args, expected):
    spot = '<emitter type="spot" id="spot"/>'
    scene = tmp_path / "s.xml"
    scene.write_text(_xml(spot))
    r = CliRunner().invoke(main, ["render", str(model_file), "--scene", str(scene), *args,
                                  "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2, r.output
    lines = [ln for ln in r.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and expected in lines[0], r.output
    assert not (tmp_path / "x.exr").exists()


def test_cli_refuses_xml_options_for_a_toml_scene(model_file, tmp_path):
    from nearfield.app.presets import default_scene
    r = CliRunner().invoke(main, ["render", str(model_file), "--scene", str(default_scene()),
                                  "--emitter-id", "x", "-o", str(tmp_path / "x.exr")])
    assert r.exit_code == 2 and "is TOML, whose [light] table places it" in r.output, r.output
