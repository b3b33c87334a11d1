"""python-can-remote's server on a ``virtual`` channel that can lose frames on request.

``python -m rmpc_controller.tools.can_server --channel C --port P`` is
``python -m can_remote -i virtual -c C -H 127.0.0.1 -p P`` (the same
:class:`can_remote.RemoteServer`), except that the served bus is :class:`LossyVirtualBus`:
while a loss fraction is set, each frame a client sends is dropped with that probability
(for all receivers, as a frame destroyed on the wire). The fraction is set by lines on the
server's stdin: ``drop 0.1`` / ``drop 0``. ``rmpc_faults`` uses it for its lost-frames row.

The losses are seeded per COB-ID: the n-th frame of an id is lost or not whatever the other
ids do and however the senders' threads interleave (``--seed``, default 0), so a run's loss
pattern on each stream (the SYNC, each heartbeat, each TPDO) is the same every time.
"""

from __future__ import annotations

import argparse
import logging
import random
import sys
import threading

import can
from can.interfaces.virtual import VirtualBus


class LossyVirtualBus(VirtualBus):
    """A python-can virtual bus whose sent frames are lost with probability :attr:`drop`."""

    drop = 0.0
    dropped = 0
    seed = 0
    _streams: dict[int, random.Random] = {}
    _lock = threading.Lock()

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        cls = LossyVirtualBus
        if cls.drop > 0.0:
            with cls._lock:
                cob = msg.arbitration_id
                rng = cls._streams.get(cob)
                if rng is None:
                    rng = cls._streams[cob] = random.Random(cls.seed * 0x1000 + cob)
                lost = rng.random() < cls.drop
                cls.dropped += lost
            if lost:
                return
        super().send(msg, timeout)


MODULE = 'rmpc_controller.tools.can_server'
INTERFACE = 'rmpc_lossy_virtual'


def _control(bus_class: type[LossyVirtualBus]) -> None:
    for line in sys.stdin:
        parts = line.split()
        if len(parts) == 2 and parts[0] == 'drop':
            bus_class.drop = min(max(float(parts[1]), 0.0), 1.0)
            logging.info('dropping %.3f of the frames (%d dropped so far)',
                         bus_class.drop, bus_class.dropped)


def register() -> type[LossyVirtualBus]:
    """Make ``interface='rmpc_lossy_virtual'`` known to python-can in this process.

    python-can finds interfaces in ``can.interfaces.BACKENDS`` (and checks the name against
    ``can.util.VALID_INTERFACES``, built from it at import); this server is the only process
    that needs the lossy bus, so it is registered here rather than as a package entry point.
    Returns the class python-can will instantiate (the one of the importable module, which
    is not ``__main__``'s copy when run with ``-m``).
    """
    import importlib
    can.interfaces.BACKENDS[INTERFACE] = (MODULE, 'LossyVirtualBus')
    can.util.VALID_INTERFACES = frozenset(can.util.VALID_INTERFACES | {INTERFACE})
    return importlib.import_module(MODULE).LossyVirtualBus


def main(argv: list[str] | None = None) -> int:
    """Serve the channel until SIGINT."""
    from can_remote import RemoteServer
    p = argparse.ArgumentParser(prog='python -m rmpc_controller.tools.can_server',
                                description=__doc__.splitlines()[0])
    p.add_argument('--channel', default='rmpc')
    p.add_argument('--host', default='127.0.0.1')
    p.add_argument('--port', type=int, required=True)
    p.add_argument('--seed', type=int, default=0, help='seed of the loss pattern (default 0)')
    a = p.parse_args(argv)
    logging.basicConfig(format='%(asctime)-15s %(message)s', level=logging.INFO)
    bus_class = register()
    bus_class.seed = a.seed
    threading.Thread(target=_control, args=(bus_class,), daemon=True).start()
    server = RemoteServer(a.host, a.port, channel=a.channel, interface=INTERFACE)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    server.server_close()
    return 0


if __name__ == '__main__':
    sys.exit(main())
