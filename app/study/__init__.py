"""``nearfield study CONFIG -o DIR``: what accuracy costs in time (DESIGN §10).

A *study* runs the whole pipeline — simulate-acquire → process → evaluate on the truth
planes → render the room scene — over a set of *points* (choices of acquisition, model
and rendering) for one or more synthetic sources, and writes a report.

Points. The full factorial of every choice is far too big, so a study is

* a **base point** per source (the source's preset plus ``[base]``), and
* **one-axis-at-a-time sweeps**: each ``[[axes]]`` entry lists values; every value gives
  the base point with that one choice changed (the value equal to the base is the base
  point itself, not a duplicate), and optionally
* **small explicit products**: ``[[products]] axes = ["grid", "storage"]`` adds every
  combination of the values of the named axes (on top of the base).

Axis values are tables with any of: ``set`` (acquisition overrides, the ``--set`` syntax of
simulate-acquire), ``config`` (another preset — one path or a table {source name: path},
e.g. setup A vs B; a source the table does not name skips the value), ``grid = "NUxNV"``
(the grid density; the spacing keeps both the span of the grid centres — the evaluated
region keeps full partition of unity — and the reach of the supports — the grid still
covers the source — of the source's config: :func:`grid_spacing`), ``resolution = N``
(N × N sensor pixels (A) or M cells (B) with the sensor/screen extent kept), ``model``
(exact | shift_invariant), ``storage`` (float32 | float16 | srgbe) and ``render`` (backend,
spp, integrator, max_depth, gl options).

Per point: simulated acquisition time (the images; the truth planes are timed apart),
processing time (incl. the storage codec), render time of the room scene (each wall clock,
and beside it the process CPU time of the same span — every thread plus child processes,
:func:`cpu_seconds` — which a shared machine's other load does not inflate; a journal from
before CPU times were recorded still loads, its CPU figures blank), the relative L2
error ‖E_model − E_true‖/‖E_true‖ on every evaluation plane, the error of the
shift-invariant model against the exact one on the same planes (the seed's "≤ 8 %"), and the
relative L2 error of the room rendered with the model against the room rendered with the
true source at equal settings (integrator, depth, resolution; the truth render at
``room.truth_spp`` in two independently seeded halves, computed once per source and setting
and reused; their difference gives its noise).

Every point of a source is judged on the *same* truth planes: the z values and half-widths
are pinned to those of the source's base configuration (the simulator's default half-width
depends on the grid).

Caching and resume. A point whose resolved acquisition config equals another's reuses its
dataset; equal (dataset, model kind, storage) reuse the model. ``DIR/journal.json``
(rewritten atomically after every step) records finished acquisitions, models, truth
renders and points; rerunning the same command skips them, and an interrupted simulation
resumes image by image (simulate-acquire's own journal).

Rendering back ends are pluggable (:class:`nearfield.render.backends.RenderBackend`): ``mitsuba`` (always) and
``gl`` (the GPU renderer, when :mod:`nearfield.render.gl.renderer` is importable; GL points
are skipped with the reason in the report otherwise, and redone by a later rerun).

Output: ``report.md`` (tables, the seed's claims, plots as PNG), ``points.csv``,
``planes.csv``, ``results.json`` and ``study.toml`` (the resolved study config).
"""
from __future__ import annotations

from nearfield.render.backends import GLBackend, MitsubaBackend, RenderBackend, cpu_seconds

from .config import (BACKENDS, JOURNAL, RESULTS, MODEL_CHOICES, SI_BOUND, STORAGES, Axis, AxisValue, Choice,
                     GLConfig, Product, RenderChoice, RoomConfig, SourceSpec, StudyConfig, load_study,
                     parse_study)
from .points import (Point, acquisition_key, expand, grid_overrides, grid_spacing, pinned_evaluation,
                     resolution_overrides, resolve_acquisition, truth_half_widths)
from .report import write_report
from .results import PLANE_COLUMNS, POINT_COLUMNS, pareto_front
from .runner import StudyRunner, images_done_time, resumed_times, run_study

__all__ = ["StudyConfig", "SourceSpec", "RenderChoice", "AxisValue", "Axis", "Product", "RoomConfig",
           "GLConfig", "Choice", "Point", "load_study", "parse_study", "expand", "run_study",
           "StudyRunner", "pareto_front", "write_report", "RenderBackend", "MitsubaBackend", "GLBackend",
           "STORAGES", "MODEL_CHOICES", "SI_BOUND", "BACKENDS", "JOURNAL", "RESULTS", "POINT_COLUMNS",
           "PLANE_COLUMNS", "cpu_seconds", "acquisition_key", "grid_overrides", "grid_spacing",
           "pinned_evaluation", "resolution_overrides", "resolve_acquisition", "truth_half_widths",
           "images_done_time", "resumed_times"]
