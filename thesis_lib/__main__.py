"""Command line.

* ``python -m thesis_lib reproduce --budget quick|thesis [--scheduler ADDRESS]`` runs the notebooks;
* ``python -m thesis_lib make-reference results/thesis`` turns a finished thesis-budget run
  into the committed reference ``data/reference/thesis`` (:mod:`thesis_lib.kit.reference`);
* ``python -m thesis_lib compare RUN REFERENCE`` writes RUN's report compared with another
  run folder of the same budget and seed (another CPU, another dispatch level), item by item;
* ``python -m thesis_lib measure-tolerances RUN RUN ... --out data/tolerances/quick.json``
  measures the tolerance table from runs with other seeds or dispatch levels.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from thesis_lib.experiments.budgets import BUDGET_NAMES
from thesis_lib.kit.compare import measure_tolerances
from thesis_lib.kit.notebooks import NotebookFailed, discover, run_notebooks
from thesis_lib.kit.reference import make_reference
from thesis_lib.kit.report import write_report
from thesis_lib.paths import REFERENCE_DIR, RESULTS_ROOT


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m thesis_lib")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="execute every notebook in order with papermill")
    rep.add_argument("--budget", choices=BUDGET_NAMES, default="quick")
    rep.add_argument("--seed", type=int, default=0)
    rep.add_argument("--results", default=str(RESULTS_ROOT), help="results root folder")
    rep.add_argument("--timeout", type=float, default=None, help="per-notebook limit in seconds")
    rep.add_argument(
        "--only",
        nargs="*",
        default=None,
        help="run only notebooks whose name starts with one of these prefixes",
    )
    rep.add_argument(
        "--scheduler",
        default=None,
        help="Dask cluster for notebooks 01-03: 'local' (a LocalCluster, one worker per core) "
        "or a scheduler address such as tcp://host:8786 (default: no Dask)",
    )
    rep.add_argument(
        "--log-output",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="stream cell output (default: on for the thesis budget)",
    )
    ref = sub.add_parser(
        "make-reference", help="copy a finished thesis-budget run into data/reference/thesis"
    )
    ref.add_argument("run", help="the run folder, e.g. results/thesis")
    ref.add_argument("--out", default=None, help="default: data/reference/thesis")
    ref.add_argument("--note", default="", help="how the run was made (kept in run_metadata.json)")
    cmp = sub.add_parser("compare", help="write RUN's report compared with another run folder")
    cmp.add_argument("run", help="a run folder, e.g. results/quick")
    cmp.add_argument("reference", help="the run folder to compare with")
    tol = sub.add_parser("measure-tolerances", help="measure a tolerance table from several runs")
    tol.add_argument("runs", nargs="+", help="finished run folders of one budget")
    tol.add_argument("--out", required=True, help="e.g. data/tolerances/quick.json")
    tol.add_argument("--note", default="", help="how the runs were made")
    args = parser.parse_args(argv)
    if args.command == "compare":
        return _compare(args.run, args.reference)
    if args.command == "measure-tolerances":
        table = measure_tolerances(args.runs, args.note)
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(table, indent=1) + "\n")
        print(f"{len(table['items'])} items measured: {table['how']} -> {args.out}")
        return 0
    if args.command == "make-reference":
        files = make_reference(args.run, args.out or REFERENCE_DIR, args.note)
        size = sum(f.stat().st_size for f in files)
        print(f"{len(files)} files, {size / 1e6:.1f} MB in {files[0].parent}")
        return 0

    notebooks = discover()
    if args.only:
        notebooks = [n for n in notebooks if any(n.name.startswith(p) for p in args.only)]
    log_output = args.budget == "thesis" if args.log_output is None else args.log_output
    try:
        run_notebooks(
            args.budget,
            args.seed,
            args.results,
            notebooks,
            args.timeout,
            log_output,
            scheduler=args.scheduler,
        )
    except NotebookFailed as exc:
        print(f"\nFAILED: {exc}", file=sys.stderr)
        return 1
    return 0


def _compare(run: str, other: str) -> int:
    """Write ``run``'s REPORT against ``other`` and print each item's match; exit 1 if any
    item differs or its verdict does not agree."""

    md_path, _, items = write_report(run, reference_dir=other)
    bad = 0
    for item in items:
        if item.match is None:
            print(f"{item.item.key}: not compared ({other} holds no run)")
            bad += 1
            continue
        print(f"{item.item.key}: {item.match}")
        bad += item.match.label == "differs" or item.match.verdicts_agree is False
    print(f"Report: {md_path}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
