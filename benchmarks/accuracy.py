"""Accuracy table: the default planner against the independent fine-grid ZOH reference.

Run ``python -m benchmarks.accuracy`` from the repository root. For every bundled encounter
with a conflict: the reference's best sides and cost (cvxavoid.evidence.reference, zero-order hold,
exact expm discretization, keep-out at every step), the planner's certified cost and sides,
their relative difference, the continuous-time minimum separation and the QPs solved.
"""

from __future__ import annotations

from cvxavoid.api import plan
from cvxavoid.evidence.reference import reference_solve
from cvxavoid.scenario import load_scenario

ENCOUNTERS = ["simulation1", "oblique_left", "oblique_right", "near_head_on", "vertical_crossing",
              "two_intruders"]


def main() -> int:
    print("| scenario | reference sides | reference J | planner sides | planner J | rel. diff "
          "| min separation / r | QPs solved |")
    print("|---|---|---|---|---|---|---|---|")
    for name in ENCOUNTERS:
        sc = load_scenario(name)
        ref, res = reference_solve(sc), plan(sc)
        sides = ", ".join(s or "-" for s in res.passing_sides)
        rsides = ", ".join(s or "-" for s in ref.sides)
        print(f"| {name} | {rsides} | {ref.cost:.6g} | {sides} | {res.cost:.6g} | "
              f"{res.cost / ref.cost - 1:+.1e} | {res.min_separation:.5f} / {sc.safety_distance:g} | "
              f"{res.certificate['qp_solves']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
