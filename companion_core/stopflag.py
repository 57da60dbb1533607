"""The stop signal of the service's threads: set once, slept on with a timeout many times a second.

``threading.Event.wait`` runs a ``Condition`` in Python at every call (a fresh lock, a list of
waiters, two more lock round trips): about 50 µs of CPU more per wake-up than a plain timed
lock acquisition on the 2-core machine of ``docs/performance.md``, where the service's threads
wake about 20 times a second between them (``benchmarks/budget.py``). A :class:`StopFlag`
wait is one C call: acquiring a lock that stays held until :meth:`StopFlag.set` releases it;
each waiter that gets it releases it again for the next one.
"""

from __future__ import annotations

import threading
from typing import Protocol


class StopSignal(Protocol):
    """What the threads need of a stop signal; ``threading.Event`` is one too."""

    def set(self) -> None: ...

    def is_set(self) -> bool: ...

    def wait(self, timeout: float | None = None) -> bool: ...


class StopFlag:
    """A one-way flag: :meth:`wait` sleeps up to ``timeout`` seconds or until :meth:`set`.

    ``set`` may be called from any thread or a signal handler, any number of times: it never
    blocks (a handler interrupting a ``set`` in progress finds it done and returns).
    """

    def __init__(self) -> None:
        self._gate = threading.Lock()
        self._gate.acquire()  # held until set(): waiters block on it
        self._once = threading.Lock()  # taken by the first set(), never given back
        self._set = False

    def set(self) -> None:
        if not self._once.acquire(blocking=False):
            return
        self._set = True
        self._gate.release()

    def is_set(self) -> bool:
        return self._set

    def wait(self, timeout: float | None = None) -> bool:
        """True once set (at once if it already is), False when ``timeout`` s passed first."""
        if self._set:
            return True
        if timeout is None:
            acquired = self._gate.acquire()
        else:
            acquired = self._gate.acquire(True, max(0.0, timeout))
        if acquired:
            self._gate.release()  # every other waiter wakes too
            return True
        return self._set

    def __repr__(self) -> str:
        return f"StopFlag(set={self._set})"
