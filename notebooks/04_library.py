# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 4. The offline library: the paper's Simulation II, Figs. 8-12
#
# Normalized coordinates (the paper's Section 3): ``|v_r| = 1`` m/s, ``r_n = 5`` (so r = 5 m),
# vertical maneuver, Table 2 vehicle and limits (thrust deviation in [-m g, 0.5 m g]), horizon
# ``2 D_n cos(alpha)`` symmetric about the closest approach. Figs. 8-11 are direct certified solves
# (``cvxavoid.plan``); Fig. 12 flies Simulation I's encounter from a small library
# (``cvxavoid.library``) and compares it with the paper's own recipe. Every claim is asserted.

# %%
import math
import os
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cvxavoid import load_scenario, plan  # noqa: E402
from cvxavoid.library import Library, LibrarySpec, build_library  # noqa: E402
from cvxavoid.library.spec import normalized_encounter  # noqa: E402

FIG_DIR = os.environ.get("CVXAVOID_FIGURES") or tempfile.mkdtemp(prefix="cvxavoid-nb04-")
SPEC = LibrarySpec()  # the simulation2 preset's vehicle, limits, weights, r_n = 5 s
MG = SPEC.vehicle.weight
print("figures in", FIG_DIR)


def up(res, t):
    return res.deviation_at(t)[:, 2]


# %% [markdown]
# ## Figs. 8 and 9: the D_n sweep at alpha = 0
# The optimum needs only the keep-out window (10 s at alpha = 0) and the maneuver's decay
# (~1/1.15 s): beyond D_n ~ 8 the cost no longer changes (846), and D_n only adds straight
# route. At D_n = 5.5 the maneuver is squeezed and the input approaches -m g (the paper's
# Fig. 9: "approaching its saturation"); the independent fine-grid reference
# (cvxavoid.evidence.reference) gives J = 866.65 with the input down to -0.915 m g there.

# %%
DNS = [15, 14, 13, 12, 10, 9, 8, 7, 6, 5.5]
sweep = {dn: plan(normalized_encounter(SPEC, 1.0, dn, 0.0)) for dn in DNS}
fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 6))
for dn, res in sweep.items():
    t = np.linspace(0, 2 * dn, 801)
    ax.plot(t - dn, up(res, t), label=f"D_n={dn:g} (J={res.cost:.0f})")
    if dn in (15, 8, 5.5):
        bx.plot(t - dn, res.control_at(t) if hasattr(res, "control_at") else
                np.interp(t, res.t, res.control[:, 0]), label=f"D_n={dn:g}")
ax.set(xlabel="t - t_cpa (s)", ylabel="vertical deviation (m)", title="Fig. 8")
ax.legend(fontsize=6, ncol=2)
bx.axhline(-MG, ls=":", c="k")
bx.axhline(0.5 * MG, ls=":", c="k")
bx.set(xlabel="t - t_cpa (s)", ylabel="U1 - m g (N)", title="Fig. 9")
bx.legend(fontsize=7)
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "fig8_fig9_distance_sweep.png"), dpi=110)
costs = {dn: r.cost for dn, r in sweep.items()}
print({dn: round(c, 2) for dn, c in costs.items()})
assert all(r.ok for r in sweep.values())
# equal to the planner's mesh accuracy (~1e-3, README "Accuracy"; the vertical channel is not
# monotone in the mesh)
assert all(abs(costs[dn] / costs[15] - 1) < 2e-3 for dn in (14, 13, 12, 10, 9, 8))
assert costs[5.5] > 1.02 * costs[15]
assert min(sweep[5.5].control[:, 0]) < -0.9 * MG  # close to saturation (reference: -0.915 m g)
assert min(sweep[15].control[:, 0]) > -0.5 * MG  # far from it

# %% [markdown]
# ## Figs. 10 and 11: the alpha sweep at D_n = 15 and the trajectory surface
# As alpha grows the miss distance ``b_n = D_n sin(alpha)`` grows, the keep-out half-window
# ``w = sqrt(r_n^2 - b_n^2)`` shrinks and so does the deviation; at ``arcsin(r_n / D_n)`` the route
# grazes the keep-out and stays straight.

# %%
DN = 15.0
amax = math.asin(SPEC.normalized_safety / DN)
alphas = np.linspace(0.0, amax, 10)
asweep = [plan(normalized_encounter(SPEC, 1.0, DN, a)) for a in alphas]
fig = plt.figure(figsize=(11, 4))
ax = fig.add_subplot(1, 2, 1)
surface = []
for a, res in zip(alphas, asweep, strict=True):
    tc = DN * math.cos(a)
    tau = np.linspace(-12.0, 12.0, 481)
    dev = up(res, tc + tau)
    surface.append(dev)
    ax.plot(tau, dev, label=f"{math.degrees(a):.2f} deg")
ax.set(xlabel="t - t_cpa (s)", ylabel="deviation (m)", title="Fig. 10 (D_n = 15)")
ax.legend(fontsize=6)
bx = fig.add_subplot(1, 2, 2, projection="3d")
T, A = np.meshgrid(tau, np.degrees(alphas))
bx.plot_surface(T, A, np.array(surface), cmap="viridis")
bx.set(xlabel="t - t_cpa (s)", ylabel="alpha (deg)", zlabel="deviation (m)", title="Fig. 11")
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "fig10_fig11_alpha_sweep.png"), dpi=110)
peaks = [np.max(np.abs(s)) for s in surface]
print("peak deviations", np.round(peaks, 3))
assert all(r.ok for r in asweep)
assert all(p1 > p2 for p1, p2 in zip(peaks[:-1], peaks[1:], strict=True))  # decreasing in alpha
assert peaks[-1] < 1e-6 and not asweep[-1].conflict  # tangent: the planned route
assert all(r.min_separation >= r.scenario.safety_distance * (1 - 1e-4) for r in asweep)

# %% [markdown]
# ## Fig. 12: Simulation I from the library
# Simulation I (|v_r| = 5.00066 m/s with its 3.536 m/s speeds, r = 25 m: r_n = 4.99934 s, within
# the library's tolerance below r_n = 5, so it is served, planned for its own r -- the keep-out
# depends on r_n only through w -- and verified for 25 m; D_n = 30, alpha = 8.13 deg, closest
# approach 21.2 m), here with the vertical maneuver. Its miss distance is
# ``b_n = 30 sin(8.13 deg) = 4.24`` s. The library maps it by
# ``w = sqrt(r_n^2 - b_n^2) = 2.65`` s and extends the maneuver with straight route to the
# horizon. The paper instead interpolates the D_n = 15 trajectories at alpha = 6.49 and 8.65 deg:
# at D_n = 15 those angles mean b_n = 1.70 and 2.26, a different (much harder) encounter -- its
# plan is safe but deviates 1.7 times as far. A small library (two speeds around 5 m/s, w step
# 0.5 s) keeps this notebook quick; the preset is `cvxavoid library build --preset simulation2`.

# %%
spec = LibrarySpec(speeds=(4.0, 6.0), half_windows=tuple(np.linspace(0.0, 5.0, 11)), name="nb04")
root = os.path.join(tempfile.mkdtemp(prefix="cvxavoid-nb04-lib-"), "lib")
build_library(spec, root, workers=2, progress=False)
lib = Library.open(root)
sim1 = load_scenario("simulation1").replace(maneuver="vertical")
lib.query(sim1)  # the first query compiles the kernel (Numba, cached on disk)
q = lib.query(sim1)
direct = plan(sim1)
print(q.summary())
print(f"library J = {q.cost:.2f}, direct certified J = {direct.cost:.2f} "
      f"({q.cost / direct.cost - 1:+.2%}); coordinates {q.library}")

t = np.linspace(0.0, sim1.horizon, 60001)
sep_lib = np.linalg.norm(q.position_at(t) - sim1.intruders[0].at(t), axis=1)

# the paper's recipe: average the D_n = 15 optima at 6.49 and 8.65 deg (|v_r| = 5), placed about
# Simulation I's closest approach
tc = q.library["t_cpa"]
paper = []
for a_deg in (6.49, 8.65):
    sc15 = normalized_encounter(spec, 5.0, 15.0, math.radians(a_deg))
    res15 = plan(sc15)
    t15 = 15.0 * math.cos(math.radians(a_deg))
    paper.append(lambda tt, res15=res15, t15=t15: np.where(
        np.abs(tt - tc) <= t15, res15.deviation_at(np.clip(tt - tc + t15, 0, 2 * t15))[:, 2], 0.0))
dev_paper = 0.5 * (paper[0](t) + paper[1](t))
own_paper = q.frame.to_world(t, np.column_stack([0 * t, 0 * t, dev_paper]))
sep_paper = np.linalg.norm(own_paper - sim1.intruders[0].at(t), axis=1)

fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 6))
ax.plot(t, q.deviation_at(t)[:, 2], label=f"library (J={q.cost:.0f})")
ax.plot(t, direct.deviation_at(t)[:, 2], "--", label=f"direct solve (J={direct.cost:.0f})")
ax.plot(t, dev_paper, ":", label="paper's recipe (D_n=15, 6.49/8.65 deg)")
ax.set(xlabel="t (s)", ylabel="vertical deviation (m)", title="Fig. 12: Simulation I, vertical")
ax.legend(fontsize=7)
bx.plot(t, sep_lib, label="library")
bx.plot(t, sep_paper, ":", label="paper's recipe")
bx.axhline(sim1.safety_distance, c="k", ls=":")
bx.set(xlabel="t (s)", ylabel="separation (m)", ylim=(0, 80))
bx.legend(fontsize=7)
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "fig12_simulation1_from_library.png"), dpi=110)
assert q.source == "library" and q.ok
assert sep_lib.min() >= sim1.safety_distance * (1 - 1e-9)  # own dense check
assert abs(q.library["alpha_deg"] - 8.13) < 0.01 and abs(q.library["D_n"] - 30) < 0.01
assert 0.998 * direct.cost <= q.cost <= 1.02 * direct.cost
assert sep_paper.min() >= sim1.safety_distance  # safe, but ...
assert np.max(np.abs(dev_paper)) > 1.5 * np.max(np.abs(q.deviation_at(t)[:, 2]))  # ... overshoots
print(f"peak deviation: library {np.max(np.abs(q.deviation_at(t)[:, 2])):.2f} m, "
      f"paper's recipe {np.max(np.abs(dev_paper)):.2f} m; min separation library "
      f"{sep_lib.min():.4f} m, paper's recipe {sep_paper.min():.2f} m")
