"""The fig6 closed loop of the core is bitwise the stored one (refactors change no float).

``rmpc_sim --scenario fig6`` (its setup: config, start, robot) is run and its poses,
commands and chained states per tick are compared with ``np.array_equal`` against
``test/data/fig6_trajectory_<backend>.npz``, for each PDNN backend (numba's kernel and the
numpy reference agree only to rounding, so each has its own file).

The stored trajectories are those of the current control law.  A change that is meant to
alter the closed loop (a new excitation, reference, cost) regenerates them deliberately::

    .venv/bin/python test/core/test_fig6_trajectory.py          # writes both files

and says so in its commit.  Floats may also differ on another CPU (BLAS kernels, numba's
code for the host), so regenerate after moving the reference machine.
"""

from pathlib import Path
import sys

import numpy as np
import pytest

from rmpc_controller.core.solver.pdnn import BACKEND_ENV
from rmpc_controller.tools import sim_cli

DATA = Path(__file__).resolve().parents[1] / 'data'
SCENARIO = 'fig6'
#: simulated time per backend [s]: the full default of rmpc_sim with the kernel; the slower
#: numpy reference up to well after settling (13.2 s)
DURATION = {'numba': 60.0, 'numpy': 30.0}
#: per-tick values of robot 0's tick record stored besides the poses and applied commands
FIELDS = {
    'v': lambda r: r.v, 'omega': lambda r: r.omega, 'x1': lambda r: r.x1,
    'xi1': lambda r: r.xi1, 'xi2': lambda r: r.xi2, 'u1': lambda r: r.u1,
    'u2': lambda r: r.u2, 'du1': lambda r: r.du1, 'du2': lambda r: r.du2,
    'excitation': lambda r: r.excitation,
    'iterations1': lambda r: r.sub1.iterations, 'iterations2': lambda r: r.sub2.iterations,
    'residual1': lambda r: r.sub1.residual, 'residual2': lambda r: r.sub2.residual,
}


def trajectory(duration):
    """Arrays of one fig6 closed loop: poses (ticks+1, 3), then one value per tick each."""
    run = sim_cli.setup(sim_cli.parse_args(['--scenario', SCENARIO]))
    res = sim_cli.simulate(run.config, run.starts, duration=duration,
                           v_max=run.robot.v_max, omega_max=run.robot.omega_max)
    out = {'poses': res['poses'][:, 0], 'v_applied': res['v_applied'][:, 0],
           'omega_applied': res['omega_applied'][:, 0]}
    robot0 = [r.robot(0) for r in res['records']]
    for f in FIELDS:
        out[f] = np.array([FIELDS[f](r) for r in robot0])
    return out


def cpu_fingerprint() -> str:
    """CPU model and instruction-set flags (numba compiles for the host's features)."""
    import hashlib
    import platform
    try:
        text = Path('/proc/cpuinfo').read_text()
    except OSError:
        text = ''
    keep = sorted({ln.strip() for ln in text.splitlines()
                   if ln.startswith(('model name', 'flags'))})
    return hashlib.sha256('\n'.join([platform.machine(), *keep]).encode()).hexdigest()[:16]


def pinned(name):
    """Version of ``name`` pinned in requirements.txt (the stored files are written in .venv)."""
    for line in (Path(__file__).resolve().parents[2] / 'requirements.txt').read_text().split('\n'):
        if line.startswith(f'{name}=='):
            return line.split('==')[1].split()[0]
    return None


def path(backend):
    return DATA / f'fig6_trajectory_{backend}.npz'


def backends():
    out = ['numpy']
    try:
        import numba  # noqa: F401
        out.insert(0, 'numba')
    except ImportError:
        pass
    return out


@pytest.mark.slow
@pytest.mark.parametrize('backend', ['numba', 'numpy'])
def test_fig6_closed_loop_is_bitwise_the_stored_one(backend, monkeypatch):
    if backend not in backends():
        pytest.skip('numba is not installed')
    monkeypatch.setenv(BACKEND_ENV, backend)
    with np.load(path(backend)) as f:
        stored = dict(f)
    host = str(stored.pop('cpu', ''))
    got = trajectory(DURATION[backend])
    assert set(got) == set(stored)
    if host != cpu_fingerprint() or np.__version__ != pinned('numpy'):
        # another CPU (other SIMD paths in BLAS and numba's code) or another numpy than the
        # one the files are written with (requirements.txt's; e.g. the robot's apt numpy
        # 1.26, scripts/robot_env_test.sh): rounding may differ, so only near-equality can
        # be asked for here; bitwise on the machine and numpy that stored it
        for key, ref in stored.items():
            if key.startswith(('iterations', 'residual')):
                continue      # solver internals: counts and residuals follow the rounding
            np.testing.assert_allclose(got[key], ref, rtol=0, atol=1e-6, equal_nan=True,
                                       err_msg=key)
        return
    for key, ref in stored.items():
        assert got[key].shape == ref.shape, key
        bad = np.flatnonzero(~((got[key] == ref) | (np.isnan(got[key]) & np.isnan(ref))))
        assert np.array_equal(got[key], ref, equal_nan=True), (
            f'{key} differs from the stored fig6 trajectory first at index {bad[0]} '
            f'({got[key].flat[bad[0]]!r} != {ref.flat[bad[0]]!r}); if the control law was '
            'changed on purpose, regenerate: python test/core/test_fig6_trajectory.py')


def write() -> None:
    """Regenerate the stored trajectories (one file per available backend)."""
    import os
    DATA.mkdir(exist_ok=True)
    for backend in backends():
        os.environ[BACKEND_ENV] = backend
        np.savez_compressed(path(backend), cpu=cpu_fingerprint(),
                            **trajectory(DURATION[backend]))
        print(f'wrote {path(backend)}')


if __name__ == '__main__':
    write()
    sys.exit(0)
