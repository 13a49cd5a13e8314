"""docs/guide.md runs as written: every ``sh`` block, in order, in one fresh folder, with the
installed ``nearfield`` on PATH. A guide command that no longer exists, changed its options or
fails on the simulated photographs fails this test."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GUIDE = ROOT / "docs" / "guide.md"


def sh_blocks(text: str) -> list[str]:
    return re.findall(r"^```sh\n(.*?)^```", text, flags=re.S | re.M)


def test_the_guide_has_commands_for_both_setups():
    blocks = sh_blocks(GUIDE.read_text(encoding="utf-8"))
    commands = {m for b in blocks for m in re.findall(r"^nearfield ([a-z-]+(?: init)?)", b, flags=re.M)}
    assert {"filters", "targets", "simulate-acquire", "dataset init", "process", "evaluate", "info"} <= commands
    assert any("guide_A" in b for b in blocks) and any("guide_B" in b for b in blocks)


def test_every_guide_block_runs(tmp_path):
    nearfield = Path(sys.executable).parent / "nearfield"
    if not nearfield.exists():
        pytest.skip(f"the nearfield console script is not installed beside {sys.executable}")
    (tmp_path / "configs").symlink_to(ROOT / "configs")
    env = {**os.environ, "PATH": f"{nearfield.parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    for n, block in enumerate(sh_blocks(GUIDE.read_text(encoding="utf-8"))):
        r = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=tmp_path, env=env,
                           capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, f"guide block {n + 1} failed:\n{block}\n--- output ---\n{r.stdout}\n{r.stderr}"
    for made in ("slides/filters.json", "targets/charuco.json", "targets/registration.json",
                 "dataset_a/dataset.json", "dataset_b/dataset.json", "model_a.exr", "model_b.exr",
                 "wall_a.exr", "wall_b.exr"):
        assert (tmp_path / made).is_file(), made
    assert not (tmp_path / "shoot_a" / "dataset.json").exists()     # photos, not a dataset
