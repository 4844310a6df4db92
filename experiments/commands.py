"""The `codesign` subcommands: each is its experiment's argument dataclass (the parser is built from
it, experiments/arguments.py) and the function that runs it, both imported only when needed."""

from __future__ import annotations

import dataclasses
import importlib


@dataclasses.dataclass(frozen=True)
class Command:
    name: str
    help: str
    module: str  # experiments.<module> holds both:
    args_class: str  # the argument dataclass
    runner: str  # runner(args) -> an output folder, an exit status, or a record
    done: str | None = None  # printed after a run that returns a folder, with {out}

    def args(self) -> type:
        return getattr(importlib.import_module(f"experiments.{self.module}"), self.args_class)

    def run(self, args) -> int:
        result = getattr(importlib.import_module(f"experiments.{self.module}"), self.runner)(args)
        if self.done is None:
            return result if isinstance(result, int) else 0
        print(self.done.format(out=result))
        return 0


COMMANDS = (
    Command("validate", "compare the Warp arm with MuJoCo C and MuJoCo-Warp", "validate", "ValidateArgs",
            "run_validate"),
    Command("optimize", "optimise one condition on one target with one solver", "optimize", "OptimizeArgs",
            "run_optimize", "wrote {out}/result.json, history.csv, convergence.png"),
    Command("reproduce", "the paper's study: every layout, every target, both conditions", "reproduce",
            "ReproduceArgs", "run_reproduce", "report: {out}/report.md"),
    Command("compare-solvers", "registered solvers on the same targets at equal budgets", "compare_solvers",
            "CompareArgs", "run_compare", "wrote {out}/compare.md"),
    Command("sweep", "the study over seeds, solvers, protocols, layouts and conditions as Ray tasks", "sweep",
            "SweepArgs", "run_sweep"),
    Command("study", "the per-target results of reproduce runs as one table, and the study's tables (MuJoCo first)",
            "study", "StudyArgs", "run_study", "wrote {out}/study.md"),
    Command("paper-points", "the study's per-target table read the paper's way: error bands, sectors, horizon",
            "paper_points", "PaperPointsArgs", "run_paper_points", "wrote {out}/paper_points.md"),
    Command("sensitivity", "each design's MuJoCo final error replayed from a start pose moved by a hair", "sensitivity",
            "SensitivityArgs", "run_sensitivity", "wrote {out}/sensitivity.md"),
    Command("results", "every table behind docs/results.md made again from the committed data", "results_tables",
            "ResultsArgs", "run_results"),
    Command("tune", "each solver's settings tuned alike (Optuna) on targets the study never evaluates", "tune",
            "TuneArgs", "run_tune"),
    Command("gradcheck", "gradients against float64 central differences, per parameter class and horizon",
            "gradcheck", "GradcheckArgs", "run_gradcheck", "wrote {out}/gradcheck.json, gradcheck.png"),
    Command("bench", "steps/s of our rollout paths against MuJoCo C, mujoco.rollout and MuJoCo-Warp", "bench",
            "BenchArgs", "run_bench"),
)
