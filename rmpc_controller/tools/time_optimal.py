"""The minimum time to a goal's tolerance set: the yardstick of ``rmpc_sim --random-starts``.

With the velocities in a box |v| <= v_max, |omega| <= omega_max, the minimum time from a pose
to a goal pose is the Reeds-Shepp path length for the turning radius v_max / omega_max,
divided by v_max (the convexified Reeds-Shepp car of Sussmann and Tang; a spin in place is
never faster). The path lengths are OMPL's (``ompl.base.ReedsSheppStateSpace``, pip ``ompl``,
in ``requirements-bench.txt``). The controller's goal is a set, not a pose: within ``xy_tol``
of the goal's position and ``yaw_tol`` of its heading (``core.metrics.SETTLE_BOX``, where
``rmpc_sim``'s settle time starts). A path into the set crosses its boundary first, so the
minimum over the set is the minimum over the boundary: the side (the position on the circle
of radius ``xy_tol``, any heading within ``yaw_tol``) and the two caps (any position within
``xy_tol``, the heading at +-``yaw_tol``). :class:`TimeOptimal` searches both on a grid and
refines the best points with Nelder-Mead; a start inside the set takes 0 s.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from rmpc_controller.core.chained import pose_error
from rmpc_controller.core.metrics import SETTLE_BOX

__all__ = ['TimeOptimal']

#: grid of the boundary search: angles on the side, headings on the side, radii and angles
#: on each cap
SIDE_ANGLES, SIDE_HEADINGS, CAP_RADII, CAP_ANGLES = 72, 11, 5, 24


class TimeOptimal:
    """Minimum times of a box-limited differential drive (see the module docstring)."""

    def __init__(self, v_max: float, omega_max: float, xy_tol: float = SETTLE_BOX[0],
                 yaw_tol: float = SETTLE_BOX[1]) -> None:
        try:
            from ompl import base as ob
        except ImportError as e:   # the bench extra
            raise ImportError('the minimum time needs OMPL: pip install -r '
                              'requirements-bench.txt') from e
        if not (v_max > 0 and omega_max > 0 and xy_tol >= 0 and yaw_tol >= 0):
            raise ValueError(f'v_max (={v_max}) and omega_max (={omega_max}) must be > 0, '
                             f'xy_tol (={xy_tol}) and yaw_tol (={yaw_tol}) >= 0')
        self.v_max, self.omega_max = float(v_max), float(omega_max)
        self.xy_tol, self.yaw_tol = float(xy_tol), float(yaw_tol)
        self._space = ob.ReedsSheppStateSpace(v_max / omega_max)
        self._a, self._b = self._space.allocState(), self._space.allocState()

    def pose_time(self, start: Sequence[float], goal: Sequence[float]) -> float:
        """Return the minimum time [s] from ``start`` to exactly ``goal`` (x, y, theta)."""
        a, b = self._a, self._b
        a.setX(float(start[0]))
        a.setY(float(start[1]))
        a.setYaw(float(start[2]))
        b.setX(float(goal[0]))
        b.setY(float(goal[1]))
        b.setYaw(float(goal[2]))
        return self._space.distance(a, b) / self.v_max

    def set_time(self, start: Sequence[float], goal: Sequence[float] = (0.0, 0.0, 0.0)) -> float:
        """Return the minimum time [s] from ``start`` into ``goal``'s tolerance set."""
        e = pose_error(np.asarray(start, float), np.asarray(goal, float))   # in goal's frame
        if math.hypot(e[0], e[1]) <= self.xy_tol and abs(e[2]) <= self.yaw_tol:
            return 0.0
        side = lambda p: (self.xy_tol * math.cos(p[0]), self.xy_tol * math.sin(p[0]),  # noqa
                          float(np.clip(p[1], -self.yaw_tol, self.yaw_tol)))
        caps = [lambda p, s=s: (float(np.clip(p[0], 0.0, self.xy_tol)) * math.cos(p[1]),
                                float(np.clip(p[0], 0.0, self.xy_tol)) * math.sin(p[1]),
                                s * self.yaw_tol) for s in (-1.0, 1.0)]
        grids = [(side, [(f, t) for f in np.linspace(0, 2 * math.pi, SIDE_ANGLES, False)
                         for t in np.linspace(-self.yaw_tol, self.yaw_tol, SIDE_HEADINGS)])]
        grids += [(cap, [(r, f) for r in np.linspace(0, self.xy_tol, CAP_RADII)
                         for f in np.linspace(0, 2 * math.pi, CAP_ANGLES, False)])
                  for cap in caps]
        best = math.inf
        for face, points in grids:
            times = [self.pose_time(e, face(p)) for p in points]
            i = int(np.argmin(times))
            best = min(best, times[i], self._refine(e, face, points[i]))
        return best

    def _refine(self, e: np.ndarray, face, p0) -> float:
        from scipy.optimize import minimize
        res = minimize(lambda p: self.pose_time(e, face(p)), np.array(p0, float),
                       method='Nelder-Mead', options={'xatol': 1e-6, 'fatol': 1e-9})
        return float(res.fun)
