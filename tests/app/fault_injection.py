"""SIGKILL a ``nearfield`` run at a temporary→final rename and check what it leaves.

Every file the project writes goes to a temporary name and is renamed into place
(``nearfield.io.atomic_path``). This script runs the CLI in a child process whose
``os.replace`` counts those renames and kills the process (SIGKILL: no clean-up code runs)
just before or just after the n-th one. Afterwards:

* simulate-acquire: every visible image is complete, the next ``--resume`` run finishes,
  and the folder is then byte-identical to an uninterrupted run's (no stray temporaries);
* process: the model file is the old one or the complete new one, and its report is either
  in step with it (it records the model's hash) or recognised as stale.

    python tests/app/fault_injection.py            # sweep every rename of a small simulate and process run

prints, per area, the kills tried and how many were handled cleanly (exit status 1 if any
was not). ``tests/app/test_faults.py`` runs a sample of these in ``make test`` and the whole
sweep as a slow test.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DISK_PRESET = ROOT / "configs" / "lambertian_disk_A.ci.toml"
#: a 2×2-position acquisition with a 6×6 sensor and one truth plane: ~20 renames in ~10 s
TINY_SETS = ["--set", "grid.n_u=2", "--set", "grid.n_v=2", "--set", "grid.h=0.03",
             "--set", "sensor.n_s=6", "--set", "sensor.n_t=6", "--set", "simulation.spp=4",
             "--set", "evaluation.cells=4", "--set", "evaluation.planes=[0.1]",
             "--set", "simulation.truth_spp=4", "--set", "simulation.truth_noise=1.0"]

#: Run in the child: count the renames of our temporaries and kill at the chosen one.
_CHILD = r"""
import os, re, signal, sys
when, n = sys.argv[1], int(sys.argv[2])
ours = re.compile(r"^\..+\.\d+\.[A-Za-z0-9_]{8}\.tmp")
real = os.replace
count = [0]
def replace(src, dst, *a, **k):
    if not ours.match(os.path.basename(os.fspath(src))):
        return real(src, dst, *a, **k)
    count[0] += 1
    if when == "before" and count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)
    real(src, dst, *a, **k)
    if when == "after" and count[0] == n:
        os.kill(os.getpid(), signal.SIGKILL)
    if when == "count":
        with open(os.environ["NF_RENAME_LOG"], "a") as f:
            f.write(os.fspath(dst) + "\n")
os.replace = replace
sys.argv = ["nearfield"] + sys.argv[3:]
from nearfield.app.cli import main
main()
"""


@dataclasses.dataclass
class KillResult:
    area: str
    when: str
    n: int
    killed: bool
    problems: list

    @property
    def ok(self) -> bool:
        return not self.problems


def run_killed(args, when: str, n: int, log: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    if log is not None:
        env["NF_RENAME_LOG"] = str(log)
    return subprocess.run([sys.executable, "-c", _CHILD, when, str(n), *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=600)


def folder_bytes(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


def simulate_args(out: Path) -> list:
    return ["simulate-acquire", DISK_PRESET, "-o", out, *TINY_SETS]


def count_renames(args) -> list[str]:
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "log"
        log.write_text("")
        r = run_killed(args, "count", 0, log)
        if r.returncode != 0:
            raise RuntimeError(r.stderr)
        return log.read_text().splitlines()


def _visible_images_complete(folder: Path) -> list:
    from nearfield import io
    bad = []
    for p in folder.rglob("*"):
        if p.is_file() and p.suffix in (".exr", ".png") and not p.name.startswith("."):
            try:
                io.read_image(p)
            except Exception as e:  # noqa: BLE001 - any failure to read is the finding
                bad.append(f"{p.name}: {e}")
    return bad


def kill_simulate_at(out: Path, when: str, n: int, reference: Path) -> KillResult:
    """Kill a simulate run at rename ``n`` (``when`` = before/after; ``last``: after the
    final one), then resume it and compare with ``reference``."""
    if when == "last":
        when, n = "after", len(count_renames(simulate_args(out.with_name(out.name + "_count"))))
    r = run_killed(simulate_args(out), when, n)
    killed = r.returncode == -signal.SIGKILL
    problems = [] if killed else [f"not killed (exit {r.returncode}): {r.stderr.strip()[-300:]}"]
    problems += _visible_images_complete(out)
    res = subprocess.run([sys.executable, "-m", "nearfield.app.cli", *map(str, simulate_args(out)), "--resume"],
                         capture_output=True, text=True, cwd=ROOT, timeout=600)
    if res.returncode != 0:
        problems.append(f"--resume failed: {res.stderr.strip()}")
    else:
        got, want = folder_bytes(out), folder_bytes(reference)
        if got.keys() != want.keys():
            problems.append(f"files differ: extra {sorted(got.keys() - want.keys())}, "
                            f"missing {sorted(want.keys() - got.keys())}")
        else:
            problems += [f"{k}: bytes differ" for k in want if got[k] != want[k]]
    return KillResult("simulate-acquire", when, n, killed, problems)


def kill_process_at(work: Path, dataset: Path, when: str, n: int) -> KillResult:
    """A good model and report are in place; a second ``process`` (shift-invariant, so a
    different model) is killed at rename ``n``. The pair left must be consistent."""
    from nearfield.process.pipeline import read_report
    model = work / "m.exr"
    subprocess.run([sys.executable, "-m", "nearfield.app.cli", "process", str(dataset), "-o", str(model)],
                   check=True, capture_output=True, cwd=ROOT, timeout=600)
    first = model.read_bytes()
    r = run_killed(["process", dataset, "-o", model, "--shift-invariant"], when, n)
    killed = r.returncode == -signal.SIGKILL
    problems = [] if killed else [f"not killed (exit {r.returncode}): {r.stderr.strip()[-300:]}"]
    from nearfield import io
    try:
        io.read_image(model)
    except Exception as e:  # noqa: BLE001
        problems.append(f"model unreadable: {e}")
    report = read_report(model)
    if model.read_bytes() != first and report is not None and report.get("model_kind") != "shift_invariant":
        problems.append("a new model is paired with the old report")
    if report is not None and report.get("model_sha256") != io.sha256_file(model):
        problems.append("read_report returned a report of another model")
    again = subprocess.run([sys.executable, "-m", "nearfield.app.cli", "process", str(dataset), "-o", str(model)],
                           capture_output=True, text=True, cwd=ROOT, timeout=600)
    if again.returncode != 0:
        problems.append(f"the next run failed: {again.stderr.strip()}")
    stray = [p.name for p in work.iterdir() if ".tmp" in p.name]
    if stray:
        problems.append(f"temporaries left after the next run: {stray}")
    return KillResult("process", when, n, killed, problems)


def sweep_simulate(work: Path, reference: Path) -> list[KillResult]:
    n = len(count_renames(simulate_args(work / "count")))
    return [kill_simulate_at(work / f"{when}_{k}", when, k, reference)
            for k in range(1, n + 1) for when in ("before", "after")]


def sweep_process(work: Path, dataset: Path) -> list[KillResult]:
    out = []
    for k in (1, 2):
        for when in ("before", "after"):
            d = work / f"p_{when}_{k}"
            d.mkdir()
            out.append(kill_process_at(d, dataset, when, k))
    return out


def main() -> int:
    with tempfile.TemporaryDirectory(prefix="nf_faults_") as d:
        work = Path(d)
        ref = work / "reference"
        subprocess.run([sys.executable, "-m", "nearfield.app.cli", *map(str, simulate_args(ref))],
                       check=True, capture_output=True, cwd=ROOT)
        ds = work / "dataset"
        shutil.copytree(ROOT / "datasets_synthetic" / "lambertian_disk_A", ds)
        results = sweep_simulate(work, ref) + sweep_process(work, ds)
    bad = 0
    for area in ("simulate-acquire", "process"):
        rs = [r for r in results if r.area == area]
        ok = sum(r.ok for r in rs)
        bad += len(rs) - ok
        print(f"{area:17s} kills tried {len(rs):3d}   handled cleanly {ok:3d}")
        for r in rs:
            if not r.ok:
                print(f"  {r.when} rename {r.n}: {'; '.join(r.problems)}")
    print(json.dumps({"tried": len(results), "clean": len(results) - bad}))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
