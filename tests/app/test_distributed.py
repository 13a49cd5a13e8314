"""--workers / --scheduler: simulate-acquire, render and study on a Dask cluster give the
serial run's results (docs/distributed.md). One local cluster of 2 spawned worker
processes serves the whole module; the CLI reaches it through --scheduler, so only the
tests of bad options start (or refuse to start) a cluster of their own."""
from __future__ import annotations

import csv
import json
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import io
from nearfield.app.cli import main
from nearfield.cluster import gather_as_completed, open_client
from nearfield.errors import ConfigError

ROOT = Path(__file__).resolve().parents[2]
PRESET = ROOT / "configs" / "slide_projector_A.ci.toml"
SCENE = ROOT / "configs" / "scenes" / "room.toml"
#: the ci projector preset at 2×2 positions (8 split images) and two truth planes: every
#: kind of task, a few seconds per run
SMALL = ["grid.n_u=2", "grid.n_v=2", "grid.h=0.03", "sensor.n_s=8", "sensor.n_t=8", "simulation.spp=16",
         "simulation.truth_spp=16", "simulation.truth_noise=0.5", "evaluation.cells=8",
         "evaluation.planes=[0.11, 3.0]"]

pytestmark = pytest.mark.filterwarnings("ignore::ResourceWarning", "ignore::DeprecationWarning")


def _sets(overrides):
    return [a for o in overrides for a in ("--set", o)]


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def client():
    with open_client(workers=2) as c:
        yield c


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The serial run of SMALL (this process, no cluster)."""
    out = tmp_path_factory.mktemp("serial") / "ds"
    r = _cli("simulate-acquire", PRESET, "-o", out, *_sets(SMALL), "-q")
    assert r.exit_code == 0, r.output
    return out


def _config():
    from nearfield.acquire.config import load_config
    return load_config(PRESET, SMALL)


class _Stop(Exception):
    pass


def test_workers_give_the_serial_bytes_and_resume_what_is_missing(tmp_path, client, reference):
    from nearfield.acquire.simulate import JOURNAL, simulate
    out = tmp_path / "ds"

    def stop(done, total):
        if done == 3:
            raise _Stop
    with pytest.raises(_Stop):                 # interrupted after 3 images came back
        simulate(_config(), out, progress=stop, client=client)
    assert (out / JOURNAL).is_file() and not (out / "dataset.json").exists()
    # the CLI, on the same cluster, continues it: only what is missing is submitted
    r = _cli("simulate-acquire", PRESET, "-o", out, *_sets(SMALL), "--resume",
             "--scheduler", client.scheduler.address, "--json")
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    ref, got = _files(reference), _files(out)
    assert doc["images_kept"] == 3 and doc["images_computed"] == len(ref) - 2 - 3   # all but the json files
    assert sorted(got) == sorted(ref)
    # every file, dataset.json included (it holds no time stamp: equal bytes are the test)
    assert [n for n in ref if ref[n] != got[n]] == []
    assert len([n for n in ref if n.startswith("images/")]) == 8
    assert sum(n.startswith("truth/") for n in ref) == 2


def test_a_worker_killed_mid_run_is_replaced_and_the_files_are_the_same(tmp_path, client, reference):
    from nearfield.acquire.simulate import simulate
    pids = client.run(os.getpid)              # worker address → its process id
    killed = []

    def progress(done, total):
        if done == 1 and not killed:          # one image back: both workers hold a task
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            killed.append(victim)
    res = simulate(_config(), tmp_path / "ds", progress=progress, client=client)
    assert killed and res.skipped == 0 and res.computed == len(_files(reference)) - 2   # all but the json files
    assert _files(tmp_path / "ds") == _files(reference)
    client.wait_for_workers(2, timeout=120)   # the nanny has started a new one
    assert killed[0] not in client.run(os.getpid).values()


def test_a_task_failing_on_a_worker_stops_the_run_once_with_its_error(client):
    import hashlib
    from nearfield.acquire.simulate import compute_task
    cfg = _config()
    chash = hashlib.sha256(b"a config the workers have not seen").hexdigest()
    names = ["images/pos_00_00_positive.exr", "images/pos_09_09_positive.exr"]
    keys = [f"test-fail-{n}" for n in names]
    got = []
    with pytest.raises(ConfigError, match=r"has no task 'images/pos_09_09_positive.exr'") as e:
        gather_as_completed(client, compute_task, [(n,) for n in names], shared=(cfg, chash), keys=keys,
                            on_result=lambda n, out: got.append(out.name))
    assert "\n" not in str(e.value)
    # raised once: the failing task ran on one worker one time (no retries)
    story = client.story(keys[1])
    assert sum(1 for t in story if "processing" in t and "erred" in t) == 1, story


def test_bad_options_and_bad_configs_are_one_line_exit_2(tmp_path):
    for args in (["--workers", "0"], ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"],
                 ["--workers", "2", "--set", "simulation.spp=0"]):
        r = _cli("simulate-acquire", PRESET, "-o", tmp_path / "x", *_sets(SMALL), *args)
        assert r.exit_code == 2, r.output
        assert r.stderr.startswith("error: ") and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "x").exists()
    # a scheduler that is not there: one line naming the address (exit 2, bad input), after
    # dask's connect timeout (shortened here)
    import dask
    import distributed       # its defaults loaded first: config.set restores around them
    assert distributed.Client
    with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
        r = _cli("simulate-acquire", PRESET, "-o", tmp_path / "y", *_sets(SMALL), "--scheduler", "tcp://127.0.0.1:9")
    assert r.exit_code == 2 and "tcp://127.0.0.1:9" in r.stderr, r.output
    assert len(r.stderr.strip().splitlines()) == 1


# -- render ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def model(reference, tmp_path_factory):
    path = tmp_path_factory.mktemp("model") / "m.exr"
    r = _cli("process", reference, "-o", path, "-q")
    assert r.exit_code == 0, r.output
    return path


@pytest.fixture(scope="module")
def scene():
    from nearfield.render.scene import load_scene
    return load_scene(SCENE).with_camera(width=32, height=24)


def test_render_and_truth_from_two_passes_per_worker_on_are_the_serial_images(tmp_path, client, model, reference):
    # spp = 2 × PASS_SPP: the serial run's two passes, each on a worker: the same bits, for
    # the model render and the --truth render (whose passes are tasks on the cluster too)
    from distributed import get_task_stream
    args = ["render", model, "--scene", SCENE, "--width", 16, "--spp", 128, "--max-depth", 2, "--truth", reference]
    a = _cli(*args, "-o", tmp_path / "a.exr", "-q")
    with get_task_stream(client) as stream:
        b = _cli(*args, "-o", tmp_path / "b.exr", "--scheduler", client.scheduler.address, "-q")
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    keys = [str(t["key"]) for t in stream.data]
    assert [sum(k.startswith(f"nearfield-{w}-") for k in keys) for w in ("render", "truth-render")] == [2, 2]
    for name in ("", "_truth"):
        img = io.read_image(tmp_path / f"a{name}.exr")
        assert np.any(img > 0) and np.array_equal(img, io.read_image(tmp_path / f"b{name}.exr"))


def test_recorded_only_truth_on_the_cluster_is_the_serial_image(client, reference, scene):
    # the dataset's geometry travels with the config and the restricted source is rebuilt
    # on the workers: 2 × 64 spp over 2 workers are the serial run's passes, the same bits
    from nearfield.app.truth_render import render_truth
    kw = dict(spp=128, max_depth=2, seed=5)
    serial = render_truth(reference, scene, recorded_only=True, **kw)
    assert np.array_equal(render_truth(reference, scene, recorded_only=True, client=client, **kw), serial)
    # the restriction took effect: the same samples with the unrecorded rays' radiance
    # zeroed, so no pixel is brighter than the full source's and the total is smaller
    full = render_truth(reference, scene, **kw)
    assert np.all(serial <= full) and serial.sum() < full.sum()


def _kurtosis(x):
    x = x - x.mean()
    return float(np.mean(x ** 4) / np.mean(x ** 2) ** 2)


def test_render_split_has_the_serial_mean_and_its_noise_falls_with_spp(client, model, scene):
    from nearfield.render.mitsuba_render import distributed_passes, render_model
    kw = dict(max_depth=2)
    # one pass per worker at least; from 2 × 64 spp on, the serial run's passes
    assert distributed_passes(8, 2) == [4, 4] and distributed_passes(1, 2) == [1]
    assert distributed_passes(200, 2) == [50] * 4 and distributed_passes(129, 3) == [43] * 3
    serial = render_model(model, scene, spp=8, seed=3, **kw)
    split = render_model(model, scene, spp=8, seed=3, client=client, **kw)
    assert not np.array_equal(serial, split)          # other seeds: independent samples
    # same expectation: the per-value differences have mean 0; Z of their mean over the
    # P values (independent pixels, std from the sample) — |Z| < 4.5 fails by chance with
    # probability 7e-6
    d = (split - serial).ravel()
    z = d.mean() / (d.std(ddof=1) / math.sqrt(d.size))
    assert abs(z) < 4.5, z
    # noise ∝ 1/√spp: the variance of the difference of two independently seeded renders
    # at 8 and at 32 spp are in ratio 4. A sample variance over P values has relative
    # standard error √((κ − 1)/P) (κ: the kurtosis, measured); 4 of those on the ratio
    diffs = {8: (split - render_model(model, scene, spp=8, seed=12, client=client, **kw)).ravel()}
    a = render_model(model, scene, spp=32, seed=11, client=client, **kw)
    diffs[32] = (a - render_model(model, scene, spp=32, seed=12, client=client, **kw)).ravel()
    v8, v32 = (float(np.var(diffs[s])) for s in (8, 32))
    rel = math.sqrt(sum((_kurtosis(diffs[s]) - 1) / diffs[s].size for s in (8, 32)))
    assert v32 > 0 and abs(v8 / v32 / 4 - 1) < 4 * rel, (v8 / v32, rel)


# -- study ----------------------------------------------------------------------------------

SMALL_STUDY = """
[study]
name = "small"
description = "the distributed test's study: one dataset shared by two points"

[[sources]]
name = "sp"
config = "{preset}"
set = {sets}

[base]
render = {{ spp = 4, max_depth = 2 }}

[[axes]]
name = "storage"
values = [{{ storage = "float32" }}, {{ storage = "srgbe" }}]

[room]
scene = "{scene}"
width = 12
height = 8
truth_spp = 4

[gl]
timing = false
"""

#: SMALL at 4 × 4 pixels, 4 spp and one truth plane: the study's steps, each as small as it goes
STUDY_SET = [*SMALL[:3], "sensor.n_s=4", "sensor.n_t=4", "sensor.pitch=0.022", "simulation.spp=4",
             "simulation.truth_spp=16", "simulation.truth_noise=0.5", "evaluation.cells=6",
             "evaluation.planes=[3.0]"]

#: the columns that are clocks (and the Pareto flag, drawn from the clocks): they differ
#: between any two runs; every other column is a result and must be equal
TIME_COLUMNS = {"acquisition_s", "truth_s", "processing_s", "evaluation_s", "render_s", "total_s",
                "acquisition_cpu_s", "processing_cpu_s", "render_cpu_s", "total_cpu_s", "gl_ms_per_frame",
                "pareto"}


def _table(path: Path):
    with open(path / "points.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in rows]


def _study_equal(tmp_path, config: Path, client):
    a = _cli("study", config, "-o", tmp_path / "serial", "-q")
    b = _cli("study", config, "-o", tmp_path / "cluster", "--scheduler", client.scheduler.address, "-q")
    assert a.exit_code == 0 and b.exit_code == 0, (a.output, b.output)
    ta, tb = _table(tmp_path / "serial"), _table(tmp_path / "cluster")
    assert ta and ta == tb
    assert all(r["plane_error_mean"] and r["room_rel_l2"] for r in ta)
    return ta


@pytest.mark.slow       # a study serially, then on the cluster: 115 s on this 2-core machine under load 9
def test_study_on_the_cluster_gives_the_serial_table(tmp_path, client):
    path = tmp_path / "small.toml"
    path.write_text(SMALL_STUDY.format(preset=PRESET.as_posix(), scene=SCENE.as_posix(),
                                       sets="[" + ", ".join(f'"{s}"' for s in STUDY_SET) + "]"))
    rows = _study_equal(tmp_path, path, client)
    assert len(rows) == 2 and {r["storage"] for r in rows} == {"float32", "srgbe"}
    assert sorted(r["shared_dataset"] for r in rows) == ["False", "True"]     # one acquisition


# the ci study serially and on the cluster: 130 s + 134 s on a 2-core machine under load
# 3 to 5, the default run's longest test (the other test worker runs the rest meanwhile)
def test_ci_study_on_the_cluster_gives_the_serial_table(tmp_path, client):
    _study_equal(tmp_path, ROOT / "configs" / "studies" / "ci.toml", client)
