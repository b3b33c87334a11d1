"""Service calls of the node tests: a managed node's ``~/change_state`` and ``~/get_state``.

``probe`` is the test's node, ``spin(seconds, until)`` the test's executor loop (it returns
whether ``until()`` became true).
"""

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState


def call(probe, spin, service: str, srv_type, request, timeout: float = 30.0):
    """Call ``service`` and return its response (the test fails without one in time)."""
    client = probe.create_client(srv_type, service)
    assert client.wait_for_service(timeout_sec=5.0), service
    future = client.call_async(request)
    assert spin(timeout, until=future.done), service
    probe.destroy_client(client)
    return future.result()


def change_state(probe, spin, node: str, label: str, timeout: float = 30.0) -> bool:
    """Ask the managed node ``node`` (its full name) for a transition; return its success."""
    request = ChangeState.Request(transition=Transition(label=label))
    return call(probe, spin, f'{node}/change_state', ChangeState, request, timeout).success


def get_state(probe, spin, node: str) -> str:
    """Return the label of the managed node's state ('unconfigured', 'active', ...)."""
    return call(probe, spin, f'{node}/get_state', GetState, GetState.Request()).current_state.label
