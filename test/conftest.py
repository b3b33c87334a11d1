"""Shared test setup: DDS on loopback only, and no leaked python-can buses."""

import os

import pytest

# Before rclpy is imported anywhere: keep DDS discovery on this machine, and give this test
# run a DDS domain of its own, so that nodes of another process on the machine (a demo, a
# second test run) never exchange messages with the nodes under test.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))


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
