"""rmpc_disturbance_bound: the best any controller can do under rmpc_sim's noise.

``rmpc_sim --disturbance uniform`` adds, after every period T, independent uniform noise
|d| <= d_max to each chained coordinate (x1, xi1, xi2) (``simulate`` in
:mod:`rmpc_controller.tools.sim_cli`: the pose goes to chained form, gets the noise and comes
back).  (xi2, -xi1) is the robot's position relative to the goal in the robot's own frame
(forward, left), so the noise on x1 (turning robot and position together about the goal)
leaves (xi1, xi2) unchanged, the noise on xi1, xi2 moves it by exactly (d1, d2), and the
distance to the goal is |(xi1, xi2)|.  In one period the exact unicycle (after the
saturation, |v| <= v_max, |omega| <= omega_max) moves the robot by a chord of length
s sinc(delta / 2) (s = v T) along its heading turned by delta / 2 (delta = omega T) and
turns it by delta, which moves (xi2, xi1) by a map of its own: the state (xi2, xi1) is
exact and complete, for any controller.

Two bounds, both by dynamic programming on a grid of (xi2, xi1), over *all* feedback
policies of the exact state, with the expectation over the uniform noise done as a
separable (trapezoid-rule) box filter and bilinear interpolation between grid points:

* **final instant** (:func:`best_end_probability`): the largest probability, even for a
  policy that knows when the run ends, that the robot is within ``radius`` of the goal
  after the last period:

      V_0(e) = 1[|e| <= radius],  V_k+1(e) = max_(s, delta) E_d V_k(f(e, s, delta) + d),

  max_e V_K(e), which stops changing after a few dozen periods; leaving the grid counts as
  failure.
* **long run** (:func:`long_run_fraction`, ``--long-run``): the largest long-run average
  fraction of periods that end within ``radius`` (the average-reward optimum, the same for
  every start), by relative value iteration

      h_n+1(e) = r(e) + max_(s, delta) E_d h_n(f(e, s, delta) + d) - (same at e = 0),

  r = 1[|e| <= radius], until the span of h_n+1 - h_n is below ``tol``.  At every
  iteration min_e and max_e of (h_n+1 - h_n) bracket the optimal gain of the grid model
  (Odoni's bounds), so the result comes with a lower and an upper estimate.  Here a state
  beyond the grid is taken as the nearest edge point (0.8 m out, far from where an optimal
  policy ever goes; without it the long run would have an absorbing failure state).
  :func:`long_run_policy` returns the optimal stationary policy.
* **long run, the pose** (:func:`long_run_pose_fraction`, ``--long-run --pose``): the same
  for the periods that end within ``radius`` *and* with |heading error| <= ``heading_radius``
  (``hold_pose_fraction``: 0.1 m and 0.1 rad).  The state is then (xi2, xi1, x1): a period
  moves (xi2, xi1) as above and x1 by delta, then the noise adds d0 to x1 (|d0| <=
  ``d_heading``, by default d_max, as ``rmpc_sim --noise D``) and d1, d2 to xi1, xi2.  x1
  gets a grid of its own (``--angle-grid``, ``--angle-extent``; nearest edge beyond it, as
  in (xi2, xi1)), and the turns tried are all delta = k angle_grid up to omega_max T, so x1
  moves by whole cells and only (xi2, xi1) is interpolated (a sparse bilinear gather of rows
  of x1 values, then a shift of the x1 index).  The model is symmetric under (xi2, xi1) ->
  -(xi2, xi1) (driving in reverse) and (xi1, x1) -> -(xi1, x1) (the mirror image): only
  xi2, xi1 >= 0 gets the Bellman update.  The relative value is 0 at the goal pose;
  the bracket and the stop are as above.  :func:`long_run_pose_policy` returns the policy.

Nothing else of the robot enters: any history, any knowledge of the clock, and for the
position bounds any heading.  The grids (``--grid``, ``--pose-grid``, ``--angle-grid``) and
the control grid limit the accuracy: each value is an estimate of the grid model's optimum,
and finer grids give slightly different values (docs/results.md).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import math
import sys
import time
from typing import Sequence

import numpy as np

from rmpc_controller.core.hold_policy import (
    ANGLE_EXTENT,
    ANGLE_GRID,
    POSE_EXTENT,
    POSE_GRID,
    LongRunPosePolicy,
    check_pose,
    grid_axis,
    move,
    noise_kernel,
    solve_pose,
)
from rmpc_controller.core.metrics import HOLD_BOX, hold_fractions
from rmpc_controller.core.robot import VelocityLimits
from rmpc_controller.tools.sim_cli import print_result

__all__ = ['LongRunPolicy', 'LongRunPosePolicy', 'best_end_probability', 'long_run_fraction',
           'long_run_policy', 'long_run_pose_fraction', 'long_run_pose_policy', 'main',
           'replay_pose_policy']

#: the robot's velocity box (defaults of the command line and of the functions)
_BOX = VelocityLimits()
#: default grids of the pose problem (--pose): (xi2, xi1) cell and half width [m], x1 cell and
#: half width [rad]

FINAL_MEANING = ('best probability over all feedback policies (even ones that know when the '
                 'run ends) of being within radius_m of the goal after the last of `ticks` '
                 'periods: p_best from the best start, p_at_goal from the goal')
LONG_RUN_MEANING = ('best long-run fraction of periods that end within radius_m of the goal, '
                    'over all feedback policies (average-reward dynamic programming, the same '
                    'from every start): long_run_fraction, with the optimal gain of the grid '
                    'model bracketed by long_run_fraction_lower and long_run_fraction_upper')


def _check(radius: float, d_max: float, v_max: float, omega_max: float, period: float,
           grid: float, extent: float, n_step: int, n_turn: int) -> None:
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
    if int(n_step) < 1 or int(n_turn) < 1:
        raise ValueError('ticks, n_step and n_turn must be integers >= 1')


def _reward(e2: np.ndarray, e1: np.ndarray, radius: float) -> np.ndarray:
    """1 at the nodes within ``radius`` of the goal, those on the circle included."""
    return (np.hypot(e2, e1) <= radius * (1.0 + 1e-9)).astype(float)


def _controls(v_max: float, omega_max: float, period: float, n_step: int,
              n_turn: int) -> list[tuple[float, float]]:
    """(s, delta) = (v T, omega T) tried per period, smallest |s| + |delta| first."""
    out = [(float(s), float(d))
           for d in np.linspace(-omega_max * period, omega_max * period, int(n_turn))
           for s in np.linspace(-v_max * period, v_max * period, int(n_step))]
    return sorted(out, key=lambda c: abs(c[0]) / max(v_max * period, 1e-300) +
                  abs(c[1]) / max(omega_max * period, 1e-300))


def best_end_probability(*, radius: float = 0.1, d_max: float = 0.05, v_max: float = _BOX.v_max,
                         omega_max: float = _BOX.omega_max, period: float = 0.1, ticks: int = 40,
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

    _check(radius, d_max, v_max, omega_max, period, grid, extent, n_step, n_turn)
    if int(ticks) < 1:
        raise ValueError('ticks, n_step and n_turn must be integers >= 1')
    g = grid_axis(extent, grid)
    e2, e1 = np.meshgrid(g, g, indexing='ij')
    value = _reward(e2, e1, radius)
    half = int(round(d_max / grid))
    kernel = noise_kernel(d_max, grid)
    maps = []
    for s, delta in _controls(v_max, omega_max, period, n_step, n_turn):
        n2, n1 = move(e2, e1, s, delta)
        maps.append(np.array([(n2 - g[0]) / grid, (n1 - g[0]) / grid]))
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


@dataclass(frozen=True)
class LongRunPolicy:
    """The optimal stationary policy of the long-run problem (:func:`long_run_policy`).

    Attributes
    ----------
    axis : ndarray, shape (n,)
        Grid node coordinates [m], the same on the xi2 axis (first index) and xi1 (second).
    v, omega : ndarray, shape (n, n)
        Optimal command at each node [m/s, rad/s], indexed ``[xi2, xi1]``: the control
        maximising r + E_d h at the converged relative value h.
    relative_value : ndarray, shape (n, n)
        The converged relative value h (0 at the goal).
    period : float
        Control period T [s].
    gain : float
        The long-run fraction of :func:`long_run_fraction`.
    """

    axis: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    relative_value: np.ndarray
    period: float
    gain: float

    def command(self, xi1, xi2) -> tuple[np.ndarray, np.ndarray]:
        """Command (v, omega) [m/s, rad/s] at chained states (xi1, xi2) [m]: nearest node.

        The heading x1 does not matter; beyond the grid the edge nodes' commands apply.
        Arrays broadcast.
        """
        xi1, xi2 = np.broadcast_arrays(np.asarray(xi1, float), np.asarray(xi2, float))
        grid = self.axis[1] - self.axis[0]
        n = len(self.axis)
        i2 = np.clip(np.rint((xi2 - self.axis[0]) / grid), 0, n - 1).astype(int)
        i1 = np.clip(np.rint((xi1 - self.axis[0]) / grid), 0, n - 1).astype(int)
        return self.v[i2, i1], self.omega[i2, i1]


def _gather_setup(axis_n: int, n2: np.ndarray, n1: np.ndarray, lo: float, grid: float):
    """Bilinear gather of the grid at (n2, n1) [m], nearest beyond the edge."""
    x2 = np.clip((n2 - lo) / grid, 0.0, axis_n - 1.0)
    x1 = np.clip((n1 - lo) / grid, 0.0, axis_n - 1.0)
    i2 = np.minimum(np.floor(x2), axis_n - 2).astype(np.int32)
    i1 = np.minimum(np.floor(x1), axis_n - 2).astype(np.int32)
    return (i2 * axis_n + i1, (x2 - i2).astype(np.float32), (x1 - i1).astype(np.float32))


def _bilinear(flat: np.ndarray, n: int, base: np.ndarray, f2: np.ndarray,
              f1: np.ndarray) -> np.ndarray:
    v00 = flat[base]
    v01 = flat[base + 1]
    v10 = flat[base + n]
    v11 = flat[base + (n + 1)]
    a = v00 + f1 * (v01 - v00)
    b = v10 + f1 * (v11 - v10)
    return a + f2 * (b - a)


def _solve_long_run(*, radius: float, d_max: float, v_max: float, omega_max: float,
                    period: float, grid: float, extent: float, n_step: int, n_turn: int,
                    tol: float, max_iter: int, symmetric: bool = True):
    from scipy.ndimage import convolve1d

    _check(radius, d_max, v_max, omega_max, period, grid, extent, n_step, n_turn)
    if not (math.isfinite(tol) and tol > 0):
        raise ValueError(f'tol (={tol!r}) must be a finite number > 0')
    if int(max_iter) < 1:
        raise ValueError(f'max_iter (={max_iter!r}) must be an integer >= 1')
    t0 = time.perf_counter()
    axis = grid_axis(extent, grid)
    n = len(axis)
    mid = n // 2
    e2, e1 = np.meshgrid(axis, axis, indexing='ij')
    reward = _reward(e2, e1, radius)
    kernel = noise_kernel(d_max, grid)
    controls = _controls(v_max, omega_max, period, n_step, n_turn)
    # The model is symmetric under e -> -e (with s -> -s) and (xi2, xi1) -> (xi2, -xi1)
    # (with delta -> -delta), and so is the control grid: the value is even in both
    # coordinates, and only the quadrant xi2, xi1 >= 0 needs the Bellman update.
    sub = slice(mid, None) if symmetric else slice(None)
    q2, q1 = e2[sub, sub], e1[sub, sub]
    gathers = [_gather_setup(n, *move(q2, q1, s, d), axis[0], grid)
               for s, d in controls]
    r_sub = reward[sub, sub]

    def unfold(part: np.ndarray) -> np.ndarray:
        if not symmetric:
            return part
        part = np.concatenate([part[:0:-1], part], axis=0)
        return np.concatenate([part[:, :0:-1], part], axis=1)

    def expect(h: np.ndarray) -> np.ndarray:
        if kernel.size == 1:
            return h
        out = convolve1d(h, kernel, axis=0, mode='nearest')
        return convolve1d(out, kernel, axis=1, mode='nearest')

    h = reward.copy()
    lower, upper = 0.0, 1.0
    converged = False
    it = 0
    for it in range(1, int(max_iter) + 1):
        flat = expect(h).ravel()
        best = np.full(r_sub.shape, -np.inf)
        for base, f2, f1 in gathers:
            np.maximum(best, _bilinear(flat, n, base, f2, f1), out=best)
        new = r_sub + best
        diff = new - h[sub, sub]
        lower, upper = max(lower, float(diff.min())), min(upper, float(diff.max()))
        h = unfold(new - new[0, 0] if symmetric else new - new[mid, mid])
        if float(diff.max() - diff.min()) < tol:
            converged = True
            break
    # the greedy policy on the converged h, on the whole grid
    flat = expect(h).ravel()
    best = np.full(reward.shape, -np.inf)
    arg = np.zeros(reward.shape, int)
    for k, (s, d) in enumerate(controls):
        q = _bilinear(flat, n, *_gather_setup(n, *move(e2, e1, s, d), axis[0], grid))
        better = q > best + 1e-12
        best[better] = q[better]
        arg[better] = k
    ctrl = np.array(controls) / period
    gain = 0.5 * (lower + upper)
    policy = LongRunPolicy(axis=axis, v=ctrl[arg, 0], omega=ctrl[arg, 1], relative_value=h,
                           period=period, gain=gain)
    out = {'long_run_fraction': gain, 'long_run_fraction_lower': lower,
           'long_run_fraction_upper': upper, 'long_run_iterations': it,
           'long_run_converged': converged, 'long_run_tol': tol,
           'long_run_time_s': time.perf_counter() - t0, 'radius_m': radius, 'd_max': d_max,
           'v_max': v_max, 'omega_max': omega_max, 'period_s': period, 'grid_m': grid,
           'extent_m': extent, 'controls': len(controls)}
    return out, policy


def long_run_fraction(*, radius: float = 0.1, d_max: float = 0.05, v_max: float = _BOX.v_max,
                      omega_max: float = _BOX.omega_max, period: float = 0.1, grid: float = 0.005,
                      extent: float = 0.8, n_step: int = 11, n_turn: int = 7,
                      tol: float = 1e-4, max_iter: int = 2000) -> dict[str, float]:
    """Best long-run fraction of periods ending within ``radius`` (module docstring).

    Parameters are those of :func:`best_end_probability` (without ``ticks``), and

    tol : float
        Stop when the span of h_n+1 - h_n (the width of the bracket) is below this.
    max_iter : int
        Cap of the iterations (``long_run_converged`` is False if it is hit).

    Returns
    -------
    dict
        ``long_run_fraction`` (midpoint of the bracket), ``long_run_fraction_lower`` /
        ``_upper`` (the bracket of the grid model's optimal gain), ``long_run_iterations``,
        ``long_run_converged``, ``long_run_time_s`` and the settings.
    """
    return _solve_long_run(radius=radius, d_max=d_max, v_max=v_max, omega_max=omega_max,
                           period=period, grid=grid, extent=extent, n_step=n_step,
                           n_turn=n_turn, tol=tol, max_iter=max_iter)[0]


def long_run_policy(*, radius: float = 0.1, d_max: float = 0.05, v_max: float = _BOX.v_max,
                    omega_max: float = _BOX.omega_max, period: float = 0.1, grid: float = 0.005,
                    extent: float = 0.8, n_step: int = 11, n_turn: int = 7,
                    tol: float = 1e-4, max_iter: int = 2000) -> LongRunPolicy:
    """Solve as :func:`long_run_fraction` and return the optimal stationary policy.

    Replay it in a simulation with :meth:`LongRunPolicy.command` on the chained state.
    """
    return _solve_long_run(radius=radius, d_max=d_max, v_max=v_max, omega_max=omega_max,
                           period=period, grid=grid, extent=extent, n_step=n_step,
                           n_turn=n_turn, tol=tol, max_iter=max_iter)[1]


# ------------------------------------------------------------- long run, the pose (3-D)

POSE_MEANING = ('best long-run fraction of periods that end within radius_m of the goal and '
                'within heading_radius_rad of its heading (hold_pose_fraction), over all '
                'feedback policies (average-reward dynamic programming on (xi2, xi1, x1), the '
                'same from every start): long_run_pose_fraction, with the optimal gain of the '
                'grid model bracketed by long_run_pose_fraction_lower and '
                'long_run_pose_fraction_upper')


REPLAY_MEANING = ("the optimal stationary policy of the reward 1[pose held] + "
                  "replay_position_weight 1[position held] under --d-max, replayed from the "
                  "goal in rmpc_sim's plant under each noise: hold_fraction and "
                  "hold_pose_fraction of the last 30 s of 60 s, pooled over the runs; "
                  "replay_policy_gain is the policy's long-run average reward in the grid model")


def long_run_pose_fraction(*, radius: float = HOLD_BOX[0], heading_radius: float = HOLD_BOX[1],
                           d_max: float = 0.05, d_heading: float | None = None,
                           v_max: float = _BOX.v_max, omega_max: float = _BOX.omega_max,
                           period: float = 0.1, grid: float = POSE_GRID,
                           extent: float = POSE_EXTENT, angle_grid: float = ANGLE_GRID,
                           angle_extent: float = ANGLE_EXTENT, n_step: int = 11,
                           tol: float = 1e-4, max_iter: int = 2000,
                           symmetric: bool = True) -> dict[str, float]:
    """Best long-run fraction of periods ending within ``radius`` and ``heading_radius``.

    The state is (xi2, xi1, x1) (module docstring); the noise is uniform, |d| <= ``d_max``
    on xi1 and xi2 and |d| <= ``d_heading`` on x1 (default ``d_max``, as ``rmpc_sim
    --noise D``).

    Parameters
    ----------
    radius, heading_radius : float
        Goal box [m, rad]: distance and |heading error|.
    d_max, d_heading : float
        Noise bounds per period on (xi1, xi2) [m] (a whole number of ``grid`` cells) and on
        x1 [rad] (a whole number of ``angle_grid`` cells).
    v_max, omega_max, period : float
        Velocity bounds [m/s, rad/s] and control period T [s]; omega_max T must be a whole
        number of ``angle_grid`` cells: the turns tried are all k angle_grid up to it.
    grid, extent : float
        Cell size and half width of the (xi2, xi1) grid [m].
    angle_grid, angle_extent : float
        Cell size and half width of the x1 grid [rad].
    n_step : int
        Number of values of s = v T tried per period.
    tol, max_iter
        As :func:`long_run_fraction`.
    symmetric : bool
        Update only the quadrant xi2, xi1 >= 0 and unfold the rest by the model's two
        symmetries (exact; False updates every node, the check).

    Returns
    -------
    dict
        ``long_run_pose_fraction`` (midpoint of the bracket), ``long_run_pose_fraction_lower``
        / ``_upper``, ``long_run_pose_iterations``, ``long_run_pose_converged``,
        ``long_run_pose_time_s`` and the settings.
    """
    return solve_pose(radius=radius, heading_radius=heading_radius, d_max=d_max,
                                d_heading=d_heading, v_max=v_max, omega_max=omega_max,
                                period=period, grid=grid, extent=extent, angle_grid=angle_grid,
                                angle_extent=angle_extent, n_step=n_step, tol=tol,
                                max_iter=max_iter, symmetric=symmetric)[0]


def long_run_pose_policy(*, radius: float = HOLD_BOX[0], heading_radius: float = HOLD_BOX[1],
                         d_max: float = 0.05, d_heading: float | None = None,
                         v_max: float = _BOX.v_max, omega_max: float = _BOX.omega_max,
                         period: float = 0.1, grid: float = POSE_GRID,
                         extent: float = POSE_EXTENT, angle_grid: float = ANGLE_GRID,
                         angle_extent: float = ANGLE_EXTENT, n_step: int = 11,
                         tol: float = 1e-4, max_iter: int = 2000,
                         symmetric: bool = True,
                         position_weight: float = 0.0) -> LongRunPosePolicy:
    """Solve as :func:`long_run_pose_fraction` and return the optimal stationary policy.

    Replay it with :meth:`LongRunPosePolicy.command` on the chained state, or with
    :func:`replay_pose_policy`.  ``position_weight`` w >= 0 gives the policy of the mixed
    reward 1[pose held] + w 1[position held] (0: the pose alone; its ``gain`` is then the
    long-run average of that reward, no longer a fraction).
    """
    return solve_pose(radius=radius, heading_radius=heading_radius, d_max=d_max,
                                d_heading=d_heading, v_max=v_max, omega_max=omega_max,
                                period=period, grid=grid, extent=extent, angle_grid=angle_grid,
                                angle_extent=angle_extent, n_step=n_step, tol=tol,
                                max_iter=max_iter, symmetric=symmetric,
                                position_weight=position_weight)[1]


def replay_pose_policy(policy: LongRunPosePolicy, noise: float, *, runs: int = 100,
                       duration: float = 60.0, seed: int = 1,
                       box: tuple[float, float] = HOLD_BOX) -> dict[str, float | None]:
    """Replay ``policy`` in rmpc_sim's plant and noise; its hold fractions.

    ``runs`` robots start at the goal; each period the nearest node's command (saturated to
    the policy's own box) moves the exact unicycle, then |d| <= ``noise`` is added to each
    chained coordinate (x1, xi1, xi2), as ``rmpc_sim --noise D`` does.  Returns
    :func:`~rmpc_controller.core.metrics.hold_fractions` of the run (the last half of the
    periods, within ``box``).
    """
    from rmpc_controller.core.chained import from_chained, pose_error, to_chained, wrap_angle
    from rmpc_controller.core.kinematics import integrate_unicycle

    if not (math.isfinite(noise) and 0.0 <= noise <= 10.0):
        raise ValueError(f'noise (={noise!r}) must be in [0, 10]')
    if int(runs) != runs or runs < 1:
        raise ValueError(f'runs (={runs!r}) must be an integer >= 1')
    ticks = int(round(duration / policy.period))
    if ticks < 2:
        raise ValueError(f'duration (={duration!r}) must be at least 2 periods '
                         f'({2 * policy.period} s)')
    rng = np.random.default_rng(seed)
    goal = np.zeros(3)
    pose = np.zeros((int(runs), 3))
    dist, yaw = [np.zeros(int(runs))], [np.zeros(int(runs))]
    for _ in range(ticks):
        chi = to_chained(pose_error(pose, goal))
        v, w = policy.command(chi[:, 0], chi[:, 1], chi[:, 2])
        pose = integrate_unicycle(pose, v, w, policy.period)
        chi = to_chained(pose_error(pose, goal)) + rng.uniform(-noise, noise, pose.shape)
        pose = from_chained(chi)
        pose[:, 2] = wrap_angle(pose[:, 2])
        dist.append(np.hypot(pose[:, 0], pose[:, 1]))
        yaw.append(np.abs(pose[:, 2]))
    return hold_fractions(np.array(dist), np.array(yaw), box)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_disturbance_bound``."""
    p = argparse.ArgumentParser(prog='rmpc_disturbance_bound',
                                description=__doc__.splitlines()[0])
    p.add_argument('--radius', type=float, default=0.1)
    p.add_argument('--d-max', type=float, default=0.05,
                   help='noise bound per period on xi1 and xi2 [m] (default 0.05)')
    p.add_argument('--v-max', type=float, default=_BOX.v_max)
    p.add_argument('--omega-max', type=float, default=_BOX.omega_max)
    p.add_argument('--period', type=float, default=0.1)
    p.add_argument('--ticks', type=int, default=40)
    p.add_argument('--grid', type=float, default=0.005)
    p.add_argument('--extent', type=float, default=0.8,
                   help='half width of the (xi2, xi1) grid [m] (default 0.8)')
    p.add_argument('--long-run', action='store_true',
                   help='also the best long-run fraction of periods within --radius')
    p.add_argument('--tol', type=float, default=1e-4,
                   help='--long-run: width of the bracket at which to stop (default 1e-4)')
    p.add_argument('--pose', action='store_true',
                   help='with --long-run: also the best long-run fraction of periods within '
                        '--radius and --heading-radius (hold_pose_fraction)')
    pose_opts = {'--heading-radius': f'goal heading box [rad] (default {HOLD_BOX[1]})',
                 '--d-heading': 'noise bound per period on x1 [rad] (default: --d-max)',
                 '--pose-grid': f'cell of the (xi2, xi1) grid [m] (default {POSE_GRID})',
                 '--pose-extent': f'half width of the (xi2, xi1) grid [m] (default '
                                  f'{POSE_EXTENT})',
                 '--angle-grid': f'cell of the x1 grid [rad] (default {ANGLE_GRID})',
                 '--angle-extent': f'half width of the x1 grid [rad] (default '
                                   f'{ANGLE_EXTENT})'}
    for option, text in pose_opts.items():
        p.add_argument(option, type=float, default=None, help=f'--pose: {text}')
    p.add_argument('--replay', type=float, nargs='+', metavar='D',
                   help="--pose: replay the optimal policy (for --d-max) in rmpc_sim's plant "
                        'under noise D (each given), from the goal: its hold_fraction and '
                        'hold_pose_fraction, as rmpc_sim --runs R --noise D reports them')
    p.add_argument('--position-weight', type=float, default=None, metavar='W',
                   help='--replay: the policy of the reward 1[pose held] + W 1[position '
                        "held] (default 0: the pose bound's own policy)")
    p.add_argument('--replay-runs', type=int, default=None, metavar='R',
                   help='--replay: runs per noise (default 100)')
    p.add_argument('--replay-seed', type=int, default=None, metavar='S',
                   help='--replay: seed of the noise (default 1)')
    p.add_argument('--json', action='store_true')
    a = p.parse_args(argv)
    common = dict(radius=a.radius, d_max=a.d_max, v_max=a.v_max, omega_max=a.omega_max,
                  period=a.period, grid=a.grid, extent=a.extent)

    def given(option: str):
        return getattr(a, option[2:].replace('-', '_'))

    pose = dict(radius=a.radius, d_max=a.d_max, v_max=a.v_max, omega_max=a.omega_max,
                period=a.period, tol=a.tol, n_step=11, max_iter=2000,
                heading_radius=given('--heading-radius'), d_heading=given('--d-heading'),
                grid=given('--pose-grid'), extent=given('--pose-extent'),
                angle_grid=given('--angle-grid'), angle_extent=given('--angle-extent'))
    for key, default in (('heading_radius', HOLD_BOX[1]), ('grid', POSE_GRID),
                         ('extent', POSE_EXTENT), ('angle_grid', ANGLE_GRID),
                         ('angle_extent', ANGLE_EXTENT)):
        pose[key] = default if pose[key] is None else pose[key]
    labels = {'grid': 'pose_grid', 'extent': 'pose_extent'}
    try:
        if a.pose and not a.long_run:
            raise ValueError('--pose needs --long-run')
        replay_opts = ('--position-weight', '--replay-runs', '--replay-seed')
        if a.replay is None:
            unused = [o for o in replay_opts if given(o) is not None]
            if unused:
                raise ValueError(f'{unused[0]} needs --replay')
        if not a.pose:
            unused = [o for o in (*pose_opts, '--replay') if given(o) is not None]
            if unused:
                raise ValueError(f'{unused[0]} needs --pose')
        else:   # before the position problems, which take a minute (also the replay's)
            check_pose(labels, **dict(pose, d_heading=(a.d_max if pose['d_heading'] is None
                                                        else pose['d_heading'])))
        if a.pose and a.replay is not None:
            weight = 0.0 if a.position_weight is None else a.position_weight
            runs = 100 if a.replay_runs is None else a.replay_runs
            seed = 1 if a.replay_seed is None else a.replay_seed
            for d in a.replay:
                if not (math.isfinite(d) and 0.0 <= d <= 10.0):
                    raise ValueError(f'--replay (={d!r}) must be in [0, 10]')
            if runs < 1:
                raise ValueError(f'--replay-runs (={runs}) must be an integer >= 1')
            if not (math.isfinite(weight) and weight >= 0):
                raise ValueError(f'--position-weight (={weight!r}) must be a finite number '
                                 '>= 0')
        t0 = time.perf_counter()
        out = best_end_probability(ticks=a.ticks, **common)
        if a.long_run:
            out['final_instant_time_s'] = time.perf_counter() - t0
            out['final_instant_meaning'] = FINAL_MEANING
            out.update(long_run_fraction(tol=a.tol, **common))
            out['long_run_meaning'] = LONG_RUN_MEANING
        if a.pose:
            res, policy = solve_pose(labels=labels, **pose)
            out.update(res)
            out['long_run_pose_meaning'] = POSE_MEANING
        if a.pose and a.replay is not None:
            if weight > 0:
                policy = solve_pose(labels=labels, position_weight=weight,
                                              **pose)[1]
            out['replay_position_weight'] = weight
            out['replay_policy_gain'] = policy.gain
            out['replay'] = [dict(noise=d, runs=runs, seed=seed,
                                  **replay_pose_policy(policy, d, runs=runs, seed=seed))
                             for d in a.replay]
            out['replay_meaning'] = REPLAY_MEANING
    except ValueError as e:
        print(f'rmpc_disturbance_bound: error: {e}', file=sys.stderr)
        return 2
    print_result(out, a.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
