"""The query's hot path: interpolate, restore safety, verify -- one compiled loop.

:func:`query_kernel` is plain Python over NumPy arrays, compiled with Numba when it is installed
(as the fast path's kernel is). For one encounter in library coordinates it

0. maps the world states to library coordinates (:func:`coordinates`) and checks the domain;
1. brackets the relative speed (linear in ``1 / |v_r|``) and the keep-out half-window ``w``
   (linear in ``w``) and forms, per side, the nonnegative combination of the four neighbouring
   normalized trajectories. Every stored trajectory is an exact trajectory of the double
   integrator that returns to equilibrium within its support, so the combination is one too, and
   it respects the input limits exactly: the normalized limits ``[lo, hi] / |v_r|`` are linear in
   ``1 / |v_r|``, with the same weights;
2. restores safety: the keep-out bound is concave in the encounter parameters, so a combination
   can cut it (DESIGN.md: 19.30 m for r = 20 m). A scaled trajectory is still a trajectory (zero
   boundary deviation, linear dynamics), so the deviation is scaled by the smallest factor
   ``k >= 1`` that clears the bound at every cell end with the cell's curvature allowance. If the
   scaled inputs exceed the limits (saturated arcs), the combination is moved instead towards
   the neighbour of larger ``w``, which is safe for this encounter (its bound is higher) and,
   being a convex combination, within the limits;
3. verifies the result without the library's assumptions, against the *actual* intruder track:
   squared separation ``f(t) = a2 t^2 + a1 t + a0 + (d(t) - qz(t))^2 - r^2`` at every cell end
   and a rigorous lower bound between them: with ``M`` an upper bound of
   ``f'' = 2 a2 + 2 (d' - wz)^2 + 2 (d - qz) d''`` on the cell (``d''`` constant, ``d'`` linear,
   the exact range of the quadratic ``d``), ``f >= chord - M x (h - x) / 2``, minimized exactly;
   the planned route outside the maneuver (exact minimum of a quadratic), the input limits on
   every cell (the input is constant there, so this is everywhere), the dynamics residual of the
   cell recurrences, the boundary states, and that the maneuver fits in the horizon;
4. keeps the cheaper side that verifies (the other is verified only if the cheaper fails).
"""

from __future__ import annotations

import math

import numpy as np

from cvxavoid._numba import compiled

__all__ = ["query_kernel", "compiled_kernel", "coordinates", "CODES", "INFO", "PARAMS", "RN_TOLERANCE"]

#: Return codes of :func:`query_kernel` and what they mean (``reason`` of a fallback).
CODES = {
    0: "ok",
    1: "outside the library's domain: relative speed outside the speed grid",
    2: "outside the library's domain: the maneuver does not fit in the horizon about the closest approach",
    3: "no neighbouring grid trajectory is available on either side (infeasible or failed grid point)",
    4: "the restored trajectory failed the independent verification on both sides",
    5: "outside the library's domain: r / |v_r| differs from the library's r_n (r fixed in metres?)",
    6: "outside the library's domain: the intruder is not at the own altitude (offset or rate)",
    7: "outside the library's domain: no relative horizontal motion",
}

#: Fields of the ``info`` output array, by index.
INFO = ("code", "side", "cost", "scale", "retreat", "bound_separation", "node_separation",
        "node_separation_time", "dynamics_residual", "boundary_error", "input_violation", "cells",
        "mu", "lam", "k", "i", "other_cost", "speed", "t_cpa", "miss2", "half_window")


def _combine(D, V, U, STATUS, ks, iis, j, wts, n, d, v, u):
    """d, v (n + 1 values) and u (n) := the weighted sum of the four grid points ``(ks[c],
    iis[c])`` at cell ``j``; False (and d, v, u incomplete) if a weighted point is not solved."""
    for q in range(n + 1):
        d[q] = 0.0
        v[q] = 0.0
    for q in range(n):
        u[q] = 0.0
    for c in range(4):
        wc = wts[c]
        if wc == 0.0:
            continue
        kk, ii = ks[c], iis[c]
        if STATUS[kk, ii, j] != 1.0:
            return False
        for q in range(n + 1):
            d[q] += wc * D[kk, ii, j, q]
            v[q] += wc * V[kk, ii, j, q]
        for q in range(n):
            u[q] += wc * U[kk, ii, j, q]
    return True


def _side_candidate(D, V, U, STATUS, NC, k, i, mu, lam, j, sgn, s, w, h, mass, lo, hi, wd, wi,
                    d, v, u, res):
    """Build and restore one side: fills d, v, u (world units), res[0] the cost, res[1] the
    scale, res[2] the retreat, res[9] the cells; returns whether a candidate exists."""
    wts = ((1.0 - mu) * (1.0 - lam), (1.0 - mu) * lam, mu * (1.0 - lam), mu * lam)
    ks = (k, k, k + 1, k + 1)
    iis = (i, i + 1, i, i + 1)
    n = 0
    for c in range(4):
        if wts[c] > 0.0:
            if STATUS[ks[c], iis[c], j] != 1.0:
                return False
            if NC[iis[c]] > n:
                n = NC[iis[c]]
    nn = n + 1
    # combination in normalized units; A: the i-column part, B: the i+1-column part
    _combine(D, V, U, STATUS, ks, iis, j, wts, n, d, v, u)
    # --- restore safety: smallest scale k >= 1 (normalized geometry: f_n = tau^2 + d^2 - w^2)
    w2 = w * w
    scale = 1.0
    for _ in range(3):
        k2 = 1.0
        for q in range(n):
            if q * h > w + h:
                break  # beyond the window the bound is slack whatever d is
            a = u[q] / mass
            # curvature allowance of the cell, at the scale reached so far (plus 1 %)
            lo_d, hi_d = _cell_range(d[q], v[q], d[q + 1], a, h)
            curv = 2.0 * max(v[q] ** 2, v[q + 1] ** 2) + 2.0 * max(lo_d * a, hi_d * a)
            # f_n'' <= 2 + curv k^2 for the final k in [scale, 1.01 scale]: its largest value
            kk = scale * 1.01 if curv > 0.0 else scale
            allow = h * h / 8.0 * max(0.0, 2.0 + curv * kk * kk)
            for e in (q, q + 1):
                tau = e * h
                need = w2 - tau * tau + allow
                if need > 0.0:
                    if sgn * d[e] <= 0.0:
                        return False
                    req = need / (d[e] * d[e])
                    if req > k2:
                        k2 = req
        new = math.sqrt(k2) * (1.0 + 1e-12)
        if new <= scale * 1.01 or new == scale:
            scale = max(scale, new)
            break
        scale = new
    retreat = 0.0
    umax = 0.0
    for q in range(n):
        x = s * scale * u[q]
        umax = max(umax, x - hi, lo - x)
    if umax > 1e-12 * (hi - lo) and lam < 1.0:
        # move the combination towards the larger-w neighbour instead (within the limits); the
        # curvature allowance is that of the current combination, so iterate a few times (the
        # verification below is the judge)
        scale = 1.0
        lam2 = lam
        for _ in range(4):
            lam_prev = lam2
            for q in range(nn):
                tau = q * h
                # d(lam') = A + lam' B, A and B from the stored columns
                A = 0.0
                B = 0.0
                for c in range(4):
                    wm = (1.0 - mu) if c < 2 else mu
                    val = D[ks[c], iis[c], j, q]
                    if c % 2 == 0:
                        A += wm * val
                        B -= wm * val
                    else:
                        B += wm * val
                allow = 0.0
                for cq in (q - 1, q):
                    if 0 <= cq < n:
                        a = u[cq] / mass
                        lo_d, hi_d = _cell_range(d[cq], v[cq], d[cq + 1], a, h)
                        curv = 2.0 * max(v[cq] ** 2, v[cq + 1] ** 2) + 2.0 * max(lo_d * a, hi_d * a)
                        allow = max(allow, h * h / 8.0 * max(0.0, 2.0 + curv))
                need = w2 - tau * tau + allow
                if need > 0.0:
                    g = math.sqrt(need) * (1.0 + 1e-12)
                    if sgn * (A + lam2 * B) < g:
                        if sgn * B <= 0.0:
                            return False
                        lam2 = min(1.0, (g - sgn * A) / (sgn * B))
            wts2 = ((1.0 - mu) * (1.0 - lam2), (1.0 - mu) * lam2, mu * (1.0 - lam2), mu * lam2)
            if not _combine(D, V, U, STATUS, ks, iis, j, wts2, n, d, v, u):
                return False
            if lam2 - lam_prev <= 1e-12:
                break
        retreat = lam2 - lam
    # --- world units
    f = s * scale
    for q in range(nn):
        d[q] *= f
        v[q] *= f
    for q in range(n):
        u[q] *= f
    cost = 0.0
    for q in range(n):
        a = u[q] / mass
        dm = d[q] + v[q] * (h / 2) + 0.5 * a * (h / 2) ** 2
        cost += 0.5 * (wd * h / 6.0 * (d[q] ** 2 + 4.0 * dm * dm + d[q + 1] ** 2) + wi * h * u[q] ** 2)
    res[0] = 2.0 * cost
    res[1] = scale
    res[2] = retreat
    res[9] = n
    return True


def _verify(d, v, u, n, h, mass, lo, hi, t_cpa, T, a2, a1, a0, qz0, wz, r, res):
    """Verify a world-unit candidate against the actual track (module docstring, step 3):
    fills res[3..8]; returns ok."""
    nn = n + 1
    placement_ok = n * h <= min(t_cpa, T - t_cpa) + 1e-9
    r2 = r * r
    lb = math.inf
    node_min = math.inf
    node_t = t_cpa
    dscale = 0.0
    vscale = 0.0
    for q in range(nn):
        dscale = max(dscale, abs(d[q]))
        vscale = max(vscale, abs(v[q]))
    dscale = max(dscale, 1e-300)
    vscale = max(vscale, 1e-300)
    dyn = 0.0
    viol = 0.0
    t_star = -a1 / (2.0 * a2) if a2 > 0.0 else math.inf
    for q in range(n):
        a = u[q] / mass
        # dynamics residual of the recurrence (exact ZOH integration)
        dyn = max(dyn, abs(d[q + 1] - d[q] - v[q] * h - 0.5 * a * h * h) / dscale,
                  abs(v[q + 1] - v[q] - a * h) / vscale)
        viol = max(viol, u[q] - hi, lo - u[q])
        lo_d, hi_d = _cell_range(d[q], v[q], d[q + 1], a, h)
        for half in (1.0, -1.0):
            ta = t_cpa + half * q * h
            tb = t_cpa + half * (q + 1) * h
            ha = a2 * ta * ta + a1 * ta + a0 - r2
            hb = a2 * tb * tb + a1 * tb + a0 - r2
            fa = ha + (d[q] - qz0 - wz * ta) ** 2
            fb = hb + (d[q + 1] - qz0 - wz * tb) ** 2
            if ha >= 0.0 and hb >= 0.0 and not (min(ta, tb) < t_star < max(ta, tb)):
                # the horizontal distance alone clears r on the whole cell (s2 is monotone there)
                if fa < node_min:
                    node_min = fa
                    node_t = ta
                continue
            qlo = qz0 + wz * min(ta, tb)
            qhi = qz0 + wz * max(ta, tb)
            if wz < 0.0:
                qlo, qhi = qhi, qlo
            x1 = (lo_d - qhi) * a
            x2 = (hi_d - qlo) * a
            x3 = (lo_d - qlo) * a
            x4 = (hi_d - qhi) * a
            ra = half * v[q] - wz
            rb = half * v[q + 1] - wz
            # upper bound of f'' = 2 a2 + 2 (d' - wz)^2 + 2 (d - qz) d'' on the cell (d' linear)
            M = 2.0 * a2 + 2.0 * max(ra * ra, rb * rb) + 2.0 * max(max(x1, x2), max(x3, x4))
            cell_lb = min(fa, fb)
            if M > 0.0:
                # f >= chord - M x (h - x) / 2; its exact minimum on the cell
                xs = h / 2.0 - (fb - fa) / (M * h)
                if 0.0 < xs < h:
                    cell_lb = min(cell_lb, fa + (fb - fa) * xs / h - 0.5 * M * xs * (h - xs))
            lb = min(lb, cell_lb)
            if fa < node_min:
                node_min = fa
                node_t = ta
            if fb < node_min:
                node_min = fb
                node_t = tb
    # the planned route outside the maneuver: f = A t^2 + B t + C on [0, t1] and [t2, T]
    Aq = a2 + wz * wz
    Bq = a1 + 2.0 * qz0 * wz
    Cq = a0 + qz0 * qz0 - r2
    t1 = t_cpa - n * h
    t2 = t_cpa + n * h
    for (x0, x1_) in ((0.0, t1), (t2, T)):
        if x1_ <= x0:
            continue
        fm = min(Aq * x0 * x0 + Bq * x0 + Cq, Aq * x1_ * x1_ + Bq * x1_ + Cq)
        if Aq > 0.0:
            tv = -Bq / (2.0 * Aq)
            if x0 < tv < x1_:
                fm = min(fm, Cq - Bq * Bq / (4.0 * Aq))
        lb = min(lb, fm)
    bc = max(abs(d[n]) / dscale, abs(v[n]) / vscale, abs(v[0]) / vscale)
    ok = (placement_ok and lb >= -1e-12 * r2 and dyn <= 1e-9 and bc <= 1e-9
          and viol <= 1e-9 * (hi - lo))
    res[3] = math.sqrt(max(r2 + lb, 0.0))
    res[4] = math.sqrt(max(r2 + node_min, 0.0))
    res[5] = node_t
    res[6] = dyn
    res[7] = bc
    res[8] = viol
    return ok


def _cell_range(d0, v0, d1, a, h):
    """Exact range of the quadratic d0 + v0 t + a t^2 / 2 on [0, h] (d1 its end value)."""
    lo_d = min(d0, d1)
    hi_d = max(d0, d1)
    if a != 0.0:
        ts = -v0 / a
        if 0.0 < ts < h:
            dv = d0 + v0 * ts + 0.5 * a * ts * ts
            lo_d = min(lo_d, dv)
            hi_d = max(hi_d, dv)
    return lo_d, hi_d


def coordinates(ox, oy, oz, ovx, ovy, ovz, ix, iy, iz, ivx, ivy, ivz, r):
    """Library coordinates of an own / intruder pair (world states at t = 0, safety ``r``):
    ``(speed, t_cpa, miss^2, r_n, w, dz, vz, a2, a1, a0)`` -- |v_r|, time and squared distance of
    the horizontal closest approach, ``r / |v_r|``, the half-window ``w = sqrt(r_n^2 - b_n^2)``
    (0 without a horizontal conflict), the intruder's vertical offset and vertical relative
    velocity, and ``s2(t) = a2 t^2 + a1 t + a0`` (squared horizontal distance)."""
    dx, dy, dz = ix - ox, iy - oy, iz - oz
    ux, uy, uz = ivx - ovx, ivy - ovy, ivz - ovz
    a2 = ux * ux + uy * uy
    a1 = 2.0 * (dx * ux + dy * uy)
    a0 = dx * dx + dy * dy
    speed = math.sqrt(a2 + uz * uz)
    if a2 > 0.0:
        t_cpa = -a1 / (2.0 * a2)
        miss2 = max(a0 - a1 * a1 / (4.0 * a2), 0.0)
    else:
        t_cpa = math.inf
        miss2 = a0
    rn = r / speed if speed > 0.0 else math.inf
    bn2 = miss2 / (speed * speed) if speed > 0.0 else math.inf
    w = math.sqrt(rn * rn - bn2) if bn2 < rn * rn else 0.0
    return speed, t_cpa, miss2, rn, w, dz, uz, a2, a1, a0


#: A query whose r / |v_r| is at most this fraction below the library's r_n is served: its
#: keep-out bound ``|v_r| sqrt(w^2 - (t - t_cpa)^2)`` depends on r_n only through its own
#: half-window ``w = sqrt(r_n^2 - b_n^2)``, which the grid covers (``w < r_n``), so it is planned
#: for its actual r, e.g. Simulation I's r = 25 m at |v_r| = 5.00066 m/s (r_n = 4.99934 s).
RN_TOLERANCE = 1e-3

#: Layout of the kernel's parameter vector: library constants, then the encounter.
PARAMS = ("cell", "mass", "lo", "hi", "w_dev", "w_in", "r_n", "own_x", "own_y", "own_z",
          "own_vx", "own_vy", "own_vz", "intr_x", "intr_y", "intr_z", "intr_vx", "intr_vy",
          "intr_vz", "r", "T")


def query_kernel(D, V, U, STATUS, NC, speeds, wgrid, prm, out_d, out_v, out_u, work_d, work_v,
                 work_u, info):
    """Map, interpolate, restore and verify one encounter (see the module docstring).

    ``D, V`` (speeds, half-windows, 2, cells + 1) and ``U`` (..., cells): the normalized grid
    trajectories; ``STATUS`` (speeds, half-windows, 2): 1 where a side solved; ``NC``: cells per
    half-window; ``prm``: the parameters (:data:`PARAMS`): library constants and the encounter's
    world states, safety distance and horizon. Fills ``out_*`` (world units) with the chosen
    side and ``info`` (fields :data:`INFO`); returns the code (:data:`CODES`).
    """
    h, mass, lo, hi, wd, wi, rn_lib = prm[0], prm[1], prm[2], prm[3], prm[4], prm[5], prm[6]
    r, T = prm[19], prm[20]
    s, t_cpa, miss2, rn, w, qz0, wz, a2, a1, a0 = coordinates(
        prm[7], prm[8], prm[9], prm[10], prm[11], prm[12], prm[13], prm[14], prm[15], prm[16],
        prm[17], prm[18], r)
    info[17] = s
    info[18] = t_cpa
    info[19] = miss2
    info[20] = w
    if not (s > 0.0 and a2 > 0.0):
        info[0] = 7.0
        return 7
    if rn > rn_lib * (1.0 + 1e-12) or rn < rn_lib * (1.0 - RN_TOLERANCE):
        info[0] = 5.0
        return 5
    # r_n enters the keep-out only through w = sqrt(r_n^2 - b_n^2) (module spec's derivation), so
    # a slightly smaller r_n is planned exactly from its own w (< the grid's last w)
    if abs(qz0) > 1e-9 * r or abs(wz) > 1e-9 * s:
        info[0] = 6.0
        return 6
    ns = speeds.shape[0]
    nw = wgrid.shape[0]
    info[0] = 0.0
    if s < speeds[0] * (1.0 - 1e-12) or s > speeds[ns - 1] * (1.0 + 1e-12):
        info[0] = 1.0
        return 1
    k = 0
    while k < ns - 2 and s > speeds[k + 1]:
        k += 1
    mu = (1.0 / speeds[k] - 1.0 / s) / (1.0 / speeds[k] - 1.0 / speeds[k + 1])
    mu = min(1.0, max(0.0, mu))
    i = 0
    while i < nw - 2 and w > wgrid[i + 1]:
        i += 1
    lam = (w - wgrid[i]) / (wgrid[i + 1] - wgrid[i])
    lam = min(1.0, max(0.0, lam))
    nmax = NC[i + 1] if lam > 0.0 else NC[i]
    if nmax * h > min(t_cpa, T - t_cpa) + 1e-9:
        info[0] = 2.0
        return 2
    res = np.zeros((2, 10))
    have = np.zeros(2)
    for j in range(2):
        sgn = 1.0 if j == 0 else -1.0
        dd = out_d if j == 0 else work_d
        vv = out_v if j == 0 else work_v
        uu = out_u if j == 0 else work_u
        if _side_candidate(D, V, U, STATUS, NC, k, i, mu, lam, j, sgn, s, w, h, mass, lo, hi,
                           wd, wi, dd, vv, uu, res[j]):
            have[j] = 1.0
    if have[0] == 0.0 and have[1] == 0.0:
        info[0] = 3.0
        return 3
    # verify the cheaper side first; the other only if it fails
    first = 0 if (have[0] == 1.0 and (have[1] == 0.0 or res[0, 0] <= res[1, 0])) else 1
    best = -1
    for j in (first, 1 - first):
        if have[j] == 0.0:
            continue
        dd = out_d if j == 0 else work_d
        vv = out_v if j == 0 else work_v
        uu = out_u if j == 0 else work_u
        if _verify(dd, vv, uu, int(res[j, 9]), h, mass, lo, hi, t_cpa, T, a2, a1, a0, qz0, wz, r,
                   res[j]):
            best = j
            break
    if best < 0:
        info[0] = 4.0
        return 4
    if best == 1:
        n = int(res[1, 9])
        for q in range(n + 1):
            out_d[q] = work_d[q]
            out_v[q] = work_v[q]
        for q in range(n):
            out_u[q] = work_u[q]
    for q in range(10):
        info[2 + q] = res[best, q]
    info[1] = best
    other = 1 - best
    info[16] = res[other, 0] if have[other] == 1.0 else math.inf
    # info layout: code, side, cost, scale, retreat, bound_sep, node_sep, node_t, dyn, bc, viol,
    # cells, mu, lam, k, i, other_cost
    info[12] = mu
    info[13] = lam
    info[14] = k
    info[15] = i
    return 0


_COMPILED: list = []


def compiled_kernel():
    """:func:`query_kernel` compiled with Numba (cached on disk), or the Python function."""
    if not _COMPILED:
        kernel = compiled(query_kernel)  # cvxavoid._numba: None without Numba
        if kernel is not None:
            g = globals()  # the helpers the kernel calls, compiled in their place
            for name in ("_cell_range", "_combine", "_side_candidate", "_verify", "coordinates"):
                g[name] = compiled(g[name])
        _COMPILED.append(query_kernel if kernel is None else kernel)
    return _COMPILED[0]
