"""The threads' stop signal: a timed wait that ends at once when set, from any thread or a
signal handler, for every waiter, however often it is set."""

from __future__ import annotations

import signal
import threading
import time

from companion_core.stopflag import StopFlag


def test_a_wait_times_out_until_set_then_returns_at_once() -> None:
    flag = StopFlag()
    assert not flag.is_set()
    assert flag.wait(0.01) is False
    assert flag.wait(0) is False
    flag.set()
    assert flag.is_set()
    assert flag.wait(0) is True
    assert flag.wait(30.0) is True  # does not sleep: the suite would notice 30 s
    assert flag.wait() is True


def test_set_from_another_thread_wakes_every_waiter_before_its_timeout() -> None:
    flag = StopFlag()
    results: list[tuple[bool, float]] = []
    lock = threading.Lock()

    def waiter() -> None:
        t0 = time.monotonic()
        woke = flag.wait(60.0)
        with lock:
            results.append((woke, time.monotonic() - t0))

    threads = [threading.Thread(target=waiter) for _ in range(5)]
    for thread in threads:
        thread.start()
    time.sleep(0.05)
    flag.set()
    for thread in threads:
        thread.join(20.0)
    assert len(results) == 5
    assert all(woke and waited < 30.0 for woke, waited in results)


def test_setting_many_times_from_many_threads_never_fails() -> None:
    flag = StopFlag()
    errors: list[BaseException] = []
    start = threading.Barrier(8)

    def setter() -> None:
        start.wait()
        try:
            for _ in range(100):
                flag.set()
                flag.wait(0)
        except BaseException as exc:  # a double release would raise RuntimeError here
            errors.append(exc)

    threads = [threading.Thread(target=setter) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(20.0)
    assert errors == []
    assert flag.is_set() and flag.wait(0)


def test_a_signal_handler_setting_it_ends_the_main_threads_wait() -> None:
    flag = StopFlag()
    previous = signal.signal(signal.SIGALRM, lambda signum, frame: flag.set())
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        t0 = time.monotonic()
        assert flag.wait(60.0) is True
        assert time.monotonic() - t0 < 30.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
