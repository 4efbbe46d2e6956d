"""Offline trajectory library and verified online queries (the paper's Simulation II).

- :mod:`~cvxavoid.library.spec` -- what a library spans (derivation in its docstring), the spec,
  presets, library coordinates;
- :mod:`~cvxavoid.library.point` -- one grid point: certified solves, exact ZOH representation;
- :mod:`~cvxavoid.library.build` -- the resumable build on a ``concurrent.futures`` executor;
- :mod:`~cvxavoid.library.store` -- the HDF5 file, metadata, content hash;
- :mod:`~cvxavoid.library.kernel` -- the query's compiled hot path (interpolate, restore, verify);
- :mod:`~cvxavoid.library.library` -- :class:`Library` and its results.
"""

from cvxavoid.library.build import build_library
from cvxavoid.library.library import Library, LibraryPlan
from cvxavoid.library.spec import PRESETS, LibrarySpec, library_coordinates, preset
from cvxavoid.library.store import LibraryError, library_info

__all__ = ["Library", "LibraryPlan", "LibrarySpec", "LibraryError", "PRESETS", "preset",
           "build_library", "library_info", "library_coordinates"]
