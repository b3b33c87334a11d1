"""The QP solver of the controller: the LVI primal-dual neural network and its OSQP reference.

The QP is

    minimize    1/2 z^T H z + c^T z
    subject to  E z <= b,   z_min <= z <= z_max

(one problem, or a batch with a leading axis).  The names below are the sub-package's
interface; its modules are its implementation and may change:

- :mod:`.pdnn`: :func:`solve_qp` and :func:`trusted_solver` (the network, both backends'
  orchestration, the numpy backend);
- :mod:`.numba_kernel`: the compiled backend (numba), loaded on the first solve;
- :mod:`.elimination`: the exact elimination of the separable (disturbance) variables;
- :mod:`.dual_active_set`: the Goldfarb-Idnani finisher;
- :mod:`.tuning`: :class:`PdnnOptions` and the tuning constants of both backends;
- :mod:`.result`: :class:`QPResult`, :class:`QPError`, validation and the KKT residual;
- :mod:`.osqp_reference`: OSQP on the same data (:func:`solve_qp_osqp`, :class:`OsqpSolver`),
  the reference of the tests and the controller's fallback;
- :mod:`.random_qps`: random QPs with a known answer (tests, ``rmpc_bench --random-qps``).
"""

from .osqp_reference import OsqpSolver, solve_qp_osqp
from .pdnn import BACKEND_ENV, BACKENDS, backend_in_use, get_solver, solve_qp, trusted_solver
from .result import QPError, QPResult, kkt_residual, validate_qp
from .tuning import PdnnOptions

__all__ = ['BACKENDS', 'BACKEND_ENV', 'OsqpSolver', 'PdnnOptions', 'QPError', 'QPResult',
           'backend_in_use', 'get_solver', 'kkt_residual', 'solve_qp', 'solve_qp_osqp',
           'trusted_solver', 'validate_qp']
