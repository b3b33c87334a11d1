"""rmpc_disturbance_bound: the best any controller can do under rmpc_sim's noise.

``rmpc_sim --disturbance uniform`` adds, after every period T, independent uniform noise
|d| <= d_max to each chained coordinate (x1, xi1, xi2).  (xi2, xi1) is the goal's position
in the robot's frame, so the noise on x1 (turning robot and position together about the
goal) leaves it unchanged, and the distance to the goal is |(xi1, xi2)|.  In one period a
unicycle with |v| <= v_max, |omega| <= omega_max moves that vector by a chord of length
s sinc(delta / 2) (s = v T) along the heading turned by delta / 2 (delta = omega T) and
turns it by delta: exactly, for any controller.

This tool computes, by dynamic programming on a grid of (xi2, xi1), the largest
probability over *all* policies (any feedback of the exact state, even one that knows when
the run ends) that the robot is within ``radius`` of the goal after the last period:

    V_0(e) = 1[|e| <= radius],  V_k+1(e) = max_(s, delta) E_d V_k(f(e, s, delta) + d),

with the expectation over the uniform noise done as a separable (trapezoid-rule) box filter
and bilinear interpolation between grid points.  The answer is
max_e V_K(e), which stops changing after a few dozen periods.  The grid (``--grid``) and
the control grid limit the accuracy: the value is an estimate from below of the grid
model's optimum, and finer grids give slightly larger values (see the README).
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Sequence

import numpy as np

from rmpc_controller.tools.sim_cli import print_result

__all__ = ['best_end_probability', 'main']


def best_end_probability(*, radius: float = 0.1, d_max: float = 0.05, v_max: float = 0.5,
                         omega_max: float = 0.5, period: float = 0.1, ticks: int = 40,
                         grid: float = 0.005, extent: float = 0.8, n_step: int = 11,
                         n_turn: int = 7) -> dict[str, float]:
    """Best probability of ending within ``radius`` (see the module docstring).

    Parameters
    ----------
    radius : float
        Goal radius [m].
    d_max : float
        Noise bound per period on xi1 and xi2 [m].
    v_max, omega_max : float
        Velocity bounds [m/s, rad/s].
    period : float
        Control period T [s].
    ticks : int
        Periods before the end that the value iteration looks ahead.
    grid : float
        Cell size of the (xi2, xi1) grid [m].
    extent : float
        Half width of the grid [m]; leaving it counts as failure.
    n_step, n_turn : int
        Number of values of s = v T and delta = omega T tried per period.

    Returns
    -------
    dict
        ``p_best`` (max over start states), ``p_at_goal`` (starting at the goal),
        ``ticks`` and the settings.
    """
    from scipy.ndimage import convolve1d, map_coordinates

    for name, val in (('radius', radius), ('grid', grid), ('extent', extent),
                      ('period', period)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f'{name} (={val!r}) must be a finite number > 0')
    for name, val in (('d_max', d_max), ('v_max', v_max), ('omega_max', omega_max)):
        if not (math.isfinite(val) and val >= 0):
            raise ValueError(f'{name} (={val!r}) must be a finite number >= 0')
    if extent < 2 * radius:
        raise ValueError(f'extent (={extent}) must be at least 2 radius (={2 * radius})')
    cells = d_max / grid
    if abs(cells - round(cells)) > 1e-9 * max(1.0, cells):
        raise ValueError(f'd_max (={d_max}) must be a whole number of grid cells '
                         f'(grid = {grid}), or the noise would be rounded')
    if int(ticks) < 1 or int(n_step) < 1 or int(n_turn) < 1:
        raise ValueError('ticks, n_step and n_turn must be integers >= 1')
    g = np.arange(-extent, extent + grid / 2, grid)
    e2, e1 = np.meshgrid(g, g, indexing='ij')
    value = (np.hypot(e2, e1) <= radius).astype(float)
    half = int(round(d_max / grid))
    # the uniform density on [-d_max, d_max] by the trapezoid rule (end points weigh 1/2),
    # so the discrete noise has the continuous variance up to O(grid^2)
    kernel = np.ones(2 * half + 1)
    kernel[[0, -1]] = 0.5
    kernel /= kernel.sum()
    maps = []
    for delta in np.linspace(-omega_max * period, omega_max * period, int(n_turn)):
        chord = np.sinc(delta / (2 * math.pi))   # sin(delta/2) / (delta/2)
        for s in np.linspace(-v_max * period, v_max * period, int(n_step)):
            # the goal seen from the robot: translate by the chord, then turn by delta
            a = delta / 2
            c2 = e2 - s * chord * math.cos(a)
            c1 = e1 + s * chord * math.sin(a)
            n2 = math.cos(delta) * c2 - math.sin(delta) * c1
            n1 = math.sin(delta) * c2 + math.cos(delta) * c1
            maps.append(np.array([(n2 + extent) / grid, (n1 + extent) / grid]))
    for _ in range(int(ticks)):
        noisy = value
        if half:
            for axis in (0, 1):
                noisy = convolve1d(noisy, kernel, axis=axis, mode='constant', cval=0.0)
        best = np.zeros_like(value)
        for m in maps:
            np.maximum(best, map_coordinates(noisy, m, order=1, mode='constant', cval=0.0),
                       out=best)
        value = best
    mid = len(g) // 2
    return {'p_best': float(value.max()), 'p_at_goal': float(value[mid, mid]),
            'ticks': int(ticks), 'radius_m': radius, 'd_max': d_max, 'v_max': v_max,
            'omega_max': omega_max, 'period_s': period, 'grid_m': grid,
            'controls': int(n_step) * int(n_turn)}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_disturbance_bound``."""
    p = argparse.ArgumentParser(prog='rmpc_disturbance_bound',
                                description=__doc__.splitlines()[0])
    p.add_argument('--radius', type=float, default=0.1)
    p.add_argument('--d-max', type=float, default=0.05)
    p.add_argument('--v-max', type=float, default=0.5)
    p.add_argument('--omega-max', type=float, default=0.5)
    p.add_argument('--period', type=float, default=0.1)
    p.add_argument('--ticks', type=int, default=40)
    p.add_argument('--grid', type=float, default=0.005)
    p.add_argument('--json', action='store_true')
    a = p.parse_args(argv)
    try:
        out = best_end_probability(radius=a.radius, d_max=a.d_max, v_max=a.v_max,
                                   omega_max=a.omega_max, period=a.period, ticks=a.ticks,
                                   grid=a.grid)
    except ValueError as e:
        print(f'rmpc_disturbance_bound: error: {e}', file=sys.stderr)
        return 2
    print_result(out, a.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
