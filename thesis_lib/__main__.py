"""Command line.

* ``python -m thesis_lib reproduce --budget quick|thesis [--scheduler ADDRESS]`` runs the notebooks;
* ``python -m thesis_lib make-reference results/thesis`` turns a finished thesis-budget run
  into the committed reference ``data/reference/thesis`` (:mod:`thesis_lib.reference`).
"""

from __future__ import annotations

import argparse
import sys

from thesis_lib.notebooks import BUDGETS, RESULTS_ROOT, NotebookFailed, discover, run_notebooks


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m thesis_lib")
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser("reproduce", help="execute every notebook in order with papermill")
    rep.add_argument("--budget", choices=BUDGETS, default="quick")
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
    args = parser.parse_args(argv)
    if args.command == "make-reference":
        from thesis_lib.reference import REFERENCE_DIR, make_reference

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


if __name__ == "__main__":
    sys.exit(main())
