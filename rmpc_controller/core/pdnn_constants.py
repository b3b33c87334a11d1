"""Tuning constants of the LVI-PDNN solver, shared by both backends.

:mod:`rmpc_controller.core.pdnn` (numpy reference) and
:mod:`rmpc_controller.core.pdnn_kernel` (numba) both read their constants here, and
neither imports the other's constants.  The kernel gets them at run time as one vector
(:func:`vector`, positions ``K_*``), never as compiled-in globals, since numba keys its
on-disk cache on the kernel file only.  The sources of every constant's rule are named in
:mod:`rmpc_controller.core.pdnn`'s docstring.  Only the standard library is imported.
"""

STEP_RULES = ('switch', 'fixed', 'adaptive')
ACCELERATIONS = ('anderson', 'none')
SCALINGS = ('ruiz', 'none')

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
#: Safeguarded switch (step='switch'): every SWITCH_WINDOW iterations the best residual must
#: have fallen below SWITCH_PROGRESS times its value at the previous check, else the problem
#: leaves the fixed step for the adaptive rule (for good, Anderson history cleared), and at a
#: second such stall it leaves Anderson acceleration and freezes beta (from then on the plain
#: projection-contraction network with constant beta, which converges for every monotone LVI
#: with a solution: He 1997; the self-adaptive beta can cycle).
SWITCH_WINDOW = 200
SWITCH_PROGRESS = 0.5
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

#: Names of the constants the compiled kernel takes, in the order of :func:`vector`.
KERNEL_NAMES = ('GAMMA', 'DUAL_SCALE', 'RUIZ_ITERATIONS', 'SCALE_MIN', 'SCALE_MAX',
                'LANCZOS_STEPS', 'LANCZOS_MARGIN', 'BETA_LOW', 'BETA_HIGH', 'BETA_FACTOR',
                'BETA_MIN', 'BETA_MAX', 'AA_SAFEGUARD', 'AA_REGULARIZATION', 'POLISH_EVERY',
                'POLISH_NEWTON', 'POLISH_PIVOT', 'SWITCH_WINDOW', 'SWITCH_PROGRESS',
                'DETECT_EVERY', 'DETECT_TOL', 'DETECT_TOL_H', 'AA_STEP_LIMIT',
                'POLISH_INDEPENDENT')
(K_GAMMA, K_DUAL_SCALE, K_RUIZ, K_SMIN, K_SMAX, K_LANCZOS_STEPS, K_LANCZOS_MARGIN,
 K_BETA_LOW, K_BETA_HIGH, K_BETA_FACTOR, K_BETA_MIN, K_BETA_MAX, K_AA_SAFE, K_AA_REG,
 K_POL_EVERY, K_POL_NEWTON, K_POL_PIVOT, K_SW_WINDOW, K_SW_PROGRESS, K_DET_EVERY, K_DET_TOL,
 K_DET_TOL_H, K_AA_STEP, K_POL_INDEP) = range(24)
#: Step rules as the kernel's integer codes.
STEP_CODES = {'fixed': 0, 'adaptive': 1, 'switch': 2}


def vector():
    """Return the constants of KERNEL_NAMES as they are now, as floats (kernel order)."""
    g = globals()
    return [float(g[name]) for name in KERNEL_NAMES]
