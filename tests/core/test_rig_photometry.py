"""The rig file's optional [photometry] table (nearfield.rig.read_rig, rig.schema.json): one
calibration, luminous_flux (both setups) or screen_luminance with point (setup B, with the
screen's albedo), refused in one line otherwise."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from nearfield.errors import ConfigError
from nearfield.rig import read_rig

FORMATS_MD = Path(__file__).resolve().parents[2] / "docs" / "formats.md"


def rig_examples() -> dict[str, str]:
    """The setup-A and setup-B rig files of docs/formats.md without their [photometry]."""
    blocks = re.findall(r"```toml\n(.*?)```", FORMATS_MD.read_text(encoding="utf-8"), re.S)
    out = {}
    for b in blocks:
        body = b.split("[photometry]")[0]
        out[re.search(r'^setup = "(\w)"', body, re.M).group(1)] = body
    return out


@pytest.mark.parametrize("setup, table, want", [
    ("A", "", None),
    ("A", "luminous_flux = 1200.0", {"luminous_flux": 1200.0}),
    ("B", "luminous_flux = 850", {"luminous_flux": 850.0}),
    ("B", "screen_luminance = 42.0\npoint = [0.01, -0.02]",
     {"screen_luminance": 42.0, "point": (0.01, -0.02), "albedo": 0.8}),
])
def test_read(tmp_path, setup, table, want):
    path = tmp_path / "rig.toml"
    path.write_text(rig_examples()[setup] + (f"\n[photometry]\n{table}\n" if table else ""))
    assert read_rig(path).photometry == want


@pytest.mark.parametrize("setup, table, msg", [
    ("A", "screen_luminance = 3.0\npoint = [0.0, 0.0]", "photometry.screen_luminance: a setup-A rig has no screen"),
    ("B", "luminous_flux = 1.0\nscreen_luminance = 3.0\npoint = [0.0, 0.0]", "photometry: give luminous_flux or screen_luminance, not both"),
    ("B", "screen_luminance = 3.0", "photometry.point: screen_luminance and point go together"),
    ("B", "point = [0.0, 0.0]", "photometry.screen_luminance: screen_luminance and point go together"),
    ("A", "", "photometry: expected luminous_flux or screen_luminance with point"),
    ("A", "luminous_flux = 0.0", r"photometry.luminous_flux: 0.0 is not > 0"),
    ("B", "screen_luminance = nan\npoint = [0.0, 0.0]", "photometry.screen_luminance: expected a finite number"),
    ("A", "lux = 3.0", "photometry.lux: unknown key"),
])
def test_refused(tmp_path, setup, table, msg):
    path = tmp_path / "rig.toml"
    path.write_text(rig_examples()[setup] + f"\n[photometry]\n{table}\n")
    with pytest.raises(ConfigError) as e:
        read_rig(path)
    text = str(e.value)
    assert text.startswith(f"{path}: ") and msg in text and "\n" not in text, text
