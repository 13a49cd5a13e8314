"""nearfield — acquire, process and render near-field light-source models.

Public API (DESIGN §9)::

    import nearfield
    model = nearfield.load_model("model.exr")     # LightFieldModel
    model.radiance(origins, directions); model.irradiance(points, normals)
    model.flux(); model.far_field(directions)
    ds = nearfield.load_dataset("dataset_dir")    # Dataset
"""
from __future__ import annotations

import sys as _sys

if _sys.argv and _sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1] == "nearfield":
    # the console script: Ctrl-C while the modules load is the CLI's one line and exit 130
    # (nearfield.app.cli hands SIGINT back to Python's KeyboardInterrupt once it runs)
    import os as _os
    import signal as _signal

    def _interrupted_at_start_up(signum, frame):
        _os.write(2, b"error: interrupted\n")
        _os._exit(130)
    try:
        _signal.signal(_signal.SIGINT, _interrupted_at_start_up)
    except ValueError:       # not the main thread
        pass

from . import backend as _backend  # noqa: E402

# Dr.Jit must see a working libLLVM (≥ 16) before anyone imports it: do it first.
_backend.configure_llvm()

from .basis import BASES, Basis, get_basis  # noqa: E402
from .dataset import Dataset, load_dataset  # noqa: E402
from .dual import finite_grid_dual, make_dual, shift_invariant_dual  # noqa: E402
from .errors import NearfieldError  # noqa: E402
from .filters import PrintModel, SplitFilter, split_filter  # noqa: E402
from .geometry import Grid, PixelMapping, TwoPlaneGeometry, geometric_term  # noqa: E402
from .model import LightFieldModel  # noqa: E402
from .modelfile import load_model, save_model  # noqa: E402

__version__ = "0.1.0"

__all__ = ["BASES", "Basis", "get_basis", "Dataset", "load_dataset", "finite_grid_dual",
           "make_dual", "shift_invariant_dual", "NearfieldError", "PrintModel", "SplitFilter",
           "split_filter", "Grid", "PixelMapping", "TwoPlaneGeometry", "geometric_term",
           "LightFieldModel", "load_model", "save_model", "__version__"]
