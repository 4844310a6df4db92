"""workers.run_jobs: figures drawn by worker interpreters are the files drawn inline, in order,
and a worker's failure is an error of the caller."""

import operator

import pytest

from experiments import figures
from experiments.workers import run_jobs


def test_workers_return_results_in_job_order():
    jobs = [(operator.add, (i, 10 * i)) for i in range(5)]
    assert run_jobs(jobs, workers=2) == run_jobs(jobs, workers=1) == [11 * i for i in range(5)]


def test_worker_figures_are_the_inline_files(tmp_path):
    inline, pooled = tmp_path / "inline", tmp_path / "pooled"
    inline.mkdir()
    pooled.mkdir()
    spacings = (0.05, 0.1)
    paths = {}
    for folder, workers in ((inline, 1), (pooled, 2)):
        paths[workers] = run_jobs([(figures.layouts, (folder / f"fig_{s}", s)) for s in spacings], workers=workers)
    assert [p.replace(str(pooled), str(inline)) for p in paths[2]] == paths[1]
    for s in spacings:
        assert (inline / f"fig_{s}.png").read_bytes() == (pooled / f"fig_{s}.png").read_bytes()


def test_a_failing_worker_raises_with_its_message():
    with pytest.raises(RuntimeError, match="ZeroDivisionError"):
        run_jobs([(operator.truediv, (1, 0)), (operator.add, (1, 1))], workers=2)


def test_a_pool_serves_batches_in_order_and_survives_a_failed_job():
    from experiments.workers import WorkerPool

    with WorkerPool(2, preload=("operator",)) as pool:
        assert pool.run_jobs([(operator.add, (i, 10 * i)) for i in range(5)]) == [11 * i for i in range(5)]
        with pytest.raises(RuntimeError, match="ZeroDivisionError"):
            pool.submit([(operator.truediv, (1, 0))]).result()
        # the interpreter that raised still serves, and what a job prints does not reach the replies
        assert pool.submit([(print, ("noise",)), (operator.mul, (6, 7))]).result() == [None, 42]
        assert pool.run_jobs([(operator.neg, (i,)) for i in range(4)]) == [0, -1, -2, -3]


def test_pool_figures_are_the_inline_files(tmp_path):
    from experiments.workers import WorkerPool

    inline, pooled = tmp_path / "inline", tmp_path / "pooled"
    inline.mkdir()
    pooled.mkdir()
    with WorkerPool(1, preload=("experiments.figures",)) as pool:
        pooled_path = pool.run_jobs([(figures.layouts, (pooled / "fig", 0.1))])[0]
    inline_path = figures.layouts(inline / "fig", 0.1)
    assert pooled_path.replace(str(pooled), str(inline)) == inline_path
    assert (inline / "fig.png").read_bytes() == (pooled / "fig.png").read_bytes()


def test_an_interpreter_that_dies_fails_its_batch_and_is_replaced():
    import os

    from experiments.workers import WorkerPool

    with WorkerPool(1) as pool:
        with pytest.raises(RuntimeError, match="exit 3"):
            pool.submit([(os._exit, (3,))]).result()
        assert pool.run_jobs([(operator.add, (2, 3))]) == [5]


def test_a_pool_size_below_one_is_refused():
    from experiments.workers import WorkerPool

    with pytest.raises(ValueError, match="size=0"):
        WorkerPool(0)


def test_a_figure_drawn_a_format_at_a_time_is_the_figure_drawn_whole(tmp_path):
    from experiments.drawing import only_formats

    whole, split = tmp_path / "whole", tmp_path / "split"
    whole.mkdir()
    split.mkdir()
    figures.layouts(whole / "fig", 0.1)
    assert only_formats(("png",), figures.layouts, split / "fig", 0.1) == str(split / "fig.png")
    assert not (split / "fig.pdf").exists()
    only_formats(("pdf",), figures.layouts, split / "fig", 0.1)
    assert (whole / "fig.png").read_bytes() == (split / "fig.png").read_bytes()
    # a PDF carries its creation time: the same size and pages, not the same bytes
    assert abs((whole / "fig.pdf").stat().st_size - (split / "fig.pdf").stat().st_size) < 64
    with pytest.raises(ValueError, match="formats"):
        only_formats(("svg",), figures.layouts, split / "fig", 0.1)
