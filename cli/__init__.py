"""ShapeSense: six strain readings in, the 3-D shape of the patch out.

This folder is the root of the ``shapesense`` package; the other top-level folders
map to its subpackages (``shapesense.host``, ``shapesense.models``, ``shapesense.sim``,
``shapesense.calibration``), see pyproject.toml.
"""

__version__ = "0.1.0"
