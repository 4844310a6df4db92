"""`codesign results`: every table behind docs/results.md made again from the committed data.

    codesign results

Each entry below is one `codesign study`, `codesign paper-points` or `codesign sensitivity`
command over per-target tables in docs/data, writing its folder under docs/figures; the tuning summary is remade from
the tuned-settings files. docs/results.md quotes these outputs between markers that name the
same commands, and tests/test_results_tables.py checks both: every marker is an entry here, and
every quoted line is a line of that command's output.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from .arguments import option
from .records import atomic_write_text


@dataclasses.dataclass(frozen=True)
class Table:
    command: str  # "study", "paper-points" or "sensitivity"
    data: str  # one per-target table, or several comma-separated
    out: str
    baseline: str | None = None
    gradient_cost: float = 4.0


D = "docs/data/"
QUICK = D + "study_quick_10seeds_cpu.csv.gz"
H200 = D + "study_full_10seeds_h200.csv.gz," + D + "study_full_3seeds_cost8_h200.csv.gz"
# The gradient solvers at full scale on the CPU, seeds 0-2, beside the H200's costs 8 and 16: Adam at costs 4 and 2
# in every layout (and at 16 in a and d against the H200's run of the same units); the hybrid at 4 and 2 in every
# layout and at 8 in the units its H200 run at 8 did not finish
CPU_COST4 = ",".join(D + f for f in ("study_full_3seeds_adam_ad_cost4_cpu.csv.gz", "study_full_3seeds_adam_bce_cost4_cpu.csv.gz"))
CPU_LOW_COSTS = ",".join([CPU_COST4] + [D + f for f in ("study_full_3seeds_adam_ad_cost2_cpu.csv.gz",
                                                        "study_full_3seeds_adam_bce_cost2_cpu.csv.gz",
                                                        "study_full_3seeds_hybrid_cost4_cpu.csv.gz",
                                                        "study_full_3seeds_hybrid_cost2_cpu.csv.gz",
                                                        "study_full_3seeds_hybrid_cost8_cpu.csv.gz")])
TABLES = (
    Table("study", QUICK, "docs/figures/study_quick_10seeds"),
    Table("paper-points", QUICK, "docs/figures/study_quick_10seeds"),
    Table("study", D + "study_quick_10seeds_tuned_cpu.csv.gz", "docs/figures/study_quick_10seeds_tuned", baseline=QUICK),
    Table("paper-points", D + "study_quick_10seeds_tuned_cpu.csv.gz", "docs/figures/study_quick_10seeds_tuned"),
    Table("study", D + "study_quick_10seeds_terminal1_cpu.csv.gz", "docs/figures/study_quick_10seeds_terminal1"),
    Table("study", D + "study_quick_10seeds_ga_gen3_cpu.csv.gz", "docs/figures/study_quick_10seeds_ga_gen3"),
    Table("paper-points", D + "study_quick_10seeds_ga_gen3_cpu.csv.gz", "docs/figures/study_quick_10seeds_ga_gen3"),
    Table("study", D + "study_quick_10seeds_ga_gen10_cpu.csv.gz", "docs/figures/study_quick_10seeds_ga_gen10"),
    Table("paper-points", D + "study_quick_10seeds_ga_gen10_cpu.csv.gz", "docs/figures/study_quick_10seeds_ga_gen10"),
    Table("study", D + "study_quick_10seeds_ga_ablations_cpu.csv.gz", "docs/figures/study_quick_10seeds_ga_ablations",
          baseline=QUICK),
    Table("study", D + "study_full_seed0_cpu.csv.gz", "docs/figures/study_full_seed0"),
    Table("paper-points", D + "study_full_seed0_cpu.csv.gz", "docs/figures/study_full_seed0"),
    # Adam at full scale, seeds 0-2, cost 4: the time-averaged loss, and the terminal error weighted against it
    Table("study", CPU_COST4, "docs/figures/study_full_3seeds_adam_cost4_cpu"),
    Table("study", D + "study_full_3seeds_adam_terminal1_cpu.csv.gz", "docs/figures/study_full_3seeds_adam_terminal1_cpu",
          baseline=CPU_COST4),
    Table("study", H200, "docs/figures/study_full_10seeds_h200", gradient_cost=16.0),
    Table("paper-points", H200, "docs/figures/study_full_10seeds_h200", gradient_cost=16.0),
    # every cost measured at full scale; its main tables at this CPU's declared cost, 4
    Table("study", H200 + "," + CPU_LOW_COSTS, "docs/figures/study_full_costs"),
    Table("study", D + "study_full_3seeds_adam_ad_cost16_cpu.csv.gz", "docs/figures/study_full_adam_ad_cost16_cpu",
          baseline=H200, gradient_cost=16.0),
    Table("sensitivity", D + "sensitivity_quick_10seeds_cpu.csv.gz", "docs/figures/sensitivity_quick_10seeds"),
    Table("sensitivity", D + "sensitivity_quick_10seeds_tuned_cpu.csv.gz", "docs/figures/sensitivity_quick_10seeds_tuned"),
)
TUNED_SETTINGS = "docs/data/tuned_quick"  # its tuning.md: the summary of the tuned-settings files


@dataclasses.dataclass
class ResultsArgs:
    only: str | None = option(None, "remake only the tables whose output folder contains this text")


def run_results(args: ResultsArgs, log=print) -> int:
    from .paper_points import PaperPointsArgs, run_paper_points
    from .sensitivity import SensitivityArgs, run_sensitivity
    from .study import StudyArgs, run_study
    from .tune import summary_markdown

    chosen = [t for t in TABLES if args.only is None or args.only in t.out]
    if not chosen and (args.only is None or args.only not in TUNED_SETTINGS):
        raise ValueError(f"only={args.only!r} matches no output folder; folders: {sorted({t.out for t in TABLES})}")
    for table in chosen:
        if table.command == "study":
            run_study(StudyArgs(data=table.data, baseline=table.baseline, gradient_cost=table.gradient_cost,
                                out=table.out), log=log)
        elif table.command == "sensitivity":
            run_sensitivity(SensitivityArgs(data=table.data, out=table.out), log=log)
        else:
            run_paper_points(PaperPointsArgs(data=table.data, gradient_cost=table.gradient_cost, out=table.out), log=log)
        log(f"wrote {table.out} ({table.command})")
    if args.only is None or args.only in TUNED_SETTINGS:
        atomic_write_text(Path(TUNED_SETTINGS) / "tuning.md", summary_markdown(TUNED_SETTINGS))
        log(f"wrote {TUNED_SETTINGS}/tuning.md")
    return 0
