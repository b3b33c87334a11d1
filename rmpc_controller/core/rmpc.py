"""The two-subsystem receding-horizon controller (batched over robots in lockstep).

One tick (Sec. IV, steps 2-6, with the fixes of docs/design.md's "Differences from the paper"):

1. pose error in the goal frame -> chained state (x1, xi1, xi2);
2. the excitation and references: ``excitation='error'`` (default) chooses them from the
   error every tick (:mod:`.reference`): with ``reference='shortest_path'`` (the robot
   files') the minimum-time path to the goal, its heading the reference of subsystem 1, its
   turn rate the excitation, its positions the reference of subsystem 2; with
   ``'line_of_sight'`` the line-of-sight heading, its rate e as the excitation, a speed bound
   and a back-off reference of xi2; ``'clock'`` is the paper's lambda exp(-alpha t), t counted
   from the goal's arrival;
3. subsystem 1: the QP of the heading (relative to the reference) in increment form, solved
   by the PDNN; u1 = u1* + excitation;
4. subsystem 2: given the planned u1 sequence, the exact LTV prediction of (xi1, xi2), the
   QP solved by the PDNN (clock: cost in scaled coordinates z1 = xi1 / rho(t)); u2;
5. v = u2 + u1 xi1, omega = u1.

Warm starts are the previous primal-dual solutions shifted by one step.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import numpy as np

from .chained import to_chained, wrap_finite
from .config import ControllerConfig
from .hold_policy import hold_policy_for
from .prediction import add_lateral_cost, hold_matrix, predict_subsystem1, predict_subsystem2
from .qp import QPData, build_qp
from .record import SubsystemSolution, TickRecord
from .reference import LineOfSight, ShortestPath
from .solver import PdnnOptions, backend_in_use, solve_qp_osqp, trusted_solver

PLAN_TOL = 1e-6


class _TickReference(NamedTuple):
    """The references of one tick (:meth:`RMPC._references`)."""

    tau: np.ndarray           # (B,) time of the excitation [s]
    x1: np.ndarray            # (B,) state of subsystem 1 (heading error to its reference)
    exc: np.ndarray           # (B, max(n1, n2)) excitation of u1 over the horizon
    ref_pred: np.ndarray      # (B, n1) predicted heading offset (the bound is on theta)
    u_off1: np.ndarray        # (B, nu1) u1's known term in QP 1
    v_bound: Any              # bound of |v| in QP 2's velocity rows (scalar or (B, 1))
    x_ref: np.ndarray | None  # (B, 2 n2) reference of xi in QP 2 (None: the origin)
    path_xy: np.ndarray | None = None   # (B, n2, 2) position reference, goal frame [m]
    heading: np.ndarray | None = None   # (B,) heading theta of the tick [rad]
    off_axis: np.ndarray | None = None  # (B,) shortest_path: holds the goal, |xi1| beyond
    #                                     hold_lateral: the hold terms act
    returning: np.ndarray | None = None   # (B,) shortest_path: back by the line of sight


class RMPC:
    """Robust MPC of the chained robot; ``batch`` robots are controlled in lockstep.

    Parameters
    ----------
    config : ControllerConfig
        Validated parameters.
    batch : int
        Number of robots solved together (the PDNN is vectorised over them).
    """

    def __init__(self, config: ControllerConfig, batch: int = 1) -> None:
        if int(batch) < 1:
            raise ValueError(f'batch (={batch}) must be an integer >= 1')
        self.config = config
        self.batch = int(batch)
        self._pdnn: tuple | None = None     # (options, solvers), made at the first PDNN solve
        self._backend: str | None = None    # PDNN backend, chosen at the first PDNN solve
        self.los = LineOfSight(config, self.batch)   # error-driven references
        self.path = ShortestPath(config, self.batch)
        #: the optimal hold policy (``hold_policy``; None without it)
        self.hold = (hold_policy_for(config) if config.hold_policy and config.excitation == 'error'
                     and config.reference == 'shortest_path' else None)
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, pose_error: np.ndarray | None = None) -> None:
        """Start a new goal: excitation clock, plans and warm starts back to zero.

        ``pose_error`` (B, 3) is the pose in the new goal's frame; with
        ``excitation_sign='auto'`` it chooses the sign of lambda per robot.
        """
        cfg, b = self.config, self.batch
        self.tick = 0
        self.t_start = np.zeros(b)     # start of the current excitation episode [s]
        self.rearms = np.zeros(b, int)
        self.reached = np.zeros(b, bool)
        self.prediction_error = np.zeros(b)   # running mean of |xi - predicted xi| [m]
        self.held = np.zeros(b, bool)         # has held this goal (hold_policy)
        self.hold_miss = np.zeros(b)          # ... the running mean of the miss since [m]
        self.hold_engaged = np.zeros(b, bool)  # ... and it is above hold_policy_engage
        self.by_policy = np.zeros(b, bool)    # the hold policy's plan is this tick's reference
        self._xi_pred: np.ndarray | None = None
        self._xi_plan: np.ndarray | None = None   # (B, n2, 2) xi planned at the last tick
        self.u1_star = np.zeros(b)
        self.u2 = np.zeros(b)
        self.v = np.zeros(b)          # v of the previous tick
        self.omega = np.zeros(b)      # u1 = omega of the previous tick
        self.los.reset()
        self.path.reset()
        self._warm1: np.ndarray | None = None
        self._warm2: np.ndarray | None = None
        self._plan1: np.ndarray | None = None
        self._plan2: np.ndarray | None = None
        lam = np.full(b, cfg.excitation_lambda)
        if cfg.excitation_sign == 'auto' and pose_error is not None:
            lam = excitation_sign(np.asarray(pose_error, float).reshape(b, 3), lam)
        self.lam = lam

    def excitation(self, tau: np.ndarray, steps: int) -> np.ndarray:
        """Lambda exp(-alpha (tau + jT)), j = 0..steps-1; tau (B,); shape (B, steps)."""
        cfg = self.config
        tj = np.asarray(tau, float)[:, None] + cfg.period * np.arange(steps)[None, :]
        return self.lam[:, None] * np.exp(-cfg.excitation_alpha * tj)

    def heading_reference(self, tau: np.ndarray) -> np.ndarray:
        """theta_e(tau): heading offset the remaining excitation will turn; tau (B,) or (B, N).

        With piecewise-constant e_k = lambda exp(-alpha k T), the sum of T e_i over i >= k is
        T lambda exp(-alpha t) / (1 - exp(-alpha T)); theta_e = -that, so theta - theta_e
        obeys x1+ = x1 + T u1* exactly.
        """
        cfg = self.config
        a, tp = cfg.excitation_alpha, cfg.period
        scale = tp / (1.0 - math.exp(-a * tp))
        tau = np.asarray(tau, float)
        return -self.lam.reshape((-1,) + (1,) * (tau.ndim - 1)) * scale * np.exp(-a * tau)

    # ------------------------------------------------------------------ tick
    def step(self, pose_error: np.ndarray, t: float | None = None) -> TickRecord:
        """Run one tick.

        Parameters
        ----------
        pose_error : ndarray, shape (B, 3) or (3,) when batch == 1
            Robot pose (x, y, theta) in the goal frame [m, m, rad].
        t : float, optional
            Time since the goal's arrival [s]; default ``tick * period``.

        Returns
        -------
        TickRecord
            Chained state, u1, u2, du1, du2, v, omega, disturbance variables, predicted
            states, and both subsystems' solutions (iterations, residuals, solve times,
            flags); ``.robot(i)`` is robot i's view.
        """
        cfg, bsz = self.config, self.batch
        err = np.asarray(pose_error, float).reshape(bsz, 3)
        if not np.isfinite(err).all():
            raise ValueError(f'pose_error must be finite, got {err.tolist()}')
        t = self.tick * cfg.period if t is None else float(t)
        t_start = time.perf_counter()
        chi = to_chained(err)
        theta, xi = chi[:, 0], chi[:, 1:]
        ref = self._references(err, theta, xi, t)
        p1, s1, u1_star_seq, u1_seq = self._subsystem1(ref, xi)
        nu1, nu2, n2 = cfg.nu1, cfg.nu2, cfg.n2
        du1 = s1.z[:, :nu1]
        u1 = u1_seq[:, 0]
        p2, s2 = self._subsystem2(ref, xi, u1_seq)
        du2 = s2.z[:, :nu2]
        u2 = self.u2 + du2[:, 0]

        v = u2 + u1 * xi[:, 0]
        pred_xi = (p2.f + np.einsum('bij,bj->bi', p2.G, du2)).reshape(bsz, n2, 2)
        # ---- commit: shift plans and warm starts -------------------------------------
        self.u1_star = u1_star_seq[:, 0].copy()
        self.u2 = u2
        self.v = v
        self.omega = u1
        self._xi_pred = pred_xi[:, 0].copy()
        self._xi_plan = pred_xi
        self._warm1, self._plan1 = s1.next_warm, s1.next_warm[:, :s1.z.shape[1]]
        self._warm2, self._plan2 = s2.next_warm, s2.next_warm[:, :s2.z.shape[1]]
        self.tick += 1
        exc = ref.exc
        return TickRecord(
            t=t, tau=ref.tau.copy(),
            lam=self.lam.copy() if cfg.excitation == 'clock' else np.zeros(bsz),
            x1=theta.copy(),
            xi1=xi[:, 0].copy(), xi2=xi[:, 1].copy(), x1_mpc=np.atleast_1d(ref.x1).copy(),
            u1=u1, u1_star=u1_star_seq[:, 0].copy(), excitation=exc[:, 0].copy(),
            u2=u2, du1=du1[:, 0].copy(), du2=du2[:, 0].copy(), v=v, omega=u1,
            d1=s1.z[:, nu1].copy() if s1.qp.n_dist else np.zeros(bsz),
            d2=s2.z[:, nu2:nu2 + 2].copy() if s2.qp.n_dist else np.zeros((bsz, 2)),
            pred_x1=p1.f + np.einsum('bij,bj->bi', p1.G, du1) + ref.ref_pred, pred_xi=pred_xi,
            prediction_error=self.prediction_error.copy(), rearms=self.rearms.copy(),
            u1_seq=u1_seq, sub1=s1, sub2=s2, tick_time=time.perf_counter() - t_start)

    def _references(self, err: np.ndarray, theta: np.ndarray, xi: np.ndarray,
                    t: float) -> _TickReference:
        """Return the tick's references and excitation, error-driven or by the clock."""
        cfg, bsz = self.config, self.batch
        n1, nu1, n2 = cfg.n1, cfg.nu1, cfg.n2
        if cfg.excitation == 'error' and cfg.reference == 'shortest_path':
            self._track_prediction(xi)
            path = self.path.update(err)
            if self.hold is not None:
                self._hold_reference(err, path)
            exc = path.rate                                     # (B, max(n1, n2))
            self.u1_star = self.omega - exc[:, 0]
            x1 = wrap_finite(theta - path.theta[:, 0])
            ref_pred = (theta - x1)[:, None] + (path.theta[:, 1:n1 + 1] - path.theta[:, :1])
            ref = _TickReference(np.full(bsz, t), x1, exc, ref_pred, exc[:, :nu1], cfg.v_max,
                                 None, path.xy[:, :n2], theta,
                                 path.holding & (np.abs(xi[:, 0]) > cfg.hold_lateral) &
                                 ~self.by_policy, path.returning & ~self.by_policy)
            return self._way_back(ref, err, theta, xi) if ref.returning.any() else ref
        if cfg.excitation == 'error':
            self._track_prediction(xi)
            tau = np.full(bsz, t)
            ref = self._line_of_sight(self.los.update(err, xi, self.v), theta, tau)
            # the increment bound is on the applied u1 = omega: u1* is re-based on it, so a
            # change of the excitation from one tick to the next needs no increment
            self.u1_star = self.omega - ref.exc[:, 0]
            return ref
        self._maybe_rearm(err, xi, t)
        tau = t - self.t_start                      # time since the excitation started
        exc = self.excitation(tau, max(n1, n2))
        x1, ref_pred, u_off1 = self._clock_heading(theta, tau, exc)
        return _TickReference(tau, x1, exc, ref_pred, u_off1, cfg.v_max, None)

    def _hold_reference(self, err: np.ndarray, path) -> None:
        """Make the hold policy's plan the path of the robots it holds (``by_policy``).

        A robot that has held the goal (``held``, until the next goal) and whose running
        mean of the prediction miss since (``hold_miss``) exceeds hold_policy_engage (until
        it falls below half of that) is held by the policy within hold_policy_radius: its
        path becomes the policy's noise-free rollout from its pose.
        """
        cfg = self.config
        self.held |= path.holding
        lim = cfg.hold_policy_engage
        if lim > 0.0:
            above = np.where(self.hold_engaged, self.hold_miss >= 0.5 * lim,
                             self.hold_miss > lim)
        else:
            above = np.ones(self.batch, bool)
        self.hold_engaged = self.held & above
        sel = self.hold_engaged & (np.hypot(err[:, 0], err[:, 1]) < cfg.hold_policy_radius)
        self.by_policy = sel
        if sel.any():
            theta, xy = self.hold.rollout(err[sel], path.theta.shape[1] - 1)
            path.theta[sel] = theta
            path.rate[sel] = np.diff(theta, axis=1) / cfg.period
            path.xy[sel] = xy

    def _line_of_sight(self, los, theta: np.ndarray, tau: np.ndarray) -> _TickReference:
        """Build the tick's references from a :class:`~.reference.LineOfSight` update."""
        cfg, bsz = self.config, self.batch
        n1, nu1, n2, tp = cfg.n1, cfg.nu1, cfg.n2, cfg.period
        x1 = wrap_finite(theta - los.theta_r)
        exc = np.repeat(los.rate[:, None], max(n1, n2), axis=1)
        # predicted heading, unwrapped from the current one (the bound is on theta)
        ref_pred = (theta - x1)[:, None] + \
            (tp * np.arange(1, n1 + 1))[None, :] * los.rate[:, None]
        x_ref = np.zeros((bsz, 2 * n2))
        x_ref[:, 1::2] = los.xi2_ref[:, None]
        return _TickReference(tau, x1, exc, ref_pred, exc[:, :nu1], los.v_limit[:, None], x_ref)

    def _way_back(self, ref: _TickReference, err: np.ndarray, theta: np.ndarray,
                  xi: np.ndarray) -> _TickReference:
        """Give the robots on their way back to the goal the line of sight's references.

        Those are the robots :class:`~.reference.ShortestPath` marks ``returning``: pushed out
        of the aligning region but still within align_exit_radius.  The others keep their
        path's.
        """
        back = self.path.back
        sel = ref.returning
        los = self._line_of_sight(back.update(err, xi, self.v), theta, ref.tau)
        back.direction = np.where(sel, back.direction, 0.0)    # a new choice next time
        col = sel[:, None]
        exc = np.where(col, los.exc, ref.exc)
        self.u1_star = self.omega - exc[:, 0]
        return ref._replace(x1=np.where(sel, los.x1, ref.x1), exc=exc,
                            ref_pred=np.where(col, los.ref_pred, ref.ref_pred),
                            u_off1=np.where(col, los.u_off1, ref.u_off1),
                            v_bound=np.where(col, los.v_bound, self.config.v_max),
                            x_ref=los.x_ref)

    def _lateral_cost(self, qp: QPData, ref: _TickReference, xi: np.ndarray) -> None:
        """Add hold_q_lateral ||xi1 predicted||^2 of the robots off the axis to QP 1's cost.

        xi2 over the horizon: now, then as QP 2 planned it at the last tick
        (:func:`~.prediction.add_lateral_cost`).
        """
        cfg, bsz = self.config, self.batch
        n1 = cfg.n1
        x2 = np.empty((bsz, n1 + 1))
        x2[:, 0] = xi[:, 1]
        plan = self._xi_plan
        if plan is None:
            x2[:, 1:] = xi[:, 1:2]
        else:       # plan[:, j] is xi at this tick + j: j = 1.. are still to come
            m = min(n1, plan.shape[1] - 1)
            x2[:, 1:m + 1] = plan[:, 1:m + 1, 1]
            x2[:, m + 1:] = x2[:, m:m + 1]
        add_lateral_cost(qp.H, qp.c, xi, x2, self.u1_star[:, None] + ref.exc[:, :n1],
                         np.where(ref.off_axis, cfg.hold_q_lateral, 0.0), cfg.nu1, cfg.period)

    def _subsystem1(self, ref: _TickReference, xi: np.ndarray):
        """Solve QP 1 (the heading): (prediction, solution, u1* sequence, u1 sequence)."""
        cfg, bsz = self.config, self.batch
        n1, nu1, n2, tp = cfg.n1, cfg.nu1, cfg.n2, cfg.period
        p1 = predict_subsystem1(np.atleast_1d(ref.x1), self.u1_star, n1, nu1, tp)
        q1 = np.full((bsz, n1), cfg.q_x1)
        q1[self.by_policy] = cfg.hold_policy_q
        qp1 = build_qp(p1, q1, cfg.r_u1, self.u1_star, ref.u_off1,
                       cfg.omega_max, cfg.du1_max, -cfg.x1_max - ref.ref_pred,
                       cfg.x1_max - ref.ref_pred, cfg.robust, cfg.d1_max)
        if ref.off_axis is not None and cfg.hold_q_lateral > 0.0 and ref.off_axis.any():
            self._lateral_cost(qp1, ref, xi)
        s1 = self._solve(qp1, self._warm1, self._plan1, 1)
        du1 = s1.z[:, :nu1]
        u1_star_seq = self.u1_star[:, None] + du1 @ hold_matrix(n2, nu1).T   # (B, n2)
        return p1, s1, u1_star_seq, u1_star_seq + ref.exc[:, :n2]

    def _subsystem2(self, ref: _TickReference, xi: np.ndarray, u1_seq: np.ndarray):
        """Solve QP 2 (the position, given u1's sequence): (prediction, solution)."""
        cfg, bsz = self.config, self.batch
        nu2, n2, tp = cfg.nu2, cfg.n2, cfg.period
        u1 = u1_seq[:, 0]
        if cfg.excitation == 'error':
            # u2 re-based on the applied v: v = u2 + u1 xi1 continues from the last tick's v
            # and |du2| bounds the change of v itself (u1 xi1 alone can jump by more than
            # du2_max when |xi1| is large, which made the velocity rows infeasible)
            self.u2 = np.clip(self.v, -cfg.v_max, cfg.v_max) - u1 * xi[:, 0]
        p2 = predict_subsystem2(xi, self.u2, u1_seq, nu2, tp, midpoint=ref.off_axis)
        w = np.empty((bsz, 2 * n2))
        w[:, 1::2] = cfg.q_xi2
        if cfg.scaling == 'exp' and cfg.excitation == 'clock':
            tj = ref.tau[:, None] + tp * np.arange(1, n2 + 1)[None, :]
            rho = np.maximum(np.exp(-cfg.excitation_alpha * tj), cfg.rho_min)
            w[:, 0::2] = cfg.q_xi1 / rho ** 2
        else:
            w[:, 0::2] = cfg.q_xi1
        if ref.off_axis is not None and cfg.hold_q_xi1 > 0.0:
            # the weight of xi1 grows with it: a robot far off the axis backs away (the turn
            # moves xi1 in proportion to xi2), one near it stays on the goal
            hold = cfg.q_xi1 + cfg.hold_q_xi1 * (xi[:, 0] / cfg.align_radius) ** 2
            w[:, 0::2] = np.where(ref.off_axis, hold, cfg.q_xi1)[:, None]
        w[self.by_policy] = cfg.hold_policy_q
        x_ref = ref.x_ref
        if ref.path_xy is not None:
            # the path's positions in the chained coordinates of the heading QP 1 plans
            th = ref.heading[:, None] + np.cumsum(tp * u1_seq, axis=1)       # (B, n2)
            px, py = ref.path_xy[..., 0], ref.path_xy[..., 1]
            c, s = np.cos(th), np.sin(th)
            x_ref = np.empty((bsz, 2 * n2))
            x_ref[:, 0::2] = px * s - py * c
            x_ref[:, 1::2] = px * c + py * s
            if ref.returning is not None and ref.returning.any():
                x_ref = np.where(ref.returning[:, None], ref.x_ref, x_ref)
        rows = rhs = None
        if cfg.velocity_constraint:
            rows, rhs = velocity_rows(p2, xi[:, 0], self.u2, u1_seq, nu2, ref.v_bound)
        xlim = np.full((bsz, 2 * n2), cfg.xi_max)
        qp2 = build_qp(p2, w, cfg.r_u2, self.u2, np.zeros((bsz, nu2)), cfg.u2_max,
                       cfg.du2_max, -xlim, xlim, cfg.robust, cfg.d2_max, rows, rhs, x_ref)
        return p2, self._solve(qp2, self._warm2, self._plan2, 2)

    def _clock_heading(self, theta: np.ndarray, tau: np.ndarray,
                       exc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """State x1 of subsystem 1, its predicted heading offset and u1's known term (clock).

        In reference mode x1 = theta - theta_e(tau), theta_e the heading the remaining
        excitation will still turn; in the paper's mode x1 = theta and the excitation is an
        unmodelled add-on.
        """
        cfg, bsz, n1, nu1 = self.config, self.batch, self.config.n1, self.config.nu1
        if cfg.heading_mode == 'reference':
            steps1 = tau[:, None] + cfg.period * np.arange(1, n1 + 1)[None, :]
            ref_now = self.heading_reference(tau)
            x1 = wrap_finite(theta - ref_now)
            # predicted heading, unwrapped from the current one (the bound is on theta)
            ref_pred = self.heading_reference(steps1) + (theta - x1 - ref_now)[:, None]
            return x1, ref_pred, exc[:, :nu1]
        return theta, np.zeros((bsz, n1)), np.zeros((bsz, nu1))

    def _track_prediction(self, xi: np.ndarray) -> None:
        """Update the running mean (weight 0.1 per tick) of |xi - xi predicted before|.

        Also ``hold_miss``, the same mean since the robot has held the goal (0 before), of
        each miss up to twice hold_policy_engage: a disturbance that lasts engages the hold
        policy, a single push (one large miss) does not.
        """
        if self._xi_pred is not None:
            miss = np.hypot(*(xi - self._xi_pred).T)
            self.prediction_error += 0.1 * (miss - self.prediction_error)
            cap = 2.0 * self.config.hold_policy_engage
            part = np.minimum(miss, cap) if cap > 0.0 else miss
            self.hold_miss = np.where(self.held, self.hold_miss + 0.1 * (part - self.hold_miss),
                                      0.0)

    def _maybe_rearm(self, err: np.ndarray, xi: np.ndarray, t: float) -> None:
        """Restart the excitation of robots that have lost it while away from the goal.

        Once ``lambda exp(-alpha tau)`` has died out the chained system can no longer move
        xi1, so a robot left away from the goal stays there.  A new episode starts now, with
        |lambda| scaled by min(1, distance / rearm_scale) and its sign chosen as at arrival,
        for a robot that either

        * had reached the goal (distance below ``rearm_distance``) and is now farther than
          twice that (a push, wheel slip), or
        * is farther than ``rearm_distance``, its excitation has decayed below
          ``rearm_excitation`` of its start value, and it is disturbed: the running mean
          (weight 0.1 per tick) of the one-tick prediction error |xi - xi predicted at the
          previous tick| is above ``rearm_prediction_error``.  On the model the controller
          predicts with this error is ~0, so an undisturbed approach is never restarted;
          0 switches this trigger off (the default).

        ``rearm_distance = 0`` switches both off.
        """
        cfg = self.config
        self._track_prediction(xi)
        if cfg.rearm_distance <= 0.0:
            return
        dist = np.hypot(err[:, 0], err[:, 1])
        self.reached |= dist < cfg.rearm_distance
        decayed = np.exp(-cfg.excitation_alpha * (t - self.t_start)) < cfg.rearm_excitation
        pushed = self.reached & (dist > 2.0 * cfg.rearm_distance)
        disturbed = (cfg.rearm_prediction_error > 0.0) & \
            (self.prediction_error > cfg.rearm_prediction_error) & \
            (dist > cfg.rearm_distance) & decayed
        hit = pushed | disturbed
        if not hit.any():
            return
        lam_new = abs(cfg.excitation_lambda) * np.minimum(1.0, dist / cfg.rearm_scale)
        sign = np.sign(excitation_sign(err, np.ones(self.batch))) \
            if cfg.excitation_sign == 'auto' else np.sign(self.lam)
        self.lam = np.where(hit, sign * lam_new, self.lam)
        self.t_start = np.where(hit, t, self.t_start)
        self.reached &= ~hit
        self.rearms += hit

    # ------------------------------------------------------------------ solving
    def _solve(self, qp: QPData, warm: np.ndarray | None, plan: np.ndarray | None,
               state_dim: int) -> SubsystemSolution:
        cfg = self.config
        t0 = time.perf_counter()
        warm_z = None
        if warm is not None and warm.shape[1] == qp.H.shape[1] + qp.E.shape[1]:
            warm_z = warm
        if cfg.solver == 'pdnn':
            # state_dim is the subsystem: 1 (xi1) or 2 (xi2, xi3)
            res = self._pdnn_solver(state_dim)(qp.H, qp.c, qp.E, qp.b, qp.z_min, qp.z_max,
                                               warm_z)
        else:
            res = solve_qp_osqp(qp.H, qp.c, qp.E, qp.b, qp.z_min, qp.z_max, warm_start=warm_z)
        elapsed = time.perf_counter() - t0
        n = qp.H.shape[1]
        zeta = np.concatenate([np.reshape(res.z, (self.batch, -1)),
                               np.reshape(res.y, (self.batch, -1))], axis=1).astype(float)
        z = zeta[:, :n]                 # a view: a fallback plan is written into zeta too
        conv = np.atleast_1d(np.asarray(res.converged, bool)).copy()
        fallback = np.zeros(self.batch, bool)
        for i in np.flatnonzero(~conv) if not conv.all() else ():
            fallback[i] = True
            zi = None
            if cfg.fallback == 'osqp':
                zi = self._fallback_osqp(qp.take(i), zeta, i, same=cfg.solver == 'osqp')
            if zi is None:   # shifted previous plan, clipped to the box
                prev = plan[i] if plan is not None and plan.shape[1] == z.shape[1] else 0 * z[i]
                zi = np.clip(prev, qp.z_min[i], qp.z_max[i])
            z[i] = zi
        next_warm = zeta.copy()
        shift_plan(z, qp.nu, state_dim, out=next_warm[:, :n])
        return SubsystemSolution(qp=qp, z=z, iterations=np.atleast_1d(res.iterations).copy(),
                                 residual=np.atleast_1d(res.residual).astype(float),
                                 converged=conv, fallback=fallback,
                                 violation=qp.violation(z), solve_time=elapsed,
                                 next_warm=next_warm)


    def _pdnn_solver(self, sub: int):
        """Return the PDNN solver of the config's options for subsystem ``sub`` (1 or 2).

        One solver per subsystem, each keeping its result for its own QP size (``reuse``:
        :meth:`_solve` copies all it keeps of a result before the next solve).
        ``$RMPC_PDNN_BACKEND`` is read at the first PDNN solve and kept for the controller's
        life; the solvers are made again if the options change.
        """
        cfg = self.config
        if self._backend is None:
            self._backend = backend_in_use()
        opts = (cfg.pdnn_theta, cfg.pdnn_tol, cfg.pdnn_max_iter, cfg.pdnn_polish)
        if self._pdnn is None or self._pdnn[0] != opts:
            options = PdnnOptions(theta=opts[0], tol=opts[1], max_iter=opts[2], polish=opts[3])
            self._pdnn = (opts, tuple(
                trusted_solver(options, backend=self._backend, reuse=True) for _ in range(2)))
        return self._pdnn[1][sub - 1]

    @staticmethod
    def _fallback_osqp(one: QPData, zeta: np.ndarray, i: int, same: bool) -> np.ndarray | None:
        """Solve with OSQP: the same QP, else without the state rows, else input rows only.

        Dropping the state rows keeps the physical input, increment and velocity bounds and
        makes the state bounds best effort for this tick; the last try also drops the extra
        (velocity) rows, which the drives' saturation then enforces.  The plan's violation is
        still counted.
        """
        tries = [] if same else [one]
        if one.E.shape[1] > 2 * one.nu + one.n_state:     # extra (velocity) rows to keep
            tries.append(one.without_state_rows())
        tries.append(one.input_rows_only())
        for q in tries:
            alt = solve_qp_osqp(q.H, q.c, q.E, q.b, q.z_min, q.z_max)
            if bool(np.atleast_1d(alt.converged)[0]):
                zeta[i, :q.H.shape[1]] = np.asarray(alt.z).reshape(-1)
                zeta[i, q.H.shape[1]:] = 0.0
                return np.asarray(alt.z).reshape(-1)
        return None


def shift_plan(z: np.ndarray, nu: int, m: int, out: np.ndarray | None = None) -> np.ndarray:
    """Shift a plan [du (nu), d (N blocks of m)] by one step (into ``out`` if given).

    The increments move one step earlier and a zero increment is appended; the
    disturbance blocks move one block earlier and the last block is repeated.
    """
    if out is None:
        out = np.empty_like(z)
    out[:, :nu - 1] = z[:, 1:nu]
    out[:, nu - 1] = 0.0
    nd = z.shape[1] - nu
    if nd:
        out[:, nu:nu + nd - m] = z[:, nu + m:]
        out[:, nu + nd - m:] = z[:, nu + nd - m:]
    return out


def excitation_sign(pose_error: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Sign of lambda so that the heading sweep passes the line of sight to the goal.

    In reference mode the heading follows theta_e(t) = -c lambda exp(-alpha t) (c > 0),
    sweeping from -c lambda to 0.  The line through robot and goal has direction
    phi = atan2(y, x) modulo pi, folded to (-pi/2, pi/2]; lambda gets the sign of -phi.
    """
    phi = np.arctan2(pose_error[:, 1], pose_error[:, 0])
    phi = (phi + np.pi / 2) % np.pi - np.pi / 2
    sign = np.where(phi > 0, -1.0, 1.0)
    return np.abs(lam) * sign


def velocity_rows(pred, xi1_now: np.ndarray, u2_prev: np.ndarray, u1_seq: np.ndarray,
                  nu: int, v_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Rows of |v(j)| = |u2(j) + u1(j) xi1(j)| <= v_max, j < nu, linear in du2.

    So that the plan never needs the curvature-preserving saturation.
    """
    bsz = u1_seq.shape[0]
    # xi1(j) and its sensitivity: the current value for j = 0, else predicted state 2(j-1)
    g1 = np.empty((bsz, nu, nu))
    g1[:, 0] = 0.0
    g1[:, 1:] = pred.G[:, 0:2 * (nu - 1):2]
    f1 = np.empty((bsz, nu))
    f1[:, 0] = xi1_now
    f1[:, 1:] = pred.f[:, 0:2 * (nu - 1):2]
    u1 = u1_seq[:, :nu]
    a = pred.S[:nu][None] + u1[:, :, None] * g1
    c = u2_prev[:, None] + u1 * f1
    return np.concatenate([a, -a], axis=1), np.concatenate([v_max - c, v_max + c], axis=1)
