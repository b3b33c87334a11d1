"""The optimal policy of holding a reached goal under a bounded disturbance (ROS-free).

Holding a goal under a disturbance of |d| <= D per period on each chained coordinate (x1,
xi1, xi2) is a Markov decision problem on the exact state (xi2, xi1, x1): a period of the
unicycle moves (xi2, xi1) by a map of its own and x1 by omega T, then the noise adds d.  Its
long-run average-reward optimum, over all feedback policies, is found by relative value
iteration on a grid (``rmpc_disturbance_bound --long-run --pose`` reports its gain as the
pose bound; :func:`hold_policy` solves and caches it).  The reward is 1[pose held] + w
1[position held] (w the ``position_weight``; 0.1 m and 0.1 rad, :data:`~.metrics.HOLD_BOX`).

What the optimal policy does (docs/results.md, "Holding the goal"): it turns at omega_max
nearly always, the way that shrinks the lateral error (xi1' = u1 xi2), stands off the goal
along its axis by a few centimetres so that the turn has a lever, and backs off at full speed
when the lateral error grows beyond about 0.13 m.  Quadratic costs in two QPs do not plan that:
the RMPC tracks the policy's rollout (:meth:`LongRunPosePolicy.rollout`) as the reference of
both QPs (:class:`~.rmpc.RMPC`, ``hold_policy``).

:func:`hold_policy` solves once per (velocity box, period, noise, weight) and keeps the result
in memory and in a cache directory (``RMPC_CACHE_DIR``, else ``$XDG_CACHE_HOME`` or
``~/.cache``, then ``rmpc_controller``): a solve takes 10-20 s, loading it milliseconds.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import math
import os
from pathlib import Path
import tempfile
import time
import zipfile

import numpy as np

from .chained import to_chained, wrap_finite
from .kinematics import integrate_unicycle
from .metrics import HOLD_BOX

__all__ = ['ANGLE_EXTENT', 'ANGLE_GRID', 'POSE_EXTENT', 'POSE_GRID', 'LongRunPosePolicy',
           'cache_dir', 'check_pose', 'grid_axis', 'hold_policy', 'hold_policy_for', 'move',
           'noise_kernel', 'solve_pose']

#: default grids of the pose problem: (xi2, xi1) cell and half width [m], x1 cell and half
#: width [rad]
POSE_GRID, POSE_EXTENT, ANGLE_GRID, ANGLE_EXTENT = 0.01, 0.4, 0.01, 0.6
#: the cache file format; a change of the solver that changes its policies bumps it
CACHE_VERSION = 2


def grid_axis(extent: float, grid: float) -> np.ndarray:
    """Grid nodes [m] of both axes: symmetric about the goal, which is a node."""
    m = int(round(extent / grid))
    return grid * np.arange(-m, m + 1)


def noise_kernel(d_max: float, grid: float) -> np.ndarray:
    """Uniform density on [-d_max, d_max] on the grid, by the trapezoid rule.

    The end points weigh 1/2, so the discrete noise has the continuous variance up to
    O(grid^2).
    """
    half = int(round(d_max / grid))
    kernel = np.ones(2 * half + 1)
    kernel[[0, -1]] = 0.5
    return kernel / kernel.sum()


def move(e2, e1, s: float, delta: float):
    """Return (xi2, xi1) after one period of (s, delta) = (v T, omega T) from (e2, e1)."""
    chord = np.sinc(delta / (2 * math.pi))   # sin(delta/2) / (delta/2)
    a = delta / 2
    # the robot, at (xi2, -xi1) in its own frame, moves by the chord, then turns by delta
    c2 = e2 + s * chord * math.cos(a)
    c1 = e1 - s * chord * math.sin(a)
    return (math.cos(delta) * c2 - math.sin(delta) * c1,
            math.sin(delta) * c2 + math.cos(delta) * c1)


@dataclass(frozen=True)
class LongRunPosePolicy:
    """The optimal stationary policy of the hold problem (:func:`hold_policy`).

    Attributes
    ----------
    axis : ndarray, shape (n,)
        Position node coordinates [m], the same on the xi2 axis (first index) and xi1
        (second).
    angle_axis : ndarray, shape (m,)
        Heading error nodes x1 [rad] (third index).
    v, omega : ndarray, shape (n, n, m)
        Optimal command at each node [m/s, rad/s], indexed ``[xi2, xi1, x1]``.
    relative_value : ndarray, shape (n, n, m)
        The converged relative value h (0 at the goal pose); empty when loaded from the
        cache.
    period : float
        Control period T [s].
    gain : float
        The long-run average reward: with ``position_weight`` 0 the fraction of periods
        that end with the pose held (``rmpc_disturbance_bound --long-run --pose``).
    """

    axis: np.ndarray
    angle_axis: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    relative_value: np.ndarray
    period: float
    gain: float

    def command(self, x1, xi1, xi2) -> tuple[np.ndarray, np.ndarray]:
        """Command (v, omega) [m/s, rad/s] at chained states (x1, xi1, xi2): nearest node.

        x1 [rad] is wrapped to (-pi, pi]; beyond the grid the edge nodes' commands apply.
        Arrays broadcast.
        """
        x1, xi1, xi2 = np.broadcast_arrays(np.asarray(x1, float), np.asarray(xi1, float),
                                           np.asarray(xi2, float))
        x1 = wrap_finite(x1)
        n, m = len(self.axis), len(self.angle_axis)
        grid = self.axis[1] - self.axis[0]
        cell = self.angle_axis[1] - self.angle_axis[0]
        i2 = np.clip(np.rint((xi2 - self.axis[0]) / grid), 0, n - 1).astype(int)
        i1 = np.clip(np.rint((xi1 - self.axis[0]) / grid), 0, n - 1).astype(int)
        i0 = np.clip(np.rint((x1 - self.angle_axis[0]) / cell), 0, m - 1).astype(int)
        return self.v[i2, i1, i0], self.omega[i2, i1, i0]

    def rollout(self, pose: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """Roll the policy out from ``pose`` (B, 3; goal frame), without noise.

        Returns the heading at steps 0..steps (B, steps + 1) [rad], unwrapped from the
        robot's own, and the position after each step (B, steps, 2) [m], the exact unicycle
        under the nearest node's command.
        """
        pose = np.array(pose, float).reshape(-1, 3)
        theta = np.empty((pose.shape[0], steps + 1))
        xy = np.empty((pose.shape[0], steps, 2))
        theta[:, 0] = pose[:, 2]
        for j in range(steps):
            v, w = self.command(*to_chained(pose).T)
            pose = np.atleast_2d(integrate_unicycle(pose, v, w, self.period))
            theta[:, j + 1] = theta[:, j] + w * self.period
            xy[:, j] = pose[:, :2]
        return theta, xy


def _cells(name: str, value: float, cell: float, cell_name: str,
           why: str = 'or it would be rounded') -> int:
    """``value`` / ``cell`` if it is a whole number (within rounding), else ValueError."""
    cells = value / cell
    if abs(cells - round(cells)) > 1e-9 * max(1.0, cells):
        raise ValueError(f'{name} (={value:.10g}) must be a whole number of {cell_name} cells '
                         f'({cell_name} = {cell:.10g}), {why}')
    return int(round(cells))


def check_pose(labels: dict[str, str], *, radius: float, heading_radius: float,
                d_max: float, d_heading: float, v_max: float, omega_max: float,
                period: float, grid: float, extent: float, angle_grid: float,
                angle_extent: float, n_step: int, tol: float, max_iter: int) -> int:
    """Check the pose problem's settings; return the turn cells K = omega_max T / angle_grid.

    ``labels`` renames parameters in the messages (the command line's options).
    """
    def name(key: str) -> str:
        return labels.get(key, key)

    for key, val in (('radius', radius), ('heading_radius', heading_radius), ('grid', grid),
                     ('extent', extent), ('angle_grid', angle_grid),
                     ('angle_extent', angle_extent), ('period', period), ('tol', tol)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f'{name(key)} (={val!r}) must be a finite number > 0')
    for key, val in (('d_max', d_max), ('d_heading', d_heading), ('v_max', v_max),
                     ('omega_max', omega_max)):
        if not (math.isfinite(val) and val >= 0):
            raise ValueError(f'{name(key)} (={val!r}) must be a finite number >= 0')
    if grid > radius:
        raise ValueError(f'{name("grid")} (={grid}) must be in (0, {name("radius")}] '
                         f'({name("radius")} = {radius})')
    if angle_grid > heading_radius:
        raise ValueError(f'{name("angle_grid")} (={angle_grid}) must be in '
                         f'(0, {name("heading_radius")}] ({name("heading_radius")} = '
                         f'{heading_radius})')
    if extent < 2 * radius:
        raise ValueError(f'{name("extent")} (={extent}) must be at least 2 {name("radius")} '
                         f'(={2 * radius})')
    if angle_extent < 2 * heading_radius:
        raise ValueError(f'{name("angle_extent")} (={angle_extent}) must be at least '
                         f'2 {name("heading_radius")} (={2 * heading_radius})')
    _cells(name('d_max'), d_max, grid, name('grid'))
    _cells(name('d_heading'), d_heading, angle_grid, name('angle_grid'))
    turn = _cells(f'{name("omega_max")} * {name("period")}', omega_max * period, angle_grid,
                  name('angle_grid'), 'as the turns tried are the whole cells up to it')
    for key, val in (('n_step', n_step), ('max_iter', max_iter)):
        if int(val) != val or int(val) < 1:
            raise ValueError(f'{name(key)} (={val!r}) must be an integer >= 1')
    return turn


def _bilinear_matrix(n: int, n2: np.ndarray, n1: np.ndarray, lo: float,
                     grid: float):
    """Sparse (points, n * n) matrix of the bilinear gather at (n2, n1) [m] (nearest edge).

    The weights stay float64, so that mirrored points get mirrored weights to rounding.
    """
    import scipy.sparse as sp

    x2 = np.clip((np.ravel(n2) - lo) / grid, 0.0, n - 1.0)
    x1 = np.clip((np.ravel(n1) - lo) / grid, 0.0, n - 1.0)
    i2 = np.minimum(np.floor(x2), n - 2)
    i1 = np.minimum(np.floor(x1), n - 2)
    f2, f1 = x2 - i2, x1 - i1
    base = (i2 * n + i1).astype(np.int32)
    cols = np.stack([base, base + 1, base + n, base + (n + 1)], axis=-1)
    vals = np.stack([(1 - f2) * (1 - f1), (1 - f2) * f1, f2 * (1 - f1), f2 * f1], axis=-1)
    indptr = np.arange(0, cols.size + 1, 4)
    return sp.csr_matrix((vals.ravel(), cols.ravel(), indptr), shape=(base.size, n * n))


def solve_pose(*, radius: float, heading_radius: float, d_max: float,
                         d_heading: float | None, v_max: float, omega_max: float,
                         period: float, grid: float, extent: float, angle_grid: float,
                         angle_extent: float, n_step: int, tol: float, max_iter: int,
                         symmetric: bool = True, labels: dict[str, str] | None = None,
                         position_weight: float = 0.0):
    from scipy.ndimage import convolve1d

    d_heading = d_max if d_heading is None else d_heading
    if not (math.isfinite(position_weight) and position_weight >= 0):
        name = (labels or {}).get('position_weight', 'position_weight')
        raise ValueError(f'{name} (={position_weight!r}) must be a finite number >= 0')
    turn = check_pose(labels or {}, radius=radius, heading_radius=heading_radius,
                       d_max=d_max, d_heading=d_heading, v_max=v_max, omega_max=omega_max,
                       period=period, grid=grid, extent=extent, angle_grid=angle_grid,
                       angle_extent=angle_extent, n_step=n_step, tol=tol, max_iter=max_iter)
    t0 = time.perf_counter()
    axis, angles = grid_axis(extent, grid), grid_axis(angle_extent, angle_grid)
    n, m = len(axis), len(angles)
    mid, amid = n // 2, m // 2
    e2, e1, th = np.meshgrid(axis, axis, angles, indexing='ij')
    near = np.hypot(e2, e1) <= radius * (1.0 + 1e-9)
    # 1[pose held] + w 1[position held] (w = 0: the pose bound)
    reward = (near & (np.abs(th) <= heading_radius * (1.0 + 1e-9))) + position_weight * near
    kernels = (noise_kernel(d_max, grid), noise_kernel(d_max, grid),
               noise_kernel(d_heading, angle_grid))
    steps = np.unique(np.linspace(-v_max * period, v_max * period, int(n_step)))
    turns = range(-turn, turn + 1)
    # The model is symmetric under (xi2, xi1) -> -(xi2, xi1) (with s -> -s) and under
    # (xi1, x1) -> -(xi1, x1) (with delta -> -delta), and so is the control grid: only the
    # quadrant xi2, xi1 >= 0 (all x1) needs the Bellman update.
    sub = slice(mid, None) if symmetric else slice(None)
    q2, q1 = e2[sub, sub, 0], e1[sub, sub, 0]
    points = q2.size
    per_turn = _transitions(q2, q1, axis, m, steps, turns, angle_grid)
    r_sub = reward[sub, sub]

    def unfold(part: np.ndarray) -> np.ndarray:
        if not symmetric:
            return part
        # xi1 < 0 from (xi2, -xi1, -x1), then xi2 < 0 from (-xi2, -xi1, x1)
        part = np.concatenate([part[:, :0:-1, ::-1], part], axis=1)
        return np.concatenate([part[:0:-1, ::-1], part], axis=0)

    def expect(h: np.ndarray) -> np.ndarray:
        for ax, kernel in enumerate(kernels):
            if kernel.size > 1:
                h = convolve1d(h, kernel, axis=ax, mode='nearest')
        return h

    goal = (0, 0, amid) if symmetric else (mid, mid, amid)
    h = reward.copy()
    lower, upper = 0.0, 1.0 + position_weight     # the reward's range
    converged = False
    it = 0
    for it in range(1, int(max_iter) + 1):
        flat = expect(h).reshape(n * n, m)
        best = None
        for mat, shift in per_turn:
            q = (mat @ flat).reshape(len(steps), points, m).max(axis=0)[:, shift]
            best = q if best is None else np.maximum(best, q, out=best)
        new = r_sub + best.reshape(r_sub.shape)
        diff = new - h[sub, sub]
        lower, upper = max(lower, float(diff.min())), min(upper, float(diff.max()))
        h = unfold(new - new[goal])
        if float(diff.max()) - float(diff.min()) < tol:
            converged = True
            break
    v, omega, n_controls = _greedy(expect(h).reshape(n * n, m), axis, m, steps, turns, turn,
                                   v_max, period, angle_grid)
    gain = 0.5 * (lower + upper)
    policy = LongRunPosePolicy(axis=axis, angle_axis=angles, v=v, omega=omega,
                               relative_value=h, period=period, gain=gain)
    out = {'long_run_pose_fraction': gain, 'long_run_pose_fraction_lower': lower,
           'long_run_pose_fraction_upper': upper, 'long_run_pose_iterations': it,
           'long_run_pose_converged': converged, 'long_run_pose_tol': tol,
           'long_run_pose_time_s': time.perf_counter() - t0, 'radius_m': radius,
           'heading_radius_rad': heading_radius, 'd_max': d_max, 'd_heading': d_heading,
           'v_max': v_max, 'omega_max': omega_max, 'period_s': period,
           'pose_grid_m': grid, 'pose_extent_m': float(axis[-1]),
           'angle_grid_rad': angle_grid, 'angle_extent_rad': float(angles[-1]),
           'pose_controls': n_controls, 'pose_states': int(reward.size),
           'position_weight': position_weight}
    return out, policy


def _transitions(q2: np.ndarray, q1: np.ndarray, axis: np.ndarray, m: int, steps: np.ndarray,
                 turns: range, angle_grid: float) -> list:
    """Per turn k (delta = k angle_grid): the (xi2, xi1) gathers of all steps s stacked.

    With each, the exact shift of the x1 index by k (clipped: nearest edge).
    """
    import scipy.sparse as sp

    n, grid = len(axis), axis[1] - axis[0]
    return [(sp.vstack([_bilinear_matrix(n, *move(q2, q1, s, k * angle_grid), axis[0], grid)
                        for s in steps], format='csr'), np.clip(np.arange(m) + k, 0, m - 1))
            for k in turns]


def _greedy(flat: np.ndarray, axis: np.ndarray, m: int, steps: np.ndarray, turns: range,
            turn: int, v_max: float, period: float, angle_grid: float):
    """Return the greedy policy on E h (``flat``, (n n, m)) on the whole grid: v, omega, #controls.

    Of the controls within 1e-9 of the best, the one of smallest |s| + |delta|.
    """
    n = len(axis)
    grid = axis[1] - axis[0]
    controls = sorted(((s, k) for k in turns for s in steps),
                      key=lambda c: abs(c[0]) / max(v_max * period, 1e-300) +
                      abs(c[1]) / max(turn, 1))
    best = np.full((n * n, m), -np.inf)
    arg = np.zeros((n * n, m), int)
    f2, f1 = np.meshgrid(axis, axis, indexing='ij')
    for i, (s, k) in enumerate(controls):
        mat = _bilinear_matrix(n, *move(f2, f1, s, k * angle_grid), axis[0], grid)
        q = (mat @ flat)[:, np.clip(np.arange(m) + k, 0, m - 1)]
        better = q > best + 1e-9
        best[better] = q[better]
        arg[better] = i
    ctrl = np.array([(s / period, k * angle_grid / period) for s, k in controls])
    return (ctrl[arg, 0].reshape(n, n, m), ctrl[arg, 1].reshape(n, n, m), len(controls))


def cache_dir() -> Path:
    """Return the directory of cached policies: ``RMPC_CACHE_DIR``, else the user's cache."""
    env = os.environ.get('RMPC_CACHE_DIR')
    if env:
        return Path(env)
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'rmpc_controller'


_MEMO: dict[str, LongRunPosePolicy] = {}


def hold_policy(*, v_max: float, omega_max: float, period: float, noise: float,
                position_weight: float, log=None, solve: bool = True,
                grid: float = POSE_GRID, extent: float = POSE_EXTENT,
                angle_grid: float = ANGLE_GRID,
                angle_extent: float = ANGLE_EXTENT) -> LongRunPosePolicy | None:
    """Return the optimal hold policy of a robot, solved once and cached.

    Parameters
    ----------
    v_max, omega_max : float
        The velocity box [m/s, rad/s]; omega_max T must be a whole number of 0.01 rad.
    period : float
        Control period T [s].
    noise : float
        The disturbance bound D per period on (x1, xi1, xi2) the policy is optimal for [m,
        rad]; a whole number of 0.01.
    position_weight : float
        w >= 0 of the reward 1[pose held] + w 1[position held].
    log : callable, optional
        Called with one line before a solve (which takes 10-20 s) and after it.
    solve : bool
        False: None unless the policy is in memory or in the cache (nothing is solved).
    grid, extent, angle_grid, angle_extent : float
        The grid of the solve (:func:`~rmpc_controller.tools.disturbance_bound.main`'s
        ``--pose-grid`` etc.; coarser ones for tests).

    Raises
    ------
    ValueError
        If a setting is out of range (with its name), as the grid model needs.
    """
    key = repr((CACHE_VERSION, float(v_max), float(omega_max), float(period), float(noise),
                float(position_weight), HOLD_BOX, float(grid), float(extent), float(angle_grid),
                float(angle_extent)))
    digest = hashlib.sha1(key.encode()).hexdigest()[:16]
    if digest in _MEMO:
        return _MEMO[digest]
    path = cache_dir() / f'hold_policy-{digest}.npz'
    policy = _load(path, key)
    if policy is None and not solve:
        return None
    if policy is None:
        if log is not None:
            log(f'solving the hold policy (noise {noise}, position weight {position_weight}; '
                f'once, cached in {path})')
        t0 = time.perf_counter()
        policy = solve_pose(
            radius=HOLD_BOX[0], heading_radius=HOLD_BOX[1], d_max=noise, d_heading=None,
            v_max=v_max, omega_max=omega_max, period=period, grid=grid, extent=extent,
            angle_grid=angle_grid, angle_extent=angle_extent, n_step=11,
            tol=1e-4, max_iter=2000, position_weight=position_weight,
            labels={'d_max': 'noise', 'd_heading': 'noise'})[1]
        _save(path, key, policy)
        if log is not None:
            log(f'hold policy solved in {time.perf_counter() - t0:.1f} s')
    _MEMO[digest] = policy
    return policy


def hold_policy_for(config, *, log=None, solve: bool = True) -> LongRunPosePolicy | None:
    """Return :func:`hold_policy` of a :class:`~.config.ControllerConfig`'s settings.

    Its velocity box, period, ``hold_policy_noise`` and ``hold_policy_position_weight``;
    ``log`` and ``solve`` as there.
    """
    return hold_policy(v_max=config.v_max, omega_max=config.omega_max, period=config.period,
                       noise=config.hold_policy_noise,
                       position_weight=config.hold_policy_position_weight, log=log,
                       solve=solve)


def _load(path: Path, key: str) -> LongRunPosePolicy | None:
    """Load the policy cached at ``path`` for ``key``; None if absent, unreadable or other."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z['key']) != key:
                return None
            return LongRunPosePolicy(axis=z['axis'], angle_axis=z['angle_axis'],
                                     v=z['v'], omega=z['omega'],
                                     relative_value=np.empty(0), period=float(z['period']),
                                     gain=float(z['gain']))
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None


def _save(path: Path, key: str, policy: LongRunPosePolicy) -> None:
    """Write the policy atomically (a temporary file renamed); a failure only warns."""
    import warnings

    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix='.npz.tmp')
        with os.fdopen(fd, 'wb') as f:
            np.savez_compressed(f, key=np.array(key), axis=policy.axis,
                                angle_axis=policy.angle_axis,
                                v=policy.v, omega=policy.omega,
                                period=policy.period, gain=policy.gain)
        os.replace(tmp, path)
        tmp = None
    except OSError as e:
        warnings.warn(f'the hold policy could not be cached in {path}: {e}', stacklevel=3)
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
