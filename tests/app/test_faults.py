"""Faults lose no data: a full disk, a kill at any moment, damaged finished files, two runs
at once, deep or odd input files.

The full-disk tests run every writing verb on a small tmpfs filled to just below what the
verb needs: each must exit non-zero with ``error: PATH: No space left on device`` (one line),
leave the previous file as it was and no temporary file behind. Mounting needs root (and
the right to mount in a container): otherwise they skip, saying so.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from nearfield import io
from nearfield.app.cli import main
from nearfield.errors import FormatError

ROOT = Path(__file__).resolve().parents[2]
DATASETS = ROOT / "datasets_synthetic"
SCENE = ROOT / "configs" / "scenes" / "room.toml"
DISK_PRESET = ROOT / "configs" / "lambertian_disk_A.ci.toml"
sys.path.insert(0, str(Path(__file__).resolve().parent))
import fault_injection as fi  # noqa: E402


# -- a small disk -------------------------------------------------------------------------

@contextmanager
def small_disk(size: str = "8m"):
    """A tmpfs of ``size`` mounted on a fresh folder (root only)."""
    d = Path(tempfile.mkdtemp(prefix="nf_disk_"))
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)],
                       capture_output=True, text=True)
    if r.returncode != 0:
        d.rmdir()
        pytest.skip(f"cannot mount a tmpfs here ({(r.stderr or r.stdout).strip() or 'not root'})")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)
        shutil.rmtree(d, ignore_errors=True)


def fill(disk: Path, keep: int) -> None:
    """Leave about ``keep`` bytes free on ``disk`` (a filler file takes the rest)."""
    (disk / "filler").unlink(missing_ok=True)
    free = shutil.disk_usage(disk).free
    with open(disk / "filler", "wb") as f:
        f.truncate(0)
        f.write(b"\0" * max(free - keep, 0))


def temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if ".tmp" in p.name or p.name.endswith(".old")]


def fails_with_full_disk(args, disk: Path) -> str:
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exception is None or isinstance(r.exception, SystemExit), \
        f"{args}: {type(r.exception).__name__}: {r.exception}"
    assert r.exit_code != 0, (args, r.output)
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    errors = [line for line in lines if line.startswith("error: ")]
    # progress lines may come first (study); the error is one line, the last
    assert len(errors) == 1 and lines[-1] == errors[0] and "Traceback" not in r.output, (args, r.stderr)
    assert "No space left on device" in errors[0] and str(disk) in errors[0], errors[0]
    assert ".tmp" not in errors[0], "the error names the temporary file, not the target"
    assert not temporaries(disk), temporaries(disk)
    return errors[0]


def written_size(args, out: Path) -> int:
    """Bytes a verb writes beside ``out`` when there is room (run on an ordinary disk)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    r = CliRunner().invoke(main, [str(a) for a in args])
    assert r.exit_code == 0, r.output
    return sum(p.stat().st_size for p in out.parent.rglob("*") if p.is_file())




def test_process_on_a_full_disk_keeps_the_previous_model(good):
    size = good["model"].stat().st_size
    with small_disk() as disk:
        old = disk / "m.exr"
        old.write_bytes(b"the previous good model")
        for keep in (size - 4096, size // 2, 0):       # just below the model's size, half, none
            fill(disk, keep)
            line = fails_with_full_disk(["process", good["dataset"], "-o", old], disk)
            assert str(old) in line
            assert old.read_bytes() == b"the previous good model"


def test_evaluate_on_a_full_disk_leaves_no_empty_files(good, tmp_path):
    args = ["evaluate", good["model"], "-z", "0.105", "--truth", good["dataset"], "-o"]
    need = written_size(args + [tmp_path / "ok" / "e.exr"], tmp_path / "ok" / "e.exr")
    with small_disk() as disk:
        for keep in (need // 2 + 4096, 0):           # some of the files fit, none fit
            fill(disk, keep)
            fails_with_full_disk(args + [disk / "e.exr"], disk)
            assert not [p for p in disk.iterdir() if p.is_file() and p.stat().st_size == 0]


def test_render_on_a_full_disk(good, tmp_path):
    args = ["render", good["model"], "--scene", SCENE, "--spp", "1", "--max-depth", "2", "-o"]
    need = written_size(args + [tmp_path / "ok" / "r.exr"], tmp_path / "ok" / "r.exr")
    with small_disk() as disk:
        old = disk / "r.exr"
        old.write_bytes(b"previous render")
        fill(disk, need - 4096)          # the EXR may fit, its PNG preview does not
        fails_with_full_disk(args + [old], disk)
        assert old.read_bytes() == b"previous render" or io.read_image(old).shape[-1] == 3
        old.write_bytes(b"previous render")
        fill(disk, 0)
        fails_with_full_disk(args + [old], disk)
        assert old.read_bytes() == b"previous render"


@pytest.mark.gl
def test_gl_render_and_view_screenshot_on_a_full_disk(good):
    with small_disk() as disk:
        old = disk / "v.png"
        old.write_bytes(b"previous screenshot")
        fill(disk, 0)
        fails_with_full_disk(["view", good["model"], "--headless", "--frames", "1", "--screenshot", old], disk)
        assert old.read_bytes() == b"previous screenshot"
        fails_with_full_disk(["render", good["model"], "--scene", SCENE, "--backend", "gl",
                              "-o", disk / "g.exr"], disk)


def test_filters_on_a_full_disk_keeps_the_previous_set():
    with small_disk() as disk:
        out = disk / "slides"
        r = CliRunner().invoke(main, ["filters", "--grid", "2x2", "--dpi", "300", "-o", str(out)])
        assert r.exit_code == 0, r.output
        before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
        fill(disk, 20000)
        fails_with_full_disk(["filters", "--grid", "3x3", "--dpi", "300", "-o", out], disk)
        assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def _tiny_simulate_args(out: Path) -> list:
    return ["simulate-acquire", DISK_PRESET, "-o", out, *fi.TINY_SETS]


def test_simulate_acquire_on_a_full_disk_resumes_once_there_is_room():
    with small_disk("4m") as disk:
        out = disk / "ds"
        fill(disk, 40000)             # room for the start and a few images, not all of them
        fails_with_full_disk(_tiny_simulate_args(out), disk)
        (disk / "filler").unlink()
        r = CliRunner().invoke(main, [str(a) for a in _tiny_simulate_args(out)] + ["--resume"])
        assert r.exit_code == 0, r.output
        assert (out / "dataset.json").exists() and not temporaries(disk)


LIGHT_SETS = ["--set", 'simulation.estimator="light"', "--set", "simulation.rays=32768",
              "--set", "simulation.rotations=32", "--set", "evaluation.planes=[0.5]", "-q"]


def test_light_batches_on_a_full_disk_resume_to_the_same_bytes(tmp_path):
    """Light tracing in batches keeps its sums in light_batches.npz (3 MB here): a disk
    with room for one copy but not for its next atomic rewrite fails in one line naming
    it, keeps the last batch's sums, and --resume there (once there is room) writes the
    files of a run that never stopped."""
    flash = ROOT / "configs" / "flashlight_A.ci.toml"
    ref = tmp_path / "ref"
    r = CliRunner().invoke(main, ["simulate-acquire", str(flash), "-o", str(ref), *LIGHT_SETS])
    assert r.exit_code == 0, r.output
    with small_disk("5m") as disk:
        out = disk / "ds"
        args = ["simulate-acquire", flash, "-o", out, *LIGHT_SETS]
        line = fails_with_full_disk(args, disk)
        assert "light_batches.npz" in line
        with np.load(out / "light_batches.npz") as z:
            assert 1 <= int(z["batches"]) < 16
        subprocess.run(["mount", "-o", "remount,size=64m", str(disk)], check=True)
        r = CliRunner().invoke(main, [str(a) for a in args] + ["--resume"])
        assert r.exit_code == 0, r.output
        assert not (out / "light_batches.npz").exists() and not temporaries(disk)
        names = sorted(p.relative_to(ref) for p in ref.rglob("*") if p.is_file())
        assert names == sorted(p.relative_to(out) for p in out.rglob("*") if p.is_file())
        for name in names:
            assert (ref / name).read_bytes() == (out / name).read_bytes(), name


def test_study_on_a_full_disk(tmp_path):
    from test_study import TINY
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY)
    with small_disk("4m") as disk:
        fill(disk, 30000)
        fails_with_full_disk(["study", cfg, "-o", disk / "study"], disk)
        journal = disk / "study" / "journal.json"
        if journal.exists():
            json.loads(journal.read_text())          # never a truncated journal


def test_a_failed_writer_is_reported_with_the_operating_systems_reason():
    with small_disk("1m") as disk:
        fill(disk, 0)
        with pytest.raises(OSError) as e:
            io.write_image(disk / "a.exr", np.random.default_rng(0).random((64, 64, 3), np.float32))
        assert e.value.filename == str(disk / "a.exr") and e.value.strerror == "No space left on device"
        with pytest.raises(OSError) as e:
            io.write_json(disk / "a.json", {"x": list(range(10000))})
        assert e.value.filename == str(disk / "a.json")
        assert not temporaries(disk)


# -- temporaries, starts and resumes ------------------------------------------------------

def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_stale_temporaries_of_killed_runs_are_removed_live_ones_kept(tmp_path):
    dead = _dead_pid()
    stale = tmp_path / f".m.exr.{dead}.abcdefgh.tmp.exr"
    stale.write_bytes(b"half")
    live = tmp_path / f".m.exr.{os.getpid()}.abcdefgh.tmp.exr"
    live.write_bytes(b"being written")
    other = tmp_path / ".notes.tmp"                   # not one of ours: never touched
    other.write_bytes(b"x")
    io.write_json(tmp_path / "m.exr", {"a": 1})      # a write of the same target cleans its own
    assert not stale.exists() and live.exists() and other.exists()
    sub = tmp_path / "images"
    sub.mkdir()
    (sub / f".pos.exr.{dead}.zzzzzzzz.tmp.exr").write_bytes(b"half")
    (tmp_path / f".slides.{dead}.qwertyui.tmp").mkdir()
    removed = io.remove_stale_temporaries(tmp_path)
    assert len(removed) == 2 and live.exists() and other.exists()


def test_a_folder_swap_killed_between_its_renames_is_put_back(tmp_path):
    dead = _dead_pid()
    old = tmp_path / f".slides.{dead}.abcdefgh.old"
    (old / "slides").mkdir(parents=True)
    (old / "slides" / "filters.json").write_text("{}")
    with io.atomic_dir(tmp_path / "other"):
        pass
    assert not (tmp_path / "slides").exists()        # another target: untouched
    with pytest.raises(RuntimeError):
        with io.atomic_dir(tmp_path / "slides"):
            raise RuntimeError("the new set failed")
    assert (tmp_path / "slides" / "filters.json").read_text() == "{}" and not old.exists()


def _simulate(out: Path, *extra, check=True):
    r = CliRunner().invoke(main, [str(a) for a in _tiny_simulate_args(out)] + list(extra))
    if check:
        assert r.exit_code == 0, r.output
    return r


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "ds"
    _simulate(out)
    return out


def test_a_folder_with_only_start_up_files_is_resumable_and_startable(tmp_path, reference):
    for resume in ((), ("--resume",)):
        out = tmp_path / f"start{len(resume)}"
        out.mkdir()
        (out / ".simulate.lock").write_text("")
        (out / "config.toml").write_text("# a start killed before its journal\n")
        (out / "inputs").mkdir()
        _simulate(out, *resume)
        assert fi.folder_bytes(out) == fi.folder_bytes(reference)


def test_resume_recomputes_a_finished_image_that_was_damaged_in_place(tmp_path, reference):
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        _interrupted_simulate(out, after=5)
    img = sorted((out / "images").glob("*.exr"))[0]
    data = bytearray(img.read_bytes())
    data[len(data) // 2] ^= 0x10                      # same size, one bit flipped
    img.write_bytes(bytes(data))
    _simulate(out, "--resume")
    assert fi.folder_bytes(out) == fi.folder_bytes(reference)


def _interrupted_simulate(out: Path, after: int):
    from nearfield.acquire.config import load_config
    from nearfield.acquire.simulate import simulate

    def stop(done, total):
        if done == after:
            raise KeyboardInterrupt
    simulate(load_config(DISK_PRESET, fi.TINY_SETS[1::2]), out, progress=stop)


def test_a_failure_before_the_first_image_removes_what_the_run_created(tmp_path, monkeypatch):
    import nearfield.acquire.simulate as sim

    def broken(self, *a, **k):
        raise FormatError("found only while the first image is written")
    monkeypatch.setattr(sim._SetupA, "_image", broken)
    out = tmp_path / "new"
    r = _simulate(out, check=False)
    assert r.exit_code == 2 and "first image" in r.stderr
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    r = _simulate(kept, check=False)
    assert r.exit_code == 2 and kept.exists() and list(kept.iterdir()) == []


def test_two_runs_on_one_folder_the_second_is_refused(tmp_path):
    out = tmp_path / "ds"
    # the first run must still be writing when the second starts: a sensor and spp that take
    # seconds (the tiny preset alone finishes in well under the poll's first look)
    slow = ["--set", "sensor.n_s=100", "--set", "sensor.n_t=100", "--set", "sensor.pitch=0.00048",
            "--set", "simulation.spp=144"]
    first = subprocess.Popen([sys.executable, "-m", "nearfield.app.cli", *map(str, _tiny_simulate_args(out)), *slow],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        deadline = time.time() + 120
        while not (out / ".simulate.lock").exists() or not (out / ".simulate-journal.json").exists():
            assert first.poll() is None and time.time() < deadline, first.communicate()
            time.sleep(0.05)
        r = _simulate(out, *slow, "--resume", check=False)
        assert r.exit_code == 2
        assert "another simulate-acquire run is writing into this folder" in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
    finally:
        out, err = first.communicate(timeout=300)      # also closes the pipes
        assert first.returncode == 0, err


# -- kills at every rename ----------------------------------------------------------------

# in the default run: just after an image's rename (its journal record not yet written) and
# at the manifest; `make test-all` kills at every rename (test_simulate_killed_at_every_rename)
SAMPLED_KILLS = [("after", 3), ("last", 0)]


@pytest.mark.parametrize("when,n", SAMPLED_KILLS)
def test_simulate_killed_at_a_rename_resumes_to_the_same_bytes(tmp_path, reference, when, n):
    res = fi.kill_simulate_at(tmp_path / "ds", when, n, reference)
    assert res.ok, res.problems


@pytest.mark.slow
def test_simulate_killed_at_every_rename(tmp_path, reference):
    results = fi.sweep_simulate(tmp_path, reference)
    assert results and all(r.ok for r in results), [r.problems for r in results if not r.ok]


@pytest.mark.parametrize("when", ["before", "after"])
@pytest.mark.parametrize("n", [1, 2])
def test_process_killed_at_a_rename_keeps_model_and_report_in_step(tmp_path, good, when, n):
    res = fi.kill_process_at(tmp_path, good["dataset"], when, n)
    assert res.ok, res.problems


# -- input files ------------------------------------------------------------------------

def test_deep_json_in_a_manifest_or_model_header_is_one_line(tmp_path, good):
    ds = tmp_path / "ds"
    shutil.copytree(good["dataset"], ds)
    doc = json.loads((ds / "dataset.json").read_text())
    doc["images"][0]["notes"] = json.loads("[" * 100 + "]" * 100)
    (ds / "dataset.json").write_text(json.dumps(doc))
    for args in (["process", ds, "-o", tmp_path / "m.exr"], ["info", ds]):
        r = CliRunner().invoke(main, [str(a) for a in args])
        assert r.exit_code == 2 and "nested deeper than" in r.stderr, r.output
        assert len(r.stderr.strip().splitlines()) == 1
    (ds / "dataset.json").write_text("{\"a\": " + "[" * 100000 + "]" * 100000 + "}")
    with pytest.raises(FormatError, match="nested deeper"):
        import nearfield
        nearfield.load_dataset(ds)
    from nearfield.modelfile import ATTRIBUTE
    pix, names = io.read_image_and_channels(good["model"])
    head = io.loads_checked(io.read_image_metadata(good["model"])[ATTRIBUTE], "header")
    head["notes"] = json.loads("[" * 80 + "]" * 80)
    bad = tmp_path / "deep.exr"
    io.write_image(bad, pix, attributes={ATTRIBUTE: json.dumps(head)}, channel_names=list(names))
    r = CliRunner().invoke(main, ["info", str(bad)])
    assert r.exit_code == 2 and "nested deeper than" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_a_config_with_a_byte_order_mark_is_read(tmp_path):
    text = DISK_PRESET.read_text()
    bom = tmp_path / "bom.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + text.replace('extends = "', f'extends = "{DISK_PRESET.parent}/').encode())
    r = CliRunner().invoke(main, ["simulate-acquire", str(bom), "--explain"])
    assert r.exit_code == 0, r.output


def test_images_are_checked_against_their_extension_and_never_written_non_finite(tmp_path):
    io.write_image(tmp_path / "a.png", np.zeros((4, 4, 3), np.uint8))
    shutil.copy(tmp_path / "a.png", tmp_path / "a.exr")
    with pytest.raises(FormatError, match="content is PNG data, not the OpenEXR"):
        io.read_image(tmp_path / "a.exr")
    img = np.ones((4, 4, 3), np.float32)
    img[1, 2, 0] = np.inf
    with pytest.raises(FormatError, match="1 non-finite"):
        io.write_image(tmp_path / "b.exr", img)
    assert not (tmp_path / "b.exr").exists() and not temporaries(tmp_path)


def test_simulated_images_carry_their_position_and_sign(reference):
    doc = json.loads((reference / "dataset.json").read_text())
    for e in doc["images"]:
        meta = io.read_image_metadata(reference / e["file"])
        assert meta["nearfield:position"] == f"{e['index'][0]},{e['index'][1]}"
        assert meta["nearfield:sign"] == e["sign"]


def test_info_pairs_a_model_only_with_its_own_report(tmp_path, good):
    m = tmp_path / "m.exr"
    for extra in ((), ("--shift-invariant",)):
        r = CliRunner().invoke(main, ["process", str(good["dataset"]), "-o", str(m), *extra])
        assert r.exit_code == 0, r.output
    out = CliRunner().invoke(main, ["info", str(m)]).output
    assert "m.report.json (matches this model file" in out
    shutil.copy(good["model"], m)                   # a kill between a model and its report
    out = CliRunner().invoke(main, ["info", str(m)]).output
    assert "none usable" in out and "stale report" in out
