"""nearfield.render — see DESIGN §2.

Importing the package registers the light-field emitter plugin ``nearfield_lightfield``
(:mod:`nearfield.render.emitter`) with every Mitsuba variant that
:func:`nearfield.backend.import_mitsuba` sets, so scene dicts and XML can name it.
"""
from nearfield.backend import on_variant

from .emitter import register_if_supported

on_variant(register_if_supported)
