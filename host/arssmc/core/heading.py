"""Headings over any number of turns: angle differences taken modulo 2 pi.

The pose sensor reports the heading reduced to [-pi, pi] (as a localisation system does), and
everything that subtracts two headings (the heading error of the laws, the velocity estimator's
difference, the board's pose gate) takes the difference modulo 2 pi, so a run may turn any
number of times without a value growing. The board does the same arithmetic in float32:

    wrap32(d) = d                               when |d| <= PI32
              = d - TWO_PI32 k,  k = floor(d INV_TWO_PI32 + 0.5)   otherwise

with every operation rounded to float32 in the order written (``PI32``, ``TWO_PI32`` and
``INV_TWO_PI32`` are the float32 roundings of pi, 2 pi and 1 / (2 pi)).
"""

from __future__ import annotations

import math

import numpy as np

PI32 = np.float32(math.pi)
TWO_PI32 = np.float32(2.0 * math.pi)
INV_TWO_PI32 = np.float32(1.0 / (2.0 * math.pi))
HALF32 = np.float32(0.5)


TWO_PI = 2.0 * math.pi


def wrap_pi(d: float) -> float:
    """``d`` reduced to about [-pi, pi] (float64): ``d`` when ``|d| <= pi``, else
    ``d - 2 pi floor(d / (2 pi) + 1/2)`` (plain IEEE operations, so the compiled evaluators
    compute the same bits)."""
    if -math.pi <= d <= math.pi:
        return d
    return d - TWO_PI * math.floor(d / TWO_PI + 0.5)


def wrap32(d):
    """The float32 reduction above (the board's); ``d`` a numpy float32."""
    if -PI32 <= d <= PI32:
        return d
    k = np.floor(d * INV_TWO_PI32 + HALF32)
    return d - TWO_PI32 * k
