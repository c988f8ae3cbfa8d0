"""Pipeline work off the GUI thread: one job at a time, with progress and cancellation.

A job is a plain function ``work(*args, progress) -> result`` that computes (and may write results
the way the pipeline's stages do: everything computed first, then an atomic write). Its progress
reports and its end come back to the GUI thread as Qt signals, so that only the GUI thread
touches widgets. Cancelling asks the function to stop at its next progress report
(:class:`pipeline.core.progress.Cancelled`), which the pipeline's stages honour before writing.

Two ways to run one:

- :class:`Job` runs it on a worker thread of this process (any callable);
- :class:`ProcessJob` runs it in a worker process (a module-level function with picklable
  arguments and result). The pipeline's numpy, scipy and torch calls hold Python's global lock for
  up to a few hundred milliseconds at a time, which would freeze the window if they ran in this
  process; in their own process they cannot. One worker process is started when first needed and
  serves every job after it (its imports cost seconds once, not per job).
"""

from __future__ import annotations

import atexit
import contextlib
import multiprocessing
import queue
import threading
import time
import traceback
from collections.abc import Callable
from enum import StrEnum
from typing import Any

from PySide6.QtCore import QObject, QTimer, Signal

from pipeline.core.errors import InputError
from pipeline.core.progress import Cancelled, Progress

Work = Callable[[Progress], Any]


class JobStatus(StrEnum):
    """How a job ended (:attr:`JobRunner.finished`'s ``status``)."""

    DONE = "done"
    FAILED = "failed"
    CANCELLED = "cancelled"


class _Report(StrEnum):
    """What a job's thread or the worker process reports of a task."""

    PROGRESS = "progress"
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    CANCELLED = "cancelled"


class Job(QObject):
    """One piece of pipeline work on a worker thread.

    Signals (delivered on the thread that owns the job, normally the GUI thread)
    -------
    progressed(float fraction, str message)
    succeeded(object result)
    failed(str line)
        One line naming the file and the problem for bad input; for a bug, its type and message
        (the traceback goes to stderr).
    cancelled()
    ended()
        After any of the three above.
    """

    progressed = Signal(float, str)
    succeeded = Signal(object)
    failed = Signal(str)
    cancelled = Signal()
    ended = Signal()

    def __init__(self, name: str, work: Work, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.name = name
        self._work = work
        self._progress = Progress(self._report)
        self._thread: threading.Thread | None = None
        self.seconds = 0.0

    def start(self) -> None:
        """Run the work on a new worker thread."""
        if self._thread is not None:
            raise RuntimeError(f"job {self.name!r} was already started")
        self._thread = threading.Thread(target=self._run, name=f"job: {self.name}", daemon=True)
        self._thread.start()

    def cancel(self) -> None:
        """Ask the work to stop at its next progress report."""
        self._progress.cancel()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the worker thread ends (for closing the window and for tests)."""
        if self._thread is None:
            return True
        self._thread.join(timeout_s)
        return not self._thread.is_alive()

    def _report(self, fraction: float, message: str) -> None:
        _emit(self.progressed, fraction, message)

    def _run(self) -> None:
        start = time.perf_counter()
        try:
            result = self._work(self._progress)
        except Cancelled:
            outcome = (_Report.CANCELLED, None)
        except InputError as error:
            outcome = (_Report.FAILED, str(error))
        except Exception as error:  # a bug: say so in one line, keep the details on stderr
            traceback.print_exc()
            outcome = (_Report.FAILED, f"{self.name} failed: {type(error).__name__}: {error}")
        else:
            outcome = (_Report.SUCCEEDED, result)
        self.seconds = time.perf_counter() - start
        kind, value = outcome
        if kind == _Report.CANCELLED:
            _emit(self.cancelled)
        elif kind == _Report.FAILED:
            _emit(self.failed, value)
        else:
            _emit(self.succeeded, value)
        _emit(self.ended)


def _emit(signal, *args) -> None:
    """Emit from the worker thread; a job whose owner was deleted meanwhile (the window closed
    while it ran) has nobody left to tell, and its signals raise ``RuntimeError``."""
    with contextlib.suppress(RuntimeError):
        signal.emit(*args)


# ----------------------------------------------------------------------------------------------
# The worker process


class _ChildProgress(Progress):
    """Progress in the worker process: reports go to the parent (at most every 50 ms), and the
    parent's cancel request is seen at the next report."""

    def __init__(self, events, cancel, task: int) -> None:
        super().__init__(None)
        self._events, self._cancel_event, self._task = events, cancel, task
        self._last = 0.0

    def __call__(self, fraction: float, message: str = "") -> None:
        if self._cancel_event.is_set():
            raise Cancelled(message)
        now = time.monotonic()
        if now - self._last >= 0.05 or fraction >= 1.0:
            self._last = now
            fraction = min(max(float(fraction), 0.0), 1.0)
            self._events.put((self._task, _Report.PROGRESS, (fraction, message)))

    @property
    def cancelled(self) -> bool:
        return self._cancel_event.is_set()


def _serve(tasks, events, cancel) -> None:
    """The worker process's loop: run each task it is sent, report how it ended."""
    try:  # the solvers' small batched operations gain nothing from threads here
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    while True:
        item = tasks.get()
        if item is None:
            return
        task, function, args = item
        progress = _ChildProgress(events, cancel, task)
        try:
            result = function(*args, progress)
        except Cancelled:
            events.put((task, _Report.CANCELLED, None))
        except InputError as error:
            events.put((task, _Report.FAILED, str(error)))
        except Exception as error:
            traceback.print_exc()
            events.put((task, _Report.FAILED, f"{type(error).__name__}: {error}"))
        else:
            events.put((task, _Report.SUCCEEDED, result))


class WorkerProcess:
    """One long-lived process that runs jobs' functions, one at a time."""

    def __init__(self) -> None:
        context = multiprocessing.get_context("spawn")
        self.tasks, self.events, self.cancel = context.Queue(), context.Queue(), context.Event()
        self.process = context.Process(
            target=_serve,
            args=(self.tasks, self.events, self.cancel),
            daemon=True,
            name="furelise-worker",
        )
        self.process.start()
        self._next = 0

    def submit(self, function: Callable, args: tuple) -> int:
        self._next += 1
        self.cancel.clear()
        self.tasks.put((self._next, function, args))
        return self._next

    @property
    def alive(self) -> bool:
        return self.process.is_alive()

    def stop(self) -> None:
        if self.process.is_alive():
            self.cancel.set()
            self.tasks.put(None)
            self.process.join(2)
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(2)


_worker: WorkerProcess | None = None


def shared_worker() -> WorkerProcess:
    """The process's worker, started (again) when needed."""
    global _worker
    if _worker is None or not _worker.alive:
        _worker = WorkerProcess()
    return _worker


_loader: WorkerProcess | None = None


def loader_worker() -> WorkerProcess:
    """A second worker, for reading an opened session's files into the views' arrays: it runs
    beside the jobs (a stage can start while a long session is still loading)."""
    global _loader
    if _loader is None or not _loader.alive:
        _loader = WorkerProcess()
    return _loader


@atexit.register
def _stop_worker() -> None:
    for worker in (_worker, _loader):
        if worker is not None:
            worker.stop()


class ProcessJob(QObject):
    """One piece of pipeline work in the worker process (signals as :class:`Job`'s)."""

    progressed = Signal(float, str)
    succeeded = Signal(object)
    failed = Signal(str)
    cancelled = Signal()
    ended = Signal()

    POLL_MS = 15

    def __init__(
        self,
        name: str,
        function: Callable,
        args: tuple,
        parent: QObject | None = None,
        worker: Callable[[], WorkerProcess] | None = None,
    ) -> None:
        super().__init__(parent)
        self.name, self._function, self._args = name, function, args
        self._worker_of = worker or shared_worker
        self._worker: WorkerProcess | None = None
        self._task = 0
        self._start = 0.0
        self._done = False
        self.seconds = 0.0
        self._timer = QTimer(self, interval=self.POLL_MS)
        self._timer.timeout.connect(self._poll)

    def start(self) -> None:
        self._worker = self._worker_of()
        self._start = time.perf_counter()
        self._task = self._worker.submit(self._function, self._args)
        self._timer.start()

    def cancel(self) -> None:
        if self._worker is not None:
            self._worker.cancel.set()

    @property
    def running(self) -> bool:
        return self._worker is not None and not self._done

    def wait(self, timeout_s: float | None = None) -> bool:
        """Process the worker's reports until the job ends (for closing and for tests)."""
        deadline = None if timeout_s is None else time.perf_counter() + timeout_s
        while self.running and (deadline is None or time.perf_counter() < deadline):
            self._poll(block_s=0.05)
        return not self.running

    def _poll(self, block_s: float = 0.0) -> None:
        worker = self._worker
        while worker is not None and not self._done:
            try:
                if block_s:
                    task, kind, value = worker.events.get(timeout=block_s)
                else:
                    task, kind, value = worker.events.get_nowait()
            except queue.Empty:
                if not worker.alive:
                    code = worker.process.exitcode
                    self._end(
                        _Report.FAILED, f"{self.name}: the worker process ended (exit code {code})"
                    )
                return
            if task == self._task:
                self._handle(kind, value)

    def _handle(self, kind: str, value: Any) -> None:
        if kind == _Report.PROGRESS:
            self.progressed.emit(*value)
        else:
            self._end(kind, value)

    def _end(self, kind: str, value: Any) -> None:
        self._done = True
        self._timer.stop()
        self.seconds = time.perf_counter() - self._start
        if kind == _Report.SUCCEEDED:
            self.succeeded.emit(value)
        elif kind == _Report.CANCELLED:
            self.cancelled.emit()
        else:
            self.failed.emit(value)
        self.ended.emit()


class JobRunner(QObject):
    """Runs one :class:`Job` at a time and tells the window what is going on.

    Signals
    -------
    started(str name)
    progressed(str name, float fraction, str message)
    finished(str name, str status, str message)
        ``status`` a :class:`JobStatus`; ``message`` a line for the user.
    """

    started = Signal(str)
    progressed = Signal(str, float, str)
    finished = Signal(str, str, str)

    def __init__(self, parent: QObject | None = None) -> None:
        super().__init__(parent)
        self.current: Job | ProcessJob | None = None
        self._on_success: Callable[[Any], str | None] | None = None

    @property
    def busy(self) -> bool:
        return self.current is not None

    def run(
        self,
        name: str,
        work: Work,
        on_success: Callable[[Any], str | None] | None = None,
    ) -> Job:
        """Start ``work``; ``on_success(result)`` runs on the GUI thread when it succeeds.

        It may return the line to show (default: the job's name and its time).

        Raises
        ------
        RuntimeError
            When a job is already running (the window disables its actions meanwhile).
        """
        if self.current is not None:
            raise RuntimeError(f"{self.current.name} is still running")
        job = Job(name, work, self)
        # Bound methods of this GUI-thread object: Qt queues the worker's signals to them.
        self._watch(job, on_success)
        job.start()
        return job

    def run_in_process(
        self,
        name: str,
        function: Callable[..., Any],
        args: tuple,
        on_success: Callable[[Any], str | None] | None = None,
    ) -> ProcessJob:
        """Start ``function(*args, progress)`` in the worker process (see :meth:`run`).

        ``function`` must be defined at a module's top level, its arguments and result picklable.
        """
        if self.current is not None:
            raise RuntimeError(f"{self.current.name} is still running")
        job = ProcessJob(name, function, args, self)
        self._watch(job, on_success)
        job.start()
        return job

    def _watch(self, job, on_success) -> None:
        job.progressed.connect(self._job_progressed)
        job.succeeded.connect(self._job_succeeded)
        job.failed.connect(self._job_failed)
        job.cancelled.connect(self._job_cancelled)
        self.current, self._on_success = job, on_success
        self.started.emit(job.name)

    def cancel(self) -> None:
        if self.current is not None:
            self.current.cancel()

    def wait(self, timeout_s: float | None = None) -> bool:
        """Block until the running job ends (a thread job's signals are then still queued)."""
        return True if self.current is None else self.current.wait(timeout_s)

    def _job_progressed(self, fraction: float, message: str) -> None:
        if self.current is not None:
            self.progressed.emit(self.current.name, fraction, message)

    def _job_succeeded(self, result: Any) -> None:
        job, on_success = self.current, self._on_success
        if job is None:
            return
        try:
            message = on_success(result) if on_success is not None else None
        except InputError as error:
            self._end(JobStatus.FAILED, str(error))
            return
        self._end(JobStatus.DONE, message or f"{job.name} done in {job.seconds:.1f} s")

    def _job_failed(self, line: str) -> None:
        self._end(JobStatus.FAILED, line)

    def _job_cancelled(self) -> None:
        if self.current is not None:
            self._end(JobStatus.CANCELLED, f"{self.current.name} cancelled: nothing was written")

    def _end(self, status: JobStatus, message: str) -> None:
        job, self.current, self._on_success = self.current, None, None
        if job is None:
            return
        self.finished.emit(job.name, status, message)
        if job.running:  # a worker thread still to emit its last signal: not deleted under it
            job.ended.connect(job.deleteLater)
        else:
            job.deleteLater()
