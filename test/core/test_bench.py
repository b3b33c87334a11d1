"""Correctness parts of rmpc_bench (no timing assertions) and the PDNN backends."""

import importlib.util
import json
import sys

import numpy as np
import pytest

from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.solver import pdnn, tuning
from rmpc_controller.core.solver.tuning import PdnnOptions
from rmpc_controller.tools import bench

sys.path.insert(0, str(__import__('pathlib').Path(__file__).resolve().parent))
from test_pdnn import random_qp, stack  # noqa: E402

HAS_NUMBA = importlib.util.find_spec('numba') is not None
HAS_DAQP = importlib.util.find_spec('daqp') is not None
needs_numba = pytest.mark.skipif(not HAS_NUMBA, reason='numba (compiled PDNN) not installed')


@pytest.fixture(scope='module')
def seqs():
    """Record 0.5 s of QPs of every scenario in the modes none and paper."""
    return bench.record(0.5, modes=('none', 'paper'))


def test_recorded_sequences_have_the_controller_sizes(seqs):
    assert len(seqs) == 2 * 4 * 2
    for (mode, _, sub), seq in seqs.items():
        h, c, e, b, lo, hi, nu = seq[0]
        n, m = h.shape[0], e.shape[0]
        extra = 15 if sub == 1 else 30
        assert n == (5 if sub == 1 else 8) + (extra if mode == 'paper' else 0)
        assert m == (40 if sub == 1 else 92)
        assert len(seq) == 5


@pytest.mark.slow
def test_every_solver_agrees_with_the_reference(seqs):
    cfg = ControllerConfig()
    for (mode, name, sub), seq in seqs.items():
        if name not in ('fig6', 'fig9'):
            continue
        ref = bench.reference(seq)
        runs = {
            'pdnn': bench.run_pdnn(seq, sub, cfg, polish=True)[2],
            'pdnn_network': bench.run_pdnn(seq, sub, cfg)[2],
            'pdnn_numpy': bench.run_pdnn(seq, sub, cfg, backend='numpy', limit=2)[2],
            'osqp_1e-5': bench.run_osqp(seq, 1e-5, False)[2],
            'slsqp': bench.run_slsqp(seq, 2)[2],
        }
        if HAS_DAQP:
            runs['daqp'] = bench.run_daqp(seq)[2]
        for solver, zs in runs.items():
            idx = range(0, len(seq), 2) if solver == 'slsqp' else range(len(zs))
            dist = max(float(np.max(np.abs(z - ref[i]))) for z, i in zip(zs, idx))
            assert dist <= bench.AGREEMENT[solver], (mode, name, sub, solver, dist)


def test_warm_start_is_formed_as_in_the_controller():
    z = np.arange(8.0)
    y = -np.ones(3)
    w = bench.next_warm(z, y, 8, 2)
    np.testing.assert_array_equal(w, np.r_[np.arange(1.0, 8.0), 0.0, y])


@pytest.mark.slow
@pytest.mark.skipif(not HAS_DAQP, reason='daqp (bench extra) not installed')
def test_quick_json_structure(capsys):
    assert bench.main(['--json', '--quick']) == 0
    out = json.loads(capsys.readouterr().out)
    assert out['quick'] is True
    assert set(out['qp_types']) == {f'{m}/{s}' for m in bench.MODES for s in (1, 2)}
    for v in out['qp_types'].values():
        assert set(v['solvers']) == set(bench.SOLVERS)
        for solver, st in v['solvers'].items():
            assert set(st) == {'solves', 'median_us', 'p99_us', 'iterations_median',
                               'iterations_p99', 'max_dist'}
            assert st['solves'] >= 1
            assert st['max_dist'] <= bench.AGREEMENT[solver], solver
        assert 'pdnn/osqp_1e-5' in v['ratios'] and 'slsqp/pdnn' in v['ratios']
    assert set(out['tick']) == {f'pdnn ({m})' for m in bench.MODES} | {
        'pdnn_network (all modes)', 'osqp (all modes)'}
    assert all(t['p99_ms'] >= t['p50_ms'] > 0 for t in out['tick'].values())
    assert set(out['batched']) == {f'{s} ({m}/2)' for s in ('pdnn', 'pdnn_network', 'pdnn_numpy')
                                   for m in ('tightened', 'paper')}
    assert set(out['batched']['pdnn (paper/2)']) == {'1', '10', '100'}
    assert all(b['converged'] == 1.0 for v in out['batched'].values() for b in v.values())
    assert out['memory']['peak_rss_mb'] > 0
    assert out['machine']['numpy'] == np.__version__
    rand = {k: v for k, v in out['random_qps'].items() if isinstance(v, dict)}
    assert set(rand) == {'numba', 'numpy', 'batched (numba)', 'batched (numpy)'}
    for key, v in rand.items():     # solved to 1e-6 of the reference, certificates found
        assert v['converged_fraction'] == 1.0 and v['detected_fraction'] == 1.0, key


# ------------------------------------------------------------------------- PDNN backends
@pytest.mark.kernel
@needs_numba
@pytest.mark.parametrize('kw', [dict(accel='none', max_iter=3000),
                                dict(accel='none', step='adaptive', max_iter=3000)])
def test_backends_agree_to_rounding_without_anderson(kw):
    for n, m, seed in ((5, 40, 1), (10, 20, 2), (30, 120, 3)):
        qp = random_qp(n, m, seed)
        a = pdnn.solve_qp(*qp, backend='numpy', options=PdnnOptions(**kw))
        b = pdnn.solve_qp(*qp, backend='numba', options=PdnnOptions(**kw))
        assert a.iterations == b.iterations and a.converged == b.converged
        np.testing.assert_allclose(b.z, a.z, rtol=0, atol=1e-11)
        np.testing.assert_allclose(b.y, a.y, rtol=0, atol=1e-11)


@pytest.mark.kernel
@needs_numba
@pytest.mark.parametrize('kw', [dict(), dict(step='adaptive'), dict(scaling='none'),
                                dict(memory=3), dict(polish=True), dict(tol=1e-6)])
def test_backends_agree_within_the_documented_tolerance(kw):
    tol = kw.get('tol', 1e-9)
    for n, m, seed in ((5, 40, 11), (10, 20, 12), (30, 120, 13), (8, 0, 14)):
        qp = random_qp(n, m, seed)
        a = pdnn.solve_qp(*qp, backend='numpy', options=PdnnOptions(**kw))
        b = pdnn.solve_qp(*qp, backend='numba', options=PdnnOptions(**kw))
        assert a.converged and b.converged
        assert a.residual <= tol and b.residual <= tol
        assert np.max(np.abs(a.z - b.z)) <= 100 * tol
        assert abs(a.iterations - b.iterations) <= max(3, 0.25 * a.iterations)


@pytest.mark.kernel
@needs_numba
def test_compiled_batch_equals_single_bitwise_and_threaded_batch():
    qps = [random_qp(10, 40, 600 + s) for s in range(70)]   # >= PARALLEL_FROM: threaded
    batch = pdnn.solve_qp(*stack(qps), backend='numba')
    for i in (0, 13, 69):
        one = pdnn.solve_qp(*qps[i], backend='numba')
        assert np.array_equal(batch.z[i], one.z) and np.array_equal(batch.y[i], one.y)
        assert batch.iterations[i] == one.iterations
    assert np.all(batch.converged)


def test_polish_matches_plain_network_and_cuts_iterations():
    for backend in ('numpy',) + (('numba',) if HAS_NUMBA else ()):
        for n, m, seed in ((10, 40, 21), (30, 120, 22)):
            qp = random_qp(n, m, seed)
            plain = pdnn.solve_qp(*qp, backend=backend, options=PdnnOptions(polish=False))
            pol = pdnn.solve_qp(*qp, backend=backend, options=PdnnOptions(polish=True))
            assert pol.converged and pol.residual <= 1e-9
            assert np.max(np.abs(pol.z - plain.z)) <= 1e-7
            assert pol.iterations < plain.iterations
            warm = pdnn.solve_qp(*qp, warm_start=pol.zeta, backend=backend,
                                 options=PdnnOptions(polish=True))
            assert warm.iterations == 0


def test_polish_newton_chain_solves_from_a_wrong_active_set(monkeypatch):
    """The chain of active-set updates (POLISH_NEWTON) ends at the solution at once.

    From a cold start the first predicted set is wrong: one set alone needs network steps,
    the chain reaches OSQP's solution at iteration 0; both backends take the same path.
    """
    from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
    for n, m, seed in ((10, 40, 21), (8, 30, 5), (20, 60, 7)):
        qp = random_qp(n, m, seed)
        ref = solve_qp_osqp(*qp, eps_abs=1e-10, eps_rel=1e-10)
        chain = pdnn.solve_qp(*qp, backend='numpy', options=PdnnOptions(polish=True))
        assert chain.converged and chain.iterations == 0
        assert np.max(np.abs(chain.z - ref.z)) <= 1e-7
        monkeypatch.setattr(tuning, 'POLISH_NEWTON', 0)
        single = pdnn.solve_qp(*qp, backend='numpy', options=PdnnOptions(polish=True))
        assert single.converged and single.iterations > 0
        assert np.max(np.abs(single.z - ref.z)) <= 1e-7
        if HAS_NUMBA:
            from rmpc_controller.core.solver import numba_kernel
            monkeypatch.setattr(numba_kernel, 'CONSTANTS', numba_kernel.constants())
            fast_single = pdnn.solve_qp(*qp, backend='numba', options=PdnnOptions(polish=True))
            assert fast_single.iterations == single.iterations
            monkeypatch.undo()
            fast = pdnn.solve_qp(*qp, backend='numba', options=PdnnOptions(polish=True))
            assert fast.iterations == 0
            np.testing.assert_allclose(fast.z, chain.z, rtol=0, atol=1e-12)
        monkeypatch.undo()


def test_backend_option_and_environment(monkeypatch):
    qp = random_qp(5, 4, 31)
    monkeypatch.setenv(pdnn.BACKEND_ENV, 'numpy')
    assert pdnn.backend_in_use() == 'numpy'
    monkeypatch.delenv(pdnn.BACKEND_ENV)
    assert pdnn.backend_in_use() == ('numba' if HAS_NUMBA else 'numpy')
    with pytest.raises(pdnn.QPError, match='backend must be one of'):
        pdnn.solve_qp(*qp, backend='fortran')
    assert pdnn.solve_qp(*qp, backend='numpy').converged


@pytest.mark.kernel
@needs_numba
def test_kernel_takes_the_constants_at_run_time(monkeypatch):
    # numba keys its on-disk cache on the kernel file only: a constant of pdnn.py frozen
    # into the compiled code would survive a change of pdnn.py.  The kernel gets them as
    # an argument instead, so a changed constant takes effect without recompiling.
    from rmpc_controller.core.solver import numba_kernel
    qp = random_qp(5, 40, 1)
    base = pdnn.solve_qp(*qp, backend='numba', options=PdnnOptions(accel='none', polish=False))
    monkeypatch.setattr(tuning, 'RUIZ_ITERATIONS', 1)
    monkeypatch.setattr(numba_kernel, 'CONSTANTS', numba_kernel.constants())
    ref = pdnn.solve_qp(*qp, backend='numpy', options=PdnnOptions(accel='none', polish=False))
    fast = pdnn.solve_qp(*qp, backend='numba', options=PdnnOptions(accel='none', polish=False))
    assert fast.iterations == ref.iterations != base.iterations
    np.testing.assert_allclose(fast.z, ref.z, rtol=0, atol=1e-11)


def test_random_judge_takes_z_star_where_osqp_stops_short():
    """The random-QP judge measures against z* where OSQP at eps 1e-10 stops short of it.

    QP 84 of random_suite(seed 0): cond(H) = 3e4, one row; OSQP stops 1.5e-4 from the
    generator's solution z* (its residual test is met), the PDNN's polished point is z* to
    1e-11.
    """
    from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
    from rmpc_controller.core.solver.random_qps import random_suite
    q = random_suite(85, 0)[84]
    ref = bench._quiet(solve_qp_osqp, *q.args, eps_abs=1e-10, eps_rel=1e-10)
    assert ref.converged and bench._rel(np.asarray(ref.z), q.z_star) > 1e-5
    z_ref, used_osqp = bench._reference(q, np.asarray(ref.z), True)
    assert not used_osqp and z_ref is q.z_star
    res = pdnn.solve_qp(*q.args, backend='numpy')
    ok, d = bench._judge(q, res.status, res.z, np.asarray(ref.z), True)
    assert ok and d <= 1e-9
    # where OSQP agrees with z*, OSQP is the reference
    q0 = random_suite(1, 0)[0]
    if q0.z_star is not None and q0.kind != 'semidefinite':
        r0 = bench._quiet(solve_qp_osqp, *q0.args, eps_abs=1e-10, eps_rel=1e-10)
        if bench._rel(np.asarray(r0.z), q0.z_star) <= bench.RANDOM_DIST:
            assert bench._reference(q0, np.asarray(r0.z), True)[1]
