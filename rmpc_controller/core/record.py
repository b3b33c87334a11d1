"""What one controller tick returns: :class:`TickRecord`, and the ``~/debug`` row built from it.

``RMPC.step`` returns a frozen :class:`TickRecord` for the whole batch (arrays with a
leading batch axis B), embedding each subsystem's :class:`SubsystemSolution`;
:meth:`TickRecord.robot` gives the view of one robot (:class:`RobotTick`, scalars, with
:class:`RobotSolution` per subsystem).  :data:`DEBUG_COLUMNS` defines the ``~/debug`` row of
one robot: labels, meanings and values, so that the node's layout, the README's list and
the values cannot drift apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .qp import QPData


@dataclass(frozen=True, eq=False)
class SubsystemSolution:
    """Outcome of one subsystem's QPs for the whole batch."""

    qp: QPData
    z: np.ndarray            # (B, n) the applied plan [du, d]
    iterations: np.ndarray   # (B,) PDNN iterations (OSQP's when that backend is chosen)
    residual: np.ndarray     # (B,)
    converged: np.ndarray    # (B,) the chosen backend converged
    fallback: np.ndarray     # (B,) a fallback supplied the plan
    violation: np.ndarray    # (B,) largest violation of the QP's constraints by the plan
    solve_time: float        # wall time of the solve for the batch [s]
    next_warm: np.ndarray    # (B, n + m) shifted primal-dual warm start for the next tick

    def robot(self, i: int) -> RobotSolution:
        """Robot ``i``'s part of the solution."""
        return RobotSolution(qp=self.qp.take(i), z=self.z[i],
                             iterations=int(self.iterations[i]),
                             residual=float(self.residual[i]),
                             converged=bool(self.converged[i]),
                             fallback=bool(self.fallback[i]),
                             violation=float(self.violation[i]), solve_time=self.solve_time)


@dataclass(frozen=True, eq=False)
class RobotSolution:
    """One robot's part of a :class:`SubsystemSolution` (see there for the fields)."""

    qp: QPData               # the robot's QP, with a batch dimension of one
    z: np.ndarray            # (n,)
    iterations: int
    residual: float
    converged: bool
    fallback: bool
    violation: float
    solve_time: float        # of the whole batch [s]


@dataclass(frozen=True, eq=False)
class TickRecord:
    """One tick of :class:`~rmpc_controller.core.rmpc.RMPC` for a batch of B robots.

    Attributes
    ----------
    t : float
        Time since the goal's arrival [s].
    tau : ndarray, shape (B,)
        Time since the current excitation episode started [s] (error excitation: since the
        goal).
    lam : ndarray, shape (B,)
        Excitation gain lambda of the episode [rad/s] (0 with the error excitation).
    x1 : ndarray, shape (B,)
        Heading error theta [rad] (chained x1).
    xi1, xi2 : ndarray, shape (B,)
        Chained coordinates [m].
    x1_mpc : ndarray, shape (B,)
        State of subsystem 1's QP: theta, or theta - theta_e(t) in reference mode [rad].
    u1, u1_star, excitation : ndarray, shape (B,)
        u1 = u1* + lambda exp(-alpha tau) [rad/s], its optimal part and the excitation.
    u2 : ndarray, shape (B,)
        Chained input of subsystem 2 [m/s].
    du1, du2 : ndarray, shape (B,)
        First optimal input increments.
    v, omega : ndarray, shape (B,)
        Command v = u2 + u1 xi1 [m/s], omega = u1 [rad/s] (before any saturation).
    d1 : ndarray, shape (B,)
        Disturbance variable of subsystem 1 (``robust='paper'``), else 0.
    d2 : ndarray, shape (B, 2)
        Disturbance variables of subsystem 2 (``robust='paper'``), else 0.
    pred_x1 : ndarray, shape (B, n1)
        Predicted heading theta at k+1..k+n1 [rad].
    pred_xi : ndarray, shape (B, n2, 2)
        Predicted (xi1, xi2) at k+1..k+n2 [m].
    prediction_error : ndarray, shape (B,)
        Running mean of the one-tick prediction error of xi [m].
    rearms : ndarray, shape (B,)
        Restarts of the excitation so far.
    u1_seq : ndarray, shape (B, n2)
        Planned u1 over subsystem 2's horizon [rad/s].
    sub1, sub2 : SubsystemSolution
        The two subsystems' QPs and solutions.
    tick_time : float
        Wall time of the tick [s].
    """

    t: float
    tau: np.ndarray
    lam: np.ndarray
    x1: np.ndarray
    xi1: np.ndarray
    xi2: np.ndarray
    x1_mpc: np.ndarray
    u1: np.ndarray
    u1_star: np.ndarray
    excitation: np.ndarray
    u2: np.ndarray
    du1: np.ndarray
    du2: np.ndarray
    v: np.ndarray
    omega: np.ndarray
    d1: np.ndarray
    d2: np.ndarray
    pred_x1: np.ndarray
    pred_xi: np.ndarray
    prediction_error: np.ndarray
    rearms: np.ndarray
    u1_seq: np.ndarray
    sub1: SubsystemSolution
    sub2: SubsystemSolution
    tick_time: float

    @property
    def batch(self) -> int:
        """Number of robots B."""
        return self.v.shape[0]

    def robot(self, i: int) -> RobotTick:
        """Return robot ``i``'s view (scalars; arrays without the batch axis)."""
        return RobotTick(
            t=self.t, tau=float(self.tau[i]), lam=float(self.lam[i]), x1=float(self.x1[i]),
            xi1=float(self.xi1[i]), xi2=float(self.xi2[i]), x1_mpc=float(self.x1_mpc[i]),
            u1=float(self.u1[i]), u1_star=float(self.u1_star[i]),
            excitation=float(self.excitation[i]), u2=float(self.u2[i]),
            du1=float(self.du1[i]), du2=float(self.du2[i]), v=float(self.v[i]),
            omega=float(self.omega[i]), d1=float(self.d1[i]), d2=self.d2[i],
            pred_x1=self.pred_x1[i], pred_xi=self.pred_xi[i],
            prediction_error=float(self.prediction_error[i]), rearms=int(self.rearms[i]),
            u1_seq=self.u1_seq[i], sub1=self.sub1.robot(i), sub2=self.sub2.robot(i),
            tick_time=self.tick_time)


@dataclass(frozen=True, eq=False)
class RobotTick:
    """One robot's view of a :class:`TickRecord`: the same names, without the batch axis."""

    t: float
    tau: float
    lam: float
    x1: float
    xi1: float
    xi2: float
    x1_mpc: float
    u1: float
    u1_star: float
    excitation: float
    u2: float
    du1: float
    du2: float
    v: float
    omega: float
    d1: float
    d2: np.ndarray           # (2,)
    pred_x1: np.ndarray      # (n1,)
    pred_xi: np.ndarray      # (n2, 2)
    prediction_error: float
    rearms: int
    u1_seq: np.ndarray       # (n2,)
    sub1: RobotSolution
    sub2: RobotSolution
    tick_time: float

    def debug_row(self) -> list[float]:
        """Return the ``~/debug`` values of this tick, in the order of :data:`DEBUG_LABELS`."""
        return [float(value(self)) for _, _, value in DEBUG_COLUMNS]


#: The ``~/debug`` row (std_msgs/Float64MultiArray, one float each, in this order):
#: (label, meaning, value of a :class:`RobotTick`).  Labels are the bag's column names.
DEBUG_COLUMNS: tuple[tuple[str, str, Callable[[RobotTick], float]], ...] = (
    ('t', 'time since the goal [s]', lambda r: r.t),
    ('x1', 'heading error θ [rad]', lambda r: r.x1),
    ('xi1', 'chained coordinate ξ1 [m]', lambda r: r.xi1),
    ('xi2', 'chained coordinate ξ2 [m]', lambda r: r.xi2),
    ('u1', 'u1 = u1* + λe^{−αt} [rad/s]', lambda r: r.u1),
    ('u2', 'u2 [m/s]', lambda r: r.u2),
    ('du1', 'first optimal increment Δu1', lambda r: r.du1),
    ('du2', 'first optimal increment Δu2', lambda r: r.du2),
    ('d1', 'disturbance variable of subsystem 1 (`paper` robust mode, else 0)',
     lambda r: r.d1),
    ('d2_1', 'first disturbance variable of subsystem 2 (`paper` robust mode, else 0)',
     lambda r: r.d2[0]),
    ('d2_2', 'second disturbance variable of subsystem 2 (`paper` robust mode, else 0)',
     lambda r: r.d2[1]),
    ('excitation', 'excitation λe^{−αt} [rad/s]', lambda r: r.excitation),
    ('v', 'command v (before saturation) [m/s]', lambda r: r.v),
    ('omega', 'command ω (before saturation) [rad/s]', lambda r: r.omega),
    ('iterations1', 'solver iterations, subsystem 1', lambda r: r.sub1.iterations),
    ('iterations2', 'solver iterations, subsystem 2', lambda r: r.sub2.iterations),
    ('residual1', 'solver residual, subsystem 1', lambda r: r.sub1.residual),
    ('residual2', 'solver residual, subsystem 2', lambda r: r.sub2.residual),
    ('solve_time1', 'solve time, subsystem 1 [s]', lambda r: r.sub1.solve_time),
    ('solve_time2', 'solve time, subsystem 2 [s]', lambda r: r.sub2.solve_time),
    ('tick_time', 'time of the whole tick [s]', lambda r: r.tick_time),
    ('fallback1', '1 when a fallback gave the plan of subsystem 1', lambda r: r.sub1.fallback),
    ('fallback2', '1 when a fallback gave the plan of subsystem 2', lambda r: r.sub2.fallback),
    ('prediction_error', 'running mean of the one-tick prediction error of ξ [m]',
     lambda r: r.prediction_error),
    ('rearms', 'restarts of the excitation so far', lambda r: r.rearms),
)
#: The ``~/debug`` labels (``layout.dim[0].label``, comma-separated).
DEBUG_LABELS: tuple[str, ...] = tuple(label for label, _, _ in DEBUG_COLUMNS)


def debug_layout_markdown() -> str:
    """Return the README's ``~/debug`` table (a test keeps the README equal to it)."""
    out = ['| index | label | value |', '|---:|---|---|']
    out += [f'| {i} | `{label}` | {doc} |' for i, (label, doc, _) in enumerate(DEBUG_COLUMNS)]
    return '\n'.join(out) + '\n'


if __name__ == '__main__':
    print(debug_layout_markdown(), end='')
