"""The study's accuracy analyses: the noise extrapolation against its closed form, and a
tiny study with a noise sweep, the three model kinds and a pinhole acquisition whose report
carries the projection limit, the recorded light, the model kinds and the point-sampling
pictures, each analysis computed once."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from nearfield.app import study as S
from nearfield.errors import ConfigError
from nearfield.app.study.analyses import noise_extrapolation

ROOT = Path(__file__).resolve().parents[2]
PRESET = (ROOT / "configs" / "slide_projector_A.ci.toml").as_posix()


def test_noise_extrapolation_recovers_the_noise_free_error():
    # e² = b² + k·x exactly: the fit returns b and k to round-off
    b, k = 0.05, 3.0
    x = np.array([1 / 16, 1 / 64, 1 / 256])
    fit = noise_extrapolation(x, np.sqrt(b * b + k * x))
    assert fit["noise_free"] == pytest.approx(b, rel=1e-9)
    assert fit["slope"] == pytest.approx(k, rel=1e-9)
    assert not fit["clamped"] and fit["residual"] < 1e-12
    # an error that falls faster than the noise allows: b² < 0 is clamped and flagged
    fit = noise_extrapolation([0.5, 0.25], [0.5, 0.1])
    assert fit["noise_free"] == 0.0 and fit["clamped"]
    # one distinct x: nothing to extrapolate
    assert noise_extrapolation([0.1, 0.1], [0.2, 0.3]) is None


TINY = f"""
[study]
name = "tiny-accuracy"

[[sources]]
name = "sp"
config = "{PRESET}"
set = ["grid.n_u=3", "grid.n_v=3", "grid.h=0.03", "sensor.n_s=8", "sensor.n_t=8", "sensor.pitch=0.066",
       "simulation.spp=4", "simulation.truth_spp=16", "simulation.truth_noise=0.5", "evaluation.cells=6",
       "evaluation.planes=[0.11, 3.0]"]

[base]
render = {{ spp = 4, max_depth = 2 }}

[[axes]]
name = "spp"
x = "spp"
values = [{{ spp = 4 }}, {{ spp = 16 }}]

[[axes]]
name = "model"
values = [{{ model = "exact" }}, {{ model = "shift_invariant" }}, {{ model = "normalised" }}]

[[axes]]
name = "filter"
values = [{{ label = "pinhole", model = "shift_invariant", set = ["filter.kind=\\"pinhole\\"",
             "filter.basis=\\"tent\\"", "filter.split=false", "filter.aperture=0.2"] }}]

[room]
enabled = false

[gl]
timing = false
"""


def test_accuracy_sections_of_a_tiny_study(tmp_path):
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    out = tmp_path / "out"
    msgs: list[str] = []
    res = S.run_study(S.load_study(path), out, progress=msgs.append)
    recs = res["points"]
    assert len(recs) == 5 and all(r["final"] for r in recs)
    base = next(r for r in recs if ["base", "base"] in r["memberships"])
    hole = next(r for r in recs if r["filter_kind"] == "pinhole")
    # one image per pinhole position, two (t⁺, t⁻) per dual position
    assert hole["images"] == 9 and base["images"] == 18
    more = next(r for r in recs if r["spp"] == 16)
    assert more["inv_spp"] == pytest.approx(1 / 16) and base["inv_spp"] == pytest.approx(1 / 4)
    journal = json.loads((out / S.JOURNAL).read_text())
    kinds = {a["analysis"]: a for a in journal["analyses"].values()}
    assert set(kinds) == {"recorded", "limit", "pictures"}
    for p in kinds["recorded"]["planes"]:
        # E_rec ≤ E up to its own noise, and each kind has its three errors
        assert 0.0 < p["recorded_fraction"] <= 1.0 + 3 * p["recorded_noise"] + 0.01
        assert set(p["models"]) == {"exact", "shift_invariant", "normalised"}
    assert [p["z"] for p in kinds["limit"]["planes"]] == [0.11, 3.0]
    assert all(p["distance"] > 0 for p in kinds["limit"]["planes"])
    assert (out / kinds["pictures"]["file"]).is_file()
    md = (out / "report.md").read_text()
    for title in ("## Time per stage and error per plane", "## Prefiltering against point sampling",
                  "## The projection limit", "## Where the rig is blind", "## Model kinds"):
        assert title in md, title
    assert f"]({kinds['pictures']['file']})" in md
    # a rerun computes no analysis again
    msgs.clear()
    S.run_study(S.load_study(path), out, progress=msgs.append)
    assert not any(m.endswith((": recorded", ": limit", ": pictures")) for m in msgs)
    assert json.loads((out / S.JOURNAL).read_text())["analyses"] == journal["analyses"]
    # a picture that is not the one the journal names (left by other inputs, or damaged) is
    # made again; the other analyses are not
    pic = out / kinds["pictures"]["file"]
    pic.write_bytes(b"a picture of other inputs")
    msgs.clear()
    S.run_study(S.load_study(path), out, progress=msgs.append)
    assert [m for m in msgs if m.endswith((": recorded", ": limit", ": pictures"))] == [
        m for m in msgs if m.endswith(": pictures")] != []
    again = {a["analysis"]: a for a in json.loads((out / S.JOURNAL).read_text())["analyses"].values()}
    assert again["pictures"]["file_sha256"] == hashlib.sha256(pic.read_bytes()).hexdigest()


def test_source_axes_limit_its_sweeps(tmp_path):
    text = TINY.replace('"evaluation.planes=[0.11, 3.0]"]', '"evaluation.planes=[0.11, 3.0]"]\naxes = ["model"]')
    path = tmp_path / "tiny.toml"
    path.write_text(text, encoding="utf-8")
    pts = S.expand(S.load_study(path))
    assert {a for p in pts for a, _ in p.memberships} == {"base", "model"}
    bad = text.replace('axes = ["model"]', 'axes = ["modle"]')
    path.write_text(bad, encoding="utf-8")
    with pytest.raises(ConfigError, match=r"sources\[0\]\.axes: no axis named 'modle'"):
        S.load_study(path)


def test_image_noise_summary_of_light_traced_images(tmp_path):
    """Light-traced images record no samples per pixel (spp None): the summary's noise is
    the RMS of the recorded noises and its inv_spp None; images not made yet are left out."""
    from nearfield.app.study.analyses import image_noise_summary
    files = {"a.exr": {"noise": 0.01, "spp": None}, "b.exr": {"noise": 0.02, "spp": None},
             "c.exr": {"noise": None, "spp": None}}
    (tmp_path / "dataset.json").write_text(json.dumps({"truth": {"images": {"files": files}}}))
    got = image_noise_summary(tmp_path)
    assert got["image_noise"] == pytest.approx(np.sqrt((0.01 ** 2 + 0.02 ** 2) / 2), rel=1e-12)
    assert got["inv_spp"] is None
