"""Certified choice of passing sides by branch and bound over side combinations.

Each intruder with a keep-out window can be passed on either side; a full assignment of sides
gives a convex QP, and the minimum over assignments is the global optimum of the nonconvex
problem (see :mod:`cvxavoid.encounter.geometry`). With k intruders there are 2^k assignments. The search
assigns intruders in order of their windows and solves the QP with only the assigned keep-outs
(a relaxation, so its cost is a lower bound for every completion). A node is pruned when

- its relaxation is infeasible (so is every completion) -- only on an established
  infeasibility (status ``infeasible``): any other failure of its QP, an unconfirmed
  inaccurate infeasibility included, leaves the search uncertified, unless its cheap lower
  bound turns out to be no better than the final incumbent (then nothing cheaper can hide
  there and it counts as pruned by bound), or
- its lower bound is no better than the incumbent, or
- its relaxed solution already keeps clear of every unassigned keep-out: then it is optimal
  for the completion whose sides it takes, and no other completion can be cheaper.

Before a node's QP is solved, a cheap lower bound (:mod:`cvxavoid.convex.relaxation`) is compared
with the incumbent, and sibling nodes are visited best-bound first, so that in a typical
encounter only the winning side's QP is solved. The root relaxation (no keep-out) is the
planned route with cost 0 and is not solved.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from cvxavoid.convex.problem import QPSolution
from cvxavoid.status import INFEASIBLE, OPTIMAL, SOLVER_ERROR

__all__ = ["SideCandidate", "SideSearch", "search_sides"]

#: Relative tolerance under which a lower bound does not beat the incumbent.
PRUNE_RTOL = 1e-9


@dataclass(frozen=True)
class SideCandidate:
    """One solved node: the signs per keep-out (0 = not imposed), status and scaled cost."""

    signs: tuple[int, ...]
    status: str
    objective: float
    solution: QPSolution | None
    complete: bool
    lower_bound: float = 0.0


@dataclass
class SideSearch:
    """Outcome of the search."""

    best: SideCandidate | None
    candidates: list[SideCandidate] = field(default_factory=list)
    pruned_bound: int = 0
    pruned_infeasible: int = 0
    errors: int = 0

    @property
    def certified(self) -> bool:
        """True when every node was solved or soundly pruned (no solver failure that could
        hide a cheaper side)."""
        return self.errors == 0


def search_sides(
    n_keepouts: int,
    choices: Sequence[Sequence[int]],
    solve: Callable[[dict[int, int]], QPSolution],
    clear_of: Callable[[np.ndarray, int], int],
    lower_bound: Callable[[dict[int, int]], float] | None = None,
) -> SideSearch:
    """Depth-first branch and bound over side signs.

    Parameters
    ----------
    n_keepouts : int
        Number of keep-outs, already in the order to branch on.
    choices : sequence of sequences of int
        Allowed signs per keep-out (``(1, -1)``, or one forced sign).
    solve : callable
        ``solve(assignment) -> QPSolution`` for a partial assignment ``{index: sign}``.
    clear_of : callable
        ``clear_of(z, k)`` returns the sign of the side on which solution ``z`` passes keep-out
        ``k`` if it keeps clear of it at every sample, else 0.
    lower_bound : callable, optional
        ``lower_bound(assignment)``: a number that the assignment's QP optimum cannot be below.
    """
    out = SideSearch(best=None)
    found = out.candidates
    threshold = 1 + PRUNE_RTOL

    def visit(assign: dict[int, int], parent: tuple[int, ...], depth: int) -> None:
        # ``parent``: the signs of ``assign`` per keep-out (0 from ``depth`` on), carried along
        kids = []
        for sign in choices[depth]:
            node = {**assign, depth: sign}
            signs = parent[:depth] + (sign,) + parent[depth + 1 :]
            kids.append((lower_bound(node) if lower_bound else 0.0, node, signs))
        kids.sort(key=lambda kid: kid[0])  # best bound first (stable: a tie keeps the choices' order)
        for lb, node, signs in kids:
            best = out.best
            if best is not None and lb >= best.objective * threshold:
                out.pruned_bound += 1
                found.append(SideCandidate(signs, "pruned", np.nan, None, False, lb))
                continue
            sol = solve(node)
            if sol.status != OPTIMAL:
                # only an established infeasibility prunes; anything else is a failure
                status = INFEASIBLE if sol.status == INFEASIBLE else SOLVER_ERROR
                if status == INFEASIBLE:
                    out.pruned_infeasible += 1
                else:
                    out.errors += 1
                found.append(SideCandidate(signs, status, np.nan, sol, False, lb))
                continue
            if best is not None and sol.objective >= best.objective * threshold:
                out.pruned_bound += 1
                found.append(SideCandidate(signs, "pruned", sol.objective, sol, False, lb))
                continue
            rest = tuple(clear_of(sol.z, k) for k in range(depth + 1, n_keepouts))
            clear = all(r in choices[k] for k, r in enumerate(rest, depth + 1))
            complete = signs[: depth + 1] + rest if clear else None
            if complete is not None:
                cand = SideCandidate(complete, OPTIMAL, sol.objective, sol, True, lb)
                found.append(cand)
                # a tie within PRUNE_RTOL (mirror-symmetric sides) goes to the first visited:
                # the best bound, then the order of the choices, not round-off
                if best is None or cand.objective < best.objective * (1 - PRUNE_RTOL):
                    out.best = cand
                continue
            found.append(SideCandidate(signs, "branched", sol.objective, sol, False, lb))
            visit(node, signs, depth + 1)

    if n_keepouts:
        visit({}, (0,) * n_keepouts, 0)
    if out.best is not None and out.errors:
        # a failed node whose lower bound the final incumbent meets cannot hide a cheaper side
        for i, cand in enumerate(found):
            if cand.status == SOLVER_ERROR and cand.lower_bound >= out.best.objective * threshold:
                found[i] = replace(cand, status="pruned")
                out.errors -= 1
                out.pruned_bound += 1
    return out
