"""The two numerical pieces the planner's path smoothing needs, in numpy.

``gaussian_filter1d`` and ``make_interp_spline`` have the call signatures (the part the
planner uses) and results of ``scipy.ndimage.gaussian_filter1d`` and
``scipy.interpolate.make_interp_spline``: the Gaussian filter sums in the same order
(the same values to the last bit in our tests), the spline is the same piecewise
polynomial solved another way (equal to about 1e-12 m). Importing
``scipy.interpolate`` took the cloud agent about 0.4 s of start-up (1.5 s on a slow
host); these take nothing to import.
"""

from __future__ import annotations

import functools

import numpy as np


def gaussian_filter1d(a: np.ndarray, sigma: float, axis: int = 0, mode: str = "nearest",
                      truncate: float = 4.0) -> np.ndarray:
    """A Gaussian filter along ``axis`` with the edge values extended (``mode="nearest"``);
    the kernel reaches ``truncate`` standard deviations, as scipy's."""
    if mode != "nearest":
        raise ValueError(f"mode {mode!r} is not supported (only 'nearest')")
    a = np.asarray(a, dtype=np.float64)
    if axis != 0:
        a = np.moveaxis(a, axis, 0)
    radius, w = _kernel(float(sigma), float(truncate))
    n = len(a)
    pad = np.concatenate([np.repeat(a[:1], radius, axis=0), a, np.repeat(a[-1:], radius, axis=0)])
    out = pad[radius:radius + n] * w[radius]
    for j in range(radius, 0, -1):  # a symmetric kernel: pairs from the outside in, as scipy sums them
        out += (pad[radius + j:radius + j + n] + pad[radius - j:radius - j + n]) * w[radius + j]
    return out if axis == 0 else np.moveaxis(out, 0, axis)


@functools.lru_cache(maxsize=16)
def _kernel(sigma: float, truncate: float) -> tuple[int, list[float]]:
    """The radius and weights of the Gaussian kernel (built once per sigma)."""
    radius = int(truncate * sigma + 0.5)
    x = np.arange(-radius, radius + 1)
    w = np.exp(-0.5 / (sigma * sigma) * x**2)
    return radius, (w / w.sum()).tolist()


class _PiecewiseCubic:
    """An interpolating spline through (t_i, y_i) given by its second derivatives at the
    knots (a cubic per interval; a line or one parabola for two or three points)."""

    def __init__(self, t: np.ndarray, y: np.ndarray, m: np.ndarray | None, quad: np.ndarray | None = None):
        self.t, self.y, self.m, self.quad = t, y, m, quad

    def __call__(self, s, nu: int = 0) -> np.ndarray:
        s = np.asarray(s, dtype=np.float64)
        t, y = self.t, self.y
        if self.quad is not None:  # one parabola: coefficients (3, D), highest power first
            c = self.quad
            if nu == 0:
                return (c[0] * s[..., None] + c[1]) * s[..., None] + c[2]
            if nu == 1:
                return 2.0 * c[0] * s[..., None] + c[1]
            return np.broadcast_to(2.0 * c[0], s.shape + c[0].shape).copy()
        j = np.minimum(np.maximum(t.searchsorted(s, side="right") - 1, 0), len(t) - 2)  # as np.clip
        h = (t[j + 1] - t[j])[..., None]
        A = (t[j + 1][..., None] - s[..., None]) / h
        B = 1.0 - A
        y0, y1 = y[j], y[j + 1]
        if self.m is None:  # a line
            if nu == 0:
                return A * y0 + B * y1
            if nu == 1:
                return (y1 - y0) / h
            return np.zeros(s.shape + y.shape[1:])
        m0, m1 = self.m[j], self.m[j + 1]
        if nu == 0:
            return A * y0 + B * y1 + ((A**3 - A) * m0 + (B**3 - B) * m1) * h * h / 6.0
        if nu == 1:
            return (y1 - y0) / h - (3.0 * A * A - 1.0) * h * m0 / 6.0 + (3.0 * B * B - 1.0) * h * m1 / 6.0
        if nu == 2:
            return A * m0 + B * m1
        raise ValueError(f"derivative order {nu} is not supported (0, 1 or 2)")

    def values_and_derivatives(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(self(s), self(s, nu=1), self(s, nu=2))``, the same values, with the
        interval of each ``s`` looked up once for all three."""
        if self.quad is not None or self.m is None:
            return self(s), self(s, nu=1), self(s, nu=2)
        s = np.asarray(s, dtype=np.float64)
        t, y = self.t, self.y
        j = np.minimum(np.maximum(t.searchsorted(s, side="right") - 1, 0), len(t) - 2)  # as np.clip
        j1 = j + 1
        t1 = t[j1]
        h = (t1 - t[j])[..., None]
        A = (t1[..., None] - s[..., None]) / h
        B = 1.0 - A
        y0, y1 = y[j], y[j1]
        m0, m1 = self.m[j], self.m[j1]
        value = A * y0 + B * y1 + ((A**3 - A) * m0 + (B**3 - B) * m1) * h * h / 6.0
        d1 = (y1 - y0) / h - (3.0 * A * A - 1.0) * h * m0 / 6.0 + (3.0 * B * B - 1.0) * h * m1 / 6.0
        return value, d1, A * m0 + B * m1


def make_interp_spline(t, y, k: int = 3, bc_type: str | None = None) -> _PiecewiseCubic:
    """The interpolating spline of degree ``k`` through ``(t[i], y[i])`` (``y`` (n, D)),
    ``t`` strictly increasing: k=3 with ``bc_type="natural"`` (second derivative 0 at
    both ends, n >= 4), k=1 through two points, k=2 through three (one parabola). The
    result is called as ``spline(s, nu=0|1|2)`` (value, first, second derivative)."""
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    n = len(t)
    h = t[1:] - t[:-1]  # np.diff(t)
    if n != len(y) or n < 2 or (h <= 0).any():
        raise ValueError("t must be strictly increasing, with one y per t")
    if k == 1 and n == 2 and bc_type is None:
        return _PiecewiseCubic(t, y, None)
    if k == 2 and n == 3 and bc_type is None:
        v = np.vander(t, 3)  # t^2, t, 1
        return _PiecewiseCubic(t, y, None, quad=np.linalg.solve(v, y))
    if k == 3 and bc_type == "natural" and n >= 4:
        slope = (y[1:] - y[:-1]) / h[:, None]  # np.diff(y, axis=0)
        m = np.zeros_like(y)
        m[1:-1] = _natural_system(h, 6.0 * (slope[1:] - slope[:-1]))
        return _PiecewiseCubic(t, y, m)
    raise ValueError(f"k={k}, bc_type={bc_type!r} with {n} points is not supported")


def _natural_system(h: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """The second derivatives (n - 2, D) at the inner knots of a natural cubic spline
    with knot spacings ``h`` (n - 1,): the tridiagonal system with 2 (h[i] + h[i + 1])
    on the diagonal and h[i + 1] beside it, right-hand side ``rhs`` (n - 2, D), solved
    by elimination down the rows and substitution back up (the Thomas algorithm; the
    matrix is strictly diagonally dominant, so no pivoting is needed). That is O(n);
    the dense solve it replaces was O(n^3) (a 300-point path took 1.4 ms) and, on a
    multi-threaded BLAS, waited for its threads on a busy host (24 ms)."""
    hl = h.tolist()
    w = len(hl) - 1
    off = hl[1:-1]  # beside the diagonal, either side
    low = [0.0] * w  # the elimination's multipliers
    piv = [0.0] * w  # the diagonal after elimination
    p = piv[0] = 2.0 * (hl[0] + hl[1])
    for i in range(1, w):
        f = low[i] = off[i - 1] / p
        p = piv[i] = 2.0 * (hl[i] + hl[i + 1]) - f * off[i - 1]
    cols = [c.tolist() for c in np.asarray(rhs, dtype=np.float64).reshape(w, -1).T]
    for b in cols:
        v = b[0]
        for i in range(1, w):
            v = b[i] = b[i] - low[i] * v
        v = b[-1] = v / piv[-1]
        for i in range(w - 2, -1, -1):
            v = b[i] = (b[i] - off[i] * v) / piv[i]
    return np.array(cols, dtype=np.float64).T
