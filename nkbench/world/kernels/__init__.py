"""Compiled inner loops of the renderer and the assistant's reference queries (numba).

Only arithmetic that gives numpy's bits runs here: float32/float64 products, sums and
quotients in the numpy formulation's order and dtypes, sqrt, integer index arithmetic,
comparisons, table lookups, and the float64 sin, cos, hypot and floor numpy also takes from
libm. numpy's vectorised arctan2, tanh and float32 log, log2, sin and cos differ from libm's
in the last bit, so those stay in numpy (the renderer calls them on flat arrays between the
compiled passes). tests/world/test_render_oracle.py checks the renderer's passes against
the whole-array numpy formulation, bit for bit.

The loops live in one module per pass or query: ``depth`` (the depth rays' marching),
``views`` (the object, landmark and target channels), ``place`` (the place channels),
``noise`` (the counter-keyed noise), ``lookahead`` (the assistant's reference look-ahead),
``collision`` (the point collision test); ``numpy_scalars`` holds numpy's scalar ``maximum`` / ``minimum`` / ``clip``
they share. Import the module you need: each compiles (and caches, ``cache=True``) its own
loops. numba's cache of a loop is keyed on its own file only: after editing
``numpy_scalars``, touch ``depth.py`` and ``views.py`` (or clear their ``__pycache__``) so
their cached loops recompile with it.
"""
