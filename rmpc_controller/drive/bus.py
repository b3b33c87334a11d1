"""Open the python-can bus a node's parameters name (``can_interface``, ``can_channel``).

``remote`` is python-can-remote's client (a bus served over a websocket by
``python -m can_remote``, used for the stack as separate processes on one machine). Two of
its behaviours are replaced here:

* periodic frames (the bridge's SYNC and heartbeats, the drives' heartbeats) are sent from
  the client process by python-can's own thread-based cyclic task, as they are on a real
  interface, instead of by the server (python-can-remote 0.3.0 starts them on the server:
  a killed client's heartbeat would then go on, and its ``modify_data`` fails with
  ``super() argument 1 must be a type``);
* its socket sends at once (``TCP_NODELAY``, as the server's): without it, Nagle's
  algorithm holds small frames back for up to tens of milliseconds and the bridge sees
  stale TPDOs;
* ``shutdown`` after the server has gone ends quietly instead of raising from ``select``.
"""

from __future__ import annotations

import functools
import socket
from typing import Any

import can

#: interfaces without a bit rate of their own (the bit rate is the server's / not simulated)
NO_BITRATE = ('virtual', 'remote')


def open_bus(interface: str, channel: str, bitrate: int) -> can.BusABC:
    """Open ``interface``/``channel`` (``bitrate`` [bit/s] where the interface has one)."""
    if interface == 'remote':
        return remote_bus_class()(channel)
    kwargs: dict[str, Any] = dict(interface=interface, channel=channel)
    if interface not in NO_BITRATE:
        kwargs['bitrate'] = bitrate
    return can.Bus(**kwargs)


@functools.cache
def remote_bus_class() -> type[can.BusABC]:
    """python-can-remote's client bus with client-side periodic frames (module docstring)."""
    try:
        from can_remote.client import RemoteBus as Base
    except ImportError as e:  # pragma: no cover - python-can-remote is in requirements.txt
        raise can.CanInterfaceNotImplementedError(
            "can_interface 'remote' needs python-can-remote (pip install python-can-remote)"
        ) from e

    class RemoteBus(Base):
        _send_periodic_internal = can.BusABC._send_periodic_internal

        def __init__(self, channel: str, **config: Any) -> None:
            super().__init__(channel, **config)
            # one CAN frame a websocket frame: no Nagle delay (the server sets it too)
            self.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

        def shutdown(self) -> None:
            if self._is_shutdown:
                return
            try:
                super().shutdown()
            except (OSError, ValueError):  # the server or the socket has gone already
                can.BusABC.shutdown(self)

    return RemoteBus


__all__ = ['NO_BITRATE', 'open_bus', 'remote_bus_class']
