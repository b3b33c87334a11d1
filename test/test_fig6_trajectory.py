"""The fig6 closed loop of the core is bitwise the stored one (refactors change no float).

``rmpc_sim --scenario fig6`` (config built as its ``main`` builds it) is run and its poses,
commands and chained states per tick are compared with ``np.array_equal`` against
``test/data/fig6_trajectory_<backend>.npz``, for each PDNN backend (numba's kernel and the
numpy reference agree only to rounding, so each has its own file).

The stored trajectories are those of the current control law.  A change that is meant to
alter the closed loop (a new excitation, reference, cost) regenerates them deliberately::

    .venv/bin/python test/test_fig6_trajectory.py          # writes both files

and says so in its commit.  Floats may also differ on another CPU (BLAS kernels, numba's
code for the host), so regenerate after moving the reference machine.
"""

from pathlib import Path
import sys

import numpy as np
import pytest

from rmpc_controller.core.config import ControllerConfig
from rmpc_controller.core.pdnn import BACKEND_ENV
from rmpc_controller.tools import scenarios as scen
from rmpc_controller.tools import sim_cli

DATA = Path(__file__).resolve().parent / 'data'
SCENARIO = 'fig6'
#: simulated time per backend [s]: the full default of rmpc_sim with the kernel; the slower
#: numpy reference up to well after settling (13.2 s)
DURATION = {'numba': 60.0, 'numpy': 30.0}
#: per-tick fields of the tick record stored besides the poses (robot 0)
FIELDS = ('v', 'omega', 'x1', 'xi1', 'xi2', 'u1', 'u2', 'du1', 'du2', 'excitation',
          'iterations1', 'iterations2', 'residual1', 'residual2')


def fig6_config():
    """Config, start and robot of ``rmpc_sim --scenario fig6`` (as its ``main`` builds them)."""
    data = scen.load()
    sc = data['scenarios'][SCENARIO]
    opts = dict(data['controller'].to_dict())
    opts.update(excitation_lambda=sc.tuned['lambda'], excitation_alpha=sc.tuned['alpha'],
                solver='pdnn', robust='none')
    return ControllerConfig.from_dict(opts), np.array([sc.start], float), sc.robot


def trajectory(duration):
    """Arrays of one fig6 closed loop: poses (ticks+1, 3), then one value per tick each."""
    cfg, starts, robot = fig6_config()
    res = sim_cli.simulate(cfg, starts, duration=duration, v_max=robot.v_max,
                           omega_max=robot.omega_max)
    recs = res['records']
    out = {'poses': res['poses'][:, 0]}
    out['v_applied'] = np.array([r['v_applied'][0] for r in recs])
    out['omega_applied'] = np.array([r['omega_applied'][0] for r in recs])
    for f in FIELDS:
        out[f] = np.array([np.atleast_1d(r[f])[0] for r in recs])
    return out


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


@pytest.mark.parametrize('backend', ['numba', 'numpy'])
def test_fig6_closed_loop_is_bitwise_the_stored_one(backend, monkeypatch):
    if backend not in backends():
        pytest.skip('numba is not installed')
    monkeypatch.setenv(BACKEND_ENV, backend)
    with np.load(path(backend)) as f:
        stored = dict(f)
    got = trajectory(DURATION[backend])
    assert set(got) == set(stored)
    for key, ref in stored.items():
        assert got[key].shape == ref.shape, key
        bad = np.flatnonzero(~((got[key] == ref) | (np.isnan(got[key]) & np.isnan(ref))))
        assert np.array_equal(got[key], ref, equal_nan=True), (
            f'{key} differs from the stored fig6 trajectory first at index {bad[0]} '
            f'({got[key].flat[bad[0]]!r} != {ref.flat[bad[0]]!r}); if the control law was '
            'changed on purpose, regenerate: python test/test_fig6_trajectory.py')


def write() -> None:
    """Regenerate the stored trajectories (one file per available backend)."""
    import os
    DATA.mkdir(exist_ok=True)
    for backend in backends():
        os.environ[BACKEND_ENV] = backend
        np.savez_compressed(path(backend), **trajectory(DURATION[backend]))
        print(f'wrote {path(backend)}')


if __name__ == '__main__':
    write()
    sys.exit(0)
