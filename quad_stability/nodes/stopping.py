"""A requested stop (SIGINT, SIGTERM) as a flag that the spin loops read between
callbacks, never as an exception in the middle of one.

Python's own SIGINT handler raises KeyboardInterrupt wherever the main thread is,
which in a node is nearly always inside a callback (the QP of a control tick, a
publish). rclpy's handler (what `rclpy.init()` installs by default) keeps that
behaviour, since it chains to Python's, and in addition shuts every context down
from a thread of its own while the callbacks still publish. rclpy's
EventsExecutor then logs the interrupted callback as "[FATAL] Exception in
'subscriptions' callback" with its traceback, and the publishers that run after
the context went down fail too. Here a signal only sets STOP; every spin loop
looks at it between callbacks and ends cleanly.

Before a node spins there are no callbacks, and a stop should not have to wait for
slow imports and construction (pinocchio, pybullet); `raising=True` makes the first
signal of that phase raise StopRequested (a BaseException: no `except Exception`
swallows it), which `run_main` and `common.run` turn into exit code 0. The launcher
starts its children with SIGINT and SIGTERM blocked (`blocked()`), so that a stop
sent while a child's interpreter is still starting stays pending until `install()`
has put the handler in place: none is lost and none raises KeyboardInterrupt.

Only the main thread may install handlers (Python's rule); everything here is
meant for the main thread of a process.
"""
import contextlib
import faulthandler
import importlib
import os
import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
# a child still running this long after its stop request writes every thread's stack
# to its log: the launcher's SIGKILL comes at 5 s, and its message then shows the tail
STACKS_AFTER_STOP_S = 4.0


class StopRequested(BaseException):
    """A stop signal in a phase without callbacks (imports, start-up, report writing)."""


class StopFlag:
    """The process's stop request: the first signal's number, or None."""

    def __init__(self):
        self.signum = None
        self.raising = False  # the next signal raises StopRequested (start-up phases only)
        self.listeners = []  # called with the signal number, in the handler

    def __bool__(self) -> bool:
        return self.signum is not None

    @property
    def name(self) -> str | None:
        return None if self.signum is None else signal.Signals(self.signum).name

    def request(self, signum: int) -> None:
        if self.signum is None:
            self.signum = signum
        for listener in list(self.listeners):
            listener(signum)
        if self.raising:
            self.raising = False  # at most once: cleanup after it runs undisturbed
            raise StopRequested(signal.Signals(signum).name)

    def clear(self) -> None:
        """Forget a request (tests that call the launcher in their own process)."""
        self.signum = None
        self.raising = False


STOP = StopFlag()


def _handler(signum, frame):
    STOP.request(signum)


def install(raising: bool = False) -> StopFlag:
    """SIGINT and SIGTERM set STOP from now on (idempotent; main thread only), and
    signals blocked by the parent (see `blocked`) are let in. Call it inside the
    `try` that handles StopRequested when raising is True."""
    STOP.raising = raising
    for sig in SIGNALS:
        signal.signal(sig, _handler)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, SIGNALS)
    return STOP


@contextlib.contextmanager
def blocked():
    """SIGINT and SIGTERM blocked in this thread within: wrap the start of a child
    process, which inherits the mask and unblocks in `install()`. A signal to this
    process meanwhile waits (or goes to another thread) and is not lost."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@contextlib.contextmanager
def raising():
    """Within: a stop signal raises StopRequested (once), for long work without
    callbacks (a report); a stop that came before raises at once."""
    if STOP:
        raise StopRequested(STOP.name)
    STOP.raising = True
    try:
        yield
    finally:
        STOP.raising = False


@contextlib.contextmanager
def deferred():
    """Within: SIGINT and SIGTERM only note themselves; on leaving, each one noted is
    handed to the handler that was there before (Python's default raises
    KeyboardInterrupt, the default action ends the process). For code that spins an
    executor on behalf of a caller with its own handling (the in-process stack): the
    signal then acts between callbacks, never inside one. Yields the list of noted
    signal numbers. Outside the main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield []
        return
    noted = []
    previous = {}
    try:
        for sig in SIGNALS:
            previous[sig] = signal.signal(sig, lambda signum, frame: noted.append(signum))
        yield noted
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        for signum in dict.fromkeys(noted):
            handler = previous[signum]
            if callable(handler):
                handler(signum, None)
            elif handler == signal.SIG_DFL:
                os.kill(os.getpid(), signum)  # the default action, now that it is back


def run_main(module: str, raising: bool = True) -> int:
    """The launcher's child processes: install the handler, import `module` ("module" or
    "module:function", default main) and return that function's result; a stop before
    the node spins is exit code 0. With raising=False (the bag recorder, which must
    always finish its file) a stop is only ever the flag."""
    STOP.listeners.append(_stacks_if_still_running)
    try:
        install(raising=raising)
        module, _, function = module.partition(":")
        main = getattr(importlib.import_module(module), function or "main")
        return main()
    except StopRequested:
        return 0


def _stacks_if_still_running(signum: int) -> None:
    """run_main's listener: each stop request (re)starts a timer (faulthandler's own
    thread) that dumps the stacks if this process has not exited by then."""
    faulthandler.dump_traceback_later(STACKS_AFTER_STOP_S, exit=False)
