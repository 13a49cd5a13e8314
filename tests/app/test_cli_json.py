"""``--json`` of every verb that has it: stdout is one JSON object holding the keys
docs/cli.md documents for the verb, the human summary is on stderr; ``-q`` and progress
lines off a terminal; the examples at the end of every verb's ``--help`` parse with that
verb's options (app/cli.py, app/output.py)."""
from __future__ import annotations

import json
import re
import shlex
from types import SimpleNamespace
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

from nearfield.acquire.ies import isotropic_profile, write_ies
from nearfield.app import output
from nearfield.app.cli import main
from nearfield.modelfile import save_model
from nearfield.tm25 import RaySet, write_tm25

from conftest import random_model

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "cli.md"
DATASET = ROOT / "datasets_synthetic" / "lambertian_disk_A"
SCENE = ROOT / "configs" / "scenes" / "room.toml"
CI_CONFIG = ROOT / "configs" / "lambertian_disk_A.ci.toml"


def documented_keys() -> dict[str, set[str]]:
    """verb → the keys of its first ``JSON keys:`` line in docs/cli.md; for ``info`` also
    ``info <kind>`` → the keys of the kind's bullet."""
    out, verb = {}, None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        m = re.match(r"### `([\w -]+)`", line)
        if m:
            verb = m.group(1)
        elif line.startswith("JSON keys:") and verb and verb not in out:
            out[verb] = set(re.findall(r"`(\w+)`", line))
        elif verb == "info" and (k := re.match(r"\* `([\w ]+)`: (.*)", line)):
            out[f"info {k.group(1)}"] = set(re.findall(r"`(\w+)`", k.group(2)))
    return out


KEYS = documented_keys()


def run_json(args) -> dict:
    r = CliRunner().invoke(main, [str(a) for a in args] + ["--json"])
    assert r.exit_code == 0, (args, r.output)
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stdout                   # one object, nothing else on stdout
    doc = json.loads(lines[0])
    assert doc["ok"] is True and doc["command"] == args[0]
    return doc


def has_documented_keys(doc: dict, verb: str) -> None:
    missing = KEYS[verb] - set(doc)
    assert not missing, (verb, missing)


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return save_model(random_model("A", channels=("R", "G", "B"), dtype=np.float32),
                      tmp_path_factory.mktemp("m") / "m.exr")


def test_the_doc_names_keys_for_every_json_verb():
    for verb in ("process", "evaluate", "render", "info", "export", "study", "simulate-acquire",
                 "info model", "info dataset", "info photometry", "info rays", "info filter set"):
        assert KEYS.get(verb), verb


def test_process_json_and_its_summary_on_stderr(tmp_path):
    r = CliRunner().invoke(main, ["process", str(DATASET), "-o", str(tmp_path / "m.exr"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    has_documented_keys(doc, "process")
    assert doc["model"] == str(tmp_path / "m.exr") and Path(doc["report"]).is_file()
    assert len(doc["flux_W"]) == len(doc["channels"]) and all(f > 0 for f in doc["flux_W"])
    assert "model             " in r.stderr           # the human summary moved to stderr


def test_evaluate_and_info_json(model, tmp_path):
    doc = run_json(["evaluate", model, "-z", "0.5", "--resolution", "8", "-o", tmp_path / "e.exr"])
    has_documented_keys(doc, "evaluate")
    assert doc["cells"] == [8, 8] and doc["z_m"] == 0.5 and doc["rel_l2"] is None
    assert 0 < doc["irradiance_mean_W_m2"] <= doc["irradiance_max_W_m2"]
    assert all(Path(f).is_file() for f in doc["files"])
    doc = run_json(["info", model])
    has_documented_keys(doc, "info")
    has_documented_keys(doc, "info model")
    assert doc["kind"] == "model" and doc["channels"] == ["R", "G", "B"] and len(doc["flux_W"]) == 3
    doc = run_json(["info", DATASET])
    has_documented_keys(doc, "info dataset")
    assert doc["setup"] == "A" and doc["truth"] is True


def test_info_json_of_photometry_and_rays(tmp_path):
    ies = tmp_path / "iso.ies"
    write_ies(ies, isotropic_profile(100.0, vertical_angles=(0.0, 90.0, 180.0)))
    doc = run_json(["info", ies])
    has_documented_keys(doc, "info photometry")
    # ∫ I dω of an isotropic 100 cd table is 4π·100 lm exactly (bilinear interpolant)
    assert doc["kind"] == "photometry" and doc["flux_lm"] == pytest.approx(400 * np.pi, rel=1e-12)
    n = 64
    d = np.tile([0.0, 0.0, 1.0], (n, 1))
    rays = RaySet(position=np.zeros((n, 3)), direction=d, flux=np.full(n, 1e-3), luminous_flux=None,
                  wavelength=None, header={})
    doc = run_json(["info", write_tm25(tmp_path / "r.tm25ray", rays)])
    has_documented_keys(doc, "info rays")
    # 64 rays of 1 mW, float32 in the file: Σ within 64 × 2⁻²⁴ relative
    assert doc["rays"] == n and doc["radiant_flux_W"] == pytest.approx(0.064, rel=1e-5)
    assert doc["luminous_flux_lm"] is None and doc["forward_fraction"] == 1.0


def test_export_json(model, tmp_path):
    doc = run_json(["export", model, "--format", "ies", "--gamma-step", "15", "--c-step", "30",
                    "--no-accuracy", "-o", tmp_path / "m.ies"])
    has_documented_keys(doc, "export")
    assert doc["format"] == "ies" and doc["accuracy"] is None and Path(doc["output"]).is_file()
    assert doc["lumens"] > 0 and doc["peak_cd"] > 0


def test_simulate_acquire_json(tmp_path, monkeypatch):
    doc = run_json(["simulate-acquire", CI_CONFIG, "--explain"])
    assert doc["estimator"] and "explain" in doc
    # the simulation itself (Dr.Jit: tens of seconds) is replaced by its result record
    import nearfield.acquire.simulate as sim
    out = tmp_path / "ds"

    def fake(cfg, folder, *, resume=False, progress=None):
        for k in range(1, 5):
            progress(k, 4)
        return SimpleNamespace(folder=Path(folder), computed=4, skipped=0, samples=1000, seconds=0.5,
                               noise={"images_mean_relative": 0.01})
    monkeypatch.setattr(sim, "simulate", fake)
    doc = run_json(["simulate-acquire", CI_CONFIG, "-o", out])
    has_documented_keys(doc, "simulate-acquire")
    assert (doc["output"], doc["images_computed"], doc["samples"]) == (str(out), 4, 1000)
    assert doc["noise_mean_relative"] == 0.01 and doc["files"] == [str(out)]


def test_render_json_with_size_and_exposure(model, tmp_path):
    # the room camera is 160×120 with a 70° horizontal field of view: --width 16 keeps 4:3
    doc = run_json(["render", model, "--scene", SCENE, "--width", "16", "--spp", "1", "--max-depth", "2",
                    "--exposure", "-1.5", "-o", tmp_path / "r.exr"])
    has_documented_keys(doc, "render")
    assert (doc["width"], doc["height"]) == (16, 12)
    assert doc["exposure"] == -1.5 and doc["exposure_automatic"] is False
    assert [Path(f).suffix for f in doc["files"]] == [".exr", ".png"]


def test_study_json(tmp_path, monkeypatch):
    doc = run_json(["study", ROOT / "configs" / "studies" / "ci.toml", "-o", tmp_path / "s", "--list"])
    assert doc["points"] and all({"id", "source", "memberships"} <= set(p) for p in doc["points"])
    import nearfield.app.study as study_pkg
    report = tmp_path / "s" / "report.md"
    recs = [{"id": "a", "source": "sp", "label": "grid=3x3", "plane_error_mean": 0.1, "plane_error_max": 0.2,
             "room_rel_l2": 0.05, "total_s": 1.0}, {"id": "b", "source": "sp", "failed": "boom"}]
    monkeypatch.setattr(study_pkg, "run_study", lambda *a, **k: {"points": recs, "files": [report]})
    doc = run_json(["study", ROOT / "configs" / "studies" / "ci.toml", "-o", tmp_path / "s"])
    has_documented_keys(doc, "study")
    assert (doc["points_total"], doc["points_failed"], doc["report"]) == (2, 1, str(report))


def test_quiet_drops_summary_and_progress(tmp_path):
    r = CliRunner().invoke(main, ["-q", "process", str(DATASET), "-o", str(tmp_path / "m.exr")])
    assert r.exit_code == 0 and r.stdout == "" and r.stderr == "", r.output
    r = CliRunner().invoke(main, ["process", str(DATASET), "-o", str(tmp_path / "n.exr"), "-q", "--json"])
    assert r.exit_code == 0 and r.stderr == "" and json.loads(r.stdout)["ok"]


def test_progress_off_a_terminal_is_one_line_per_tenth(tmp_path, monkeypatch):
    monkeypatch.setattr(output, "PROGRESS_DELAY", 0.0)      # the small dataset takes < 1 s
    r = CliRunner().invoke(main, ["process", str(DATASET), "-o", str(tmp_path / "m.exr")])
    assert r.exit_code == 0, r.output
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("process:")]
    # 50 images: a line at each tenth crossed, the last at 100 %
    assert len(lines) == 10 and lines[-1].startswith("process: 100% 50/50 image"), lines
    assert all(re.search(r"\[\d\d:\d\d<\d\d:\d\d, .*image", ln) for ln in lines), lines   # elapsed<ETA, rate


@pytest.fixture
def echoed(monkeypatch):
    """(a fake clock [s], the lines progress bars echo, the CLI context) off a terminal."""
    clock = [0.0]
    monkeypatch.setattr(output.time, "perf_counter", lambda: clock[0])
    captured = []
    monkeypatch.setattr(click, "echo", lambda msg=None, err=False, **k: captured.append(msg))
    with click.Context(main) as ctx:
        ctx.meta.clear()
        yield clock, captured, ctx


def test_progress_lines_follow_a_growing_total(echoed):
    """A noise target can plan more batches as it goes: off a terminal the line that
    reports the new total comes at once, then one per tenth of the new total."""
    clock, captured, _ = echoed
    bar = output.progress_bar("batches", unit="batch")
    clock[0] = 20.0                                # past PROGRESS_DELAY
    for k in range(1, 16):
        bar(k, 16)
    captured.clear()
    bar(16, 35)                                    # the goal grew from 16 to 35 batches
    assert len(captured) == 1 and captured[0].startswith("batches:  46% 16/35 batch"), captured
    for k in range(17, 36):
        bar(k, 35)
    # 50 %, 60 %, …, 100 % of 35
    assert len(captured) == 7 and "100% 35/35" in captured[-1], captured


def test_progress_bar_lines_and_verbose(echoed):
    clock, captured, ctx = echoed
    bar = output.progress_bar("work", unit="step")
    for k in range(1, 1001):        # 0.01 s per step: silent for the first PROGRESS_DELAY = 5 s
        clock[0] = 0.01 * k
        bar(k, 1000)
    # from 5 s on (step 500, 50 %) one line per tenth: 50 %, 60 %, …, 100 %
    assert len(captured) == 6 and captured[0].startswith("work:  50% 500/1000 step [00:05<00:05"), captured
    captured.clear()
    output.settings(ctx).verbose = True
    bar = output.progress_bar("work", unit="step")
    for k in range(1, 21):
        bar(k, 20)
    assert len(captured) == 20
    captured.clear()
    output.settings(ctx).quiet = True
    bar = output.progress_bar("work")
    bar(1, 1)
    assert captured == []


def _commands(group: click.Group, prefix=()):
    for name, cmd in group.commands.items():
        if isinstance(cmd, click.Group):
            yield from _commands(cmd, prefix + (name,))
        else:
            yield prefix + (name,), cmd


@pytest.mark.parametrize("path, cmd", list(_commands(main)), ids=lambda x: " ".join(x) if isinstance(x, tuple) else "")
def test_help_ends_with_examples_that_parse(path, cmd):
    r = CliRunner().invoke(main, [*path, "--help"])
    assert r.exit_code == 0, r.output
    tail = r.output.split("Examples:", 1)
    assert len(tail) == 2, f"{' '.join(path)} --help has no examples"
    examples = [ln.strip() for ln in tail[1].splitlines() if ln.strip().startswith("nearfield ")]
    assert examples, r.output
    for line in examples:
        words = shlex.split(line)[1:]
        assert tuple(words[:len(path)]) == path, line
        cmd.make_context(path[-1], words[len(path):])      # parses the options; runs nothing


def test_scene_with_size_keeps_pose_and_horizontal_fov():
    from nearfield.errors import ConfigError
    from nearfield.render.scene import load_scene
    scene = load_scene(SCENE)                    # 160×120, 70° horizontal
    c = scene.camera
    assert scene.with_size() is scene
    big = scene.with_size(480).camera
    assert (big.width, big.height, big.fov, big.position, big.look_at) == (480, 360, c.fov, c.position, c.look_at)
    assert (scene.with_size(height=90).camera.width, scene.with_size(height=90).camera.height) == (120, 90)
    wide = scene.with_size(320, 120).camera
    assert (wide.width, wide.height, wide.fov) == (320, 120, c.fov)
    with pytest.raises(ConfigError, match="camera width 0"):
        scene.with_size(0)
