"""Child processes and real-time scheduling, shared by the CAN loop, simulators and nodes.

The CAN loop, the simulated drives, the nodes and the harnesses of the demo and the fault
matrix all use these.  Child processes (multiprocessing ``spawn``, so no rclpy state is inherited):
:func:`spawn_child` makes one with a request queue and an output queue,
:func:`await_message` waits for its start-up message, :func:`stop_child` ends it,
:func:`die_with_parent` makes it die with its parent.  The messages on the queues are
:class:`typing.NamedTuple` s defined by each side (``drive.can_process``,
``sim.sim_process``); :class:`Started` and :class:`StartFailed` are common to both.

Real-time scheduling (SCHED_FIFO, as ros2_control's ``thread_priority``; needs CAP_SYS_NICE or
an rtprio limit such as ``@realtime - rtprio 99`` in ``/etc/security/limits.conf``):
:func:`set_fifo` for one thread, :func:`fifo_calling_thread` for the calling thread and the
threads it starts later, :func:`fifo_python_threads` for those and the process's Python threads
started before, :func:`fifo_process` for every thread of a process.  Only the standard library
is imported.
"""

from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
from typing import Any, NamedTuple

__all__ = ['ChildStartError', 'Started', 'StartFailed', 'await_message', 'die_with_parent',
           'fifo_calling_thread', 'fifo_process', 'fifo_python_threads', 'ignore_stop_signals',
           'set_fifo', 'spawn_child', 'stop_child']


class ChildStartError(RuntimeError):
    """A child process did not start (its message names the step) or died."""


class Started(NamedTuple):
    """child -> parent: up and running; ``note`` is the SCHED_FIFO outcome ('' if none)."""

    note: str


class StartFailed(NamedTuple):
    """child -> parent: start-up failed; ``kind`` is the exception's class name."""

    kind: str
    message: str


def spawn_child(target, args: tuple, name: str):
    """Make (not start) a spawned child ``target(*args, requests, out, parent_pid)``.

    Returns (process, requests queue, out queue).
    """
    ctx = mp.get_context('spawn')
    requests, out = ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=target, args=(*args, requests, out, os.getpid()), name=name,
                       daemon=True)
    return proc, requests, out


def await_message(proc, out, kinds: tuple[type, ...], timeout: float, what: str,
                  error: type[Exception] = ChildStartError) -> Any:
    """Wait for the child's first message of one of the types ``kinds``; ``error`` if none."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            msg = out.get(timeout=0.1)
        except queue.Empty:
            if not proc.is_alive():
                raise error(f'{what} exited ({proc.exitcode}) during start-up') from None
            if time.monotonic() > deadline:
                raise error(f'{what} did not start within {timeout:g} s') from None
            continue
        if isinstance(msg, kinds):
            return msg


def stop_child(proc, queues, request: Any = None, wait: float = 3.0) -> None:
    """Send ``request`` and wait ``wait`` s for the child to end, else kill it; close queues."""
    if proc.is_alive() and request is not None:
        queues[0].put(request)
        proc.join(wait)
    if proc.is_alive():
        proc.kill()
        proc.join(1.0)
    for q in queues:
        q.close()
        q.cancel_join_thread()


def die_with_parent(parent: int) -> None:
    """SIGKILL this process when its parent dies (Linux prctl PR_SET_PDEATHSIG)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)   # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:   # the parent died before prctl took effect
        os._exit(1)


def ignore_stop_signals() -> None:
    """Ignore SIGINT and SIGTERM in a child: its parent shuts it down in order."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


# -- SCHED_FIFO ------------------------------------------------------------------------------
def set_fifo(tid: int, priority: int) -> None:
    """Put thread ``tid`` (0: the calling thread) under SCHED_FIFO ``priority`` (OSError)."""
    os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(int(priority)))


def fifo_calling_thread(priority: int, what: str) -> str:
    """SCHED_FIFO for the calling thread and the threads it starts; a message for the log.

    0 does nothing and returns ''.
    """
    if priority <= 0:
        return ''
    try:
        set_fifo(0, priority)
        return f'{what} at SCHED_FIFO priority {priority}'
    except (OSError, AttributeError) as exc:
        return f'could not set SCHED_FIFO priority {priority} for the {what}: {exc}'


def fifo_python_threads(priority: int, what: str) -> str:
    """:func:`fifo_calling_thread`, and the process's Python threads started before.

    The middleware's own (non-Python) threads keep the normal scheduler: at FIFO, Fast DDS's
    shutdown can hang.
    """
    note = fifo_calling_thread(priority, what)
    if note.startswith('could not'):
        return note + '; running with the normal scheduler (docs/faults.md, Real-time priority)'
    for th in threading.enumerate():
        if priority > 0 and th.native_id is not None and th is not threading.current_thread():
            try:
                set_fifo(th.native_id, priority)
            except OSError:
                pass
    return note


def fifo_process(pid: int, priority: int) -> bool:
    """Put every thread of process ``pid`` under SCHED_FIFO ``priority``; False if refused."""
    task = f'/proc/{pid}/task'
    ok = True
    for tid in os.listdir(task) if os.path.isdir(task) else []:
        try:
            set_fifo(int(tid), priority)
        except OSError:
            ok = False
    return ok
