"""Run one function call in a forked child process, with time limits.

A calibration may hang, raise, return garbage or crash the process (an
OpenCV assertion, a segfault in native code). :func:`call_isolated` forks,
runs the call in the child and sends the pickled result back through a pipe.
Whatever happens, the parent gets an :class:`Outcome` and goes on.

Two limits, so that a loaded machine does not turn a result into a timeout:

- ``cpu_s``: the child's CPU time (user + system, all its threads), enforced
  by the kernel (``RLIMIT_CPU``: SIGXCPU at the limit, SIGKILL shortly after).
  Machine load slows the wall clock, not the CPU time a computation needs, so
  this is the limit that decides. A program the child starts gets its own
  budget of the same size (rlimits are inherited per process).
- ``wall_s``: a generous wall-clock cap (default ``4 * cpu_s + 60``) for a
  call that waits without computing (a sleep, a dead lock, a hung
  subprocess); the parent kills the child past it.

``os.fork`` is used directly (not multiprocessing) so that this also works
inside daemonic processes such as Dask workers. POSIX only.
"""

from __future__ import annotations

import math
import os
import pickle
import resource
import select
import signal
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable


@dataclass
class Outcome:
    status: str  # "ok", "error" (the call raised), "timeout", "crashed"
    value: Any = None
    reason: str = ""
    seconds: float = 0.0  # wall
    cpu_seconds: float = float("nan")  # the child's user + system time (and its waited-for children's)


#: set by the command line's SIGINT handler; the executors stop at their next step when it is set, even
#: where the KeyboardInterrupt itself was swallowed (it can arrive inside an at-fork hook of the logging module)
INTERRUPTED = threading.Event()


_FORKING = threading.Event()  # set around os.fork(): its at-fork hooks would swallow (and print) an exception


def raise_if_interrupted() -> None:
    if INTERRUPTED.is_set():
        raise KeyboardInterrupt


def on_sigint(signum, frame) -> None:
    """The command line's SIGINT handler: set :data:`INTERRUPTED`; raise at once unless inside a fork."""
    INTERRUPTED.set()
    if not _FORKING.is_set():
        raise KeyboardInterrupt


def default_wall_s(cpu_s: float) -> float:
    """The wall-clock cap that goes with a CPU-time limit when none is given."""
    return 4.0 * cpu_s + 60.0


def _describe_exit(status: int) -> str:
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = str(sig)
        return f"the process died of signal {sig} ({name})"
    return f"the process exited with code {os.WEXITSTATUS(status)} without a result"


class Running:
    """A forked call in flight: poll it with :meth:`poll`, read its ``fd``."""

    def __init__(self, fn: Callable, arg: Any, cpu_s: float, wall_s: float | None = None):
        self.cpu_s = float(cpu_s)
        self.wall_s = float(wall_s) if wall_s else default_wall_s(self.cpu_s)
        r, w = os.pipe()
        self.t0 = time.perf_counter()
        _FORKING.set()
        try:
            pid = os.fork()
        finally:
            _FORKING.clear()
        if pid == 0:  # the child: run, send, leave without cleanup handlers
            os.close(r)
            code = 0
            import faulthandler

            faulthandler.disable()  # a crash is reported by the parent, not dumped here
            signal.signal(signal.SIGINT, signal.SIG_DFL)  # Ctrl-C: the parent stops the run; the child just ends
            try:
                used = sum(os.times()[:2])  # a forked child starts its count at 0; this is a safeguard
                soft = max(1, math.ceil(self.cpu_s + used))
                hard = soft + 5
                _, old_hard = resource.getrlimit(resource.RLIMIT_CPU)
                if old_hard != resource.RLIM_INFINITY:
                    soft, hard = min(soft, old_hard), min(hard, old_hard)
                resource.setrlimit(resource.RLIMIT_CPU, (soft, hard))
            except (ValueError, OSError):
                pass  # no CPU limit here: the wall-clock cap still applies
            try:
                try:
                    payload = pickle.dumps(("ok", fn(arg)))
                except BaseException as e:  # noqa: BLE001
                    payload = pickle.dumps(("error", f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"))
                view = memoryview(payload)
                while view:
                    n = os.write(w, view)
                    view = view[n:]
            except BaseException:  # noqa: BLE001
                code = 3
            finally:
                os._exit(code)
        os.close(w)
        self.pid, self.fd = pid, r
        self._chunks: list[bytes] = []
        self.outcome: Outcome | None = None

    @property
    def deadline(self) -> float:
        return self.t0 + self.wall_s

    def poll(self) -> Outcome | None:
        """Read what is available; the outcome once the child is done (or killed)."""
        if self.outcome is not None:
            return self.outcome
        while True:
            ready, _, _ = select.select([self.fd], [], [], 0)
            if not ready:
                break
            chunk = os.read(self.fd, 1 << 20)
            if not chunk:  # EOF: the child closed its end
                return self._finish()
            self._chunks.append(chunk)
        if time.perf_counter() > self.deadline:
            cpu = self._kill()
            self.outcome = Outcome("timeout", reason=f"no result within the wall-clock limit of {self.wall_s:g} s "
                                   f"(it used {cpu:.1f} s of CPU time of its {self.cpu_s:g} s)",
                                   seconds=time.perf_counter() - self.t0, cpu_seconds=cpu)
            return self.outcome
        return None

    def kill(self) -> None:
        """Stop the child now (the outcome is then never read)."""
        if self.outcome is None:
            try:
                self._kill()
            except (ChildProcessError, OSError):
                pass

    def _kill(self) -> float:
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        _, _, usage = os.wait4(self.pid, 0)
        os.close(self.fd)
        return usage.ru_utime + usage.ru_stime

    def _finish(self) -> Outcome:
        _, status, usage = os.wait4(self.pid, 0)
        os.close(self.fd)
        seconds = time.perf_counter() - self.t0
        cpu = usage.ru_utime + usage.ru_stime
        data = b"".join(self._chunks)
        if data:
            try:
                kind, value = pickle.loads(data)
            except Exception as e:  # noqa: BLE001
                self.outcome = Outcome("crashed", reason=f"unreadable result: {e}", seconds=seconds, cpu_seconds=cpu)
            else:
                self.outcome = Outcome(kind, value if kind == "ok" else None,
                                       "" if kind == "ok" else value, seconds, cpu)
        elif os.WIFSIGNALED(status) and (os.WTERMSIG(status) == signal.SIGXCPU or (  # only RLIMIT_CPU sends it
                os.WTERMSIG(status) == signal.SIGKILL and cpu >= 0.5 * self.cpu_s)):  # its hard limit, not OOM
            self.outcome = Outcome("timeout", reason=f"no result within the CPU time limit of {self.cpu_s:g} s",
                                   seconds=seconds, cpu_seconds=cpu)
        else:
            self.outcome = Outcome("crashed", reason=_describe_exit(status), seconds=seconds, cpu_seconds=cpu)
        return self.outcome


def call_isolated(fn: Callable, arg: Any, cpu_s: float, wall_s: float | None = None) -> Outcome:
    """``fn(arg)`` in a forked child, at most ``cpu_s`` seconds of CPU time and ``wall_s`` of wall time."""
    run = Running(fn, arg, cpu_s, wall_s)
    while True:
        out = run.poll()
        if out is not None:
            return out
        select.select([run.fd], [], [], max(0.0, min(0.5, run.deadline - time.perf_counter())) + 0.01)
