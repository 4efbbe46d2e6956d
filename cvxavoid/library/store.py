"""The library on disk: HDF5, chunked by grid cell, with metadata and a content hash.

Layout of a library directory ``DIR``::

    DIR/spec.json           the spec (written first; a resumed build must match it)
    DIR/points/K_I.npz      one finished grid point (written atomically by the build)
    DIR/library.h5          the consolidated library, written atomically *last*: only its
                            presence (with ``complete = True`` and a matching content hash)
                            makes the directory a whole library

``library.h5`` holds datasets ``d``, ``v`` (speeds, half-windows, 2 sides, cells + 1), ``u``,
``dmin``, ``dmax`` (..., cells), chunked one grid point per chunk, plus ``status``, ``cost``,
``planner_cost``, ``asymmetry``, ``min_separation`` (speeds, half-windows, 2), ``cells`` and
``solve_time`` (speeds, half-windows) -- see :func:`cvxavoid.library.point.solve_point` -- and
the attributes
``spec`` (JSON), ``versions`` (JSON: cvxavoid and the numerical packages), ``content_hash``
(SHA-256 of the spec and the trajectory arrays), ``complete``, ``points``, ``points_done``.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
from pathlib import Path
from typing import Any

import numpy as np

from cvxavoid.exceptions import ScenarioError
from cvxavoid.files import atomic_write
from cvxavoid.library.spec import LibrarySpec

__all__ = [
    "LibraryError",
    "ARRAYS",
    "POINT_ARRAYS",
    "spec_path",
    "points_dir",
    "library_path",
    "point_path",
    "write_point",
    "read_point",
    "content_hash",
    "write_library",
    "read_library",
    "library_info",
    "package_versions",
]

#: Per-point arrays (see :func:`cvxavoid.library.point.solve_point`), all stored.
POINT_ARRAYS = ("d", "v", "u", "dmin", "dmax", "status", "cost", "planner_cost", "asymmetry",
                "min_separation", "cells", "solve_time")
#: Arrays that define the library's content (hashed); the rest are diagnostics.
ARRAYS = ("d", "v", "u", "status", "cost")


class LibraryError(ScenarioError):
    """A library cannot serve the request: incomplete, damaged, or built for another vehicle,
    limits, weights or spec. ``field`` names what differs (``vehicle``, ``input_limits``, ...,
    or the directory)."""


def spec_path(root: Path) -> Path:
    """``DIR/spec.json``."""
    return Path(root) / "spec.json"


def points_dir(root: Path) -> Path:
    """``DIR/points``."""
    return Path(root) / "points"


def library_path(root: Path) -> Path:
    """``DIR/library.h5``."""
    return Path(root) / "library.h5"


def point_path(root: Path, k: int, i: int) -> Path:
    """File of grid point ``(k, i)``."""
    return points_dir(root) / f"{k:03d}_{i:03d}.npz"


def write_point(root: Path, k: int, i: int, arrays: dict[str, np.ndarray]) -> None:
    """Write one finished grid point atomically (a kill leaves it absent, never half-written)."""
    buf = io.BytesIO()
    np.savez(buf, **{name: np.asarray(arrays[name]) for name in POINT_ARRAYS})
    atomic_write(point_path(root, k, i), lambda fh: fh.write(buf.getvalue()), binary=True)


def read_point(root: Path, k: int, i: int) -> dict[str, np.ndarray] | None:
    """A finished grid point, or None if it is absent or unreadable."""
    p = point_path(root, k, i)
    if not p.is_file():
        return None
    try:
        with np.load(p) as z:
            return {name: np.array(z[name]) for name in POINT_ARRAYS}
    except Exception:  # noqa: BLE001 - a damaged file is redone, whatever the reason
        return None


def content_hash(spec: LibrarySpec, arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 over the spec's digest and the content arrays (float64, C order)."""
    h = hashlib.sha256(spec.digest().encode())
    for name in ARRAYS:
        h.update(name.encode())
        h.update(np.ascontiguousarray(arrays[name], dtype="<f8").tobytes())
    return h.hexdigest()


def package_versions() -> dict[str, str]:
    """Versions of cvxavoid, Python and the numerical packages the build used."""
    from importlib import metadata

    from cvxavoid._version import __version__

    out = {"cvxavoid": __version__, "python": platform.python_version()}
    for name in ("numpy", "scipy", "cvxpy", "clarabel", "osqp", "numba", "h5py"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def write_library(root: Path, spec: LibrarySpec, arrays: dict[str, np.ndarray],
                  extra: dict[str, Any] | None = None) -> str:
    """Consolidate the grid into ``DIR/library.h5`` (atomically); returns the content hash."""
    import h5py

    digest = content_hash(spec, arrays)
    buf = io.BytesIO()
    with h5py.File(buf, "w") as f:
        for name, a in arrays.items():
            a = np.asarray(a)
            chunks = (1, 1) + a.shape[2:] if a.ndim >= 3 else None
            f.create_dataset(name, data=a, chunks=chunks)
        f.attrs["spec"] = json.dumps(spec.to_dict(), sort_keys=True)
        f.attrs["versions"] = json.dumps(package_versions(), sort_keys=True)
        f.attrs["content_hash"] = digest
        f.attrs["complete"] = True
        f.attrs["points"] = len(spec.points)
        f.attrs["points_done"] = len(spec.points)
        f.attrs["format"] = "cvxavoid-library-1"
        for key, val in (extra or {}).items():
            f.attrs[key] = json.dumps(val)
    atomic_write(library_path(root), lambda fh: fh.write(buf.getvalue()), binary=True)
    return digest


def read_library(root: str | os.PathLike[str]) -> tuple[LibrarySpec, dict[str, np.ndarray], dict]:
    """Open a *complete* library: spec, arrays, attributes. A partial build, a damaged file or a
    content hash that does not match raises :class:`LibraryError` naming the directory."""
    import h5py

    root = Path(root)
    where = str(root)
    path = library_path(root)
    if not path.is_file():
        if spec_path(root).is_file():
            info = library_info(root)
            raise LibraryError(
                where, f"incomplete library: {info['points_done']} of {info['points']} grid points "
                "built; run the same build command again to finish it")
        raise LibraryError(where, "not a library directory (no library.h5 / spec.json)")
    try:
        with h5py.File(path, "r") as f:
            attrs = {k: f.attrs[k] for k in f.attrs}
            arrays = {k: np.array(f[k]) for k in f}
    except OSError as e:
        raise LibraryError(where, f"cannot read library.h5: {e}") from None
    if not bool(attrs.get("complete", False)):
        raise LibraryError(where, "library.h5 is not marked complete")
    spec = LibrarySpec.from_dict(json.loads(attrs["spec"]))
    if content_hash(spec, arrays) != attrs.get("content_hash"):
        raise LibraryError(where, "content hash mismatch: library.h5 is damaged or was modified")
    return spec, arrays, attrs


def library_info(root: str | os.PathLike[str]) -> dict[str, Any]:
    """``complete``, ``points``, ``points_done``, ``spec`` (and, when complete, the content hash,
    package versions, costs and solve statistics)."""
    import h5py

    root = Path(root)
    path = library_path(root)
    if path.is_file():
        with h5py.File(path, "r") as f:
            status = np.array(f["status"])
            out = {
                "complete": bool(f.attrs.get("complete", False)),
                "points": int(f.attrs["points"]),
                "points_done": int(f.attrs["points_done"]),
                "spec": json.loads(f.attrs["spec"]),
                "content_hash": str(f.attrs["content_hash"]),
                "versions": json.loads(f.attrs["versions"]),
                "sides_optimal": int(np.sum(status == 1)),
                "sides_infeasible": int(np.sum(status == 0)),
                "sides_failed": int(np.sum(status < 0)),
                "max_asymmetry": float(np.max(np.array(f["asymmetry"]))),
                "grid_solve_time": float(np.sum(np.array(f["solve_time"]))),
            }
            for key in ("build",):
                if key in f.attrs:
                    out[key] = json.loads(f.attrs[key])
        return out
    if not spec_path(root).is_file():
        raise LibraryError(str(root), "not a library directory (no library.h5 / spec.json)")
    spec = LibrarySpec.from_dict(json.loads(spec_path(root).read_text(encoding="utf-8")))
    done = sum(read_point(root, k, i) is not None for k, i in spec.points)
    return {"complete": False, "points": len(spec.points), "points_done": done,
            "spec": spec.to_dict()}
