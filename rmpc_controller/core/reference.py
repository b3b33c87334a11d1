"""The error-driven excitation: references of the two subsystems chosen from the pose error.

The paper excites u1 with the clock, u1 = u1* + lambda exp(-alpha t): open loop, right only
for the goals its sweep was tuned for, and gone once it has decayed (docs/design.md, "Differences
from the paper").  Here the excitation comes from the error, re-chosen every tick, so that it
vanishes only as the error does and comes back when the robot is pushed:

* **Heading reference** of subsystem 1: the line of sight to the goal, psi = atan2(-y, -x)
  in the goal frame, or psi + pi when the rear of the robot is the nearer end (the robot
  reverses; a hysteresis keeps the choice until the other end is better by
  ``reverse_hysteresis``).  Within ``align_radius`` of the goal the reference becomes the
  goal heading 0 (until the robot leaves ``align_exit_radius``).  Subsystem 1 regulates
  x1 = wrap(theta - theta_r): the heading is never unwrapped against a fixed origin, so a
  heading that crosses +-pi is no jump.
* **Excitation** u1 = u1* + e: e is the rate at which the line of sight turns, v xi1 / rho^2
  (the feedforward of the moving reference; v of the previous tick), clipped to omega_max.  The
  reference over the horizon moves with it, theta_r(k + j) = theta_r(k) + j T e, so x1 obeys
  x1+ = x1 + T u1* exactly, as with the paper's excitation in reference mode.
* **Speed bound** of subsystem 2: |v| <= los_rate_fraction omega_max rho^2 / |xi1|, i.e. the
  line of sight may turn at most that fraction of the fastest turn, unless the robot faces
  the goal (|x1| <= ``backoff_angle``) or backs off (below).  A robot that is not facing
  the goal then turns before it drives fast; without it, a robot that drives while the goal
  is abeam orbits the goal on a spiral (the line of sight turns as fast as it).
* **Back-off** (reference of xi2): with the goal off the robot's axis (|xi1| >
  ``backoff_lateral`` and |x1| > ``backoff_angle``) and nearer than ``backoff_distance``
  along it, subsystem 2 is given xi2_ref = +-backoff_distance instead of 0: the robot backs
  away along its axis while it turns, because xi1' = u1 xi2 -- a turn moves the goal
  sideways only in proportion to the distance along the axis.  This is what the
  average-reward optimal policy under the simulator's disturbance does (docs/results.md, "Measured
  figures").

That is :class:`LineOfSight` (``reference='line_of_sight'``). :class:`ShortestPath`
(``reference='shortest_path'``, the robot files') instead gives both subsystems the
minimum-time path to the goal, planned every tick (:mod:`.reeds_shepp`).

Everything is batched over B robots and keeps a small state (direction or word, aligning) per
robot.
"""

from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from . import reeds_shepp
from .chained import wrap_finite
from .config import ControllerConfig


@dataclass(frozen=True)
class ErrorReference:
    """One tick's references (all shape (B,)).

    Attributes
    ----------
    theta_r : heading reference in the goal frame [rad] (not wrapped).
    rate : excitation e, the reference's rate over the horizon [rad/s].
    v_limit : bound of |v| over subsystem 2's control horizon [m/s].
    xi2_ref : reference of xi2 in subsystem 2's cost [m].
    aligning : the goal heading is the reference (the robot is at the goal).
    direction : +1 the front, -1 the rear of the robot points at the goal.
    """

    theta_r: np.ndarray
    rate: np.ndarray
    v_limit: np.ndarray
    xi2_ref: np.ndarray
    aligning: np.ndarray
    direction: np.ndarray


class LineOfSight:
    """State and rule of the error-driven references for a batch of robots.

    ``aligns=False`` never takes the goal heading as the reference (the line of sight only:
    :class:`ShortestPath`'s way back to its aligning region).
    """

    def __init__(self, config: ControllerConfig, batch: int, aligns: bool = True) -> None:
        self.config = config
        self.batch = int(batch)
        self.aligns = bool(aligns)
        self.reset()

    def reset(self) -> None:
        """Forget the direction and the aligning phase (a new goal)."""
        self.direction = np.zeros(self.batch)
        self.aligning = np.zeros(self.batch, bool)

    def update(self, pose_error: np.ndarray, xi: np.ndarray,
               v_prev: np.ndarray) -> ErrorReference:
        """Choose this tick's references.

        Parameters
        ----------
        pose_error : ndarray, shape (B, 3)
            Pose (x, y, theta) in the goal frame [m, m, rad].
        xi : ndarray, shape (B, 2)
            Chained (xi1, xi2) of that pose [m].
        v_prev : ndarray, shape (B,)
            v commanded at the previous tick [m/s].
        """
        cfg = self.config
        x, y, theta = pose_error[:, 0], pose_error[:, 1], pose_error[:, 2]
        rho2 = x * x + y * y
        psi = np.arctan2(-y, -x)                       # bearing of the goal from the robot
        front = np.cos(psi - theta)                    # > 0: the front is the nearer end
        keep = (self.direction != 0.0) & \
            (front * self.direction > -math.sin(cfg.reverse_hysteresis))
        self.direction = np.where(keep, self.direction, np.where(front >= 0.0, 1.0, -1.0))
        self.aligning = np.where(self.aligning, rho2 < cfg.align_exit_radius ** 2,
                                 rho2 < cfg.align_radius ** 2) & self.aligns
        los = np.where(self.direction > 0.0, psi, psi + math.pi)
        theta_r = np.where(self.aligning, 0.0, los)
        xi1, xi2 = xi[:, 0], xi[:, 1]
        rho2_safe = np.maximum(rho2, 1e-12)
        rate = np.clip(v_prev * xi1 / rho2_safe, -cfg.omega_max, cfg.omega_max)
        rate = np.where(self.aligning, 0.0, rate)
        v_limit = cfg.los_rate_fraction * cfg.omega_max * rho2_safe / \
            np.maximum(np.abs(xi1), 1e-12)
        facing = np.abs(wrap_finite(theta - theta_r)) <= cfg.backoff_angle
        off_axis = (np.abs(xi1) > cfg.backoff_lateral) & ~facing & \
            (np.abs(xi2) < cfg.backoff_distance) & ~self.aligning
        # free: the goal lies near the robot's axis, or the robot backs away from it
        free = self.aligning | facing | off_axis
        v_limit = np.where(free, cfg.v_max, np.minimum(cfg.v_max, v_limit))
        xi2_ref = np.where(off_axis, self.direction * -1.0 * cfg.backoff_distance, 0.0)
        # direction +1: the goal is ahead, xi2 < 0; backing away makes xi2 more negative
        return ErrorReference(theta_r=theta_r, rate=rate, v_limit=v_limit, xi2_ref=xi2_ref,
                              aligning=self.aligning.copy(), direction=self.direction.copy())


@dataclass(frozen=True)
class PathReference:
    """One tick's references along the shortest path to the goal (shape (B, ...)).

    Attributes
    ----------
    theta : heading along the path at steps 0..N [rad] (goal frame, not wrapped; step 0 is
        the robot's own heading, or 0 when aligning).
    rate : average turn rate of the path over each step 0..N-1 [rad/s], the excitation.
    xy : position along the path at steps 1..N (B, N, 2) [m] (goal frame).
    length : the path's length [m] (0 when aligning).
    word : index of the path's word (:mod:`.reeds_shepp`; -1 when aligning).
    aligning : the goal itself is the reference (the robot is at the goal).
    holding : aligning, and has turned to the goal heading since it came within
        align_exit_radius: the robot holds the goal it has reached.
    returning : the robot has held the goal, left its aligning region but not
        align_exit_radius: the line of sight replaces the path (:attr:`ShortestPath.back`).
    """

    theta: np.ndarray
    rate: np.ndarray
    xy: np.ndarray
    length: np.ndarray
    word: np.ndarray
    aligning: np.ndarray
    holding: np.ndarray
    returning: np.ndarray


#: ticks in a row an aligning robot may rest off the goal's axis before it plans anew
STUCK_TICKS = 5


class ShortestPath:
    """Reference of both subsystems: the time-optimal path to the goal, re-planned each tick.

    The path is the Reeds-Shepp path of turning radius v_max / omega_max (:mod:`.reeds_shepp`),
    driven at v_max: full-speed arcs, straight lines and cusps, the minimum-time manoeuvre of
    the velocity box. Subsystem 1 tracks its heading (its turn rate is the excitation of u1),
    subsystem 2 its position. A path of another word is taken only once it is shorter than
    the current word's path by ``path_hysteresis``, so that two near-equal paths do not
    alternate from tick to tick. Within ``align_radius`` of the goal and ``align_lateral`` of
    its axis (until the robot leaves ``align_exit_radius``, is farther than
    ``align_max_lateral`` from the axis, or rests STUCK_TICKS ticks farther than
    ``align_exit_lateral`` from it) the goal itself is the reference: the robot turns on the
    spot, the fastest way to the goal's tolerance set from there, holding its position, then
    moves along its axis to the goal.  A robot that has left its aligning region within
    ``align_exit_radius`` (pushed sideways while it holds the goal) comes back by the line of
    sight (:attr:`back`, a :class:`LineOfSight` that does not align): its turn towards the
    goal and the drive to it stay near the goal, where the path would swing out on arcs of
    the full radius.
    """

    def __init__(self, config: ControllerConfig, batch: int) -> None:
        self.config = config
        self.batch = int(batch)
        self.radius = config.v_max / config.omega_max
        self.steps = max(config.n1, config.n2)
        self.back = LineOfSight(config, self.batch, aligns=False)
        self.reset()

    def reset(self) -> None:
        """Forget the word and the aligning phase (a new goal)."""
        self.word = np.full(self.batch, -1, np.int64)
        self.stuck = np.zeros(self.batch, int)
        self.aligning = np.zeros(self.batch, bool)
        self.arrived = np.zeros(self.batch, bool)   # turned to the goal heading, not left since
        self.back.reset()

    def update(self, pose_error: np.ndarray) -> PathReference:
        """Plan the path from ``pose_error`` (B, 3; the pose in the goal frame) to the goal."""
        cfg, b, n = self.config, self.batch, self.steps
        theta = np.empty((b, n + 1))
        xy = np.empty((b, n, 2))
        length = np.empty(b)
        returning = np.empty(b, np.bool_)
        _track(np.ascontiguousarray(pose_error, float), self.word, self.stuck, self.aligning,
               self.arrived, self.radius, cfg.omega_max * cfg.period,
               cfg.path_hysteresis / self.radius, cfg.align_radius, cfg.align_exit_radius,
               cfg.align_lateral, cfg.align_exit_lateral, cfg.align_max_lateral, theta, xy,
               length, returning)
        return PathReference(theta=theta, rate=np.diff(theta, axis=1) / cfg.period, xy=xy,
                             length=length, word=self.word.copy(),
                             aligning=self.aligning.copy(),
                             holding=self.arrived & self.aligning, returning=returning)


@reeds_shepp.compiled
def _track(err, word, stuck, aligning, arrived, rad, turn, hysteresis, r_in, r_out, lat_in,
           lat_out, lat_max, theta, xy, length, returning):
    """:meth:`ShortestPath.update` for each robot, in one compiled call (state in place).

    ``turn`` is omega_max T [rad], ``hysteresis`` in units of the radius ``rad``; the outputs
    ``theta`` (B, N+1), ``xy`` (B, N, 2), ``length`` and ``returning`` (B,) as
    :class:`PathReference`'s.
    """
    n = xy.shape[1]
    arc = turn * np.arange(1.0, n + 1.0)              # [radius]: v_max T = omega_max T rad
    parts = np.empty((reeds_shepp.N_CANDIDATES, 5))
    lens = np.empty(reeds_shepp.N_CANDIDATES)
    local = np.empty((n, 3))
    near = 0.2 * lat_out
    for i in range(err.shape[0]):
        x, y, th = err[i, 0], err[i, 1], err[i, 2]
        rho2 = x * x + y * y
        w = reeds_shepp.wrap(th)
        # a turn on the spot, then the move along the goal's axis, leave |y| as it is: a
        # robot that has done both (for STUCK_TICKS ticks in a row) but is still farther than
        # align_exit_lateral from the axis plans the path again
        if aligning[i] and abs(y) > lat_out and abs(x) <= near and abs(w) <= near / rad:
            stuck[i] += 1
        else:
            stuck[i] = 0
        if aligning[i]:
            aligning[i] = rho2 < r_out * r_out and stuck[i] < STUCK_TICKS and abs(y) <= lat_max
        else:
            aligning[i] = rho2 < r_in * r_in and abs(y) <= lat_in
        # arrived: has turned to the goal heading while aligning and not left align_exit_radius
        # since; a robot that rests off the axis plans the path (the shortest way to the
        # goal's tolerance from there), only one pushed out of the region comes back by the
        # line of sight
        held = arrived[i]
        arrived[i] = ((held or (aligning[i] and abs(w) <= turn)) and rho2 < r_out * r_out
                      and stuck[i] < STUCK_TICKS)
        returning[i] = arrived[i] and not aligning[i]
        c, s = math.cos(th), math.sin(th)
        # the goal in the robot's frame, in units of the radius
        word[i], length[i] = reeds_shepp.plan_one((-c * x - s * y) / rad, (s * x - c * y) / rad,
                                                  -th, word[i], hysteresis, arc, parts, lens,
                                                  local)
        length[i] *= rad
        if not aligning[i]:
            theta[i, 0] = th
            for j in range(n):
                theta[i, j + 1] = th + local[j, 2]
                xy[i, j, 0] = x + rad * (c * local[j, 0] - s * local[j, 1])
                xy[i, j, 1] = y + rad * (s * local[j, 0] + c * local[j, 1])
            continue
        word[i], length[i] = -1, 0.0
        # a turn on the spot at omega_max to the goal heading, each step at most half of what
        # is left (full steps while more than two are left, then halvings), so that a late
        # robot does not turn past it at full speed; the position held while more than one
        # step is left, then along the axis to the goal
        sign = 1.0 if w > 0.0 else -1.0 if w < 0.0 else 0.0
        full = max(math.ceil(abs(w) / turn - 2.0), 0.0)
        for j in range(n + 1):
            left = (abs(w) - turn * min(j, full)) * 0.5 ** max(j - full, 0.0)
            theta[i, j] = 0.0 if left < 1e-3 else sign * left
            if j > 0:
                hold = left > turn and not held
                xy[i, j - 1, 0] = x if hold else 0.0
                xy[i, j - 1, 1] = y if hold else 0.0


def compile_tracker() -> None:
    """Compile (or load from the cache) :class:`ShortestPath`'s kernel: one tick of one robot."""
    ShortestPath(ControllerConfig(reference='shortest_path'), 1).update(np.array([[1.0, 0.5,
                                                                                  0.2]]))
