"""The one entry-point loop of every node: spin until SIGINT/SIGTERM, then stop safely.

rclpy's own signal handlers (``rclpy.init``'s default) shut the context down from inside the
signal handler, so a node's last act, publishing a zero Twist or disabling the drives, can
find its publisher already invalid (``RCLError: publisher's context is invalid``), a race
that leaves the last nonzero command in force. Here rclpy is initialised without signal
handlers (``SignalHandlerOptions.NO``); SIGINT and SIGTERM only set a flag, the executor
spins in short slices and stops at the next slice once the flag is set, the node's
``on_exit`` (zero command, safe CAN shutdown, bag close) runs with the context still valid,
and only then the node is destroyed and the context shut down. A node's ``thread_priority``
(an attribute, from its parameter) is applied here, to every thread of the process, so it
never applies to nodes running as threads of a test or of ``rmpc_demo``. The process exits 0 on a
signal, 2 on an invalid parameter (the message names it), 1 on any other start-up error.
As ``ros2 run`` and ``ros2 launch`` send SIGINT first and SIGTERM after a grace period, both
lead to the same orderly stop.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any, Callable, Sequence

from rmpc_controller.runtime.processes import fifo_python_threads

#: longest time the loop waits in the executor before checking for a stop request [s]
SLICE = 0.02


def set_thread_priority(priority: int) -> str:
    """Run the process's Python threads, and those they start later, at SCHED_FIFO ``priority``.

    As ros2_control's ``thread_priority``: the timing-critical loops (the bridge's SYNC and
    heartbeat threads, its CAN receive thread, its executor) then preempt ordinary processes
    of a busy robot computer. Needs CAP_SYS_NICE or an rtprio limit (``/etc/security/
    limits.conf``: ``@realtime - rtprio 99``); without it the normal scheduler stays and the
    returned message says so. 0 does nothing. Returns a message for the log
    (:func:`rmpc_controller.runtime.processes.fifo_python_threads`).
    """
    return fifo_python_threads(priority, 'node')


#: True in a process started by :func:`run_node` (a node's own process): only there may a
#: node change the process's scheduling (never in a test or in rmpc_demo's threads)
_OWN_PROCESS = False


def early_thread_priority(node, priority: int) -> None:
    """Apply ``thread_priority`` from inside a node's constructor, in its own process only.

    The bridge and the simulated drives call it before they start their CAN threads, so the
    heartbeat and SYNC threads never run at the normal priority, also not while the drives are
    configured and enabled.
    """
    if _OWN_PROCESS and priority > 0:
        msg = set_thread_priority(priority)
        log = node.get_logger()
        (log.warning if msg.startswith('could not') else log.info)(msg)
        node.thread_priority_applied = True


class StopRequest:
    """Set by SIGINT / SIGTERM (or by :meth:`set`); the signal number is kept."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum: int | None = None

    def set(self, signum: int | None = None) -> None:
        if self.signum is None:
            self.signum = signum
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def install(self) -> dict[int, Any]:
        """Install the handlers for SIGINT and SIGTERM; return the previous ones."""
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda signum, frame: self.set(signum))
        return previous


def run_node(name: str, make_node: Callable[[], Any], args: Sequence[str] | None = None, *,
             on_exit: Callable[[Any], None] | None = None,
             config_errors: tuple[type[BaseException], ...] = (),
             startup_errors: tuple[type[BaseException], ...] = ()) -> int:
    """Create the node, spin it until a stop is requested, stop it safely; return the code.

    Parameters
    ----------
    name : str
        Executable name for messages.
    make_node : callable
        Creates the node (after ``rclpy.init``).
    on_exit : callable, optional
        ``node -> None``, run after the spin ends and before the node is destroyed, with the
        context still valid (e.g. publish a zero command).
    config_errors : tuple of exception types
        Errors of invalid parameters: printed as ``<name>: invalid parameter: ...``, exit 2.
    startup_errors : tuple of exception types
        Other expected start-up errors (a drive that does not answer): printed, exit 1.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    global _OWN_PROCESS
    _OWN_PROCESS = True
    stop = StopRequest()
    previous = stop.install()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:  # noqa: BLE001 - rcl's RCLError: e.g. a --params-file not YAML
        print(f'{name}: invalid arguments: {e}', file=sys.stderr)
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        return 2
    node = None
    code = 0
    executor = SingleThreadedExecutor()
    try:
        node = make_node()
        rt = '' if getattr(node, 'thread_priority_applied', False) else \
            set_thread_priority(int(getattr(node, 'thread_priority', 0)))
        if rt:
            log = node.get_logger()
            (log.warning if rt.startswith('could not') else log.info)(rt)
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=SLICE)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except config_errors as e:
        print(f'{name}: invalid parameter: {e}', file=sys.stderr)
        code = 2
    except startup_errors as e:
        print(f'{name}: {e}', file=sys.stderr)
        code = 1
    finally:
        try:
            if node is not None:
                if on_exit is not None and rclpy.ok():
                    try:
                        on_exit(node)
                    except Exception as e:  # noqa: BLE001 - still destroy and shut down
                        print(f'{name}: on exit: {e!r}', file=sys.stderr)
                        code = code or 1
                executor.remove_node(node)
                node.destroy_node()
        finally:
            executor.shutdown(timeout_sec=1.0)
            rclpy.try_shutdown()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    if stop.signum is not None and code == 0:
        print(f'{name}: stopped by {signal.Signals(stop.signum).name}', file=sys.stderr)
    return code


__all__ = ['SLICE', 'StopRequest', 'run_node', 'set_thread_priority']
