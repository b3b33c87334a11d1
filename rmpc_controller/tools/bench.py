"""rmpc_bench: the PDNN against OSQP, daqp and SLSQP on the controller's own QPs.

1. Records the QP sequences of the four scenarios (both subsystems, robust modes none /
   paper / tightened) by running the real controller (``solver='osqp'``).
2. Times, in one run and on identical QPs, for each QP type (mode, subsystem):

   ``pdnn``          the PDNN exactly as the controller calls it (``RMPC._solve``:
                     :func:`~rmpc_controller.core.solver.pdnn.trusted_solver` with the config's
                     options, polishing on, the compiled backend), warm-started with the
                     shifted previous primal-dual solution (``next_warm``);
   ``pdnn_network``  the plain network exactly as the controller calls it with
                     ``pdnn_polish: false`` (``trusted_solver(PdnnOptions(polish=False))``,
                     warm-started the same way);
   ``pdnn_numpy``    the same on the numpy reference backend (first ticks of each sequence
                     only);
   ``osqp_1e-5``     OSQP (its own API) set up once, updated and warm-started each tick
                     (eps 1e-5, no polishing); ``osqp_high``: eps 1e-9 with polishing;
   ``daqp``          the compiled dual active-set solver (cold, as it is called);
   ``slsqp``         scipy's SLSQP (every ``slsqp_every``-th QP).

   Each: median / p99 µs per solve, median / p99 iterations and the worst infinity-norm
   distance of z to the reference (OSQP at eps 1e-10 with polishing, cross-checked by
   daqp).
3. The full controller tick (p50 / p99, from ``RMPC.step``'s ``tick_time``) of the default
   controller per robust mode, and pooled over the modes for the plain network and OSQP;
   the batched PDNN (µs per QP) on the robust subsystem-2 QPs (modes tightened and paper)
   at batch 1, 100 and 10,000; peak memory.

``--quick`` runs a small version (a few ticks) for the tests.  Needs the bench extra
(``pip install -r requirements-bench.txt``: daqp).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import resource
import sys
import time
import tracemalloc
from typing import Any, Sequence

import numpy as np

from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.rmpc import shift_plan
from rmpc_controller.core.solver import pdnn
from rmpc_controller.core.solver.osqp_reference import csc_pattern, csc_values, osqp_bounds
from rmpc_controller.tools import scenarios as scen
from rmpc_controller.tools.sim_cli import simulate

MODES = ('none', 'paper', 'tightened')
SOLVERS = ('pdnn', 'pdnn_network', 'pdnn_numpy', 'osqp_1e-5', 'osqp_high', 'daqp', 'slsqp')
#: Agreement every solver must reach with the reference (test/core/test_bench.py checks it).
AGREEMENT = {'pdnn': 1e-5, 'pdnn_network': 1e-5, 'pdnn_numpy': 1e-5,
             'osqp_1e-5': 1e-2, 'osqp_high': 1e-5, 'daqp': 1e-5, 'slsqp': 1e-3}
_INF = 1e30
#: Interleaved timing rounds of the per-QP benchmark (a QP's time: its fastest round).
ROUNDS = 3


# ----------------------------------------------------------------------------- recording
def configs(mode: str) -> list[tuple[str, ControllerConfig, Any]]:
    """(scenario name, controller config, scenario) of the four scenarios in ``mode``.

    The parameters of the scenario's robot file (config/<robot>.yaml) as shipped, with
    ``robust`` set to ``mode``.
    """
    data = scen.load()
    out = []
    for name, sc in data['scenarios'].items():
        opts = scen.controller_params(sc.robot.name)
        opts.update(robust=mode)
        out.append((name, ControllerConfig.from_dict(opts), sc))
    return out


def record(duration: float, modes: Sequence[str] = MODES) -> dict[tuple, list]:
    """QP sequences ``{(mode, scenario, subsystem): [QP tuple, ...]}`` of the real loop.

    A QP tuple is (H, c, E, b, z_min, z_max, nu), unbatched.
    """
    seqs = {}
    for mode in modes:
        for name, cfg, sc in configs(mode):
            cfg = ControllerConfig.from_dict({**cfg.to_dict(), 'solver': 'osqp'})
            res = simulate(cfg, np.array([sc.start]), duration=duration,
                           v_max=sc.robot.v_max, omega_max=sc.robot.omega_max)
            for sub in (1, 2):
                seqs[(mode, name, sub)] = [
                    tuple(a[0] for a in (q.H, q.c, q.E, q.b, q.z_min, q.z_max)) + (q.nu,)
                    for q in ((r.sub1 if sub == 1 else r.sub2).qp for r in res['records'])]
    return seqs


def next_warm(z: np.ndarray, y: np.ndarray, nu: int, sub: int) -> np.ndarray:
    """Warm start of the next tick exactly as ``RMPC._solve`` forms it: [shift(z), y]."""
    return np.concatenate([shift_plan(z[None], nu, sub)[0], y])


# ----------------------------------------------------------------------------- solvers
def reference(seq: list) -> list[np.ndarray]:
    """High-accuracy z of every QP: OSQP at eps 1e-10 with polishing."""
    from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
    out = []
    for qp in seq:
        r = solve_qp_osqp(*qp[:6], eps_abs=1e-10, eps_rel=1e-10)
        out.append(np.asarray(r.z))
    return out


def pdnn_options(cfg, *, polish=False):
    """Return the PdnnOptions of the controller config ``cfg`` (``polish`` as given)."""
    return pdnn.PdnnOptions(theta=cfg.pdnn_theta, tol=cfg.pdnn_tol, max_iter=cfg.pdnn_max_iter,
                            polish=polish)


def run_pdnn(seq, sub, cfg, *, polish=False, backend=None, limit=None):
    """PDNN over a sequence as the controller runs it; (times, iterations, zs).

    ``trusted_solver`` with the config's options (checked and the backend chosen once, as
    ``RMPC`` does, and its result reused), batched float64 data with the checks skipped,
    warm-started with the shifted previous primal-dual solution (``next_warm``).
    """
    times, its, zs = [], [], []
    warm = None
    solve = pdnn.trusted_solver(pdnn_options(cfg, polish=polish), backend=backend, reuse=True)
    for qp in seq[:limit]:
        args = [np.asarray(a, np.float64)[None] for a in qp[:6]]
        w = None if warm is None else np.asarray(warm, np.float64)[None]
        t0 = time.perf_counter()
        r = solve(*args, w)
        times.append(time.perf_counter() - t0)
        z, y = r.z[0].copy(), r.y[0]     # the result is overwritten by the next solve
        its.append(int(r.iterations[0]))
        zs.append(z)
        warm = next_warm(z, y, qp[6], sub)
    return times, its, zs


def _osqp_arrays(qp, pattern):
    h, c, e, b, lo, hi, _ = qp
    px, ax = csc_values(h, e, pattern)
    lo_all, hi_all = osqp_bounds(b, lo, hi)
    return px, ax, c, lo_all, hi_all


def run_osqp(seq, eps, polish):
    """OSQP set up once on the first QP, then update + warm start (previous x, y) + solve.

    OSQP's own API (dense CSC patterns of :mod:`~rmpc_controller.core.solver.osqp_reference`), so
    the times are OSQP's, without the project wrapper's validation.
    """
    import osqp
    import scipy.sparse as sp

    h, _, e, _, _, _, _ = seq[0]
    n, m = h.shape[0], e.shape[0]
    pattern = csc_pattern(n, m)
    p_indptr, p_rows, _, a_indptr, a_rows = pattern
    pre = [_osqp_arrays(q, pattern) for q in seq]
    px, ax, q0, l0, u0 = pre[0]
    solver = osqp.OSQP()
    solver.setup(sp.csc_matrix((px, p_rows, p_indptr), shape=(n, n)), q0,
                 sp.csc_matrix((ax, a_rows, a_indptr), shape=(m + n, n)), l0, u0,
                 eps_abs=eps, eps_rel=eps, polishing=polish, verbose=False,
                 max_iter=200000)
    times, its, zs = [], [], []
    for px, ax, q, lo_all, hi_all in pre:
        t0 = time.perf_counter()
        solver.update(q=q, l=lo_all, u=hi_all, Px=px, Ax=ax)
        res = solver.solve(raise_error=False)
        times.append(time.perf_counter() - t0)
        its.append(int(res.info.iter))
        zs.append(np.array(res.x))
    return times, its, zs


def _quiet(fn, *args, **kwargs):
    """Call fn with the C-level stdout sent to /dev/null (OSQP prints polishing notes)."""
    sys.stdout.flush()
    saved = os.dup(1)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        with contextlib.redirect_stdout(io.StringIO()):
            return fn(*args, **kwargs)
    finally:
        _c_flush()
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


def _c_flush():
    """Flush the C library's stdout buffer (so OSQP's notes go where fd 1 points now)."""
    try:
        import ctypes
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):
        pass


def run_daqp(seq):
    """Solve with daqp (cold start): simple bounds first, then the rows of E."""
    import daqp
    times, its, zs = [], [], []
    for h, c, e, b, lo, hi, _ in seq:
        hh = np.ascontiguousarray(h)
        up = np.concatenate([np.minimum(hi, _INF), b])
        low = np.concatenate([np.maximum(lo, -_INF), np.full(b.shape, -_INF)])
        a = np.ascontiguousarray(e)
        sense = np.zeros(up.shape[0], dtype=np.int32)
        t0 = time.perf_counter()
        x, _, flag, info = daqp.solve(hh, c, a, up, low, sense)
        times.append(time.perf_counter() - t0)
        its.append(int(info.get('iterations', 0)) if isinstance(info, dict) else 0)
        zs.append(np.array(x) if flag >= 1 else np.full(h.shape[0], np.nan))
    return times, its, zs


def run_slsqp(seq, every):
    """Solve with scipy SLSQP (cold start at the box-clipped zero, analytic gradients)."""
    from scipy.optimize import minimize
    times, its, zs, idx = [], [], [], []
    for i in range(0, len(seq), every):
        h, c, e, b, lo, hi, _ = seq[i]
        bounds = [(None if not np.isfinite(a) else a, None if not np.isfinite(z) else z)
                  for a, z in zip(lo, hi)]
        cons = {'type': 'ineq', 'fun': lambda z, e=e, b=b: b - e @ z,
                'jac': lambda z, e=e: -e}
        x0 = np.clip(np.zeros(h.shape[0]), lo, hi)
        t0 = time.perf_counter()
        r = minimize(lambda z: 0.5 * z @ h @ z + c @ z, x0, jac=lambda z: h @ z + c,
                     bounds=bounds, constraints=[cons], method='SLSQP',
                     options={'ftol': 1e-12, 'maxiter': 500})
        times.append(time.perf_counter() - t0)
        its.append(int(r.nit))
        zs.append(np.array(r.x))
        idx.append(i)
    return times, its, zs, idx


# ----------------------------------------------------------------------------- statistics
def _stats(times, its, dists):
    t = np.asarray(times) * 1e6
    it = np.asarray(its, float)
    d = np.asarray(dists, float)
    return {'solves': int(t.size), 'median_us': float(np.median(t)),
            'p99_us': float(np.percentile(t, 99)), 'iterations_median': float(np.median(it)),
            'iterations_p99': float(np.percentile(it, 99)),
            'max_dist': float(np.nanmax(d)) if np.all(np.isfinite(d)) else float('inf')}


def bench_qps(seqs, cfg, *, numpy_ticks, slsqp_every, rounds=ROUNDS):
    """Per QP type: stats of every solver and the ratios.

    Every solver but the numpy reference runs each sequence ``rounds`` times in interleaved
    rounds (all solvers once, then again); a QP's time is its fastest round.  The runs are
    deterministic (same iterates each round), so this only takes out the drift and hiccups
    of a shared machine, which otherwise fall on whichever solver ran at the time.
    """
    types: dict[str, dict[str, list]] = {}
    shapes = {}
    for (mode, _, sub), seq in seqs.items():
        key = f'{mode}/{sub}'
        shapes[key] = (int(seq[0][0].shape[0]), int(seq[0][2].shape[0]))
        acc = types.setdefault(key, {s: [[], [], []] for s in SOLVERS})
        ref = reference(seq)
        runs = {'pdnn_numpy': run_pdnn(seq, sub, cfg, backend='numpy', limit=numpy_ticks)}
        timed = []
        for _ in range(rounds):
            timed.append({
                'pdnn': run_pdnn(seq, sub, cfg, polish=True),
                'pdnn_network': run_pdnn(seq, sub, cfg),
                'osqp_1e-5': _quiet(run_osqp, seq, 1e-5, False),
                'osqp_high': _quiet(run_osqp, seq, 1e-9, True),
                'daqp': run_daqp(seq),
                'slsqp': run_slsqp(seq, slsqp_every),
            })
        for name, first in timed[0].items():
            fastest = np.min([rd[name][0] for rd in timed], axis=0).tolist()
            runs[name] = (fastest,) + tuple(first[1:])
        for name, (t, it, zs) in ((k, v[:3]) for k, v in runs.items() if k != 'slsqp'):
            acc[name][0] += t
            acc[name][1] += it
            acc[name][2] += [float(np.max(np.abs(z - r))) for z, r in zip(zs, ref)]
        t, it, zs, idx = runs['slsqp']
        acc['slsqp'][0] += t
        acc['slsqp'][1] += it
        acc['slsqp'][2] += [float(np.max(np.abs(z - ref[i]))) for z, i in zip(zs, idx)]
    out = {}
    for key, acc in types.items():
        st = {s: _stats(*acc[s]) for s in SOLVERS}
        med = {s: st[s]['median_us'] for s in SOLVERS}
        out[key] = {
            'n': shapes[key][0], 'm': shapes[key][1], 'solvers': st,
            'ratios': {
                'pdnn/osqp_1e-5': med['pdnn'] / med['osqp_1e-5'],
                'pdnn/osqp_high': med['pdnn'] / med['osqp_high'],
                'pdnn/daqp': med['pdnn'] / med['daqp'],
                'slsqp/pdnn': med['slsqp'] / med['pdnn'],
                'pdnn_network/osqp_1e-5': med['pdnn_network'] / med['osqp_1e-5'],
                'slsqp/pdnn_network': med['slsqp'] / med['pdnn_network'],
                'pdnn_numpy/pdnn_network': med['pdnn_numpy'] / med['pdnn_network'],
            }}
    return out


def bench_ticks(duration, modes):
    """Full controller tick p50 / p99 [ms] (all four scenarios each).

    The default controller per robust mode; the plain network and OSQP pooled over the modes.
    """
    variants = [(f'pdnn ({mode})', 'pdnn', True, (mode,)) for mode in modes]
    variants += [('pdnn_network (all modes)', 'pdnn', False, modes),
                 ('osqp (all modes)', 'osqp', False, modes)]
    out = {}
    for label, solver, polish, mlist in variants:
        ticks = []
        for mode in mlist:
            for _, cfg, sc in configs(mode):
                cfg = ControllerConfig.from_dict({**cfg.to_dict(), 'solver': solver,
                                                  'pdnn_polish': polish})
                res = simulate(cfg, np.array([sc.start]), duration=duration,
                               v_max=sc.robot.v_max, omega_max=sc.robot.omega_max,
                               keep_history=False)
                ticks += list(res['tick_time'][1:])   # tick 0 is a cold start
        t = np.array(ticks) * 1e3
        out[label] = {'ticks': int(t.size), 'p50_ms': float(np.median(t)),
                      'p99_ms': float(np.percentile(t, 99)), 'max_ms': float(t.max())}
    return out


def bench_batched(seqs, cfg, sizes, numpy_max: int = 100):
    """Batched PDNN on the robust subsystem-2 QPs: µs per QP per batch size and QP type.

    The numpy backend runs batches up to ``numpy_max`` QPs only (its memory, traced, takes
    20 s at 100 paper-mode QPs).
    """
    out = {}
    for mode in ('tightened', 'paper'):
        pool, warms = [], []
        for (m, _, sub), seq in seqs.items():
            if m != mode or sub != 2:
                continue
            warm = None
            for qp in seq:
                r = pdnn.solve_qp(*qp[:6], warm_start=warm,
                                  options=pdnn_options(cfg, polish=True))
                if warm is not None:        # tick 0 (cold) is left out, as in lockstep
                    pool.append(qp)
                    warms.append(warm)
                warm = next_warm(r.z, r.y, qp[6], sub)
        ws = np.array(warms)
        arrays = [np.array([q[i] for q in pool]) for i in range(6)]
        for label, kw in (('pdnn', {'options': pdnn_options(cfg, polish=True), 'check': False}),
                          ('pdnn_network', {'options': pdnn_options(cfg)}),
                          ('pdnn_numpy', {'options': pdnn_options(cfg), 'backend': 'numpy'})):
            res = {}
            for size in sizes:
                if label == 'pdnn_numpy' and size > numpy_max:
                    continue
                idx = np.arange(size) % len(pool)
                args = [np.ascontiguousarray(a[idx]) for a in arrays]
                wsi = np.ascontiguousarray(ws[idx])
                t0 = time.perf_counter()
                r = pdnn.solve_qp(*args, warm_start=wsi, **kw)
                dt = time.perf_counter() - t0
                # memory in a second, untimed solve: tracing every allocation slows the
                # compiled kernel's own allocations several times over
                tracemalloc.start()
                pdnn.solve_qp(*args, warm_start=wsi, **kw)
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
                res[str(size)] = {'us_per_qp': dt / size * 1e6, 'converged': float(
                    np.mean(r.converged)), 'tracemalloc_peak_mb': peak / 2 ** 20}
            out[f'{label} ({mode}/2)'] = res
    return out


# ----------------------------------------------------------------------------- random QPs
#: Relative distance ||z - z_ref|| / max(1, ||z_ref||) a solved random QP must reach.
RANDOM_DIST = 1e-6
#: Shapes (n, m) of the batched part of the random-QP benchmark.
RANDOM_BATCH_SHAPES = ((5, 20), (20, 80), (50, 200))


def _rel(z, ref):
    return float(np.linalg.norm(z - ref) / max(1.0, np.linalg.norm(ref)))


def _objective(q, z):
    return float(0.5 * z @ q.H @ z + q.c @ z)


def _reference(q, ref_z, ref_ok):
    """(z_ref, osqp_used) for a solvable random QP with a definite H.

    OSQP at eps 1e-10 when it solved the QP and its z is within RANDOM_DIST of the
    generator's solution z* (unique for a definite H, exact to rounding by construction);
    else z*: at cond(H) up to 1e6 OSQP's stopping test (on the residuals) can stop 1e-5 to
    1e-2 away from z*, and the judge must not then fail the solver that found z*.
    """
    if ref_ok and _rel(ref_z, q.z_star) <= RANDOM_DIST:
        return ref_z, True
    return q.z_star, False


def _judge(q, status, z, ref_z, ref_ok):
    """(ok, distance) of one PDNN answer to a random QP ``q``.

    Solvable: status 'solved' and, for a definite H, z within RANDOM_DIST of the reference
    (:func:`_reference`: OSQP at eps 1e-10, or the generator's z* where OSQP is farther
    than RANDOM_DIST from it) or, for a semidefinite H (z not unique), the objective
    within RANDOM_DIST (relative) of z*'s.  Infeasible / unbounded: that status.
    """
    if q.status != 'solved':
        return status == q.status, float('nan')
    if status != 'solved':
        return False, float('inf')
    if q.kind == 'semidefinite':
        f, f0 = _objective(q, z), _objective(q, q.z_star)
        d = abs(f - f0) / max(1.0, abs(f0))
        return d <= RANDOM_DIST, d
    d = _rel(z, _reference(q, ref_z, ref_ok)[0])
    return d <= RANDOM_DIST, d


def _random_stats(rows):
    """Summary of per-QP rows (kind, ok, status, iterations, seconds, dist, osqp seconds)."""
    solv = [r for r in rows if r[0] not in ('infeasible', 'unbounded')]
    its = np.array([r[3] for r in solv], float)
    out = {'qps': len(rows), 'solvable': len(solv),
           'converged_fraction': float(np.mean([r[1] for r in solv])) if solv else 1.0,
           'not_converged': int(sum(not r[1] for r in solv)),
           'iterations_p50': float(np.percentile(its, 50)) if solv else 0.0,
           'iterations_p99': float(np.percentile(its, 99)) if solv else 0.0,
           'iterations_max': float(its.max()) if solv else 0.0,
           'max_dist': float(max((r[5] for r in solv), default=0.0))}
    for kind in ('infeasible', 'unbounded'):
        sel = [r for r in rows if r[0] == kind]
        out[f'{kind}_detected'] = f'{sum(r[1] for r in sel)}/{len(sel)}'
    cert = [r for r in rows if r[0] in ('infeasible', 'unbounded')]
    out['detected_fraction'] = float(np.mean([r[1] for r in cert])) if cert else 1.0
    out['false_certificates'] = int(sum(1 for r in rows if r[2] in ('infeasible', 'unbounded')
                                        and r[2] != r[0]))
    t = np.array([r[4] for r in rows])
    to = np.array([r[6] for r in rows])
    out['median_us'] = float(np.median(t) * 1e6)
    out['osqp_1e-5_median_us'] = float(np.median(to) * 1e6)
    out['pdnn/osqp_1e-5 (median of per-QP ratios)'] = float(np.median(t / to))
    return out


def bench_random(count: int, seed: int = 0, *, numpy_count: int | None = None,
                 batch: int = 100, shapes=RANDOM_BATCH_SHAPES) -> dict[str, Any]:
    """Run the PDNN with its defaults on ``count`` random QPs (``core.solver.random_qps``).

    Per backend (numba, numpy: the first ``numpy_count`` QPs), every QP solved alone with
    ``solve_qp``'s defaults and judged against OSQP at eps 1e-10 (``_judge``); OSQP at eps
    1e-5 is timed on the same QP (one-shot API calls both).  ``batched``: ``batch`` QPs of
    each shape of RANDOM_BATCH_SHAPES in one ``solve_qp`` call per backend.
    """
    from rmpc_controller.core.solver.osqp_reference import solve_qp_osqp
    from rmpc_controller.core.solver.random_qps import random_qp, random_suite
    qps = random_suite(count, seed)
    refs, osqp_t = [], []
    for q in qps:
        r = _quiet(solve_qp_osqp, *q.args, eps_abs=1e-10, eps_rel=1e-10)
        refs.append((np.asarray(r.z), bool(r.converged)))
        t0 = time.perf_counter()
        _quiet(solve_qp_osqp, *q.args, eps_abs=1e-5, eps_rel=1e-5)
        osqp_t.append(time.perf_counter() - t0)
    definite = [(q, r) for q, r in zip(qps, refs) if q.z_star is not None
                and q.kind != 'semidefinite']
    out: dict[str, Any] = {'count': count, 'seed': seed,
                           'osqp_1e-10_solved': int(sum(ok for _, ok in refs)),
                           'osqp_1e-10_off_z_star': int(sum(
                               not _reference(q, *r)[1] for q, r in definite))}
    for backend, num in (('numba', count), ('numpy', numpy_count or count)):
        rows = []
        for q, (rz, rok), to in list(zip(qps, refs, osqp_t))[:num]:
            t0 = time.perf_counter()
            r = pdnn.solve_qp(*q.args, backend=backend)
            dt = time.perf_counter() - t0
            ok, d = _judge(q, r.status, r.z, rz, rok)
            rows.append((q.kind, ok, r.status, int(r.iterations), dt, d, to))
        out[backend] = _random_stats(rows)
    rng = np.random.default_rng(seed + 1)
    for backend in ('numba', 'numpy'):
        rows = []
        for n, m in shapes:
            group = [random_qp(rng, n, m, float(np.exp(rng.uniform(0, np.log(1e6)))), kind)
                     for kind in rng.choice(['solved', 'semidefinite', 'degenerate',
                                             'infeasible', 'unbounded'], batch,
                                            p=[0.55, 0.15, 0.15, 0.075, 0.075])]
            args = [np.stack([getattr(q, a) for q in group])
                    for a in ('H', 'c', 'E', 'b', 'z_min', 'z_max')]
            t0 = time.perf_counter()
            r = pdnn.solve_qp(*args, backend=backend)
            dt = (time.perf_counter() - t0) / len(group)
            for i, q in enumerate(group):
                ref = _quiet(solve_qp_osqp, *q.args, eps_abs=1e-10, eps_rel=1e-10)
                ok, d = _judge(q, str(r.status[i]), r.z[i], np.asarray(ref.z),
                               bool(ref.converged))
                rows.append((q.kind, ok, str(r.status[i]), int(r.iterations[i]), dt, d, dt))
        st = _random_stats(rows)
        for key in ('osqp_1e-5_median_us', 'pdnn/osqp_1e-5 (median of per-QP ratios)'):
            st.pop(key)
        out[f'batched ({backend})'] = st
        if backend == 'numba':
            rng = np.random.default_rng(seed + 1)     # the numpy batch: the same QPs
    return out


def random_table(res: dict[str, Any]) -> str:
    """Markdown table of :func:`bench_random`."""
    keys = [k for k in res if isinstance(res[k], dict)]
    cols = ['qps', 'converged_fraction', 'not_converged', 'iterations_p50', 'iterations_p99',
            'iterations_max', 'max_dist', 'infeasible_detected', 'unbounded_detected',
            'false_certificates', 'median_us']
    lines = ['| backend | ' + ' | '.join(cols) + ' |', '|---|' + '---:|' * len(cols)]
    for k in keys:
        lines.append(f'| {k} | ' + ' | '.join(
            f'{res[k][c]:.4g}' if isinstance(res[k][c], float) else str(res[k][c])
            for c in cols) + ' |')
    return '\n'.join(lines)


def machine() -> dict[str, Any]:
    """CPU, Python and library versions."""
    import osqp
    import scipy
    info = {'python': platform.python_version(), 'numpy': np.__version__,
            'scipy': scipy.__version__, 'osqp': osqp.__version__,
            'platform': platform.platform(), 'cpus': os.cpu_count(),
            'pdnn_backend': pdnn.backend_in_use()}
    try:
        import numba
        info['numba'] = numba.__version__
    except ImportError:
        info['numba'] = None
    from importlib.metadata import PackageNotFoundError, version
    try:
        info['daqp'] = version('daqp')
    except PackageNotFoundError:
        info['daqp'] = None
    try:
        with open('/proc/cpuinfo') as f:
            names = [ln.split(':', 1)[1].strip() for ln in f if ln.startswith('model name')]
        info['cpu'] = names[0] if names else platform.processor()
    except OSError:
        info['cpu'] = platform.processor()
    return info


def run(quick: bool = False) -> dict[str, Any]:
    """Run the whole benchmark and return the JSON-able results."""
    duration = 0.5 if quick else 30.0
    sizes = (1, 10, 100) if quick else (1, 100, 10000)
    cfg = ControllerConfig()
    t0 = time.perf_counter()
    pdnn.solve_qp(np.eye(2), np.ones(2), None, None, -1.0, 1.0)     # load / compile
    pdnn.solve_qp(np.eye(2)[None].repeat(100, 0), np.ones(2), None, None, -1.0, 1.0)
    ones = np.ones((100, 2))
    pdnn.solve_qp(np.eye(2)[None].repeat(100, 0), ones, np.zeros((100, 0, 2)),
                  np.zeros((100, 0)), -ones, ones, warm_start=np.zeros((100, 2)),
                  options=pdnn.PdnnOptions(polish=True), check=False)   # the controller's path
    pdnn.solve_qp(np.eye(2)[None], ones[:1], np.zeros((1, 0, 2)), np.zeros((1, 0)),
                  -ones[:1], ones[:1], warm_start=np.zeros((1, 2)),
                  options=pdnn.PdnnOptions(polish=True), check=False)   # its serial driver
    warmup = time.perf_counter() - t0
    seqs = record(duration)
    qps = bench_qps(seqs, cfg, numpy_ticks=3 if quick else 20,
                    slsqp_every=5 if quick else 10, rounds=1 if quick else ROUNDS)
    ticks = bench_ticks(duration, MODES)
    batched = bench_batched(seqs, cfg, sizes, numpy_max=10 if quick else 100)
    rand = bench_random(10 if quick else 300, 0, numpy_count=3 if quick else 100,
                        batch=2 if quick else 20,
                        shapes=RANDOM_BATCH_SHAPES[:1] if quick else RANDOM_BATCH_SHAPES)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    worst_ratio = max(v['ratios']['pdnn/osqp_1e-5'] for v in qps.values())
    worst_dist = max(v['solvers']['pdnn']['max_dist'] for v in qps.values())
    big = str(sizes[-1])
    targets = {
        'pdnn/osqp_1e-5 <= 1 (worst QP type)': worst_ratio,
        'pdnn agreement <= 1e-5 (worst QP)': worst_dist,
        'slsqp/pdnn >= 10 (worst QP type)': min(v['ratios']['slsqp/pdnn']
                                                for v in qps.values()),
        'pdnn_network/osqp_1e-5 <= 1 (worst QP type)': max(
            v['ratios']['pdnn_network/osqp_1e-5'] for v in qps.values()),
        'pdnn/daqp <= 1 (worst QP type)': max(v['ratios']['pdnn/daqp'] for v in qps.values()),
        'random QPs converged fraction == 1 (numba, numpy, batched)': min(
            rand[k]['converged_fraction'] for k in rand if isinstance(rand[k], dict)),
        'random QPs infeasible/unbounded detected fraction == 1 (numba, numpy, batched)': min(
            rand[k]['detected_fraction'] for k in rand if isinstance(rand[k], dict)),
    }
    for mode in MODES:
        targets[f'tick p99 <= 1 ms (pdnn, {mode})'] = ticks[f'pdnn ({mode})']['p99_ms']
    for mode in ('tightened', 'paper'):
        targets[f'batched us/QP at {big} <= 50 (pdnn, {mode}/2)'] = \
            batched[f'pdnn ({mode}/2)'][big]['us_per_qp']
    return {'quick': quick, 'duration_s': duration, 'machine': machine(),
            'qp_sequences': {f'{k[0]}/{k[2]}/{k[1]}': len(v) for k, v in seqs.items()},
            'qp_types': qps, 'tick': ticks, 'batched': batched, 'random_qps': rand,
            'memory': {'peak_rss_mb': rss}, 'warmup_s': warmup, 'targets': targets,
            'total_s': time.perf_counter() - t0}


def table(res: dict[str, Any]) -> str:
    """Markdown tables of the results."""
    lines = ['| QP type (n, m) | solver | median µs | p99 µs | iters med / p99 | '
             'max dist |', '|---|---|---:|---:|---:|---:|']
    for key, v in res['qp_types'].items():
        for s, st in v['solvers'].items():
            lines.append(f"| {key} ({v['n']}, {v['m']}) | {s} | {st['median_us']:.0f} | "
                         f"{st['p99_us']:.0f} | {st['iterations_median']:.0f} / "
                         f"{st['iterations_p99']:.0f} | {st['max_dist']:.1e} |")
    lines += ['', '| QP type | ' + ' | '.join(next(iter(res['qp_types'].values()))['ratios'])
              + ' |', '|---|' + '---:|' * len(next(iter(res['qp_types'].values()))['ratios'])]
    for key, v in res['qp_types'].items():
        lines.append(f'| {key} | ' + ' | '.join(f'{r:.2f}' for r in v['ratios'].values())
                     + ' |')
    lines += ['', '| tick | p50 ms | p99 ms | max ms |', '|---|---:|---:|---:|']
    for k, v in res['tick'].items():
        lines.append(f"| {k} | {v['p50_ms']:.3f} | {v['p99_ms']:.3f} | {v['max_ms']:.3f} |")
    lines += ['', '| batched (QP type) | batch | µs per QP | converged | tracemalloc MB |',
              '|---|---:|---:|---:|---:|']
    for k, v in res['batched'].items():
        for size, b in v.items():
            lines.append(f"| {k} | {size} | {b['us_per_qp']:.1f} | {b['converged']:.3f} | "
                         f"{b['tracemalloc_peak_mb']:.1f} |")
    lines += ['', f"peak RSS: {res['memory']['peak_rss_mb']:.0f} MB", '',
              '| target | value |', '|---|---:|']
    lines += [f'| {k} | {v:.3g} |' for k, v in res['targets'].items()]
    lines += ['', random_table(res['random_qps'])]
    return '\n'.join(lines)


def bench_node(runs: int = 3, seconds: float = 12.0) -> dict[str, Any]:
    """rmpc_node's timer callback [ms], p50 / p99 per run, with and without debug subscribers.

    fig6's geometry (goal 3 m, 2 m away, ``config/rob1.yaml``), each run ``seconds`` long or
    until the goal is reached, the node in /clock lockstep
    with the unicycle simulator in one process (:class:`~rmpc_controller.ros.lockstep.
    Lockstep`), DDS on loopback in a random domain (``random_domain_id``, as ``rmpc_demo``); also
    ``RMPC.step``'s own ``tick_time`` inside the node.  The two variants alternate in order
    from run to run.
    """
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    from rmpc_controller.ros.lockstep import Lockstep
    from rmpc_controller.tools.stack.launch import random_domain_id
    out: dict[str, list] = {'with_subscribers': [], 'no_subscribers': []}
    params = scen.config_dir() / 'rob1.yaml'
    for i in range(runs):
        for label in (list(out) if i % 2 == 0 else list(out)[::-1]):
            h = Lockstep(params_file=params,
                         domain_id=random_domain_id())
            try:
                out[label].append(_node_run(h, label == 'no_subscribers', seconds))
            finally:
                h.close()
    return out


def _node_run(h, drop: bool, seconds: float) -> dict[str, Any]:
    if drop:
        h.drop_debug_subscribers()
    h.send_goal(-3.0, -2.0, 0.0)
    steps = []
    step = h.ctrl.rmpc.step

    def timed(*args, **kw):
        rec = step(*args, **kw)
        steps.append(rec.tick_time)
        return rec
    h.ctrl.rmpc.step = timed
    h.ctrl.tick_times.clear()
    reached = h.run(seconds, until=lambda: h.ctrl.goal is None)
    node = np.array(h.ctrl.tick_times) * 1e3
    if reached:   # the callback that declared the goal reached ran no MPC step
        node = node[:-1]
    core = np.array(steps) * 1e3
    errors = h.ctrl.counters['callback_errors'] + h.ctrl.counters['stale_ticks']
    if node.size == 0 or node.size != core.size or errors:
        raise RuntimeError(f'rmpc_node did not tick cleanly: {node.size} callbacks, '
                           f'{core.size} controller steps, {errors} errors or stale ticks')
    return {'ticks': int(node.size), 'p50_ms': float(np.median(node)),
            'p99_ms': float(np.percentile(node, 99)),
            'step_p50_ms': float(np.median(core)), 'step_p99_ms': float(np.percentile(core, 99))}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``rmpc_bench``."""
    p = argparse.ArgumentParser(prog='rmpc_bench', description=__doc__.splitlines()[0])
    p.add_argument('--json', action='store_true', help='print one JSON object')
    p.add_argument('--quick', action='store_true', help='small version (for the tests)')
    p.add_argument('--node', action='store_true',
                   help="only rmpc_node's timer callback (ROS, lockstep with the simulator)")
    p.add_argument('--random-qps', type=int, metavar='N', default=0,
                   help='only the random-QP benchmark on N QPs (core.solver.random_qps)')
    p.add_argument('--numpy-qps', type=int, metavar='N', default=None,
                   help='with --random-qps: the numpy backend on the first N only')
    p.add_argument('--seed', type=int, default=0, help='with --random-qps: the seed')
    a = p.parse_args(argv)
    if a.random_qps:
        res = bench_random(a.random_qps, a.seed, numpy_count=a.numpy_qps)
        print(json.dumps(res) if a.json else random_table(res))
        return 0
    if a.node:
        try:
            import rclpy  # noqa: F401
        except ImportError:
            print('rmpc_bench: error: --node needs ROS 2 (rclpy); run scripts/setup.sh',
                  file=sys.stderr)
            return 2
        res = bench_node(runs=1 if a.quick else 3, seconds=2.0 if a.quick else 12.0)
        if a.json:
            print(json.dumps(res))
        else:
            print('| rmpc_node | run | ticks | p50 ms | p99 ms | RMPC.step p50 / p99 ms |')
            print('|---|---:|---:|---:|---:|---:|')
            for label, rows in res.items():
                for i, r in enumerate(rows, 1):
                    print(f"| {label} | {i} | {r['ticks']} | {r['p50_ms']:.2f} | "
                          f"{r['p99_ms']:.2f} | {r['step_p50_ms']:.2f} / "
                          f"{r['step_p99_ms']:.2f} |")
        return 0
    try:
        import daqp  # noqa: F401
    except ImportError:
        print('rmpc_bench: error: daqp is missing; pip install -r requirements-bench.txt',
              file=sys.stderr)
        return 2
    res = run(quick=a.quick)
    print(json.dumps(res) if a.json else table(res))
    return 0


if __name__ == '__main__':
    sys.exit(main())
