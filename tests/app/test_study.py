"""nearfield study: config parsing, axis expansion, grid re-spacing, Pareto fronts, resume,
and the report files of a tiny end-to-end study (slide projector at a toy size)."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from nearfield.app import study as S
from nearfield.errors import ConfigError, NearfieldError

ROOT = Path(__file__).resolve().parents[2]
PRESET = ROOT / "configs" / "slide_projector_A.ci.toml"
PRESET_B = ROOT / "configs" / "slide_projector_B.ci.toml"
SCENE = ROOT / "configs" / "scenes" / "room.toml"


def write(tmp_path: Path, text: str, name="study.toml") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


HEAD = f"""
[[sources]]
name = "sp"
config = "{PRESET}"
"""


# -- config -------------------------------------------------------------------------------

def test_parse_fills_defaults_and_resolves_paths(tmp_path):
    st = S.load_study(write(tmp_path, HEAD + """
[[axes]]
name = "grid"
x = "measures"
values = [{ grid = "3x3" }, { grid = "5×5", label = "five" }]
"""))
    assert st.name == "study"
    assert st.sources[0].config == str(PRESET)
    assert st.base == S.Choice()
    ax = st.axes[0]
    assert ax.kind == "acquisition" and ax.x == "measures"
    assert [v.label for v in ax.values] == ["3x3", "five"]
    assert ax.values[1].grid == (5, 5)
    assert Path(st.room.scene).name == "room.toml"


@pytest.mark.parametrize("text, where", [
    (HEAD + "[base]\nstorage = 'float8'\n", "base.storage"),
    (HEAD + "[base]\nsurprise = 1\n", "base.surprise"),
    (HEAD + "[room]\nwdth = 3\n", "room.wdth"),
    ("[[sources]]\nname = 'sp'\nconfig = 'nope.toml'\n", "sources[0].config"),
    (HEAD + "[[axes]]\nname = 'g'\nvalues = [{ grid = '3by3' }]\n", "axes[0].values[0].grid"),
    (HEAD + "[[axes]]\nname = 'g'\nvalues = [{ label = 'x' }]\n", "axes[0].values[0]"),
    (HEAD + "[[axes]]\nname = 'g'\nvalues = [{ spp = 'twice' }]\n", "axes[0].values[0].spp"),
    (HEAD + "[[axes]]\nname = 'g'\nvalues = [{ model = 'exact', colour = 1 }]\n", "axes[0].values[0].colour"),
    (HEAD + "[[axes]]\nname = 'g'\nsources = ['lamp']\nvalues = [{ model = 'exact' }]\n", "axes[0].sources"),
    (HEAD + "[[axes]]\nname = 'g'\nvalues = [{ render = { spp = 0 } }]\n", "axes[0].values[0].render.spp"),
    (HEAD + "[[axes]]\nname = 'g'\nvalues = [{ model = 'exact' }]\n[[products]]\naxes = ['g', 'h']\n",
     "products[0].axes"),
])
def test_bad_study_is_one_line_naming_file_and_key(tmp_path, text, where):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as e:
        S.load_study(p)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(str(p)) and where in msg


def test_bad_point_fails_before_anything_runs(tmp_path):
    st = S.load_study(write(tmp_path, HEAD + """
[[axes]]
name = "sensor"
values = [{ set = ["sensor.n_s=-3"] }]
"""))
    with pytest.raises(ConfigError, match=r"source 'sp', point sensor=sensor.n_s=-3: .*sensor.n_s"):
        S.StudyRunner(st, tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- expansion ----------------------------------------------------------------------------

def test_one_axis_at_a_time_and_products(tmp_path):
    st = S.load_study(write(tmp_path, HEAD + f"""
[[sources]]
name = "other"
config = "{PRESET}"

[base]
storage = "float32"

[[axes]]
name = "storage"
values = [{{ storage = "float32" }}, {{ storage = "float16" }}, {{ storage = "srgbe" }}]

[[axes]]
name = "spp"
values = [{{ render = {{ spp = 4 }}, label = "4" }}, {{ render = {{ spp = 9 }}, label = "9", sources = ["sp"] }}]

[[axes]]
name = "setup"
sources = ["sp"]
values = [{{ label = "B", config = {{ sp = "{PRESET_B}" }} }}]

[[products]]
axes = ["storage", "spp"]
"""))
    pts = S.expand(st)
    sp = [p for p in pts if p.source.name == "sp"]
    other = [p for p in pts if p.source.name == "other"]
    # sp: base (= float32) + float16 + srgbe + spp 4 + spp 9 + setup B, and of the 3×2
    # product the 4 combinations not already there (float32 × n is the "spp n" point)
    assert len(sp) == 6 + 4
    # other: no setup axis, no spp = 9 value: base + 2 + 1, and float16 × 4, srgbe × 4
    assert len(other) == 4 + 2
    base = sp[0]
    assert ("base", "base") in base.memberships and ("storage", "float32") in base.memberships
    b = next(p for p in sp if ("setup", "B") in p.memberships)
    assert b.choice.config == str(PRESET_B) and b.choice.storage == "float32"
    prod = [p for p in sp if any(a == "storage×spp" for a, _ in p.memberships)]
    assert len(prod) == 6
    assert {(p.choice.storage, p.choice.render.spp) for p in prod} == \
        {(s, n) for s in ("float32", "float16", "srgbe") for n in (4, 9)}
    # ids are content hashes: the same study expands to the same ids
    assert [p.id for p in S.expand(st)] == [p.id for p in pts]


def test_equal_resolved_acquisitions_are_one_point(tmp_path):
    """A grid value equal to the preset's grid resolves to the base acquisition: one point."""
    st = S.load_study(write(tmp_path, HEAD + """
[[axes]]
name = "grid"
values = [{ grid = "7x7" }, { grid = "3x3" }]
"""))
    assert len(S.expand(st)) == 3                    # by choice: base, 7x7, 3x3
    r = S.StudyRunner(st, tmp_path / "out")
    assert len(r.points) == 2                        # resolved: the 7x7 value is the base
    assert ("grid", "7x7") in r.points[0].memberships


def test_grid_spacing_keeps_span_and_reach():
    # base 5 positions, h = 8 mm, bell (support 1): span 32 mm, reach 48 mm
    for n in (3, 5, 7, 9, 11, 21):
        h = S.grid_spacing(5, 0.008, n, 1.0)
        assert (n - 1) * h >= 0.032 - 1e-15
        assert (n - 1 + 2) * h >= 0.048 - 1e-15
        assert min((n - 1) * h - 0.032, (n + 1) * h - 0.048) == pytest.approx(0.0, abs=1e-15)
    assert S.grid_spacing(5, 0.008, 5, 1.0) == pytest.approx(0.008)
    # a box (support ½) on a grid laid out for the bell spreads out to keep the reach
    assert S.grid_spacing(5, 0.008, 5, 1.0, 0.5) == pytest.approx(0.048 / 5)


def test_grid_and_resolution_shorthands_resolve(tmp_path):
    from nearfield.acquire.config import load_config
    st = S.load_study(write(tmp_path, HEAD + """
[[axes]]
name = "a"
values = [{ grid = "3x5" }, { resolution = "x0.5" }, { resolution = 12 }, { spp = "x0.3" },
          { set = ["filter.basis=\\"box\\"", "filter.split=false"], label = "box" }]
"""))
    r = S.StudyRunner(st, tmp_path / "out")
    base = load_config(PRESET)
    cfgs = {p.memberships[0][1]: r.config(p) for p in r.points}
    g = cfgs["3x5"].grid
    assert (g.n_u, g.n_v) == (3, 5)
    assert (g.n_u - 1) * g.h_u == pytest.approx((base.grid.n_u - 1) * base.grid.h_u)
    s = cfgs["x0.5px"].sensor
    assert s.n_s == base.sensor.n_s // 2 and s.n_s * s.pitch == pytest.approx(base.sensor.n_s * base.sensor.pitch)
    assert cfgs["12px"].sensor.n_s == 12
    assert cfgs["x0.3 spp"].simulation.spp == 20     # 0.3 × 64 = 19.2 → 19 → 20 (4×5, multijitter)
    assert cfgs["box"].grid.h_u == pytest.approx((base.grid.n_u + 1) * base.grid.h_u / base.grid.n_u)
    # every point is judged on the base's truth planes
    hw = S.truth_half_widths(base)
    for c in cfgs.values():
        assert c.evaluation.planes == base.evaluation.planes
        assert c.evaluation.half_width == pytest.approx(tuple(hw), rel=1e-10)


# -- Pareto front -------------------------------------------------------------------------

def test_pareto_front_hand_made():
    pts = [
        {"total_s": 10.0, "plane_error_mean": 0.10},   # 0 front
        {"total_s": 5.0, "plane_error_mean": 0.20},    # 1 front
        {"total_s": 12.0, "plane_error_mean": 0.10},   # 2 dominated by 0 (slower, equal error)
        {"total_s": 20.0, "plane_error_mean": 0.02},   # 3 front
        {"total_s": 8.0, "plane_error_mean": 0.25},    # 4 dominated by 1
        {"total_s": 5.0, "plane_error_mean": 0.20},    # 5 duplicate of 1: kept
        {"total_s": None, "plane_error_mean": 0.01},   # 6 no time: ignored
        {"total_s": 30.0, "plane_error_mean": 0.02},   # 7 dominated by 3
        {"total_s": 1.0, "plane_error_mean": 0.90},    # 8 front (fastest)
    ]
    assert S.pareto_front(pts) == [8, 1, 5, 0, 3]
    assert S.pareto_front([]) == []
    assert S.pareto_front(pts, error_key="room_rel_l2") == []


# -- a tiny end-to-end study ----------------------------------------------------------------

TINY = f"""
[study]
name = "tiny"
description = "toy sizes for the tests"

[[sources]]
name = "sp"
config = "{PRESET}"
set = ["grid.n_u=3", "grid.n_v=3", "grid.h=0.03", "sensor.n_s=8", "sensor.n_t=8", "sensor.pitch=0.066", "simulation.spp=4",
       "simulation.truth_spp=16", "simulation.truth_noise=0.5", "evaluation.cells=6",
       "evaluation.planes=[0.11, 3.0]"]

[base]
render = {{ spp = 4, max_depth = 2 }}

[[axes]]
name = "grid"
x = "measures"
values = [{{ grid = "3x3" }}, {{ grid = "4x4" }}]

[[axes]]
name = "storage"
values = [{{ storage = "float32" }}, {{ storage = "srgbe" }}]

[room]
scene = "{SCENE}"
width = 12
height = 8
truth_spp = 4

[gl]
timing = false
"""


class _Stop(Exception):
    pass


def test_tiny_study_resume_and_report(tmp_path, monkeypatch):
    import nearfield.acquire.simulate as sim
    import nearfield.process.pipeline as pipe
    counts = {"simulate": 0, "process": 0}
    real_sim, real_proc = sim.simulate, pipe.process_dataset

    def counting_sim(*a, **k):
        counts["simulate"] += 1
        return real_sim(*a, **k)

    def counting_proc(*a, **k):
        counts["process"] += 1
        return real_proc(*a, **k)
    monkeypatch.setattr(sim, "simulate", counting_sim)
    monkeypatch.setattr(pipe, "process_dataset", counting_proc)
    st = S.load_study(write(tmp_path, TINY))
    out = tmp_path / "out"

    # interrupted while the second point starts: the first point is finished and journaled
    def stop_at_second(msg):
        if msg.startswith("[2/"):
            raise _Stop
    with pytest.raises(_Stop):
        S.run_study(st, out, progress=stop_at_second)
    assert counts == {"simulate": 1, "process": 1}
    journal = json.loads((out / S.JOURNAL).read_text())
    assert len(journal["points"]) == 1

    # the same command again: only the rest runs (4x4 is a new acquisition; srgbe reuses the
    # base dataset)
    res = S.run_study(st, out, command="nearfield study tiny.toml -o out")
    assert counts == {"simulate": 2, "process": 3}
    recs = res["points"]
    assert len(recs) == 3 and all(r["final"] for r in recs)
    srgbe = next(r for r in recs if r["storage"] == "srgbe")
    base = next(r for r in recs if ["base", "base"] in r["memberships"])
    assert srgbe["reused_dataset"] and srgbe["dataset_key"] == base["dataset_key"]
    assert srgbe["acquisition_s"] == base["acquisition_s"]
    assert srgbe["acquisition_cpu_s"] == base["acquisition_cpu_s"]
    # sRGBE: each coefficient within half a quantisation step 2^e/510 ≤ (2/255)·max|RGB|
    assert 0 < srgbe["codec"]["coefficient_rel_l2"] < 2 / 255
    for r in recs:
        assert [p["z"] for p in r["planes"]] == [0.11, 3.0]
        assert all(p["rel_l2"] > 0 for p in r["planes"])
        assert r["total_s"] == pytest.approx(r["acquisition_s"] + r["processing_s"] + r["render_s"])
        # process CPU time beside the wall clock, for the same spans
        for k in ("acquisition_cpu_s", "processing_cpu_s", "render_cpu_s"):
            assert isinstance(r[k], float) and r[k] > 0, k
        assert r["total_cpu_s"] == pytest.approx(r["acquisition_cpu_s"] + r["processing_cpu_s"]
                                                 + r["render_cpu_s"])
        assert r["room_rel_l2"] is not None and r["room_rel_l2"] > 0
        if r["model"] == "exact":
            assert all("si_vs_exact" in p for p in r["planes"])

    # and once more: nothing is recomputed
    S.run_study(st, out, command="nearfield study tiny.toml -o out")
    assert counts == {"simulate": 2, "process": 3}

    # report files
    for name in ("report.md", "points.csv", "planes.csv", "results.json", "study.toml",
                 "pareto_sp.png", "axis_grid.png", "axis_storage.png", "shift_invariant.png"):
        assert (out / name).is_file(), name
    with open(out / "points.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 3 and list(rows[0]) == S.POINT_COLUMNS
    by_id = {r["id"]: r for r in recs}
    for row in rows:
        r = by_id[row["id"]]
        assert float(row["plane_error_mean"]) == pytest.approx(r["plane_error_mean"], rel=1e-5)
        assert float(row["total_cpu_s"]) == pytest.approx(r["total_cpu_s"], rel=1e-5)
        assert row["grid"] == r["grid"]
    results = json.loads((out / "results.json").read_text())
    assert "render_cpu_s" in json.dumps(results)
    front = S.pareto_front(recs)
    assert {row["id"] for row in rows if row["pareto"] == "True"} == {recs[k]["id"] for k in front}
    with open(out / "planes.csv", newline="") as f:
        assert len(list(csv.DictReader(f))) == 3 * 2
    md = (out / "report.md").read_text()
    assert "nearfield study tiny.toml -o out" in md
    for claim in ("Shift-invariant error bound", "20× more polygons", "Grid size vs frame rate"):
        assert claim in md
    assert "| grid | 4x4 | 4x4 |" in md
    assert "| total s | CPU s |" in md
    # the resolved study beside the report loads from there and expands to the same points
    again = S.load_study(out / "study.toml")
    assert [p.id for p in S.expand(again)] == [p.id for p in S.expand(st)]

    # a journal from before CPU times were recorded: still loads, nothing is recomputed,
    # and the CPU figures are blank (CSV) / – (report)
    jpath = out / S.JOURNAL
    journal = json.loads(jpath.read_text())
    for section in ("acquisitions", "models", "points"):
        for rec in journal[section].values():
            for k in [k for k in rec if k.endswith("_cpu_s")]:
                del rec[k]
    jpath.write_text(json.dumps(journal))
    res = S.run_study(st, out, command="nearfield study tiny.toml -o out")
    assert counts == {"simulate": 2, "process": 3}
    assert all(r.get("total_cpu_s") is None for r in res["points"])

    # another study folder sharing the work folder: the finished datasets are taken as they
    # are, their image counts and clocks read from their files
    again = {r["id"]: r for r in S.run_study(st, tmp_path / "out2", work=out / "work")["points"]}
    assert again.keys() == {r["id"] for r in recs}
    for r in recs:
        b = again[r["id"]]
        assert b["images"] == r["images"] == 2 * r["measures"]
        assert 0 < b["acquisition_s"] <= r["acquisition_s"] + r["truth_s"] + 1.0
        assert b["acquisition_cpu_s"] is None and b["planes"] == r["planes"]
    with open(out / "points.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(row["total_cpu_s"] == "" and row["render_cpu_s"] == "" for row in rows)
    md = (out / "report.md").read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith("| grid | 4x4 |"))
    cells = [c.strip() for c in line.split("|")]
    assert cells[8] == "–" and cells[7] != "–"          # CPU s blank, total s kept


def test_images_done_time_wall_and_cpu():
    """Acquisition marks (done, total, wall s, CPU s): the time at the last image, before
    the truth planes; the last mark when the images never all finished."""
    marks = [(1, 5, 0.5, 0.9), (2, 5, 1.0, 1.7), (3, 5, 1.6, 2.2), (4, 5, 2.0, 2.5), (5, 5, 2.4, 2.8)]
    assert S.images_done_time(marks, 3) == 1.6 and S.images_done_time(marks, 3, cpu=True) == 2.2
    assert S.images_done_time(marks[:2], 3) == 1.0 and S.images_done_time(marks[:2], 3, cpu=True) == 1.7
    assert S.images_done_time([], 3) == 0.0 and S.images_done_time([], 3, cpu=True) == 0.0


def test_resumed_times_split_images_from_truth():
    """Fresh: split at the last image. Resumed with 2 of 4 images to make: their time ×2.
    Resumed with every image there and only truth planes made: the images' wall clock
    comes from the files (CPU unknown) and the whole run is truth (not the truth planes'
    time scaled as if they were images)."""
    files = lambda: {"acquisition_s": 2760.0}  # noqa: E731
    marks = [(1, 6, 0.5, 0.6), (2, 6, 1.0, 1.2), (3, 6, 1.5, 1.8), (4, 6, 2.0, 2.4), (5, 6, 5.0, 6.0), (6, 6, 9.0, 11.0)]
    fresh = S.resumed_times(marks, 4, 0, 9.0, 11.0, files)
    assert (fresh["acquisition_s"], fresh["truth_s"], fresh["acquisition_cpu_s"], fresh["truth_cpu_s"]) == (2.0, 7.0, 2.4, 8.6)
    assert not fresh["time_estimated"]
    half = S.resumed_times([(3, 6, 0.5, 0.6), (4, 6, 1.0, 1.2), (5, 6, 4.0, 5.0), (6, 6, 8.0, 10.0)], 4, 2, 8.0, 10.0, files)
    assert (half["acquisition_s"], half["truth_s"], half["acquisition_cpu_s"]) == (2.0, 6.0, 2.4)
    assert half["time_estimated"]
    truth_only = S.resumed_times([(5, 6, 1300.0, 1400.0), (6, 6, 5964.0, 6000.0)], 4, 4, 5964.0, 6000.0, files)
    assert truth_only == {"acquisition_s": 2760.0, "truth_s": 5964.0, "acquisition_cpu_s": None,
                          "truth_cpu_s": 6000.0, "time_estimated": True}


def test_cli_study_list(tmp_path):
    from click.testing import CliRunner

    from nearfield.app.cli import main
    p = write(tmp_path, TINY)
    res = CliRunner().invoke(main, ["study", str(p), "-o", str(tmp_path / "o"), "--list"])
    assert res.exit_code == 0, res.output
    assert res.output.strip().endswith("3 points")
    bad = write(tmp_path, TINY.replace("[gl]", "[gl]\nfps = 3"), "bad.toml")
    res = CliRunner().invoke(main, ["study", str(bad), "-o", str(tmp_path / "o")])
    assert res.exit_code == 2 and "gl.fps: unknown key" in res.output


class _FakeGL(S.RenderBackend):
    """A stand-in GPU renderer: a black image in 2.5 ms, or unavailable."""
    name = "gl"

    def __init__(self, reason=None):
        self.reason, self.calls = reason, 0

    def available(self):
        return None if self.reason == "crash" else self.reason

    def render(self, model, scene, choice, seed):
        import numpy as np
        from nearfield.errors import BackendError
        self.calls += 1
        if self.reason == "crash":
            raise BackendError("GPU renderer failed: test")
        c = scene.camera
        return np.zeros((c.height, c.width, 3)), 0.0025


def test_pluggable_render_backend_and_unavailable_gl(tmp_path):
    text = TINY.replace('values = [{{ grid = "3x3" }}, {{ grid = "4x4" }}]'.replace("{{", "{").replace("}}", "}"),
                        'values = [{ grid = "3x3" }]')
    text = text.replace('name = "storage"\nvalues = [{ storage = "float32" }, { storage = "srgbe" }]',
                        'name = "gl"\nvalues = [{ render = { backend = "gl", gl = { lookup = "centre" } } }]')
    st = S.load_study(write(tmp_path, text))
    out = tmp_path / "out"
    absent = _FakeGL("GPU renderer not available (test)")
    recs = S.run_study(st, out, backends={"mitsuba": S.MitsubaBackend(), "gl": absent})["points"]
    gl = next(r for r in recs if r["render"]["backend"] == "gl")
    assert not gl["final"] and "not available (test)" in gl["render_note"] and gl["room_rel_l2"] is None
    assert absent.calls == 0
    md = (out / "report.md").read_text()
    assert "not available (test)" in md
    # a renderer that fails: the point is reported as failed, the study goes on
    crash = _FakeGL("crash")
    recs = S.run_study(st, out, backends={"mitsuba": S.MitsubaBackend(), "gl": crash})["points"]
    assert crash.calls == 1
    bad = [r for r in recs if r.get("failed")]
    assert len(bad) == 1 and bad[0]["failed"] == "GPU renderer failed: test" and not bad[0]["final"]
    assert "1 point(s) failed" in (out / "report.md").read_text()
    with pytest.raises(NearfieldError, match="GPU renderer failed: test"):
        S.run_study(st, out, backends={"mitsuba": S.MitsubaBackend(), "gl": _FakeGL("crash")}, strict=True)
    # the renderer arrives: only the GL point is redone, against the direct-light truth the
    # base point (path, max_depth 2) already rendered
    fake = _FakeGL()
    res = S.run_study(st, out, backends={"mitsuba": S.MitsubaBackend(), "gl": fake})
    assert fake.calls == 1
    assert res["runner"].calls == {"simulate": 0, "process": 0, "render": 1, "truth": 0}
    gl = next(r for r in res["points"] if r["render"]["backend"] == "gl")
    assert gl["final"] and gl["gl_ms_per_frame"] == pytest.approx(2.5)
    assert gl["room_rel_l2"] == 1.0          # ‖0 − truth‖/‖truth‖
    assert gl["render"]["gl"] == {"lookup": "centre"}


# -- a report kept without its journal and work folder ----------------------------------------

def _checkout(root: Path, grids: str) -> Path:
    """A copy of the presets the tiny study reads, with the study naming them relatively:
    the same study as another checkout (another folder) would hold it."""
    import shutil
    (root / "scenes").mkdir(parents=True)
    for name in ("slide_projector_A.toml", "slide_projector_A.ci.toml"):
        shutil.copy(ROOT / "configs" / name, root / name)
    shutil.copy(SCENE, root / "scenes" / "room.toml")
    text = (TINY.replace(f'config = "{PRESET}"', 'config = "slide_projector_A.ci.toml"')
                .replace(f'scene = "{SCENE}"', 'scene = "scenes/room.toml"')
                .replace('values = [{ grid = "3x3" }, { grid = "4x4" }]', f"values = [{grids}]"))
    return write(root, text)


def test_report_resumes_at_another_path_without_journal_or_work(tmp_path, monkeypatch):
    import shutil
    import nearfield.acquire.simulate as sim
    counts = {"simulate": 0}
    real_sim = sim.simulate

    def counting_sim(*a, **k):
        counts["simulate"] += 1
        return real_sim(*a, **k)
    monkeypatch.setattr(sim, "simulate", counting_sim)
    two = '{ grid = "3x3" }, { grid = "4x4" }'
    a, b = tmp_path / "a", tmp_path / "b"
    res_a = S.run_study(S.load_study(_checkout(a, two)), a / "out", command="nearfield study tiny.toml -o out")
    assert counts["simulate"] == 2
    # what a commit of the report folder carries to another checkout: no journal, no work,
    # and no path of the checkout it was made in
    assert str(a) not in (a / "out" / S.RESULTS).read_text()
    shutil.copytree(a / "out", b / "out", ignore=shutil.ignore_patterns(S.JOURNAL, "work"))
    st_b = S.load_study(_checkout(b, two))
    runner = S.StudyRunner(st_b, b / "out", backends={})
    assert {p.id for p in runner.points} == {r["id"] for r in res_a["points"]}
    assert not (b / "out" / S.JOURNAL).exists()            # taking over writes nothing by itself
    res_b = S.run_study(st_b, b / "out", command="nearfield study tiny.toml -o out")
    assert counts["simulate"] == 2                          # nothing made again
    assert [r["planes"] for r in res_b["points"]] == [r["planes"] for r in res_a["points"]]
    assert (b / "out" / "report.md").read_text() == (a / "out" / "report.md").read_text()
    results = json.loads((b / "out" / S.RESULTS).read_text())
    assert results["journal"]["truths"] and results["journal"]["analyses"]
    # an analysis that must be made again, its dataset in a work folder that is not this one
    shutil.copytree(b / "out", tmp_path / "d" / "out", ignore=shutil.ignore_patterns(S.JOURNAL, "work"))
    results["journal"]["analyses"] = {}
    (tmp_path / "d" / "out" / S.RESULTS).write_text(json.dumps(results))
    with pytest.raises(NearfieldError, match=r"sp: an analysis reads the dataset \w+, which the work folder"):
        S.run_study(st_b, tmp_path / "d" / "out")
    # a study that grows: only its new point runs
    st_c = S.load_study(write(b, _checkout(tmp_path / "c", two + ', { grid = "5x5" }').read_text()))
    res_c = S.run_study(st_c, b / "out", command="nearfield study tiny.toml -o out")
    assert counts["simulate"] == 3 and len(res_c["points"]) == 4
    old = {r["id"]: r["planes"] for r in res_a["points"]}
    assert all(r["planes"] == old[r["id"]] for r in res_c["points"] if r["id"] in old)


def test_bad_results_file_is_one_line_naming_it(tmp_path):
    st = S.load_study(_checkout(tmp_path / "a", '{ grid = "3x3" }'))
    out = tmp_path / "out"
    out.mkdir()
    (out / S.RESULTS).write_text("{ not json")
    with pytest.raises(ConfigError, match=r"results\.json: cannot read"):
        S.StudyRunner(st, out, backends={})
    (out / S.RESULTS).write_text('{"points": 3}')
    with pytest.raises(ConfigError, match=r"results\.json: not a study's results"):
        S.StudyRunner(st, out, backends={})


def test_keys_follow_file_bytes_not_checkout_path(tmp_path):
    import shutil
    from nearfield.acquire.config import load_config
    from nearfield.app.study.points import acquisition_key, scene_identity
    keys, scenes = [], []
    for d in (tmp_path / "a", tmp_path / "b"):
        shutil.copytree(ROOT / "configs" / "ies", d / "ies")
        shutil.copytree(ROOT / "configs" / "scenes", d / "scenes")
        for name in ("goniometric_A.toml", "goniometric_A.ci.toml"):
            shutil.copy(ROOT / "configs" / name, d / name)
        keys.append(acquisition_key(load_config(d / "goniometric_A.ci.toml")))
        scenes.append((scene_identity(d / "scenes" / "room.toml"), scene_identity(d / "scenes" / "room_detailed.toml")))
    assert keys[0] == keys[1] and scenes[0] == scenes[1]
    # the photometric file's bytes are part of the dataset's key; a mesh's of its scene's
    ies = tmp_path / "b" / "ies" / "downlight_example.ies"
    ies.write_bytes(ies.read_bytes() + b"\n")
    assert acquisition_key(load_config(tmp_path / "b" / "goniometric_A.ci.toml")) != keys[0]
    mesh = tmp_path / "b" / "scenes" / "meshes" / "torus.obj"
    mesh.write_bytes(mesh.read_bytes() + b"\n")
    room, detailed = scene_identity(tmp_path / "b" / "scenes" / "room.toml"), \
        scene_identity(tmp_path / "b" / "scenes" / "room_detailed.toml")
    assert room == scenes[0][0] and detailed != scenes[0][1]
