"""The tuned-settings file: one solver's options as `codesign tune` chose them, which
`codesign reproduce --tuned FILE` and `codesign sweep --tuned FILE,...` read.

    {"format": "diffcodesign tuned settings 1", "solver": "ga", "complete": true,
     "options": {...}, "default_options": {...}, "tuning": {...}, "trials": [...], "environment": {...}}

``options`` are the solver's keyword options (population size included); ``tuning`` records how
they were chosen (library, sampler, trials, targets, budget per trial, the score); ``trials``
every trial's options and score, trial 0 being the defaults.
"""

from __future__ import annotations

import json
from pathlib import Path

import solvers

FORMAT = "diffcodesign tuned settings 1"


def read_tuned(path) -> dict:
    """The whole record of a tuned-settings file (ValueError naming a file that is not one)."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise ValueError(f"tuned settings {path}: not a readable JSON file ({error})") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise ValueError(f"tuned settings {path}: not a tuned-settings file (its 'format' must be {FORMAT!r}; "
                         f"write one with codesign tune)")
    if not isinstance(record.get("options"), dict) or not isinstance(record.get("solver"), str):
        raise ValueError(f"tuned settings {path}: needs 'solver' (a name) and 'options' (an object)")
    return record


def load_tuned(path, solver: str) -> dict:
    """The options a complete tuned-settings file holds for `solver`, checked against that solver's
    options; ValueError for a file tuned for another solver or not finished."""
    record = read_tuned(path)
    if record["solver"] != solver:
        raise ValueError(f"tuned settings {path} are for solver {record['solver']!r}, not {solver!r}")
    if not record.get("complete", False):
        done, wanted = len(record.get("trials", [])), record.get("tuning", {}).get("trials", "?")
        raise ValueError(f"tuned settings {path} hold {done} of {wanted} trials: finish them with the command "
                         f"that wrote the file (codesign tune resumes)")
    solvers.get_solver(solver).check_options(record["options"])
    return dict(record["options"])


def tuned_files(paths, names) -> dict[str, str]:
    """solver -> the complete file of its settings, one for each solver in `names` (ValueError for a
    file of a solver not among them, two files for one solver, or a solver without a file)."""
    by_solver = {}
    for path in paths:
        solver = read_tuned(path)["solver"]
        if solver not in names:
            raise ValueError(f"tuned settings {path} are for solver {solver!r}, which is not among {list(names)}")
        if solver in by_solver:
            raise ValueError(f"two tuned-settings files for solver {solver!r}: {by_solver[solver]} and {path}")
        load_tuned(path, solver)
        by_solver[solver] = str(path)
    missing = [s for s in names if s not in by_solver]
    if missing:
        raise ValueError(f"no tuned settings for {missing}: give one file for each solver (or none, for the defaults)")
    return by_solver
