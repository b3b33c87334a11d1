"""Closed-loop metrics of a run: when it settled, how well it holds the goal.

One definition for ``rmpc_sim`` (many runs in lockstep), ``rmpc_demo`` (one run of the full
stack, from its bag), the benchmark and the tests:

- the **settle time** is the first time after which the pose error stays inside a box
  (:data:`SETTLE_BOX`: the controller's goal tolerances), None if the run ends outside it;
- the **hold fractions** are the fractions of the last half of the ticks spent within
  :data:`HOLD_BOX` (position only, and position and heading);
- the **position arrival** is the first time the position is within the settle box's radius,
  with the |heading error| then: what is left of the settle time after it is the final turn.
"""

from __future__ import annotations

import numpy as np

__all__ = ['HOLD_BOX', 'SETTLE_BOX', 'hold_fractions', 'position_arrivals', 'settle_time',
           'settle_times']

#: (position [m], heading [rad]) box of the settle time: rmpc_node's default goal tolerances
SETTLE_BOX = (0.05, 0.05)
#: (position [m], heading [rad]) box of the hold fractions
HOLD_BOX = (0.1, 0.1)


def settle_times(t: np.ndarray, dist: np.ndarray, yaw: np.ndarray,
                 box: tuple[float, float] = SETTLE_BOX) -> list[float | None]:
    """Settle time of each run: the first ``t`` after which it stays inside ``box``.

    ``t`` (N,) are the sample times, ``dist`` and ``yaw`` (N, K) the distance and the
    |heading error| of K runs.  None for a run whose last sample is outside.
    """
    inside = (dist <= box[0]) & (yaw <= box[1])
    out: list[float | None] = []
    for i in range(inside.shape[1]):
        if not inside[-1, i]:
            out.append(None)
            continue
        outside = np.flatnonzero(~inside[:, i])
        out.append(float(t[0] if outside.size == 0 else t[outside[-1] + 1]))
    return out


def position_arrivals(t: np.ndarray, dist: np.ndarray, yaw: np.ndarray,
                      radius: float = SETTLE_BOX[0]) -> list[tuple[float, float] | None]:
    """First time each run is within ``radius`` of the goal, and its |heading error| then.

    ``t`` (N,), ``dist`` and ``yaw`` (N, K) as in :func:`settle_times`; None for a run that
    never gets there.
    """
    near = dist <= radius
    out: list[tuple[float, float] | None] = []
    for i in range(near.shape[1]):
        hits = np.flatnonzero(near[:, i])
        out.append(None if hits.size == 0 else (float(t[hits[0]]), float(yaw[hits[0], i])))
    return out


def settle_time(t: np.ndarray, err: np.ndarray,
                box: tuple[float, float] = SETTLE_BOX) -> float | None:
    """Settle time of one run from its pose errors ``err`` (N, 3; goal frame), or None."""
    if not len(t):
        return None
    dist = np.hypot(err[:, 0], err[:, 1])
    return settle_times(t, dist[:, None], np.abs(err[:, 2])[:, None], box)[0]


def hold_fractions(dist: np.ndarray, yaw: np.ndarray,
                   box: tuple[float, float] = HOLD_BOX) -> dict[str, float | None]:
    """How well the runs hold the goal: fractions of the last half of the ticks.

    ``dist``, ``yaw`` (ticks+1, K) are the distance [m] and |heading error| [rad] of every
    run at t = 0, T, ..., ticks T. The last half are the poses after the last ``ticks // 2``
    ticks (the last 30 s of a 60 s run), pooled over all runs: 'hold_fraction' within
    ``box[0]`` (0.1 m), 'hold_pose_fraction' within ``box[0]`` and ``box[1]`` (0.1 rad).
    """
    n = (dist.shape[0] - 1) // 2
    if n < 1:
        return {'hold_fraction': None, 'hold_pose_fraction': None}
    d, y = dist[-n:], yaw[-n:]
    near = d <= box[0]
    return {'hold_fraction': float(np.mean(near)),
            'hold_pose_fraction': float(np.mean(near & (y <= box[1])))}
