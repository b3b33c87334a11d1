"""Validated, frozen configuration of the controller and the robot.

Every field has a documented range; construction rejects a value outside it with an error
that names the field, the value and the allowed range.  ``from_dict`` rejects unknown keys.
The ROS parameter declarations are generated from :data:`CONTROLLER_SCHEMA`, so the schema
here is the one place where names, defaults and ranges live.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
import math
from typing import Any, Mapping


class ConfigError(ValueError):
    """A configuration value is missing, unknown or out of its allowed range."""


@dataclass(frozen=True)
class Spec:
    """Range and description of one configuration field."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    choices: tuple[str, ...] | None = None
    integer: bool = False
    doc: str = ''

    def describe(self) -> str:
        """Human-readable allowed range."""
        if self.choices is not None:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        left = '(' if self.lo_open else '['
        lo = '-inf' if self.lo is None else f'{self.lo:g}'
        hi = 'inf' if self.hi is None else f'{self.hi:g}'
        kind = 'an integer' if self.integer else 'a finite number'
        return f'{kind} in {left}{lo}, {hi}]'

    def check(self, name: str, value: Any) -> Any:
        """Return ``value`` converted, or raise :class:`ConfigError`."""
        if self.choices is not None:
            if value not in self.choices:
                raise ConfigError(f'{name} (={value!r}) must be {self.describe()}')
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f'{name} (={value!r}) must be {self.describe()}')
        if self.integer:
            if not math.isfinite(value) or float(value) != int(value):
                raise ConfigError(f'{name} (={value!r}) must be {self.describe()}')
            value = int(value)
        else:
            value = float(value)
        ok = math.isfinite(value)
        if ok and self.lo is not None:
            ok = value > self.lo if self.lo_open else value >= self.lo
        if ok and self.hi is not None:
            ok = value <= self.hi
        if not ok:
            raise ConfigError(f'{name} (={value!r}) must be {self.describe()}')
        return value


def _f(default, doc, lo=None, hi=None, lo_open=False, integer=False, choices=None):
    spec = Spec(lo=lo, hi=hi, lo_open=lo_open, integer=integer, choices=choices, doc=doc)
    return field(default=default, metadata={'spec': spec})


_POS = dict(lo=0.0, lo_open=True)


@dataclass(frozen=True)
class ControllerConfig:
    """Parameters of the two-subsystem RMPC (defaults: Sec. VI of the paper plus our fixes).

    Units: seconds, radians, metres.  ``formulation='paper'`` with :func:`paper_config`
    gives the paper's scheme as written (which does not converge).
    """

    period: float = _f(0.1, 'MPC period T [s]', lo=0.001, hi=1.0)
    # excitation u1 = u1* + lambda exp(-alpha t)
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
    velocity_constraint: bool = field(default=True, metadata={
        'spec': None, 'doc': 'rows -v_max <= u2 + u1 xi1 <= v_max in QP 2 (the plan needs no '
                             'saturation)'})
    # horizons
    n1: int = _f(15, 'prediction horizon N of subsystem 1', lo=1, hi=100, integer=True)
    nu1: int = _f(5, 'control horizon Nu of subsystem 1 (<= N)', lo=1, hi=100, integer=True)
    n2: int = _f(15, 'prediction horizon N of subsystem 2', lo=1, hi=100, integer=True)
    nu2: int = _f(8, 'control horizon Nu of subsystem 2 (<= N)', lo=1, hi=100, integer=True)
    # weights (Q, R diagonal)
    q_x1: float = _f(0.1, 'weight Q of x1 = theta', **_POS)
    r_u1: float = _f(0.1, 'weight R of delta u1', **_POS)
    q_xi1: float = _f(0.1, 'weight Q of xi1 (of z1 when scaled)', **_POS)
    q_xi2: float = _f(0.1, 'weight Q of xi2', **_POS)
    r_u2: float = _f(0.1, 'weight R of delta u2', **_POS)
    # bounds (symmetric)
    u1_max: float = _f(0.5, 'bound of u1 = omega [rad/s]', **_POS)
    u2_max: float = _f(7.57, 'bound of u2 [m/s]', **_POS)
    du1_max: float = _f(0.833, 'bound of delta u1 per period [rad/s]', **_POS)
    du2_max: float = _f(2.0, 'bound of delta u2 per period [m/s]', **_POS)
    x1_max: float = _f(10.0, 'bound of x1 = theta [rad]', **_POS)
    xi_max: float = _f(10.0 * math.sqrt(2.0), 'bound of xi1 and xi2 [m]', **_POS)
    v_max: float = _f(0.5, 'bound of v used by the velocity constraint [m/s]', **_POS)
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
    pdnn_max_iter: int = _f(20000, 'PDNN iteration cap', lo=1, hi=10_000_000, integer=True)
    pdnn_polish: bool = field(default=True, metadata={'spec': None, 'doc':
                              'PDNN active-set polishing: every few steps, the exact '
                              'solution on the active set the network predicts is taken if '
                              'it passes the same residual test, else the set predicted at '
                              'that solution, up to 10 times (a primal-dual active-set '
                              'method); false = the pure network'})

    def __post_init__(self) -> None:
        for f in fields(self):
            spec = f.metadata.get('spec')
            value = getattr(self, f.name)
            if spec is None:
                if not isinstance(value, bool):
                    raise ConfigError(f'{f.name} (={value!r}) must be true or false')
                continue
            object.__setattr__(self, f.name, spec.check(f.name, value))
        if self.excitation_lambda == 0.0:
            raise ConfigError('excitation_lambda (=0) must be nonzero, in [-5, 5]')
        if self.nu1 > self.n1:
            raise ConfigError(f'nu1 (={self.nu1}) must be in [1, n1 = {self.n1}]')
        if self.nu2 > self.n2:
            raise ConfigError(f'nu2 (={self.nu2}) must be in [1, n2 = {self.n2}]')

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], base: 'ControllerConfig | None' = None):
        """Build from a mapping; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'unknown controller parameter(s) {unknown}; '
                              f'allowed: {sorted(known)}')
        return replace(base or cls(), **dict(data))

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of all fields."""
        return asdict(self)


def paper_config(**overrides: Any) -> ControllerConfig:
    """Return the paper's scheme as written (Sec. III and VI): N = 3, Nu = 2, no scaling."""
    base = dict(n1=3, nu1=2, n2=3, nu2=2, heading_mode='paper', scaling='none',
                excitation_sign='fixed', velocity_constraint=False, rearm_distance=0.0)
    base.update(overrides)
    return ControllerConfig.from_dict(base)


def controller_docs() -> dict[str, str]:
    """Name -> one-line description of every controller parameter."""
    out = {}
    for f in fields(ControllerConfig):
        spec = f.metadata.get('spec')
        out[f.name] = spec.doc if spec is not None else f.metadata.get('doc', '')
    return out


def controller_schema() -> dict[str, tuple[Any, Spec | None]]:
    """Name -> (default, spec) of every controller parameter, for ROS declarations."""
    default = ControllerConfig()
    return {f.name: (getattr(default, f.name), f.metadata.get('spec'))
            for f in fields(ControllerConfig)}


@dataclass(frozen=True)
class RobotConfig:
    """Physical data of one robot (Sec. VI of the paper)."""

    name: str = 'rob1'
    mass: float = _f(85.0, 'mass [kg]', **_POS)
    wheel_radius: float = _f(0.195, 'wheel radius [m]', **_POS)
    wheel_separation: float = _f(0.45, 'distance between the driving wheels [m]', **_POS)
    gear_ratio: float = _f(85.33, 'motor turns per wheel turn', **_POS)
    encoder_lines: int = _f(2048, 'encoder lines per motor turn (x4 counts)', lo=1,
                            hi=1_000_000, integer=True)
    v_max: float = _f(0.5, 'linear velocity bound [m/s]', **_POS)
    omega_max: float = _f(0.5, 'angular velocity bound [rad/s]', **_POS)
    a_max: float = _f(5.0, 'wheel acceleration bound [m/s^2]', **_POS)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f'name (={self.name!r}) must be a non-empty string')
        for f in fields(self):
            spec = f.metadata.get('spec')
            if spec is not None:
                object.__setattr__(self, f.name, spec.check(f.name, getattr(self, f.name)))

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> 'RobotConfig':
        """Build from a mapping; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'unknown robot parameter(s) {unknown}; allowed: {sorted(known)}')
        return cls(**dict(data))
