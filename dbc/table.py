"""Look-up tables of the models (the emulators' and the TCU's own): linear interpolation, held beyond the ends."""
from __future__ import annotations

import bisect


def interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    """``ys`` at ``x`` by linear interpolation between the points of increasing ``xs``, held beyond its ends
    (bisect: on a scalar a fifth of ``np.interp``'s cost)."""
    if x <= xs[0]:
        return ys[0]
    if x >= xs[-1]:
        return ys[-1]
    i = bisect.bisect_right(xs, x)
    x0, x1 = xs[i - 1], xs[i]
    return ys[i - 1] + (ys[i] - ys[i - 1]) * (x - x0) / (x1 - x0)
