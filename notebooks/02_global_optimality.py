# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 2. Why the minimum over sides is the global optimum, and what a local solver does
#
# Notebook 1 showed that each side is a convex QP, so its optimum is the global optimum *of
# that side*. The nonconvex problem allows both sides. The argument that the minimum over
# sides is its global optimum:
#
# 1. On the keep-out window ``(t_in, t_out)`` the half-width ``rho(t) > 0``, so the forbidden
#    interval ``(c - rho, c + rho)`` separates the two sides at every instant.
# 2. A continuous deviation ``d(t)`` that is on the left at one instant of the window and on
#    the right at another would, by the intermediate value theorem, be inside the forbidden
#    interval in between. So every feasible path is on **one** side for the whole window: the
#    two-sided feasible set is *exactly* the union of the two one-sided (convex) sets.
# 3. The minimum of a function over a union is the smaller of the minima over the parts:
#    ``J* = min(J_left, J_right)``, each a certified convex optimum. (With k intruders: 2^k
#    side combinations, searched by branch and bound in :mod:`cvxavoid.convex.sides`.)
#
# Then we give the *same* discretized nonconvex problem (same LG variables, equations,
# limits, samples; keep-out ``(d - m)^2 >= w^2``, at every sample exactly the union of the two
# one-sided bounds) to IPOPT from 20 initial guesses and map where they end up.

# %%
import os
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cvxavoid.api import plan  # noqa: E402
from cvxavoid.convex.planner import Planner  # noqa: E402
from cvxavoid.encounter.analysis import analyze  # noqa: E402
from cvxavoid.evidence.certify import certify  # noqa: E402
from cvxavoid.evidence.nlp import NLPProblem, casadi_available, initial_guesses  # noqa: E402
from cvxavoid.scenario import load_scenario  # noqa: E402

FIG_DIR = os.environ.get("CVXAVOID_FIGURES") or tempfile.mkdtemp(prefix="cvxavoid-nb02-")
scenario = load_scenario("near_head_on")
r = scenario.safety_distance
METHOD = "ipopt" if casadi_available() else "slsqp"
STARTS = 20 if METHOD == "ipopt" else 6  # scipy is ~20x slower
print(scenario.name, "- NLP solver", METHOD, "- figures in", FIG_DIR)

# %% [markdown]
# ## Step 3: the certified optimum is the smaller of the two convex optima

# %%
sides = {s: plan(scenario, side=s) for s in ("left", "right")}
auto = plan(scenario)  # the planner's certified side search
for s, res in sides.items():
    print(f"{s:5s}: J = {res.cost:10.3f}")
print(f"auto : J = {auto.cost:10.3f} on the {auto.side[0]}; certificate: {auto.certificate['summary']}")
assert auto.certificate["certified"]
assert auto.cost == min(res.cost for res in sides.values())

# %% [markdown]
# ## Step 2, numerically: a path that switches sides must cross the keep-out
#
# The NLP imposes the keep-out at the sample times only, so in principle a discretized path
# can be left of the intruder at one sample and right of it at the next. We will see that the
# local solver does find such "side-switching" local optima; over continuous time they all
# cut into the safety sphere, as the argument says they must.

# %%
planner = Planner(scenario)
planner.solve()
nlp = NLPProblem(planner)
report = certify(scenario, starts=STARTS, seed=0, method=METHOD, reference=planner)
print(report["summary"])
convex = report["convex_cost"]
rows = []
for run in report["nlp_runs"]:
    rows.append((run["start"], run["outcome"], run["cost"], run["sides"], run["continuous_separation"]))
    print(f"{run['start']:10s} {run['outcome']:17s} J = {run['cost']:14.1f}  sides {run['sides']}  "
          f"continuous-time separation {run['continuous_separation']}")

# the certificate: no NLP start beats the convex optimum ...
assert report["certified"] and report["gap"] >= -1e-6
# ... and the NLP is the same problem: some start reaches it
assert report["convex_status"] == "optimal" and report["gap"] <= 1e-4
feasible = [c for c in report["nlp_costs"] if c is not None]
assert min(feasible) >= convex * (1 - 1e-6)
# the local solver does not always find it
assert report["worse_fraction"] > 0.0
for _, outcome, _cost, run_sides, sep in rows:
    if run_sides and "mixed" in run_sides:  # switched sides between samples ...
        assert sep < r * (1 - 1e-3)  # ... so it cuts the sphere in continuous time
    if outcome == "same":
        assert run_sides == ["right"] and sep >= r * (1 - 1e-4)
print(f"worse local optimum from {report['worse_fraction']:.0%} of the starts; "
      f"failed {report['failed_fraction']:.0%}")

# %% [markdown]
# ## A map of where the starts end up
#
# Horizontal axis: the start's lateral deviation at the centre of the keep-out window (which
# side it leans to, and how far); vertical axis: the cost of the local optimum it ends in
# (log scale). The two horizontal lines are the two convex one-sided optima; no point is
# below the lower one.

# %%
ko = analyze(scenario, 1).keepouts[0]
t_mid = 0.5 * (ko.t_in + ko.t_out)
row = planner.transcription.state_rows(np.array([t_mid]))
guesses = initial_guesses(nlp, STARTS, seed=0)
x0 = [float((row @ z0)[0] * planner.scaling.state_scale[0]) for _, z0 in guesses]
colors = {"right": "tab:orange", "left": "tab:blue", "mixed": "tab:red"}
fig, ax = plt.subplots(figsize=(7, 4.5))
for x, (label, _outcome, cost, run_sides, _sep) in zip(x0, rows, strict=True):
    key = run_sides[0] if run_sides else "failed"
    ax.scatter(x, cost if cost else np.nan, color=colors.get(key, "k"),
               marker="o" if label.startswith("random") else "s", s=40)
for key, col in colors.items():
    ax.scatter([], [], color=col, label=f"ends {key}" + (" (cuts the sphere)" if key == "mixed" else ""))
for s, res in sides.items():
    ax.axhline(res.cost, color=colors[s], ls="--", lw=1)
ax.set_yscale("log")
ax.set_xlabel(f"start: lateral deviation at t = {t_mid:.1f} s (m)  [squares: side guesses]")
ax.set_ylabel("cost of the local optimum reached")
ax.set_title(f"{METHOD} from {STARTS} starts; dashed: the two convex one-sided optima")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "nlp_start_map.png"), dpi=100)

# %% [markdown]
# ## Side-switching local optima over continuous time
#
# One of the "mixed" NLP optima against the certified optimum: at the samples it satisfies
# the keep-out (it jumps across the intruder between two samples), over continuous time it
# does not.

# %%
mixed = [i for i, row_ in enumerate(rows) if row_[3] and "mixed" in row_[3]]
tt = np.linspace(ko.t_in - 4, ko.t_out + 4, 4000)
fig, ax = plt.subplots(figsize=(7, 3.5))
c, rho = ko.center(tt), ko.half_width(tt)
inside = (tt >= ko.t_in) & (tt <= ko.t_out)
ax.fill_between(tt[inside], (c - rho)[inside], (c + rho)[inside], color="tab:red", alpha=0.25,
                label="keep-out")
ax.plot(tt, auto.deviation_at(tt)[:, 1], color="tab:orange", label=f"certified optimum J = {convex:.0f}")
if mixed:
    k = min(mixed, key=lambda i: rows[i][2])  # the least wild one
    z = nlp.solve(guesses[k][1], method=METHOD).z
    d = planner.transcription.unpack(z).deviation_at(tt)
    ax.plot(tt, d, color="tab:red", lw=0.8, label=f"NLP local optimum J = {rows[k][2]:.3g} (switches)")
    ax.plot(planner.disc.sample_t, planner.transcription.unpack(z).deviation_at(planner.disc.sample_t),
            ".", color="tab:red", ms=2, label="its samples (where the NLP imposes the keep-out)")
    ax.set_xlim(tt[0], tt[-1])
    ax.set_ylim(-4 * r, 4 * r)
ax.set_xlabel("t (s)")
ax.set_ylabel("lateral deviation (m)")
ax.legend(fontsize=8)
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "side_switching.png"), dpi=100)
plt.close("all")
print(f"figures in {FIG_DIR}:", sorted(os.listdir(FIG_DIR)))
