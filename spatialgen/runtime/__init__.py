"""Runtime helpers of the generated Python package, kept here as ordinary, linted,
tested modules and copied into every build (``pure.py`` as ``_pure.py``, ``jit.py``
as ``_jit.py``), so that no template holds code."""
