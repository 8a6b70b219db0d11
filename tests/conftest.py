"""Suite-wide order: the longest work first, so that `make test`'s workers finish together.

The quick run of the four notebooks (tests/test_notebooks.py) is one unit of several
minutes on one xdist worker; started last, it would leave the other worker idle.
"""

from __future__ import annotations


def pytest_collection_modifyitems(items) -> None:
    def first(item) -> int:
        marks = [m.args[0] for m in item.iter_markers("xdist_group") if m.args]
        return 0 if "quick_notebook_run" in marks else 1

    items.sort(key=first)  # stable: the rest keep their order
