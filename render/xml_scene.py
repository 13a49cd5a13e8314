"""Mitsuba 3 XML scenes lit by a light-field model (``nearfield render --scene FILE.xml``,
:func:`nearfield.mitsuba.load_scene`).

An existing scene file is loaded by Mitsuba itself (``mi.load_file``: includes, ``$param``
defaults, relative paths, every plugin) and rebuilt as a scene dict of the loaded objects
(:func:`xml_scene_dict`), in which the model — the ``rectangle`` + ``nearfield_lightfield``
fragment of :func:`nearfield.render.emitter.emitter_dict`, with a black BSDF as its
housing — replaces the emitter whose ``id`` is given (an emitter attached to a shape takes
its shape with it: the lamp's geometry goes with its light), or is added when no id is given.

The model's pose (model frame → world, applied after the model's own pose; rigid):

* ``to_world`` when given (a 4×4 array; the command line's ``--to-world`` or
  ``--position`` / ``--look-at`` / ``--up``);
* else the replaced emitter's own frame when it is a light at a point (``point``, ``spot``,
  ``projector``: Mitsuba's ``world_transform()``, whose +z is a spot's or projector's beam
  axis, the model's main emission axis);
* else a :class:`~nearfield.errors.ConfigError`: an area light or an environment has no
  frame a model could take.

The scene's sensor 0 gives the image (its film's size); the integrator is the scene's own
unless the caller gives one (the command line always does: ``--integrator``,
``--max-depth``). Object ids of the file are kept as the dict's keys where they are plain
names. Errors are one line naming the file: no such file, no sensor, an unknown emitter
id (with the ids there are), a library error of a plugin (re-raised as itself).
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from nearfield import errors
from nearfield.errors import ConfigError, NearfieldError
from nearfield.mitsuba_emitter import black_bsdf, load_scene_dict

from .emitter import check_scene, emitter_dict

__all__ = ["XmlScene", "is_xml_scene", "load_xml", "xml_scene_dict", "load_checked", "film_size",
           "reraise_plugin_error"]

#: a dict key Mitsuba's load_dict takes as an object name
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")
#: a library error in the text of Mitsuba's plugin-construction RuntimeError (its last line)
_WRAPPED = re.compile(r"^(?:[\w.]+\.)?(ConfigError|FormatError|NumericalError|BackendError|CodecError): (.+)$")


@dataclass(frozen=True)
class XmlScene:
    """A Mitsuba XML scene to light with a model: ``path`` (the ``.xml`` file),
    ``emitter_id`` (the emitter the model replaces; None: the model is added), ``to_world``
    (the model's rigid 4×4 pose, None: the replaced emitter's, see the module docstring),
    ``parameters`` (``$name`` substitutions of the file, name → string)."""

    path: Path
    emitter_id: str | None = None
    to_world: np.ndarray | None = None
    parameters: dict = field(default_factory=dict)


def is_xml_scene(path) -> bool:
    """Whether ``path`` names a Mitsuba XML scene (by its ``.xml`` suffix)."""
    return Path(path).suffix.lower() == ".xml"


def reraise_plugin_error(e: RuntimeError) -> None:
    """Re-raise the library error that Mitsuba's parser wrapped in ``e`` (a plugin
    constructor's :class:`NearfieldError`, the text's last ``XxxError: message`` line) as
    itself, one line; return when there is none."""
    for line in reversed(str(e).splitlines()):
        m = _WRAPPED.match(line.strip())
        if m:
            raise getattr(errors, m.group(1))(m.group(2)) from None


def load_xml(mi, source, parameters=None):
    """The loaded scene of an XML file (a path: ``mi.load_file``) or of XML text (a string
    starting with ``<``: ``mi.load_string``), ``parameters`` its ``$name`` substitutions;
    a plugin's library error one line (:func:`reraise_plugin_error`), Mitsuba's own errors
    one line naming the file."""
    params = {str(k): str(v) for k, v in (parameters or {}).items()}
    text = source if isinstance(source, str) and source.lstrip().startswith("<") else None
    where = "<string>" if text is not None else str(source)
    if text is None and not Path(source).is_file():
        raise ConfigError(f"{source}: Mitsuba scene file not found")
    try:
        if text is not None:
            return mi.load_string(text, **params)
        return mi.load_file(str(source), **params)
    except RuntimeError as e:
        reraise_plugin_error(e)
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ConfigError(f"{where}: Mitsuba cannot load it: {first}") from None


def _matrix(transform) -> np.ndarray:
    return np.array(transform.matrix, np.float64).reshape(4, 4)


def _rigid(M: np.ndarray) -> bool:
    R = M[:3, :3]
    return bool(np.allclose(R.T @ R, np.eye(3), atol=1e-5) and np.linalg.det(R) > 0
                and np.allclose(M[3], [0, 0, 0, 1]))


def _key(obj, used: set, kind: str) -> str:
    name = obj.id() if hasattr(obj, "id") else ""
    if not name or not _NAME.match(name) or name in used or name in ("type", "integrator"):
        k = 0
        while f"{kind}_{k:03d}" in used:
            k += 1
        name = f"{kind}_{k:03d}"
    used.add(name)
    return name


def xml_scene_dict(mi, scene: XmlScene, model=None, *, integrator: dict | None = None,
                   loaded=None) -> dict:
    """The scene dict of the XML file ``scene.path`` (already loaded: ``loaded``) with the
    ``model`` (a :class:`~nearfield.model.LightFieldModel` or a model file; None: the file
    as it is) in place of ``scene.emitter_id`` or added; ``integrator``: a scene-dict
    integrator entry replacing the file's (see the module docstring)."""
    path = Path(scene.path)
    s = loaded if loaded is not None else load_xml(mi, path, scene.parameters)
    if not s.sensors():
        raise ConfigError(f"{path}: the scene has no sensor to render from")
    emitters = list(s.emitters())
    replaced = None
    if scene.emitter_id is not None:
        found = [e for e in emitters if e.id() == scene.emitter_id]
        if not found:
            ids = sorted({e.id() for e in emitters if e.id()})
            raise ConfigError(f"{path}: no emitter with id {scene.emitter_id!r} "
                              f"(emitter ids there: {', '.join(ids) if ids else 'none'})")
        replaced = found[0]
    d: dict = {"type": "scene"}
    used: set = set()
    if integrator is not None:
        d["integrator"] = integrator
    elif s.integrator() is not None:
        d["integrator"] = s.integrator()
    d[_key(s.sensors()[0], used, "sensor")] = s.sensors()[0]
    drop_shape = replaced.get_shape() if replaced is not None else None
    for sh in s.shapes():
        if drop_shape is not None and sh.ptr == drop_shape.ptr:
            continue
        d[_key(sh, used, "shape")] = sh
    for e in emitters:
        if e.get_shape() is None and (replaced is None or e.ptr != replaced.ptr):
            d[_key(e, used, "emitter")] = e
    if model is None:
        return d
    frag = emitter_dict(model, to_world=_pose(mi, path, scene, replaced), mi=mi)
    frag["bsdf"] = black_bsdf()
    name = "nearfield_light"
    while name in used:
        name += "_"
    d[name] = frag
    return d


def _pose(mi, path: Path, scene: XmlScene, replaced) -> np.ndarray:
    """The model's pose (see the module docstring)."""
    if scene.to_world is not None:
        M = np.asarray(scene.to_world, np.float64)
        if M.shape != (4, 4) or not _rigid(M):
            raise ConfigError(f"{path}: the model's to_world must be a rigid 4×4 transform "
                              "(rotation + translation)")
        return M
    if replaced is None:
        raise ConfigError(f"{path}: the model is added to the scene: give its pose "
                          "(--to-world, or --position and --look-at)")
    point_light = bool(int(replaced.flags()) & int(mi.EmitterFlags.DeltaPosition))
    if not point_light:
        raise ConfigError(f"{path}: emitter {replaced.id()!r} ({replaced.class_name()}) is no light at a point: "
                          "give the model's pose (--to-world, or --position and --look-at)")
    M = _matrix(replaced.world_transform())
    if not _rigid(M):
        raise ConfigError(f"{path}: emitter {replaced.id()!r} has a scaled or sheared to_world: give the "
                          "model's pose (--to-world, or --position and --look-at)")
    return M


def load_checked(mi, scene_dict: dict):
    """``mi.load_dict`` of a scene dict, a plugin's library error one line
    (:func:`~nearfield.mitsuba_emitter.load_scene_dict`), every light-field emitter
    checked against its rectangle (:func:`~nearfield.render.emitter.check_scene`)."""
    try:
        loaded = load_scene_dict(mi, scene_dict)
    except NearfieldError:
        raise
    except RuntimeError as e:
        reraise_plugin_error(e)
        raise
    check_scene(loaded)
    return loaded


def film_size(loaded) -> tuple[int, int]:
    """(width, height) of the loaded scene's sensor 0 film [pixels]."""
    w, h = loaded.sensors()[0].film().size()
    return int(w), int(h)
