"""The cloud's per-element loops compiled with numba (imported by :mod:`cloud_agent.kernels`
only, off the agent's start path; never import it directly).

Each kernel does, value by value, the operations of the numpy code it stands in for, in
the same order (no fast-math: no reassociation, no fused multiply-add), so it gives the
same float64 values to the last bit. Where numpy's result depends on the machine's
vector library (``x ** 3`` is SVML's pow on an AVX-512 host, the C library's elsewhere),
numpy computes it between two kernels. The caching of compiled code (``cache=True``)
goes beside this file (``__pycache__``) or, where that is not writable, to numba's
per-user cache directory.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# the lock held throughout: a kernel that let it go for its few microseconds would wait for it back behind the
# agent's receiving threads (up to the 5 ms switch interval, every call: hundreds a tick at load)
_OPTS = {"cache": True, "nogil": False, "error_model": "numpy"}


@njit(**_OPTS)
def _nmin(a, b):
    """np.minimum of two floats: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a < b else b


@njit(**_OPTS)
def _nmax(a, b):
    """np.maximum of two floats: NaN if either is NaN."""
    if a != a or b != b:
        return a + b
    return a if a > b else b


# ---------------------------------------------------------------------------- smoothing
SPLINE, GENERAL, LINE = 0, 1, 2  # what spline_a found: go on with spline_b, take numpy, take line_path


@njit(**_OPTS)
def _fail(sm, d, status):
    """What spline_a returns where it does not go on (its arrays unused)."""
    empty = np.zeros(0)
    return status, sm, empty, empty, d, np.zeros((2, 0)), np.zeros((2, 0)), empty, np.zeros(0, dtype=np.intp), \
        np.zeros((3, 0))


@njit(**_OPTS)
def _near(h, threshold):
    """A distance too near a threshold for numba's hypot (the C library's) to decide as
    CPython's would: both are faithful to within an ulp, so beyond this they agree."""
    return abs(h - threshold) <= 1e-12 * threshold


@njit(**_OPTS)
def way_points(xy, rows, cols, sx, sy, last_row, sep):
    """planner.finish's way points: the leading nodes behind the vehicle (projected on the
    route direction there) left out, then planner._way_list from the start (``sx``,
    ``sy``) through the nodes ``rows``, ``cols`` of the lattice's (R, C, 2) ``xy``. ``ok``
    False where no node is ahead or a distance is too near a threshold to decide (the
    caller takes the numpy path)."""
    k = rows.shape[0]
    first = 0
    while first < k:
        r, c = rows[first], cols[first]
        ra, rb = min(r + 1, last_row), max(r - 1, 0)
        along = (xy[r, c, 0] - sx) * (xy[ra, c, 0] - xy[rb, c, 0]) + (xy[r, c, 1] - sy) * (xy[ra, c, 1] - xy[rb, c, 1])
        if not along < 0.0:
            break
        first += 1
    kx = np.empty(k + 2)
    ky = np.empty(k + 2)
    if first >= k:
        return False, kx[:0], ky[:0]
    kx[0], ky[0] = sx, sy
    n = 1
    px, py = sx, sy
    for i in range(first, k - 1):
        x, y = xy[rows[i], cols[i], 0], xy[rows[i], cols[i], 1]
        h = math.hypot(x - px, y - py)
        if _near(h, sep):
            return False, kx[:0], ky[:0]
        if h >= sep:
            kx[n], ky[n] = x, y
            n += 1
            px, py = x, y
    lx, ly = xy[rows[k - 1], cols[k - 1], 0], xy[rows[k - 1], cols[k - 1], 1]
    while n > 1:
        h = math.hypot(lx - kx[n - 1], ly - ky[n - 1])
        if _near(h, sep):
            return False, kx[:0], ky[:0]
        if not h < sep:
            break
        n -= 1
    h = math.hypot(lx - sx, ly - sy)
    if _near(h, 1e-9):
        return False, kx[:0], ky[:0]
    if h > 1e-9:
        kx[n], ky[n] = lx, ly
        n += 1
    return True, kx[:n], ky[:n]


@njit(**_OPTS)
def spline_a(xy, rows, cols, sx, sy, last_row, sep, w, radius, step_m):
    """:func:`way_points`, then planner._smooth_common up to the cubes: the Gaussian over
    the way points (the ends repeated), the checks that it drops no point, the chord
    lengths ``t``, the sample positions ``s``, the natural spline's second derivatives
    ``m`` (the elimination of planner._natural_system2), each sample's interval ``j`` and
    ``buf`` (3, P): A, B and the speed |d1| (at least 1e-9), whose cubes numpy takes.
    The status first: SPLINE (go on with spline_b), LINE (two way points: line_path) or
    GENERAL (three, a point dropped, two coincide, or way_points' False: numpy's path)."""
    ok, wx, wy = way_points(xy, rows, cols, sx, sy, last_row, sep)
    n = wx.shape[0]
    if not ok or n < 4:
        return _fail(np.zeros((2, 0)), np.zeros((2, 0)), LINE if ok and n == 2 else GENERAL)
    sm = np.empty((2, n))
    for c in range(2):
        src = wx if c == 0 else wy
        first, last = src[0], src[n - 1]
        for i in range(n):
            # pad[k] = src[min(max(k - radius, 0), n - 1)]
            k = i + radius
            acc = src[min(max(k - radius, 0), n - 1)] * w[radius]
            for jj in range(radius, 0, -1):
                a = src[min(max(k + jj - radius, 0), n - 1)]
                b = src[min(max(k - jj - radius, 0), n - 1)]
                acc += (a + b) * w[radius + jj]
            sm[c, i] = acc
        sm[c, 0] = first
        sm[c, n - 1] = last
    d = np.empty((2, n - 1))
    nd = np.empty(n - 1)
    for i in range(n - 1):
        dx = sm[0, i + 1] - sm[0, i]
        dy = sm[1, i + 1] - sm[1, i]
        d[0, i] = dx
        d[1, i] = dy
        nd[i] = math.sqrt(dx * dx + dy * dy)
    for i in range(n - 2):
        if not nd[i] > 1e-9:
            return _fail(sm, d, GENERAL)
        ex = sm[0, i + 1] - sm[0, n - 1]
        ey = sm[1, i + 1] - sm[1, n - 1]
        if not math.sqrt(ex * ex + ey * ey) > 1e-9:
            return _fail(sm, d, GENERAL)
    t = np.empty(n)
    t[0] = 0.0
    acc = 0.0
    for i in range(n - 1):  # cumsum, in order
        acc += nd[i]
        t[i + 1] = acc
    hh = np.empty(n - 1)
    for i in range(n - 1):
        hh[i] = t[i + 1] - t[i]
        if not hh[i] > 0.0:
            return _fail(sm, d, GENERAL)
    end = t[n - 1]
    cnt = int(math.ceil(end / step_m)) if end > 0.0 else 0  # np.arange(0.0, end, step_m): i * step_m
    if cnt < 0:
        cnt = 0
    k = cnt
    lim = 1e-6 * step_m
    while k > 0 and not end - (k - 1) * step_m > lim:
        k -= 1
    p = k + 1
    s = np.empty(p)
    for i in range(k):
        s[i] = i * step_m
    s[k] = end
    slope = np.empty((2, n - 1))
    for c in range(2):
        for i in range(n - 1):
            slope[c, i] = d[c, i] / hh[i]
    # the natural system (planner._natural_system2): elimination down, substitution up
    w2 = n - 2
    m = np.zeros((2, n))
    piv = np.empty(w2)
    e = np.empty((2, w2))
    pv = 2.0 * (hh[0] + hh[1])
    piv[0] = pv
    vx = 6.0 * (slope[0, 1] - slope[0, 0])
    vy = 6.0 * (slope[1, 1] - slope[1, 0])
    e[0, 0] = vx
    e[1, 0] = vy
    for i in range(1, w2):
        o = hh[i]
        dg = 2.0 * (hh[i] + hh[i + 1])
        f = o / pv
        pv = dg - f * o
        piv[i] = pv
        vx = 6.0 * (slope[0, i + 1] - slope[0, i]) - f * vx
        vy = 6.0 * (slope[1, i + 1] - slope[1, i]) - f * vy
        e[0, i] = vx
        e[1, i] = vy
    vx = vx / pv
    vy = vy / pv
    m[0, w2] = vx
    m[1, w2] = vy
    for i in range(w2 - 2, -1, -1):
        o = hh[i + 1]
        vx = (e[0, i] - o * vx) / piv[i]
        vy = (e[1, i] - o * vy) / piv[i]
        m[0, i + 1] = vx
        m[1, i + 1] = vy
    j = np.empty(p, dtype=np.intp)
    buf = np.empty((3, p))
    for q in range(p):
        sq = s[q]
        lo, hi = 0, n  # searchsorted(t, sq, side="right"): the first t > sq
        while lo < hi:
            mid = (lo + hi) >> 1
            if t[mid] <= sq:
                lo = mid + 1
            else:
                hi = mid
        jq = min(max(lo - 1, 0), n - 2)
        j[q] = jq
        h = hh[jq]
        a = (t[jq + 1] - sq) / h
        b = 1.0 - a
        buf[0, q] = a
        buf[1, q] = b
        d1x = slope[0, jq] - (3.0 * a * a - 1.0) * h * m[0, jq] / 6.0 + (3.0 * b * b - 1.0) * h * m[0, jq + 1] / 6.0
        d1y = slope[1, jq] - (3.0 * a * a - 1.0) * h * m[1, jq] / 6.0 + (3.0 * b * b - 1.0) * h * m[1, jq + 1] / 6.0
        buf[2, q] = _nmax(math.sqrt(d1x * d1x + d1y * d1y), 1e-9)
    return SPLINE, sm, t, hh, d, slope, m, s, j, buf


@njit(**_OPTS)
def spline_b(sm, hh, slope, m, j, buf, cubes, xy, node_risk, rows, cols, stops, cruise, a_lat, slowdown, decel):
    """planner._smooth_common from the cubes on, then the risk of each point's nearest node
    of the path (``rows``, ``cols`` into the lattice's (R, C, 2) ``xy`` and (R, C)
    ``node_risk``) and planner.speed_limits: the points (P, 2) and their speed limits (P,)."""
    p = j.shape[0]
    n = sm.shape[1]
    pts = np.empty((p, 2))
    curv = np.empty(p)
    for q in range(p):
        jq = j[q]
        h = hh[jq]
        a, b = buf[0, q], buf[1, q]
        a3, b3, sp3 = cubes[0, q], cubes[1, q], cubes[2, q]
        d1x = d1y = d2x = d2y = 0.0
        for c in range(2):
            m0, m1 = m[c, jq], m[c, jq + 1]
            qq = (a3 - a) * m0
            qq += (b3 - b) * m1
            qq *= h
            qq *= h
            qq /= 6.0
            v = a * sm[c, jq]
            v += b * sm[c, jq + 1]
            v += qq
            pts[q, c] = v
            g = slope[c, jq]
            g -= (3.0 * a * a - 1.0) * h * m0 / 6.0
            g += (3.0 * b * b - 1.0) * h * m1 / 6.0
            dd = a * m0
            dd += b * m1
            if c == 0:
                d1x, d2x = g, dd
            else:
                d1y, d2y = g, dd
        curv[q] = (d1x * d2y - d1y * d2x) / sp3
    pts[0, 0], pts[0, 1] = sm[0, 0], sm[1, 0]
    pts[p - 1, 0], pts[p - 1, 1] = sm[0, n - 1], sm[1, n - 1]
    return pts, _limits(pts, curv, xy, node_risk, rows, cols, stops, cruise, a_lat, slowdown, decel)


@njit(**_OPTS)
def line_path(xy, rows, cols, sx, sy, last_row, sep, step_m, node_risk, stops, cruise, a_lat, slowdown, decel):
    """planner.smooth_path of two way points (a line, no curvature: its degree-1 spline's
    values) and :func:`_limits`: ``ok``, the points (P, 2) and their speed limits (P,).
    ``ok`` False where way_points does not give two points (the caller takes numpy's path)."""
    ok, wx, wy = way_points(xy, rows, cols, sx, sy, last_row, sep)
    if not ok or wx.shape[0] != 2:
        return False, np.zeros((0, 2)), np.zeros(0)
    dx, dy = wx[1] - wx[0], wy[1] - wy[0]
    end = math.sqrt(dx * dx + dy * dy)
    if not end > 0.0:
        return False, np.zeros((0, 2)), np.zeros(0)
    cnt = int(math.ceil(end / step_m))  # np.arange(0.0, end, step_m), without the samples too near the end
    lim = 1e-6 * step_m
    k = 0
    for i in range(cnt):
        if end - i * step_m > lim:
            k = i + 1
    p = k + 1
    pts = np.empty((p, 2))
    for q in range(p):
        sq = q * step_m if q < k else end
        a = (end - sq) / end
        pts[q, 0] = a * wx[0] + (1.0 - a) * wx[1]
        pts[q, 1] = a * wy[0] + (1.0 - a) * wy[1]
    pts[0, 0], pts[0, 1] = wx[0], wy[0]
    pts[p - 1, 0], pts[p - 1, 1] = wx[1], wy[1]
    return True, pts, _limits(pts, np.zeros(p), xy, node_risk, rows, cols, stops, cruise, a_lat, slowdown, decel)


@njit(**_OPTS)
def _limits(pts, curv, xy, node_risk, rows, cols, stops, cruise, a_lat, slowdown, decel):
    """The risk of each point's nearest node of the path (``rows``, ``cols`` into the
    lattice's (R, C, 2) ``xy`` and (R, C) ``node_risk``), then planner.speed_limits."""
    p = pts.shape[0]
    # each point's risk: one risk on the whole path, or that of its nearest node (the first nearest)
    k = rows.shape[0]
    path_risk = np.empty(k)
    node_x = np.empty(k)
    node_y = np.empty(k)
    for i in range(k):
        path_risk[i] = node_risk[rows[i], cols[i]]
        node_x[i] = xy[rows[i], cols[i], 0]
        node_y[i] = xy[rows[i], cols[i], 1]
    same = True
    for i in range(k):
        if not path_risk[i] == path_risk[0]:
            same = False
            break
    point_risk = np.empty(p)
    for q in range(p):
        if same:
            point_risk[q] = path_risk[0]
            continue
        best, best_d = 0, np.inf
        for i in range(k):
            dx = pts[q, 0] - node_x[i]
            dy = pts[q, 1] - node_y[i]
            dd = dx * dx + dy * dy
            if dd < best_d or (i == 0):
                best, best_d = i, dd
        point_risk[q] = path_risk[best]
    # speed_limits
    v = np.empty(p)
    for q in range(p):
        kk = abs(curv[q])
        bend = a_lat / kk if kk != 0.0 else np.inf
        lim = _nmin(math.sqrt(bend), cruise)
        r = _nmin(_nmax(point_risk[q], 0.0), 1.0)
        v[q] = _nmin(lim, cruise * (1.0 - slowdown * r))
    if stops and p:
        v[p - 1] = 0.0
    if p > 1:
        a2 = 2.0 * decel
        nxt = v[p - 1]
        for q in range(p - 2, -1, -1):
            dx = pts[q + 1, 0] - pts[q, 0]
            dy = pts[q + 1, 1] - pts[q, 1]
            reach = math.sqrt(nxt * nxt + a2 * math.sqrt(dx * dx + dy * dy))
            own = v[q]
            nxt = reach if reach < own else own
            v[q] = nxt
    for q in range(p):
        v[q] = _nmax(v[q], 0.0)
    return v


@njit(**_OPTS)
def preview_risk(risk, feasible, rows):
    """planner.preview_risk: the worst risk of each column over the node and the ``rows``
    rows after it, an infeasible node counting as 1 (a maximum: exact in any order)."""
    n_rows, n_cols = risk.shape
    out = np.empty((n_rows, n_cols))
    for r in range(n_rows):
        for c in range(n_cols):
            v = risk[r, c] if feasible[r, c] else 1.0
            for k in range(1, min(rows, n_rows - 1 - r) + 1):
                w = risk[r + k, c] if feasible[r + k, c] else 1.0
                v = _nmax(v, w)
            out[r, c] = v
    return out


# ---------------------------------------------------------------------------- risk
@njit(**_OPTS)
def _poly(e):
    return 0.0667 * e * e * e - 0.3 * e * e + 0.0333 * e + 1.0


@njit(**_OPTS)
def hazard_risk(ax, ay, order, table, ox, oy, h, nx, ny, hx, hy, hv, hl, hw, fx, fy, hwt, spacing, horizon, radius,
                monotone, static):
    """risk._expand's probe points of the hazards (columns: centre, speed, footprint, cos and
    sin of the yaw, class weight; each footprint's grid of points at ``spacing``, along-major),
    their probes over ``horizon`` and :func:`dynamic_risk` of them: the risk and the ETA."""
    m = hx.shape[0]
    ka = np.empty(m, dtype=np.intp)
    kw = np.empty(m, dtype=np.intp)
    total = 0
    for i in range(m):
        ka[i] = int(_nmax(np.ceil(hl[i] / spacing - 1e-9), 1.0))
        kw[i] = int(_nmax(np.ceil(hw[i] / spacing - 1e-9), 1.0))
        total += ka[i] * kw[i]
    x = np.empty(total)
    y = np.empty(total)
    dx = np.empty(total)
    dy = np.empty(total)
    v = np.empty(total)
    w = np.empty(total)
    p = 0
    for i in range(m):
        la, lw = hl[i] / ka[i], hw[i] / kw[i]
        fxi, fyi = fx[i], fy[i]
        reach = horizon * hv[i]
        for ia in range(ka[i]):
            a = (ia + 0.5) * la - hl[i] / 2
            for ib in range(kw[i]):
                b = (ib + 0.5) * lw - hw[i] / 2
                px = hx[i] + (a * fxi + b * -fyi)
                py = hy[i] + (a * fyi + b * fxi)
                x[p], y[p] = px, py
                dx[p] = (px + reach * fxi) - px
                dy[p] = (py + reach * fyi) - py
                v[p], w[p] = hv[i], hwt[i]
                p += 1
    return dynamic_risk(ax, ay, order, table, ox, oy, h, nx, ny, x, y, dx, dy, v, w, radius, monotone, static)


@njit(**_OPTS)
def dynamic_risk(ax, ay, order, table, ox, oy, h, nx, ny, x0, y0, dx, dy, v, w, radius, monotone, static):
    """risk.compute_risk's dynamic part and the sum: every anchor-probe pair of
    risk._segment_pairs, in its order (probe by probe, its cells column by column, each
    cell's anchors), the near ones' ETA and weighted risk summed per anchor in that order
    (np.bincount's), the smallest ETA per anchor; then the static layer (none: empty)
    added and the sum clipped at 1. ``table`` (2, nx * ny): each cell's first place in ``order``
    and its count."""
    n = ax.shape[0]
    m = x0.shape[0]
    acc = np.zeros(n)
    eta = np.full(n, np.inf)
    ix0 = np.empty(m, dtype=np.int64)
    ix1 = np.empty(m, dtype=np.int64)
    iy0 = np.empty(m, dtype=np.int64)
    iy1 = np.empty(m, dtype=np.int64)
    cells = 0
    for i in range(m):
        xa, ya = x0[i], y0[i]
        xb, yb = xa + dx[i], ya + dy[i]
        lx = _nmin(_nmax(np.floor((_nmin(xa, xb) - radius - ox) / h), 0.0), float(nx))
        ly = _nmin(_nmax(np.floor((_nmin(ya, yb) - radius - oy) / h), 0.0), float(ny))
        ux = _nmin(_nmax(np.floor((_nmax(xa, xb) + radius - ox) / h), -1.0), float(nx - 1))
        uy = _nmin(_nmax(np.floor((_nmax(ya, yb) + radius - oy) / h), -1.0), float(ny - 1))
        ix0[i], iy0[i], ix1[i], iy1[i] = int(lx), int(ly), int(ux), int(uy)
        cells += max(ix1[i] - ix0[i] + 1, 0) * max(iy1[i] - iy0[i] + 1, 0)
    along = cells > 16 * m  # long segments: only the cells along them
    reach = radius + h * math.sqrt(0.5) + 1e-6
    reach2 = reach * reach
    for i in range(m):
        xa, ya, sx, sy = x0[i], y0[i], dx[i], dy[i]
        l2 = sx * sx + sy * sy
        long_ = l2 > 1e-12
        vp = v[i]
        for cx in range(ix0[i], ix1[i] + 1):
            for cy in range(iy0[i], iy1[i] + 1):
                if along:
                    rx = ox + (cx + 0.5) * h - xa
                    ry = oy + (cy + 0.5) * h - ya
                    t = (rx * sx + ry * sy) / l2 if long_ else 0.0
                    t = _nmin(_nmax(t, 0.0), 1.0)
                    ex = rx - t * sx
                    ey = ry - t * sy
                    if not ex * ex + ey * ey <= reach2:
                        continue
                key = cx * ny + cy
                first, cnt = table[0, key], table[1, key]
                for kk in range(first, first + cnt):
                    a = order[kk]
                    rx = ax[a] - xa
                    ry = ay[a] - ya
                    t = (rx * sx + ry * sy) / l2 if long_ else 0.0
                    t = _nmin(_nmax(t, 0.0), 1.0)
                    ex = rx - t * sx
                    ey = ry - t * sy
                    if not math.sqrt(ex * ex + ey * ey) <= radius:
                        continue
                    pe = math.sqrt(rx * rx + ry * ry) / (vp + 0.01)
                    if monotone:
                        r = 0.5 if vp < 0.5 else _poly(_nmin(pe, 3.0))
                    else:
                        r = _poly(_nmin(pe, 3.0)) if pe <= 3.0 else 0.5
                    acc[a] += w[i] * r
                    if pe < eta[a]:
                        eta[a] = pe
    risk = np.empty(n)
    for a in range(n):
        r = 0.0 + acc[a]
        if static.shape[0]:
            r += static[a]
        risk[a] = _nmin(r, 1.0)
    return risk, eta


@njit(**_OPTS)
def risk_bytes(risk, eta):
    """risk.to_uint8 and risk.eta_to_uint8 of (N,) risk and ETA, as uint8 arrays."""
    n = risk.shape[0]
    r8 = np.empty(n, dtype=np.uint8)
    e8 = np.empty(n, dtype=np.uint8)
    for i in range(n):
        r = _nmin(_nmax(risk[i], 0.0), 1.0) * 255.0
        r8[i] = np.uint8(np.rint(r))
        e = eta[i]
        if np.isfinite(e) and e < 25.5:
            e8[i] = np.uint8(_nmin(np.rint(_nmax(e, 0.0) * 10.0), 254.0))
        else:
            e8[i] = 255
    return r8, e8


# ---------------------------------------------------------------------------- fusion
@njit(**_OPTS)
def groups(masks, ends, a, dist, gate_m):
    """fusion._groups with each track's sources as the bits of ``masks``: the group of every
    track and the first track of every group."""
    n = masks.shape[0]
    group = np.full(n, -1, dtype=np.intp)
    first = np.empty(n, dtype=np.intp)
    held = np.empty(n, dtype=np.int64)
    ng = 0
    for i in range(n):
        best, best_d = -1, gate_m
        for k in range(ends[i], ends[i + 1]):
            j = a[k]
            g = group[j]
            if first[g] == j and dist[k] <= best_d and (held[g] & masks[i]) == 0:
                best, best_d = g, dist[k]
        if best < 0:
            group[i] = ng
            first[ng] = i
            held[ng] = masks[i]
            ng += 1
        else:
            group[i] = best
            held[best] |= masks[i]
    return group, first[:ng]


@njit(**_OPTS)
def near_pairs(ax, ay, bx, by, reach, h, ox, oy, nx, ny, once):
    """fusion._near_pairs' pairs (i, j), point i of a and j of b with dx * dx + dy * dy <= the
    slack of i's reach squared (``once``: a and b the same points, each pair once as i < j),
    looked for in the 3 x 3 cells of ``h`` around each point of a: the same set, in its own
    order (its callers sort them)."""
    nb = bx.shape[0]
    key = np.empty(nb, dtype=np.intp)
    count = np.zeros(nx * ny + 1, dtype=np.intp)
    for j in range(nb):
        k = (int(np.floor((bx[j] - ox) / h)) + 1) * ny + int(np.floor((by[j] - oy) / h)) + 1
        key[j] = k
        count[k + 1] += 1
    for k in range(nx * ny):
        count[k + 1] += count[k]  # each cell's first place
    order = np.empty(nb, dtype=np.intp)
    fill = count[:-1].copy()
    for j in range(nb):
        order[fill[key[j]]] = j
        fill[key[j]] += 1
    out_i = []
    out_j = []
    for i in range(ax.shape[0]):
        slack = reach[i] * (1 + 1e-9) + 1e-9
        s2 = slack * slack
        ka = (int(np.floor((ax[i] - ox) / h)) + 1) * ny + int(np.floor((ay[i] - oy) / h)) + 1
        for dxc in (-1, 0, 1):
            for dyc in (-1, 0, 1):
                c = ka + dxc * ny + dyc
                for q in range(count[c], count[c + 1]):
                    j = order[q]
                    if once and j <= i:
                        continue
                    dx, dy = bx[j] - ax[i], by[j] - ay[i]
                    if dx * dx + dy * dy <= s2:
                        out_i.append(i)
                        out_j.append(j)
    return np.array(out_i, dtype=np.intp), np.array(out_j, dtype=np.intp)


def warm() -> None:
    """Compile (or load from the cache) every kernel for the types the callers pass."""
    wx = np.array([0.0, 1.0, 2.0, 3.0, 4.0])
    wy = np.array([0.0, 0.1, 0.3, 0.2, 0.0])
    w = np.array([0.25, 0.5, 0.25])
    xy = np.stack([wx, wy], axis=1).reshape(5, 1, 2)
    rows = np.arange(5, dtype=np.intp)
    cols = np.zeros(5, dtype=np.intp)
    ok, sm, t, hh, d, slope, m, s, j, buf = spline_a(xy, rows, cols, -1.0, 0.0, 4, 0.2, w, 1, 0.5)
    cubes = buf**3
    spline_b(sm, hh, slope, m, j, buf, cubes, xy, wy.reshape(5, 1), rows, cols, True, 8.0, 3.0, 0.5, 2.5)
    line_path(xy, rows, cols, -1.0, 0.0, 4, 0.2, 0.5, wy.reshape(5, 1), True, 8.0, 3.0, 0.5, 2.5)
    preview_risk(wy.reshape(5, 1), np.ones((5, 1), dtype=np.bool_), 4)
    ax = np.array([0.0, 1.0])
    ax.setflags(write=False)  # as an AnchorIndex holds them
    order = np.array([0, 1], dtype=np.intp)
    table = np.array([[0], [2]], dtype=np.intp)
    one = np.array([0.5])
    risk, eta = hazard_risk(ax, ax, order, table, 0.0, 0.0, 4.0, 1, 1, one, one, one, one, one, one, one, one, 1.9,
                            3.0, 2.0, False, np.zeros(2))
    risk_bytes(risk, eta)
    pts = np.array([0.0, 0.5, 3.0])
    near_pairs(pts, pts, pts, pts, np.full(3, 1.0), 1.001, 0.0, 0.0, 6, 6, True)
    near_pairs(pts, pts, pts, pts, np.full(3, 1.0), 1.001, 0.0, 0.0, 6, 6, False)
    groups(np.array([1, 2], dtype=np.int64), np.array([0, 0, 1], dtype=np.intp), np.array([0], dtype=np.intp),
           np.array([0.5]), 2.0)
