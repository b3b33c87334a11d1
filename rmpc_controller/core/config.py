"""Validated, frozen configuration of the controller.

Every field is a :func:`~rmpc_controller.core.schema.param` (default, meaning, allowed
values); construction rejects a value outside them with a :class:`ConfigError` that names the
field, the value and the allowed range.  ``from_dict`` rejects unknown keys.  The ROS
parameters of ``rmpc_node`` are declared from :func:`controller_schema` and the table of
docs/parameters.md is generated from it, so a new parameter is one line here.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, ClassVar

from rmpc_controller.core.hold_policy import ANGLE_GRID, POSE_GRID
from rmpc_controller.core.robot import VelocityLimits
from rmpc_controller.core.schema import ConfigError, Param, param, schema_of

__all__ = ['ConfigError', 'ControllerConfig', 'controller_schema', 'paper_config']

_f = param
_POS = dict(lo=0.0, lo_open=True)


@dataclass(frozen=True)
class ControllerConfig(VelocityLimits):
    """Parameters of the two-subsystem RMPC (defaults: Sec. VI of the paper plus our fixes).

    Units: seconds, radians, metres.  ``formulation='paper'`` with :func:`paper_config`
    gives the paper's scheme as written (which does not converge).  The bounds of u1 = omega
    and of v are the robot's velocity box (:class:`~rmpc_controller.core.robot.VelocityLimits`:
    ``omega_max``, ``v_max``, the names the bridge has too).
    """

    period: float = _f(0.1, 'MPC period T [s]', lo=0.001, hi=1.0)
    excitation: str = _f('error', "'error': references and excitation chosen from the pose "
                         'error every tick (line of sight, core/reference.py); '
                         "'clock': the paper's u1 = u1* + lambda exp(-alpha t) with the "
                         'excitation_* / heading_mode / scaling / rearm_* parameters below',
                         choices=('error', 'clock'))
    # error-driven excitation (excitation='error')
    reference: str = _f('line_of_sight', "error: 'shortest_path': both subsystems track the "
                        'minimum-time path to the goal (Reeds-Shepp, radius v_max / omega_max, '
                        "at v_max), re-planned every tick; 'line_of_sight': the heading "
                        'tracks the line of sight to the goal (the los_*, reverse_* and '
                        'backoff_* parameters)', choices=('shortest_path', 'line_of_sight'))
    path_hysteresis: float = _f(0.05, 'shortest_path: a path of another word is taken once it '
                                'is shorter than the current word by this [m]', lo=0.0,
                                hi=10.0)
    los_rate_fraction: float = _f(0.5, 'error: |v| <= this x omega_max x rho^2 / |xi1|, so the '
                                  'line of sight turns at most this fraction of the fastest '
                                  'turn (not while the robot faces the goal within '
                                  'backoff_angle or backs off)', lo=0.0, hi=10.0,
                                  lo_open=True)
    reverse_hysteresis: float = _f(0.3, 'error: the other end of the robot is chosen to face '
                                   'the goal once it is better by this angle [rad]',
                                   lo=0.0, hi=1.5)
    align_radius: float = _f(0.02, 'error: within this distance the goal heading becomes the '
                             'reference [m]', lo=0.0, hi=10.0, lo_open=True)
    align_exit_radius: float = _f(0.04, 'error: ... until the robot is farther than this [m] '
                                  '(>= align_radius)', lo=0.0, hi=10.0, lo_open=True)
    align_lateral: float = _f(0.04, 'shortest_path: ... and only with the goal within this of '
                              'the goal axis (|y|) [m]', lo=0.0, hi=10.0)
    align_exit_lateral: float = _f(0.05, 'shortest_path: ... and leaves it resting farther '
                                   'than this from the axis [m] (>= align_lateral)', lo=0.0,
                                   hi=10.0)
    align_max_lateral: float = _f(10.0, 'shortest_path: ... or at once farther than this [m] '
                                  '(>= align_exit_lateral); within align_exit_radius the '
                                  'robot then comes back by the line of sight',
                                  lo=0.0, hi=10.0)
    hold_lateral: float = _f(0.05, 'shortest_path: the hold terms below act on a robot that '
                             'holds the goal (turned to its heading, not left '
                             'align_exit_radius since) with |xi1| beyond this [m]',
                             lo=0.0, hi=10.0)
    hold_q_lateral: float = _f(0.0, 'shortest_path: ... weight of xi1 in QP 1 (a turn moves '
                               'xi1 by about omega xi2 T); 0 = off', lo=0.0, hi=1e6)
    hold_q_xi1: float = _f(0.0, "shortest_path: ... and QP 2's weight of xi1 is then q_xi1 + "
                           'this x (xi1 / align_radius)^2; 0 = off', lo=0.0, hi=1e6)
    hold_policy: bool = _f(False, 'shortest_path: a robot that has held the goal and '
                           'measures a disturbance above hold_policy_engage tracks the plan '
                           'of the optimal hold policy (core/hold_policy.py) within '
                           'hold_policy_radius of it, instead of the hold terms; solved once '
                           'per robot box (10-20 s) and cached')
    hold_policy_noise: float = _f(0.04, 'hold_policy: the disturbance bound per period on '
                                  '(x1, xi1, xi2) the policy is optimal for [m, rad]; a whole '
                                  'number of 0.01', lo=0.01, hi=0.1)
    hold_policy_position_weight: float = _f(2.0, 'hold_policy: w of its reward 1[pose held] '
                                            '+ w 1[position held] (0.1 m, 0.1 rad)',
                                            lo=0.0, hi=100.0)
    hold_policy_radius: float = _f(0.35, 'hold_policy: the policy holds a robot within this '
                                   'distance of the goal [m] (its grid reaches 0.4 m)',
                                   lo=0.0, hi=0.4, lo_open=True)
    hold_policy_engage: float = _f(0.01, 'hold_policy: ... once the running mean (weight '
                                   '0.1 a tick, from the goal held) of the one-tick prediction '
                                   'miss of xi, each up to twice this, exceeds this [m] (a '
                                   'single push does not), until it falls below half of it; '
                                   '0 = at once', lo=0.0, hi=1.0)
    hold_policy_q: float = _f(30.0, "hold_policy: weight of QP 1's heading and QP 2's xi "
                              "about the policy's plan", **_POS)
    backoff_distance: float = _f(0.45, 'error: a robot with the goal off its axis and nearer '
                                 'than this along it backs away to it while turning [m]; '
                                 '0 = off', lo=0.0, hi=10.0)
    backoff_lateral: float = _f(0.12, 'error: the goal is off the axis when |xi1| exceeds '
                                'this [m] ...', lo=0.0, hi=10.0)
    backoff_angle: float = _f(0.4, 'error: ... and the heading is farther than this from the '
                              'line of sight [rad]', lo=0.0, hi=math.pi)
    # clock excitation u1 = u1* + lambda exp(-alpha t) (excitation='clock')
    excitation_lambda: float = _f(0.75, 'excitation gain lambda [rad/s] (nonzero)',
                                  lo=-5.0, hi=5.0)
    excitation_alpha: float = _f(0.3, 'excitation decay rate alpha [1/s]', lo=0.0,
                                 hi=10.0, lo_open=True)
    excitation_sign: str = _f('auto', "'auto': sign of lambda chosen at goal arrival so the "
                              "heading sweep passes the line of sight; 'fixed': as given",
                              choices=('auto', 'fixed'))
    heading_mode: str = _f('reference', "'paper': subsystem 1 regulates theta and the "
                           "excitation is an unmodelled add-on; 'reference': it regulates "
                           'theta - theta_e(t), theta_e the heading the excitation alone '
                           'produces', choices=('paper', 'reference'))
    scaling: str = _f('exp', "state scaling of subsystem 2: 'exp' z1 = xi1/rho, "
                      "rho = max(exp(-alpha t), rho_min); 'none' the paper's cost",
                      choices=('exp', 'none'))
    rearm_distance: float = _f(0.1, 'once within this distance of the goal, a distance above '
                               'twice it restarts the excitation [m]; 0 = never (also '
                               'switches the disturbance trigger off)',
                               lo=0.0, hi=100.0)
    rearm_excitation: float = _f(0.4, 'a disturbed robot restarts the excitation only once '
                                 'it has decayed below this fraction of its start value',
                                 lo=0.0, hi=1.0)
    rearm_prediction_error: float = _f(0.0, 'running mean of the one-tick prediction error '
                                       'of xi above which a robot away from the goal counts '
                                       'as disturbed and restarts the excitation [m]; 0 = '
                                       'off (e.g. 0.01 for a robot pushed persistently)',
                                       lo=0.0, hi=10.0)
    rearm_scale: float = _f(1.0, 'distance at which a restarted excitation has the full '
                            'magnitude of lambda [m]', **_POS)
    rho_min: float = _f(0.005, 'floor of the scale rho', lo=1e-6, hi=1.0)
    velocity_constraint: bool = _f(True, 'rows -v_max <= u2 + u1 xi1 <= v_max in QP 2 (the '
                                   'plan needs no saturation)')
    # horizons
    n1: int = _f(15, 'prediction horizon N of subsystem 1', lo=1, hi=100)
    nu1: int = _f(5, 'control horizon Nu of subsystem 1 (<= N)', lo=1, hi=100)
    n2: int = _f(15, 'prediction horizon N of subsystem 2', lo=1, hi=100)
    nu2: int = _f(8, 'control horizon Nu of subsystem 2 (<= N)', lo=1, hi=100)
    # weights (Q, R diagonal)
    q_x1: float = _f(0.1, 'weight Q of x1 = theta', **_POS)
    r_u1: float = _f(0.1, 'weight R of delta u1', **_POS)
    q_xi1: float = _f(0.1, 'weight Q of xi1 (of z1 when scaled)', **_POS)
    q_xi2: float = _f(0.1, 'weight Q of xi2', **_POS)
    r_u2: float = _f(0.1, 'weight R of delta u2', **_POS)
    # bounds (symmetric)
    u2_max: float = _f(7.57, 'bound of u2 [m/s]', **_POS)
    du1_max: float = _f(0.833, 'bound of delta u1 per period [rad/s]', **_POS)
    du2_max: float = _f(2.0, 'bound of delta u2 per period [m/s]', **_POS)
    x1_max: float = _f(10.0, 'bound of x1 = theta [rad]', **_POS)
    xi_max: float = _f(10.0 * math.sqrt(2.0), 'bound of xi1 and xi2 [m]', **_POS)
    d1_max: float = _f(0.05, 'disturbance bound of subsystem 1 per period', lo=0.0, hi=10.0)
    d2_max: float = _f(0.05, 'disturbance bound of subsystem 2 per period', lo=0.0, hi=10.0)
    robust: str = _f('none', "'none' eq. (28); 'paper' eqs. (43)-(46); 'tightened' state "
                     'bounds tightened by the accumulated disturbance bound',
                     choices=('none', 'paper', 'tightened'))
    # solver
    solver: str = _f('pdnn', 'QP solver backend', choices=('pdnn', 'osqp'))
    fallback: str = _f('osqp', "what a tick does when the PDNN does not converge: 'osqp' "
                       "solves that QP with OSQP, 'shift' applies the shifted previous plan",
                       choices=('osqp', 'shift'))
    pdnn_theta: float = _f(0.1, 'PDNN gain theta (continuous time)', **_POS)
    pdnn_tol: float = _f(1e-9, 'PDNN stopping residual (inf-norm)', lo=1e-14, hi=1e-2)
    pdnn_max_iter: int = _f(20000, 'PDNN iteration cap', lo=1, hi=10_000_000)
    pdnn_polish: bool = _f(True, 'PDNN active-set polishing: every few steps, the exact '
                           'solution on the active set the network predicts is taken if it '
                           'passes the same residual test, else the set predicted at that '
                           'solution, up to 10 times (a primal-dual active-set method); '
                           'false = the pure network (in paper mode on what is left once '
                           'the disturbance variables are minimised exactly: Differences, '
                           'item 12)')

    KIND: ClassVar[str] = 'controller'

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.excitation_lambda == 0.0:
            raise ConfigError('excitation_lambda (=0) must be nonzero, in [-5, 5]')
        if self.nu1 > self.n1:
            raise ConfigError(f'nu1 (={self.nu1}) must be in [1, n1 = {self.n1}]')
        if self.align_exit_radius < self.align_radius:
            raise ConfigError(f'align_exit_radius (={self.align_exit_radius}) must be in '
                              f'[align_radius = {self.align_radius}, 10]')
        if self.align_exit_lateral < self.align_lateral:
            raise ConfigError(f'align_exit_lateral (={self.align_exit_lateral}) must be in '
                              f'[align_lateral = {self.align_lateral}, 10]')
        if self.align_max_lateral < self.align_exit_lateral:
            raise ConfigError(f'align_max_lateral (={self.align_max_lateral}) must be in '
                              f'[align_exit_lateral = {self.align_exit_lateral}, 10]')
        if self.hold_policy:    # the cells of the policy's grid (core/hold_policy.py)
            for name, value, cell in (('hold_policy_noise', self.hold_policy_noise, POSE_GRID),
                                      ('hold_policy_noise', self.hold_policy_noise, ANGLE_GRID),
                                      ('omega_max * period', self.omega_max * self.period,
                                       ANGLE_GRID)):
                cells = value / cell
                if abs(cells - round(cells)) > 1e-9 * max(1.0, cells):
                    raise ConfigError(f'{name} (={value:.10g}) must be a whole number of '
                                      f'{cell:g} with hold_policy (the grid of its solve)')
        if self.nu2 > self.n2:
            raise ConfigError(f'nu2 (={self.nu2}) must be in [1, n2 = {self.n2}]')


def paper_config(**overrides: Any) -> ControllerConfig:
    """Return the paper's scheme as written (Sec. III and VI): N = 3, Nu = 2, no scaling."""
    base = dict(excitation='clock', n1=3, nu1=2, n2=3, nu2=2, heading_mode='paper', scaling='none',
                excitation_sign='fixed', velocity_constraint=False, rearm_distance=0.0)
    base.update(overrides)
    return ControllerConfig.from_dict(base)


def controller_schema() -> dict[str, Param]:
    """Name -> :class:`Param` of every controller parameter (ROS, docs/parameters.md)."""
    return schema_of(ControllerConfig)
