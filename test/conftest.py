"""Shared test setup: DDS on loopback only, and no leaked python-can buses."""

import os

import pytest

# Before rclpy is imported anywhere: keep DDS discovery on this machine.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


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
