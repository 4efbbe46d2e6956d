# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
# ---

# %% [markdown]
# # 3. SCP on a free maneuver
#
# With all three translational channels of eq. (1) free (along-track via pitch, lateral via
# roll, vertical via thrust) the keep-out ``|p(t) - q(t)| >= r`` is the outside of a ball in
# 3D and no one-sided restriction makes it convex. :func:`cvxavoid.free.scp.solve_free` solves it
# by sequential convex programming: each iteration replaces the ball by tangent half-spaces
# ``n . (p - q) >= r`` at the previous iterate (a convex *inner* approximation: every iterate
# stays clear of the intruder at all samples), with a trust region, Anderson acceleration of
# the linearization point, and starts from every one-sided plan. This notebook shows the
# convergence, the iterates and the final 3D path on the near head-on encounter.

# %%
import os
import tempfile

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cvxavoid.api import plan  # noqa: E402
from cvxavoid.free.scp import run_scp, solve_free  # noqa: E402
from cvxavoid.scenario import load_scenario  # noqa: E402
from cvxavoid.verification.verify import SEPARATION_RTOL, deviation_function  # noqa: E402

FIG_DIR = os.environ.get("CVXAVOID_FIGURES") or tempfile.mkdtemp(prefix="cvxavoid-nb03-")
print("figures in", FIG_DIR)
scenario = load_scenario("near_head_on").replace(maneuver="free", side="auto")
r = scenario.safety_distance
res = solve_free(scenario)
print(res.summary())
print("stop reason:", res.stop_reason)

# %% [markdown]
# ## One-sided plans vs the free plan
#
# The SCP starts from each one-sided plan (each a certified convex optimum of its channel and
# side); the free plan may combine channels and is never worse than the best of them.

# %%
one_sided = {f"{m}:{s}": plan(scenario, maneuver=m, side=s)
             for m, ss in (("lateral", ("left", "right")), ("vertical", ("up", "down"))) for s in ss}
for k, v in one_sided.items():
    print(f"{k:15s} J = {v.cost:9.1f}")
print(f"{'free (SCP)':15s} J = {res.cost:9.1f}   passing {res.side}")
best_one_sided = min(v.cost for v in one_sided.values())
assert res.status == "optimal" and res.ok
assert res.cost <= best_one_sided
print(f"improvement over the best one-sided plan: {1 - res.cost / best_one_sided:.1%}")

# %% [markdown]
# ## Convergence
#
# Every start is iterated a few times; the promising ones continue to convergence (cost
# change, step and keep-out violation below tolerance). Left: cost above the final best, per
# run. Right: the winning run's step and keep-out violation (m); the violation at the samples
# (where the inner approximation holds exactly) stays at the QP tolerance.

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 4))
best = res.cost
for run in res.runs:
    costs = np.array([h.cost for h in run.history])
    gap = np.maximum(np.abs(costs / best - 1), 1e-10)
    axes[0].semilogy(np.arange(1, len(costs) + 1), gap, ".-", label=run.start)
axes[0].set_xlabel("iteration")
axes[0].set_ylabel("|J / J_best - 1|")
axes[0].legend(fontsize=8)
axes[0].set_title("cost of every run")
h = res.history
it = np.arange(1, len(h) + 1)
axes[1].semilogy(it, [x.step for x in h], ".-", label="step (m)")
axes[1].semilogy(it, [max(x.max_violation, 1e-12) for x in h], ".-", label="keep-out violation (m)")
axes[1].semilogy(it, [max(x.sample_violation, 1e-12) for x in h], ".-", label="... at the samples (m)")
axes[1].set_xlabel("iteration")
axes[1].legend(fontsize=8)
axes[1].set_title(f"winning run ({res.certificate['best_start']})")
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "convergence.png"), dpi=100)

costs = [x.cost for x in h]
assert res.certificate["converged"] and len(h) <= 30
assert all(b <= a * (1 + 1e-5) for a, b in zip(costs, costs[1:], strict=False))
assert max(x.sample_violation for x in h) <= 1e-7 * r
assert res.min_separation >= r * (1 - SEPARATION_RTOL)

# %% [markdown]
# ## The iterates
#
# The winning run again, one iteration at a time (runs are resumable), from its one-sided
# start. Seen from the intruder (left: the horizontal plane, in route axes; the intruder comes
# head-on, so the own UAV moves left to right relative to it), the path wraps closer around
# the safety sphere as the along-track channel joins in (right): the free optimum briefly
# surges along the track, which shortens the time spent beside the intruder.

# %%
problem = res.problem
start = one_sided[res.certificate["best_start"]] if res.certificate["best_start"] in one_sided else None
iterates = []
if start is not None:
    run = run_scp(problem, start.trajectories, label="replay", start_cost=start.cost, max_iter=1)
    iterates.append(problem.trajectories(run.z))
    while not run.finished and run.iterations < 30:
        run_scp(problem, run, max_iter=1)
        iterates.append(problem.trajectories(run.z))
    # the replay retraces the winning run (same state, deterministic QPs)
    assert abs(run.cost - res.cost) <= 1e-6 * res.cost and run.iterations == len(res.history)
track = problem.tracks[0]
t_ca = res.certificate["closest_approach_times"][0]
tt = np.linspace(t_ca - 4, t_ca + 4, 1500)
fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
phi = np.linspace(0, 2 * np.pi, 200)
axes[0].fill(r * np.cos(phi), r * np.sin(phi), color="tab:red", alpha=0.2, label="safety sphere")
picks = sorted({0, 1, 2, 4, len(iterates) - 1} & set(range(len(iterates))))
trajs_all = ([start.trajectories] if start is not None else []) + iterates
for k, trajs in enumerate(trajs_all):
    if k != 0 and (k - 1) not in picks:
        continue
    g = deviation_function(trajs)(tt) - track.at(tt)
    lab = "start (one-sided)" if k == 0 else f"iterate {k}"
    axes[0].plot(g[:, 0], g[:, 1], label=lab)
    axes[1].plot(tt, deviation_function(trajs)(tt)[:, 0], label=lab)
axes[0].set_aspect("equal")
axes[0].set_xlabel("along-track, relative to the intruder (m)")
axes[0].set_ylabel("lateral, relative to the intruder (m)")
axes[0].set_xlim(-2.4 * r, 2.4 * r)
axes[0].set_ylim(-1.6 * r, 1.6 * r)
axes[0].legend(fontsize=7)
axes[1].set_xlabel("t (s)")
axes[1].set_ylabel("along-track deviation (m)")
axes[1].set_title("the along-track channel joins in")
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "iterates.png"), dpi=100)

# %% [markdown]
# ## The final 3D path

# %%
t = np.linspace(0, scenario.horizon, 1201)
own = res.position_at(t)
route = res.frame.route(t)
intr = scenario.intruders[0].at(t)
side = one_sided["lateral:right"].position_at(t)
fig = plt.figure(figsize=(8, 6))
ax = fig.add_subplot(projection="3d")
ax.plot(*route.T, "k--", lw=0.8, label="planned route")
ax.plot(*side.T, color="tab:orange", label=f"one-sided (right), J = {one_sided['lateral:right'].cost:.0f}")
ax.plot(*own.T, color="tab:green", lw=2, label=f"free (SCP), J = {res.cost:.0f}")
ax.plot(*intr.T, color="tab:red", label="intruder")
c = scenario.intruders[0].at(np.array([t_ca]))[0]
u, v = np.meshgrid(np.linspace(0, 2 * np.pi, 30), np.linspace(0, np.pi, 15))
ax.plot_wireframe(c[0] + r * np.cos(u) * np.sin(v), c[1] + r * np.sin(u) * np.sin(v), c[2] + r * np.cos(v),
                  color="tab:red", lw=0.3, alpha=0.5)
p_ca = res.position_at(np.array([t_ca]))[0]
ax.scatter(*p_ca, color="tab:green", s=30)
ax.set_xlim(c[0] - 60, c[0] + 60)
ax.set_ylim(c[1] - 60, c[1] + 60)
ax.set_zlim(c[2] - 60, c[2] + 60)
ax.set_xlabel("x (m)")
ax.set_ylabel("y (m)")
ax.set_zlabel("z (m)")
ax.legend(fontsize=8)
ax.set_title(f"closest approach {res.min_separation:.4f} m at t = {res.min_separation_time:.2f} s")
fig.tight_layout()
fig.savefig(os.path.join(FIG_DIR, "path_3d.png"), dpi=100)
assert np.linalg.norm(p_ca - c) >= r * (1 - SEPARATION_RTOL)

# %% [markdown]
# ## A caveat: the hover model has no attitude limit
#
# The paper's linear model lets roll and pitch grow without bound (their inputs are limited,
# not the angles), and the free optimum uses that: several radians of pitch during the surge.
# With the scenario's optional ``attitude_limit`` (here 0.3 rad on roll and pitch, imposed at
# the support and uniform points as in the core planner) the free maneuver is slower and
# costlier, but still beats the best one-sided plan under the same limit.

# %%
ts = np.linspace(0, scenario.horizon, 20001)
pitch = np.abs(res.trajectories[0].states_at(ts)[:, 2]).max()
roll = np.abs(res.trajectories[1].states_at(ts)[:, 2]).max()
print(f"unlimited: max |pitch| {pitch:.2f} rad, max |roll| {roll:.2f} rad")
limited = solve_free(scenario.replace(attitude_limit=0.3))
print(limited.summary())
pitch_l = np.abs(limited.trajectories[0].states_at(ts)[:, 2]).max()
print(f"limited: J = {limited.cost:.1f} vs best one-sided {limited.certificate['best_one_sided_cost']:.1f}; "
      f"max |pitch| {pitch_l:.3f} rad")
assert limited.ok and limited.cost <= limited.certificate["best_one_sided_cost"]
assert pitch_l <= 0.3 * 1.03
plt.close("all")
print(f"figures in {FIG_DIR}:", sorted(os.listdir(FIG_DIR)))
