"""``python -m thesis_lib.data``: the stand-in experience tuples are made elsewhere now.

``thesis_lib.data`` reads, writes and validates data; it knows no learner. The
generator of the stand-in dataset runs the RC-NFQ loop, so it lives with the
learner: ``python -m thesis_lib.chapter8 make-experience`` (same options).
"""

from __future__ import annotations

import sys

MOVED = (
    "the stand-in experience tuples are made by the learner's side now:\n"
    "  python -m thesis_lib.chapter8 make-experience "
)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args and args[0] == "make-experience":
        args = args[1:]
    print(MOVED + " ".join(args), file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
