# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 1. Why the one-sided problem is convex
#
# The keep-out constraint (5) of the paper, ``|p(t) - q(t)| >= r``, says that the own UAV stays
# *outside* a ball: a nonconvex set. The paper's way out (section "Existence of the Global
# Optimal Solutions") is the **one-sided restriction**: the UAV deviates along one axis only
# (here: lateral, ``d(t)`` to the left of the route), and passes the intruder on a fixed side.
# Then, at every time ``t`` in the keep-out window, the constraint is the *linear* bound
#
# * ``d(t) >= c(t) + rho(t)`` (pass on the left), or ``d(t) <= c(t) - rho(t)`` (right),
#
# with ``c`` the intruder's lateral coordinate and ``rho = sqrt(r^2 - s^2)`` the half-width of
# the ball's slice (``s`` its distance in the other two axes). With the LG transcription
# (linear equations), the input limits (linear bounds) and the quadratic cost, each side is a
# convex **QP**. This notebook checks each ingredient numerically on the near head-on
# encounter: CVXPY's own certificates, the Hessian, the linear bound, and a picture of the
# keep-out as the union of two convex sets.

# %%
import os
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402

from cvxavoid.convex.bounds import side_bounds  # noqa: E402
from cvxavoid.convex.planner import Planner  # noqa: E402
from cvxavoid.convex.problem import UNBOUNDED  # noqa: E402
from cvxavoid.encounter.analysis import analyze  # noqa: E402
from cvxavoid.scenario import load_scenario  # noqa: E402

FIG_DIR = os.environ.get("CVXAVOID_FIGURES") or tempfile.mkdtemp(prefix="cvxavoid-nb01-")
scenario = load_scenario("near_head_on")
r = scenario.safety_distance
print(scenario.name, "- safety distance", r, "m; figures in", FIG_DIR)

# %% [markdown]
# ## CVXPY's certificates: DCP, DPP, QP
#
# The planner builds one parametric problem per mesh; the keep-out bounds are CVXPY
# `Parameter`s (``lo <= E z <= hi``), so every side and every new encounter re-solves the same
# canonicalized problem. CVXPY verifies the convexity *by construction* (disciplined convex
# programming): a convex quadratic objective, affine equality and inequality constraints.

# %%
planners = {side: Planner(scenario, side=side) for side in ("left", "right")}
results = {side: p.solve() for side, p in planners.items()}
qp = planners["right"].qp.problem
certs = {
    "is_dcp": qp.is_dcp(),
    "is_dcp(dpp=True)": qp.is_dcp(dpp=True),
    "is_qp": qp.is_qp(),
    "objective curvature": qp.objective.expr.curvature,
    "constraints affine": all(arg.is_affine() for c in qp.constraints for arg in c.args),
    "parameters": [p.shape for p in qp.parameters()],
}
for k, v in certs.items():
    print(f"{k:22s} {v}")
assert qp.is_dcp() and qp.is_dcp(dpp=True) and qp.is_qp()
assert certs["objective curvature"] == "CONVEX" and certs["constraints affine"]
for side, res in results.items():
    print(f"{side:5s}: {res.status}, J = {res.cost:10.2f}, min separation {res.min_separation:.4f} m")
    assert res.ok

# %% [markdown]
# ## The Hessian
#
# The objective is ``1/2 z' P z`` (Gauss quadrature of ``w_dev d^2 + w_in u^2``, scaled). ``P``
# is diagonal with non-negative entries: positive semidefinite. It is singular on the full
# variable space (the attitude states are not penalized), but on the affine set of the LG
# equations ``A_eq z = b_eq`` every direction changes the deviation or the input, so the
# *reduced* Hessian ``Z' P Z`` (``Z`` an orthonormal null-space basis of ``A_eq``) is positive
# definite: the QP is strictly convex and its optimum unique.

# %%
tr = planners["right"].transcription
P = tr.cost_matrix().toarray()
eig_full = np.linalg.eigvalsh(P)
Z = sla.null_space(tr.A_eq.toarray())
eig_red = np.linalg.eigvalsh(Z.T @ P @ Z)
print(f"P: {P.shape[0]} eigenvalues in [{eig_full.min():.3g}, {eig_full.max():.3g}], "
      f"{np.sum(eig_full <= 1e-14)} zero")
print(f"Z'PZ on the {Z.shape[1]}-dimensional feasible affine set: eigenvalues in "
      f"[{eig_red.min():.3g}, {eig_red.max():.3g}], condition {eig_red.max() / eig_red.min():.3g}")
assert eig_full.min() >= -1e-12
assert eig_red.min() > 0

fig, ax = plt.subplots(figsize=(6, 3))
ax.semilogy(np.sort(eig_red), ".", label="reduced Hessian Z'PZ")
ax.semilogy(np.sort(eig_full[eig_full > 1e-14]), ".", alpha=0.4, label="P (nonzero eigenvalues)")
ax.set_xlabel("index")
ax.set_ylabel("eigenvalue")
ax.legend()
ax.set_title("all eigenvalues >= 0; reduced ones > 0")
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "hessian.png"), dpi=100)

# %% [markdown]
# ## The keep-out bound is linear in the decision variables
#
# At the sample times ``t_j`` the deviation is ``E z`` (LG interpolation rows) and a side is
# ``E z >= b+`` or ``E z <= b-`` with ``b+- = c +- rho`` (plus a small compensation for the
# curvature of ``rho`` between samples, :mod:`cvxavoid.convex.bounds`). The map ``z -> E z - b`` is
# affine: it commutes with convex combinations exactly.

# %%
enc = analyze(scenario, 1)
ko = enc.keepouts[0]
pl = planners["right"]
t = pl.disc.sample_t
E = pl.disc.sample_rows(pl.transcription)
scale = pl.scaling.state_scale[0]
_, hi_r = side_bounds(enc.keepouts, {0: -1}, t, UNBOUNDED * r)
z_r = pl.qp.z.value.copy()  # the right-side optimum (scaled)
rng = np.random.default_rng(0)
z_a, z_b = rng.normal(size=tr.n_vars), rng.normal(size=tr.n_vars)
alpha = 0.3


def g(z):
    return scale * (E @ z) - hi_r  # right side: g(z) <= 0


assert np.allclose(g(alpha * z_a + (1 - alpha) * z_b), alpha * g(z_a) + (1 - alpha) * g(z_b))
inside = hi_r < UNBOUNDED * r / 2
print(f"right side: {inside.sum()} bounded samples, largest violation of the optimum "
      f"{np.max(g(z_r)[inside]):.2e} m (<= 0)")
assert np.max(g(z_r)[inside]) <= 1e-6

# %% [markdown]
# ## The keep-out as the union of two convex sets
#
# On each side the feasible trajectories form a convex set (an intersection of half-spaces):
# any mixture of two right-passing trajectories passes on the right. The two sides together
# are not convex: the average of the left and the right optimum goes straight through the
# intruder. Below, (1) the keep-out in the ``(t, d)`` plane with both optima and their
# average, and (2) the slice through two sample times inside the window: the feasible set of
# ``(d(t_1), d(t_2))`` is four convex quadrant corners; the one-sided sets are the two
# "same side" corners (the "switching" corners are excluded by continuity: notebook 2).

# %%
tt = np.linspace(ko.t_in - 6, ko.t_out + 6, 2000)
dev_r = results["right"].deviation_at(tt)[:, 1]
dev_l = results["left"].deviation_at(tt)[:, 1]
mid = 0.5 * (dev_r + dev_l)
c, rho = ko.center(tt), ko.half_width(tt)
win = (tt >= ko.t_in) & (tt <= ko.t_out)
# mixtures on one side stay clear; the mixture of the two sides does not
for w in (0.0, 0.25, 0.5, 0.75, 1.0):
    other = results["right"].deviation_at(tt)[:, 1] * 1.15  # a second right-passing path
    mix = w * dev_r + (1 - w) * other
    assert np.all(mix[win] <= (c - rho)[win] + 1e-6)
gap_mid = np.abs(mid - c) - rho
print(f"average of the left and right optima: deepest point {-gap_mid[win].min():.2f} m inside the keep-out")
assert gap_mid[win].min() < -0.5 * r

fig, axes = plt.subplots(1, 2, figsize=(11, 4))
ax = axes[0]
ax.fill_between(tt[win], (c - rho)[win], (c + rho)[win], color="tab:red", alpha=0.3, label="keep-out")
ax.plot(tt, dev_l, label=f"left optimum, J = {results['left'].cost:.0f}")
ax.plot(tt, dev_r, label=f"right optimum, J = {results['right'].cost:.0f}")
ax.plot(tt, mid, "k--", label="their average (infeasible)")
ax.set_xlabel("t (s)")
ax.set_ylabel("lateral deviation d (m)")
ax.legend(fontsize=8)
ax.set_title("each side: a linear bound on d(t)")
ax = axes[1]
j1 = np.searchsorted(tt, ko.t_in + 0.3 * (ko.t_out - ko.t_in))
j2 = np.searchsorted(tt, 0.5 * (ko.t_in + ko.t_out))
b1m, b1p, b2m, b2p = c[j1] - rho[j1], c[j1] + rho[j1], c[j2] - rho[j2], c[j2] + rho[j2]
L = 40
for (x0, x1), (y0, y1), col, lab in [
    ((b1p, L), (b2p, L), "tab:blue", "left (convex)"),
    ((-L, b1m), (-L, b2m), "tab:orange", "right (convex)"),
    ((b1p, L), (-L, b2m), "0.8", "switching sides"),
    ((-L, b1m), (b2p, L), "0.8", None),
]:
    ax.fill_between([x0, x1], [y0, y0], [y1, y1], color=col, alpha=0.5, label=lab)
ax.plot(dev_l[j1], dev_l[j2], "o", color="tab:blue")
ax.plot(dev_r[j1], dev_r[j2], "o", color="tab:orange")
ax.plot(mid[j1], mid[j2], "kx", ms=10, label="average of the optima")
ax.set_xlabel(f"d(t1 = {tt[j1]:.2f} s) (m)")
ax.set_ylabel(f"d(t2 = {tt[j2]:.2f} s) (m)")
ax.set_xlim(-L, L)
ax.set_ylim(-L, L)
ax.legend(fontsize=8, loc="center right")
ax.set_title("feasible set at two samples: a union of convex corners")
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "union_of_convex_sets.png"), dpi=100)
plt.close("all")
print(f"figures in {FIG_DIR}:", sorted(os.listdir(FIG_DIR)))
