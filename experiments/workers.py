"""Work in fresh Python interpreters: the report's figures side by side, and the MuJoCo replays
of a GPU run beside its next unit.

``python -m experiments.workers JOBS.pkl`` runs pickled ``(fn, args)`` jobs in order and writes
their results to JOBS.out. Fresh interpreters rather than multiprocessing: no fork of a process
that holds a CUDA context, and no re-import of the caller's main script (which a user's script
without a ``__main__`` guard would not survive). ``fn`` must be module-level and ``args``
picklable. A job's result is the same whichever process computes it.
"""

from __future__ import annotations

import os
import pickle
import subprocess
import sys
import tempfile
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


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


def submit(pool: ThreadPoolExecutor, jobs: list) -> Future:
    """Run the jobs in one fresh interpreter, waited on by a thread of `pool`; the future's
    result is the list of their results."""
    return pool.submit(run_in_interpreter, jobs)


def run_in_interpreter(jobs: list) -> list:
    with tempfile.TemporaryDirectory(prefix="codesign-jobs-") as tmp:
        path = Path(tmp) / "jobs.pkl"
        path.write_bytes(pickle.dumps(jobs))
        # the project's root first on the path: the worker imports the jobs' modules as this process does
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(PROJECT_ROOT),
                                                                         os.environ.get("PYTHONPATH")]))}
        done = subprocess.run([sys.executable, "-m", "experiments.workers", str(path)], capture_output=True, text=True,
                              env=env)
        if done.returncode != 0:
            raise RuntimeError(f"a worker interpreter failed (exit {done.returncode}): {done.stderr.strip()[-2000:]}")
        return pickle.loads(path.with_suffix(".out").read_bytes())


def main(path: str) -> None:
    jobs = pickle.loads(Path(path).read_bytes())
    Path(path).with_suffix(".out").write_bytes(pickle.dumps([fn(*a) for fn, a in jobs]))


if __name__ == "__main__":
    main(sys.argv[1])
