"""Tuning constants of the LVI-PDNN solver, shared by both backends.

:mod:`rmpc_controller.core.solver.pdnn` (numpy reference) and
:mod:`rmpc_controller.core.solver.numba_kernel` (numba) both read their constants here, and
neither imports the other.  The kernel gets them at run time as one vector
(:func:`vector`; ``K_<NAME>`` is the position of the constant ``<NAME>``), never as
compiled-in globals, since numba keys its on-disk cache on the kernel file only (the
positions are compiled in: the kernel checks at import that the layout is the one it was
written for).  The sources of every constant's rule are named in
:mod:`rmpc_controller.core.solver.pdnn`'s docstring.

The solver options of one solve are one frozen :class:`PdnnOptions`, validated when it is
made and passed down to both backends (the kernel takes :meth:`PdnnOptions.vector`;
``O_<NAME>`` is the position of the option ``<name>``, :data:`OPTION_NAMES`).  Only the
standard library is imported (and, for the error type, :mod:`.result`, lazily).
"""

from dataclasses import dataclass
import math
import numbers

STEP_RULES = ('switch', 'fixed', 'adaptive')
ACCELERATIONS = ('anderson', 'none')
SCALINGS = ('ruiz', 'none')
ELIMINATIONS = ('auto', 'on', 'off')

#: Step factor gamma in (0, 2) of both step rules.
GAMMA = 1.9
#: Row (dual) scale applied on top of the Ruiz row scaling.
DUAL_SCALE = 0.3
#: Ruiz equilibration passes (OSQP uses 10; on the controller's QPs 4 give the plain network
#: as few or fewer iterations and cost 60% less: see docs/benchmarks.md).
RUIZ_ITERATIONS = 4
#: Limits of a single scaling factor (as in OSQP).
SCALE_MIN, SCALE_MAX = 1e-4, 1e4
#: Lanczos steps and relative margin for L = ||I + beta M^T||_2^2 (step='fixed').
LANCZOS_STEPS = 20
LANCZOS_MARGIN = 1e-3
#: Self-adaptive beta rule (step='adaptive').
BETA_LOW, BETA_HIGH, BETA_FACTOR = 0.3, 0.7, 1.5
BETA_MIN, BETA_MAX = 1e-6, 1e6
#: Anderson safeguard: accept a candidate with ||e|| <= AA_SAFEGUARD * best ||e||.
AA_SAFEGUARD = 2.0
#: Anderson safeguard: accept a candidate only if it moves the iterate by at most
#: AA_STEP_LIMIT * max(1, ||zeta||_inf) (an extrapolation along a direction the residual does
#: not see, e.g. a ray of multipliers of opposite rows, could otherwise run away).
AA_STEP_LIMIT = 10.0
#: Tikhonov regularisation of the Anderson least-squares problem (relative to its trace).
AA_REGULARIZATION = 1e-10
#: Compact the active batch once this fraction of it has converged.
COMPACT_FRACTION = 0.1
#: Polishing (``polish=True``): try every POLISH_EVERY iterations, starting at 0.
POLISH_EVERY = 5
#: Polishing: further active-set updates per attempt, each from the previous polished point
#: (a primal-dual active-set / semismooth Newton step on the network's projection equation).
POLISH_NEWTON = 10
#: Polishing: relative pivot below which the reduced KKT system counts as singular.
POLISH_PIVOT = 1e-13
#: Polishing: a singular reduced KKT system is solved once more with POLISH_REG * max|KKT|
#: added to its H block (H semidefinite on the free variables: the regularised minimiser on
#: the set; its residual is about POLISH_REG |z|, and it is taken only if it passes).
POLISH_REG = 1e-12
#: Safeguarded switch (step='switch'): every SWITCH_WINDOW iterations the best residual must
#: have fallen below SWITCH_PROGRESS times its value at the previous check, else the problem
#: leaves the fixed step for the adaptive rule (for good, Anderson history cleared), and at a
#: second such stall it leaves Anderson acceleration and freezes beta (from then on the plain
#: projection-contraction network with constant beta, which converges for every monotone LVI
#: with a solution: He 1997; the self-adaptive beta can cycle).  1000, not 200: on an
#: ill-conditioned QP the fixed step with Anderson acceleration converges linearly with
#: plateaus of a few hundred steps, and a switch in one of them is for the worse (the
#: controller's paper/2 QPs without polishing: median 1,800 steps with 1000 or more, none
#: converged in 20,000 with 200; random strictly convex QPs: 147 of 1,267 not converged in
#: 20,000 with 1000 against 204 with 200; docs/benchmarks.md).
SWITCH_WINDOW = 1000
SWITCH_PROGRESS = 0.5
#: Stall test of the finisher (step='switch' with polishing): every FINISH_WINDOW iterations
#: the best residual must have fallen below SWITCH_PROGRESS times its value at the previous
#: such check, else the finisher runs (once; its own check, apart from the switch's).
FINISH_WINDOW = 200
#: Finisher (:mod:`.dual_active_set`, with polishing on): run once, at the first stall of
#: the switch rule, with at most FINISH_STEPS * (m + 2 n) + 100 steps; if H is not positive
#: definite, on H + FINISH_REG * max|H| * I (its point must then pass the stopping test or
#: polish to one that does).
FINISH_STEPS = 10
FINISH_REG = 1e-9
#: A solved point whose residual exceeds FINISH_EXACT * max(1, |zeta|_inf) is no exact KKT
#: point of an active set (rounding gives 1e-16 to 1e-12); with polishing the finisher is
#: then run once and its point kept if its residual is smaller (at cond(H) 1e5 a residual of
#: 1e-11 can be 1e-4 from the solution).
FINISH_EXACT = 1e-12
#: Infeasibility / unboundedness certificates: every DETECT_EVERY iterations the change of
#: the iterate since the previous check is tested as a Farkas certificate (relative
#: tolerance DETECT_TOL), as OSQP does with its iterate differences (Banjac et al. 2019).
DETECT_EVERY = 100
DETECT_TOL = 1e-6
#: Tolerance of H dz = 0 in the unboundedness certificate (relative to max|H| ||dz||): tighter
#: than DETECT_TOL, since H may have eigenvalues 1e-6 max|H| and still be definite.
DETECT_TOL_H = 1e-10
#: Status codes of the solver loops (QPResult.status names them).
STATUS_NAMES = ('max_iter', 'solved', 'infeasible', 'unbounded')
#: Polishing: a predicted active row is kept only if the part of it on the free variables
#: keeps this relative norm after removing the rows kept before (see _independent_rows).
POLISH_INDEPENDENT = 1e-8

#: Elimination of separable variables (:mod:`.elimination`): changes of the saturation
#: pattern allowed per problem before the network takes the full problem (on the
#: controller's paper QPs from the warm start's pattern: at most 5), and the iterations of
#: a pattern QP's network solve until its pattern is confirmed: at the end of the window the
#: pattern of the point reached is taken; a new one starts a new round, the same one goes on
#: with all the iterations left (a wrong pattern may be ill-conditioned and would otherwise
#: take them all; a restart every window would lose the network's acceleration history).
ELIMINATE_ROUNDS = 10
ELIMINATE_WINDOW = 1000

#: Names of the constants the compiled kernel takes, in the order of :func:`vector`.
KERNEL_NAMES = ('GAMMA', 'DUAL_SCALE', 'RUIZ_ITERATIONS', 'SCALE_MIN', 'SCALE_MAX',
                'LANCZOS_STEPS', 'LANCZOS_MARGIN', 'BETA_LOW', 'BETA_HIGH', 'BETA_FACTOR',
                'BETA_MIN', 'BETA_MAX', 'AA_SAFEGUARD', 'AA_REGULARIZATION', 'POLISH_EVERY',
                'POLISH_NEWTON', 'POLISH_PIVOT', 'SWITCH_WINDOW', 'SWITCH_PROGRESS',
                'DETECT_EVERY', 'DETECT_TOL', 'DETECT_TOL_H', 'AA_STEP_LIMIT',
                'POLISH_INDEPENDENT', 'FINISH_STEPS', 'FINISH_REG', 'FINISH_EXACT', 'POLISH_REG',
                'FINISH_WINDOW')
#: Positions in :func:`vector`: ``K_<NAME>`` is the position of the constant ``<NAME>``
#: (``kc[K_GAMMA]`` in the kernel is GAMMA).
(K_GAMMA, K_DUAL_SCALE, K_RUIZ_ITERATIONS, K_SCALE_MIN, K_SCALE_MAX, K_LANCZOS_STEPS,
 K_LANCZOS_MARGIN, K_BETA_LOW, K_BETA_HIGH, K_BETA_FACTOR, K_BETA_MIN, K_BETA_MAX,
 K_AA_SAFEGUARD, K_AA_REGULARIZATION, K_POLISH_EVERY, K_POLISH_NEWTON, K_POLISH_PIVOT,
 K_SWITCH_WINDOW, K_SWITCH_PROGRESS, K_DETECT_EVERY, K_DETECT_TOL, K_DETECT_TOL_H,
 K_AA_STEP_LIMIT, K_POLISH_INDEPENDENT, K_FINISH_STEPS, K_FINISH_REG, K_FINISH_EXACT,
 K_POLISH_REG, K_FINISH_WINDOW) = range(29)
#: Step rules as the kernel's integer codes.
STEP_FIXED, STEP_ADAPTIVE, STEP_SWITCH = 0, 1, 2
STEP_CODES = {'fixed': STEP_FIXED, 'adaptive': STEP_ADAPTIVE, 'switch': STEP_SWITCH}
#: The named phases of one solve, in the order the loop runs them; both backends define a
#: function of each name (pdnn.py with a leading underscore) and call them in this order
#: (test_pdnn checks it).  Before the loop: warm_polish (with polishing and a warm start; a
#: problem it solves ends there), scale, initial_point; per iteration: the rest (plain_step
#: without Anderson acceleration, the anderson_* phases and beta_commit with it).
PHASES = ('warm_polish', 'scale', 'initial_point', 'track_best', 'stopping_test',
          'polish_phase', 'detect_phase', 'switch_phase', 'finish_phase', 'euler_step',
          'beta_update', 'plain_step', 'anderson_record', 'anderson_candidate',
          'anderson_accept', 'beta_commit')


#: The entries of :meth:`PdnnOptions.vector` (the kernel's option vector): the fields and
#: properties of :class:`PdnnOptions` of these names, as floats (``step`` as its
#: :data:`STEP_CODES` code, the flags as 0 / 1).
OPTION_NAMES = ('theta', 'step', 'tol', 'max_iter', 'ruiz', 'anderson', 'memory', 'polish')
#: Positions in :meth:`PdnnOptions.vector`: ``O_<NAME>`` is the position of ``<name>``
#: (``ko[O_TOL]`` in the kernel is ``options.tol``).
(O_THETA, O_STEP, O_TOL, O_MAX_ITER, O_RUIZ, O_ANDERSON, O_MEMORY, O_POLISH) = range(8)
#: Length of PdnnOptions.vector().
N_OPTIONS = O_POLISH + 1


def _error(msg):
    from .result import QPError
    return QPError(msg)


def _positive_finite(x):
    return isinstance(x, numbers.Real) and math.isfinite(x) and x > 0


def _count(x, low):
    return isinstance(x, numbers.Integral) and not isinstance(x, bool) and x >= low


@dataclass(frozen=True)
class PdnnOptions:
    """Options of one PDNN solve, validated at construction (a ``QPError`` names the value).

    Parameters
    ----------
    theta : float, default 0.1
        Network gain of eq. (51) (only ``QPResult.network_time`` depends on it).
    step : {'switch', 'fixed', 'adaptive'}, default 'switch'
        Euler step rule (:data:`STEP_RULES`).
    tol : float, default 1e-9
        Stopping tolerance on the unscaled residual of eq. (50).
    max_iter : int, default 20000
        Iteration cap.
    scaling : {'ruiz', 'none'}, default 'ruiz'
    accel : {'anderson', 'none'}, default 'anderson'
    memory : int, default 10
        Anderson memory.
    polish : bool, default True
        Active-set polishing.
    eliminate : {'auto', 'on', 'off'}, default 'auto'
        Separable variables (in no row of E, a diagonal block of H) minimised exactly
        around the network (:mod:`~rmpc_controller.core.solver.elimination`); 'auto': when
        ``polish`` is off (with it, the polish solves the controller's QPs at the warm
        start and the elimination would only add its cost).  Both backends: it runs
        around them, not inside.
    """

    theta: float = 0.1
    step: str = 'switch'
    tol: float = 1e-9
    max_iter: int = 20000
    scaling: str = 'ruiz'
    accel: str = 'anderson'
    memory: int = 10
    polish: bool = True
    eliminate: str = 'auto'

    def __post_init__(self):
        if not _positive_finite(self.theta):
            raise _error(f'theta must be a positive finite number, got {self.theta!r}')
        if not isinstance(self.step, str) or self.step not in STEP_RULES:
            raise _error(f'step must be one of {STEP_RULES}, got {self.step!r}')
        if not _positive_finite(self.tol):
            raise _error(f'tol must be a positive finite number, got {self.tol!r}')
        if not _count(self.max_iter, 0):
            raise _error(f'max_iter must be an integer >= 0, got {self.max_iter!r}')
        if not isinstance(self.scaling, str) or self.scaling not in SCALINGS:
            raise _error(f'scaling must be one of {SCALINGS}, got {self.scaling!r}')
        if not isinstance(self.accel, str) or self.accel not in ACCELERATIONS:
            raise _error(f'accel must be one of {ACCELERATIONS}, got {self.accel!r}')
        if not _count(self.memory, 1):
            raise _error(f'memory must be an integer >= 1, got {self.memory!r}')
        if not isinstance(self.eliminate, str) or self.eliminate not in ELIMINATIONS:
            raise _error(f'eliminate must be one of {ELIMINATIONS}, got {self.eliminate!r}')
        # canonical Python types (numpy scalars in, the same floats out)
        for name, kind in (('theta', float), ('tol', float), ('max_iter', int),
                           ('memory', int), ('polish', bool)):
            object.__setattr__(self, name, kind(getattr(self, name)))

    @property
    def anderson(self) -> bool:
        """True with Anderson acceleration."""
        return self.accel == 'anderson'

    @property
    def eliminates(self) -> bool:
        """True when separable variables are eliminated around the network."""
        return self.eliminate == 'on' or (self.eliminate == 'auto' and not self.polish)

    @property
    def ruiz(self) -> bool:
        """True with Ruiz scaling."""
        return self.scaling == 'ruiz'

    def vector(self):
        """Return the options of :data:`OPTION_NAMES` as floats (positions ``O_*``)."""
        return [self.theta, float(STEP_CODES[self.step]), self.tol, float(self.max_iter),
                float(self.ruiz), float(self.anderson), float(self.memory),
                float(self.polish)]


def vector():
    """Return the constants of KERNEL_NAMES as they are now, as floats (kernel order)."""
    g = globals()
    return [float(g[name]) for name in KERNEL_NAMES]
