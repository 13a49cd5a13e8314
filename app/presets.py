"""Where the presets are: the ``nearfield.configs`` package data of an install, else the
checkout's ``configs/`` folder."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

#: the presets folder of a source checkout
CHECKOUT = Path(__file__).resolve().parents[1] / "configs"


def presets_dir() -> Path:
    """The folder holding the presets (``scenes/room.toml``, ``studies/ci.toml``, …)."""
    try:
        here = Path(str(resources.files("nearfield.configs")))
    except ModuleNotFoundError:
        return CHECKOUT
    return here if (here / "scenes" / "room.toml").is_file() else CHECKOUT


def default_scene() -> Path:
    """The default scene, ``scenes/room.toml``."""
    return presets_dir() / "scenes" / "room.toml"
