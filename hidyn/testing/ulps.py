"""Floating-point results of two code paths compared to a few units in the last place (ulps).

Two implementations of the same formula (a compiled kernel and the numpy code it replaces, a
fused and an unfused evaluation, two libraries) agree to round-off, not bit for bit: whether a
compiler contracts ``a * b + c`` into one fused multiply-add, or a BLAS sums in another order
or SIMD width, depends on the CPU. :func:`assert_ulp_close` allows ``ulps`` units of the
spacing of the larger of the two values, or of ``scale`` where the result comes out of a
cancellation of larger numbers (a cross product, a unit quaternion's small components, a
difference): a wrong element, a wrong sign, a wrong branch or a stale value still fails by
far more. Bit-identity stays the check where the same code runs twice.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def ulp_distance(actual: ArrayLike, desired: ArrayLike, scale: ArrayLike = 0.0) -> np.ndarray:
    """``|actual - desired|`` in spacings (``np.spacing``) of ``max(|actual|, |desired|, scale)``,
    element by element (0 where both are the same non-finite value, inf where only one is
    finite or they are different non-finite values)."""
    a, d = np.broadcast_arrays(np.asarray(actual, dtype=float), np.asarray(desired, dtype=float))
    magnitude = np.maximum(np.maximum(np.abs(a), np.abs(d)), np.abs(np.asarray(scale, dtype=float)))
    finite = np.isfinite(a) & np.isfinite(d)
    out = np.full(a.shape, np.inf)
    with np.errstate(invalid="ignore", over="ignore"):
        out[finite] = (np.abs(a - d) / np.spacing(magnitude))[finite]
    same = ~finite & ((a == d) | (np.isnan(a) & np.isnan(d)))
    out[same] = 0.0
    return out


def assert_ulp_close(actual: ArrayLike, desired: ArrayLike, ulps: float = 4.0,
                     scale: ArrayLike = 0.0, err_msg: str = "") -> None:
    """Assert ``actual`` and ``desired`` agree to ``ulps`` spacings of the larger of the two
    (or of ``scale``, broadcast against them: the magnitude of the numbers the result was
    computed from) element by element; NaN and infinities must sit at the same places.

    Raises:
        AssertionError: the shapes differ (a scalar ``desired`` is broadcast) or an element
            differs by more; the message names the worst element.
    """
    a, d = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    if d.shape != a.shape and d.shape != ():
        raise AssertionError(f"shapes differ: {a.shape} vs {d.shape} {err_msg}".rstrip())
    distance = ulp_distance(a, d, scale)
    if distance.size == 0 or float(distance.max()) <= ulps:
        return
    worst = np.unravel_index(int(np.argmax(distance)), distance.shape)
    a_w, d_w = np.broadcast_to(a, distance.shape)[worst], np.broadcast_to(d, distance.shape)[worst]
    raise AssertionError(
        f"not equal to {ulps:g} ulps: {int((distance > ulps).sum())} of {distance.size} elements "
        f"differ; the worst at index {tuple(int(i) for i in worst)}: {a_w!r} vs {d_w!r} "
        f"({distance[worst]:.3g} ulps) {err_msg}".rstrip()
    )
