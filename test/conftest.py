"""Shared test setup: DDS on loopback only, no leaked python-can buses, and --no-kernel.

The markers (slow, processes, build, kernel, alone) are registered in pytest.ini; scripts/test.sh
--quick runs the tests marked none of them.
"""

import os
import sys

import pytest

# Before rclpy is imported anywhere: keep DDS discovery on this machine, and give this test
# process DDS domains of its own, so that nodes of another process on the machine (a demo, a
# second test run, the other pytest-xdist workers of this run) never exchange messages with
# the nodes under test: ROS_DOMAIN_ID for the nodes a test runs in this process, and the
# range RMPC_DOMAIN_IDS that the process stacks and node processes draw theirs from
# (rmpc_controller.tools.stack.launch.random_domain_id). Under pytest -n each worker (gw0,
# gw1, ...) gets its own slice of the domains 1-200.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
_WORKER = os.environ.get('PYTEST_XDIST_WORKER', '')
if _WORKER.startswith('gw'):
    _SIZE = 200 // max(1, int(os.environ.get('PYTEST_XDIST_WORKER_COUNT', '1')))
    _LO = 1 + int(_WORKER[2:]) * _SIZE
    os.environ['RMPC_DOMAIN_IDS'] = f'{_LO}-{_LO + _SIZE - 1}'
    os.environ['ROS_DOMAIN_ID'] = str(_LO + os.getpid() % _SIZE)
else:
    os.environ.setdefault('RMPC_DOMAIN_IDS', '1-200')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 200))


@pytest.fixture(autouse=True)
def _no_leaked_can_bus():
    """Fail a test that leaves a python-can virtual bus open (as python-can's suite does)."""
    try:
        from can.interfaces import virtual
    except ImportError:  # python-can not installed: nothing to check
        yield
        return
    with virtual.channels_lock:
        before = set(virtual.channels)
    yield
    with virtual.channels_lock:
        leaked = {ch: len(queues) for ch, queues in virtual.channels.items() if ch not in before}
        for ch in leaked:  # clean up so that later tests are not affected
            del virtual.channels[ch]
    if leaked:
        pytest.fail(f'test leaked python-can virtual bus(es): {leaked}')


@pytest.fixture(autouse=True)
def _alone_when_marked(request, tmp_path_factory):
    """Under pytest -n, run a test marked ``alone`` while no other worker runs a test.

    Those run a whole stack in real time (two robots in one process, every node its own
    process, a node process holding the GIL): with the other workers' tests on the same cores
    the controller's tick took 70 ms instead of 1 and the robot circled the goal. A
    readers-writer lock in the run's shared temporary directory: every test holds it shared,
    a test marked ``alone`` exclusively; the gate lets no new test start while an ``alone`` one
    waits.  Without pytest -n there is nothing to wait for.
    """
    if not os.environ.get('PYTEST_XDIST_WORKER'):
        yield
        return
    import fcntl
    root = tmp_path_factory.getbasetemp().parent   # shared by the workers of this run
    alone = request.node.get_closest_marker('alone') is not None
    with open(root / 'rmpc-alone.gate', 'a') as gate, open(root / 'rmpc-alone.lock', 'a') as lock:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX if alone else fcntl.LOCK_SH)
        finally:
            if not alone:
                fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)
            if alone:
                fcntl.flock(gate, fcntl.LOCK_UN)


@pytest.fixture
def relaxed_heartbeats(monkeypatch):
    """Give the robot files 2 s heartbeat timeouts, for stacks whose nodes share a process.

    There one stall of a loaded CI machine beyond the shipped timeouts (0.35 s) latched a
    heartbeat fault mid-run; supervision has its own tests (test_drive, test_processes_stack,
    rmpc_faults).
    """
    from rmpc_controller.tools import scenarios as scen
    shipped = scen.robot_params

    def relaxed(robot):
        params = shipped(robot)
        params['rmpc_can_bridge'] = {**params['rmpc_can_bridge'],
                                     'consumer_heartbeat_time': 2.0,
                                     'drive_heartbeat_timeout': 2.0}
        return params
    monkeypatch.setattr(scen, 'robot_params', relaxed)


def pytest_addoption(parser):
    parser.addoption(
        '--no-kernel', action='store_true',
        help='run as if numba were not installed: the PDNN on its numpy backend, nothing '
             'imports or compiles the numba kernel, and the tests marked kernel are deselected')


def pytest_configure(config):
    if config.getoption('--no-kernel'):
        # Before any test module is imported: `import numba` fails and find_spec('numba') is
        # None, so that no collection or solve compiles the kernel (minutes when not cached).
        sys.modules['numba'] = None
        from rmpc_controller.core.solver.pdnn import BACKEND_ENV
        os.environ[BACKEND_ENV] = 'numpy'


def pytest_collection_modifyitems(config, items):
    """Mark kernel the cases of the compiled backend; deselect kernel on --no-kernel.

    Those cases: a parameter ``backend='numba'``, or the id ``compiled`` (the kernel's
    elimination functions in test_pdnn_eliminate).
    """
    for item in items:
        callspec = getattr(item, 'callspec', None)
        if callspec is not None and (callspec.params.get('backend') == 'numba'
                                     or 'compiled' in callspec.id.split('-')):
            item.add_marker(pytest.mark.kernel)
    if config.getoption('--no-kernel'):
        drop = [item for item in items if item.get_closest_marker('kernel') is not None]
        if drop:
            config.hook.pytest_deselected(items=drop)
            items[:] = [item for item in items if item.get_closest_marker('kernel') is None]
