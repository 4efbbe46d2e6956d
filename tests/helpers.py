"""Shared test helpers: small reference problems with analytic solutions."""

from __future__ import annotations

import hashlib
import inspect
import json

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from cvxavoid.api import plan as _real_plan  # bound at import: tests may patch cvxavoid.api.plan
from cvxavoid.convex.planner import resolve_maneuver
from cvxavoid.convex.problem import ChannelQP
from cvxavoid.scenario import InputLimits, Vehicle, Weights, load_scenario
from cvxavoid.transcription.collocation import Transcription
from cvxavoid.transcription.mesh import Mesh, single_interval
from cvxavoid.transcription.model import ChannelModel, channel_model
from cvxavoid.transcription.scaling import channel_scaling

__all__ = ["lq_bvp", "solve_unconstrained", "wide_model", "run_cli", "strict_json", "cached_plan",
           "changed_cached_plans"]

#: Results of :func:`cached_plan`: key -> (scenario, result, fingerprint of the result).
_PLANS: dict[tuple[str, str], tuple] = {}


def _fingerprint(result) -> str:
    """Digest of everything a result reports (its JSON form, trajectory included)."""
    text = json.dumps(result.to_dict(), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def cached_plan(scenario, *, solver: str = "CLARABEL", maneuver: str | None = None,
                side: str | None = None, **options):
    """:func:`cvxavoid.api.plan`, computed once per test session for each distinct input.

    Planning is a deterministic function of the (resolved) scenario, the solver and the other
    options of ``plan``, so a test that only reads a plan can share it with every other test
    that plans the same encounter. The key is the scenario's full file form (``to_dict``, which
    round-trips exactly) after the maneuver / side overrides, the solver and the options that
    differ from ``plan``'s defaults; on a hit the stored scenario must compare equal.

    Shared results must not be changed: ``conftest.py`` compares every cached result's
    fingerprint at the end of the session (:func:`changed_cached_plans`). Never call this from
    a test that patches the planner (a patched result would be served to the others).

    ``scenario`` may be a bundled scenario's name.
    """
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    resolved = resolve_maneuver(scenario, maneuver, side)
    defaults = {k: p.default for k, p in inspect.signature(_real_plan).parameters.items()}
    options = {k: v for k, v in options.items() if k not in defaults or v != defaults[k]}
    key = (json.dumps(resolved.to_dict(), sort_keys=True), solver, json.dumps(options, sort_keys=True))
    if key not in _PLANS:
        result = _real_plan(resolved, solver=solver, **options)
        _PLANS[key] = (resolved, result, _fingerprint(result))
    stored, result, _ = _PLANS[key]
    assert stored == resolved, "cache key collision"
    return result


def changed_cached_plans() -> list[str]:
    """Names of the cached plans whose content changed since they were computed."""
    return [f"{sc.name} ({key[1]})" for key, (sc, res, digest) in _PLANS.items()
            if _fingerprint(res) != digest]


def strict_json(text: str):
    """Parse JSON, rejecting NaN / Infinity (not valid JSON)."""

    def reject(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=reject)


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    """Run ``cvxavoid`` in-process: exit code, stdout, stderr."""
    from cvxavoid import cli

    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def wide_model(channel: str = "vertical") -> ChannelModel:
    """A paper channel with input limits wide enough never to bind."""
    big = (-1e6, 1e6)
    return channel_model(Vehicle(), channel, InputLimits(lateral=big, vertical=big, along_track=big))


def lq_bvp(model: ChannelModel, weights: Weights, x0, horizon: float):
    """Analytic fixed-end LQ solution (x(T) = 0) from expm of the Hamiltonian matrix.

    min 1/2 int (w_dev d^2 + w_in u^2) dt,  x' = A x + B u,  x(0) = x0,  x(T) = 0.
    Pontryagin: lambda' = -Q x - A' lambda, u = -B' lambda / w_in, so z = [x; lambda] obeys
    z' = H z. With x(T) = 0, J = 1/2 lambda(0)' x0 (d/dt (lambda' x) = -(x'Qx + u'Ru)).

    Returns
    -------
    cost : float
    trajectory : callable t -> (x(t), lambda(t), u(t))
    """
    n = model.n_states
    Q = np.zeros((n, n))
    Q[0, 0] = weights.deviation
    H = np.block([[model.A, -model.B @ model.B.T / weights.input], [-Q, -model.A.T]])
    phi = sla.expm(H * horizon)
    x0 = np.asarray(x0, dtype=float)
    lam0 = np.linalg.solve(phi[:n, n:], -phi[:n, :n] @ x0)
    z0 = np.concatenate([x0, lam0])

    def at(t):
        z = np.array([sla.expm(H * ti) @ z0 for ti in np.atleast_1d(t)])
        x, lam = z[:, :n], z[:, n:]
        u = -(lam @ model.B)[:, 0] / weights.input
        return x, lam, u

    return 0.5 * float(lam0 @ x0), at


def solve_unconstrained(
    model: ChannelModel,
    weights: Weights,
    x0,
    mesh: Mesh | None = None,
    horizon: float = 3.0,
    n: int = 12,
    solver: str = "CLARABEL",
):
    """Transcribe and solve the fixed-end LQ problem of :func:`lq_bvp` (no keep-out)."""
    mesh = mesh or single_interval(horizon, n)
    scaling = channel_scaling(model, weights, 1.0)
    tr = Transcription(model, mesh, scaling, x0=np.asarray(x0, float))
    qp = ChannelQP(tr, sp.csr_matrix((0, tr.n_vars)), solver)
    sol = qp.solve(np.zeros(0), np.zeros(0))
    return tr, sol, scaling.unscale_cost(sol.objective)
