"""Work in fresh Python interpreters: the report's figures side by side, and the MuJoCo replays
of a GPU run beside its next unit.

``python -m experiments.workers JOBS.pkl`` runs pickled ``(fn, args)`` jobs in order and writes
their results to JOBS.out. Fresh interpreters rather than multiprocessing: no fork of a process
that holds a CUDA context, and no re-import of the caller's main script (which a user's script
without a ``__main__`` guard would not survive). ``fn`` must be module-level and ``args``
picklable. A job's result is the same whichever process computes it.

``WorkerPool`` keeps such interpreters: started once (``python -m experiments.workers --serve
MODULE ...``), each imports its modules while the caller works and then runs the batches it is
sent, so that a batch does not wait for an interpreter to start (about 3 s with matplotlib and
the toolkit on a 2-core machine).
"""

from __future__ import annotations

import importlib
import os
import pickle
import queue
import subprocess
import sys
import tempfile
import traceback
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]
_LENGTH_BYTES = 8


def run_jobs(jobs: list, workers: int | None = None) -> list:
    """fn(*args) of every job, in order, shared among up to `workers` interpreters (default: one
    a core); in this process when one would do."""
    workers = min(len(jobs), workers or os.cpu_count() or 1)
    if workers <= 1:
        return [fn(*a) for fn, a in jobs]
    groups = [list(range(w, len(jobs), workers)) for w in range(workers)]
    results = [None] * len(jobs)
    with ThreadPoolExecutor(workers) as pool:
        for group, out in zip(groups, pool.map(lambda g: run_in_interpreter([jobs[i] for i in g]), groups)):
            for i, value in zip(group, out):
                results[i] = value
    return results


def _worker_environment() -> dict:
    # the project's root first on the path: the worker imports the jobs' modules as this process does
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(PROJECT_ROOT), os.environ.get("PYTHONPATH")]))}


def run_in_interpreter(jobs: list) -> list:
    with tempfile.TemporaryDirectory(prefix="codesign-jobs-") as tmp:
        path = Path(tmp) / "jobs.pkl"
        path.write_bytes(pickle.dumps(jobs))
        done = subprocess.run([sys.executable, "-m", "experiments.workers", str(path)], capture_output=True, text=True,
                              env=_worker_environment())
        if done.returncode != 0:
            raise RuntimeError(f"a worker interpreter failed (exit {done.returncode}): {done.stderr.strip()[-2000:]}")
        return pickle.loads(path.with_suffix(".out").read_bytes())


def _send(stream, payload) -> None:
    data = pickle.dumps(payload)
    stream.write(len(data).to_bytes(_LENGTH_BYTES, "little") + data)
    stream.flush()


def _receive(stream):
    """The next message on stream; None at its end."""
    header = stream.read(_LENGTH_BYTES)
    if len(header) < _LENGTH_BYTES:
        return None
    return pickle.loads(stream.read(int.from_bytes(header, "little")))


class _Interpreter:
    def __init__(self, preload):
        self.log = tempfile.TemporaryFile()  # its stderr and prints: a pipe nobody reads could fill and block it
        self.process = subprocess.Popen([sys.executable, "-m", "experiments.workers", "--serve", *preload],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log,
                                        env=_worker_environment())

    def run(self, jobs: list) -> list:
        try:
            _send(self.process.stdin, jobs)
            reply = _receive(self.process.stdout)
        except (BrokenPipeError, OSError):
            reply = None
        if reply is None:
            self.log.seek(0)
            tail = self.log.read().decode(errors="replace").strip()[-2000:]
            raise RuntimeError(f"a worker interpreter failed (exit {self.process.wait()}): {tail}")
        status, value = reply
        if status != "ok":
            raise RuntimeError(f"a job failed in a worker interpreter: {value.strip()[-2000:]}")
        return value

    def close(self) -> None:
        if self.process.stdin and not self.process.stdin.closed:
            self.process.stdin.close()
        try:
            self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.process.stdout.close()
        self.log.close()


class WorkerPool:
    """`size` interpreters started now, each importing `preload`; ``submit(jobs)`` runs a batch
    in the next free one. A failed job is a RuntimeError of its future and leaves the
    interpreter serving; an interpreter that dies fails its batch and is replaced by a fresh
    one. Use it as a context manager."""

    def __init__(self, size: int, preload: tuple[str, ...] = ()):
        if size < 1:
            raise ValueError(f"size={size}: a pool needs at least 1 interpreter")
        self._preload = tuple(preload)
        self._interpreters = [_Interpreter(self._preload) for _ in range(size)]
        self._idle = queue.SimpleQueue()
        for interpreter in self._interpreters:
            self._idle.put(interpreter)
        self._threads = ThreadPoolExecutor(size)
        self.size = size

    def _run(self, jobs: list) -> list:
        interpreter = self._idle.get()
        try:
            return interpreter.run(jobs)
        finally:
            if interpreter.process.poll() is not None:  # it died: the next batch gets a fresh one
                interpreter.close()
                self._interpreters.remove(interpreter)
                interpreter = _Interpreter(self._preload)
                self._interpreters.append(interpreter)
            self._idle.put(interpreter)

    def submit(self, jobs: list) -> Future:
        """A future of the batch's results, in order."""
        return self._threads.submit(self._run, jobs)

    def run_jobs(self, jobs: list) -> list:
        """fn(*args) of every job, in order, one job a batch."""
        return [future.result()[0] for future in [self.submit([job]) for job in jobs]]

    def close(self, cancel: bool = False) -> None:
        self._threads.shutdown(wait=True, cancel_futures=cancel)
        for interpreter in self._interpreters:
            interpreter.close()

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close(cancel=exc[0] is not None)


def serve(preload: list[str]) -> None:
    """Run the batches that arrive on stdin, each reply on the original stdout; everything the
    jobs print goes to stderr."""
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    for module in preload:
        importlib.import_module(module)
    requests = sys.stdin.buffer
    while (jobs := _receive(requests)) is not None:
        try:
            reply = ("ok", [fn(*a) for fn, a in jobs])
        except BaseException:  # the caller gets the traceback; this interpreter keeps serving
            reply = ("error", traceback.format_exc())
        _send(replies, reply)


def main(path: str) -> None:
    jobs = pickle.loads(Path(path).read_bytes())
    Path(path).with_suffix(".out").write_bytes(pickle.dumps([fn(*a) for fn, a in jobs]))


if __name__ == "__main__":
    if sys.argv[1] == "--serve":
        serve(sys.argv[2:])
    else:
        main(sys.argv[1])
