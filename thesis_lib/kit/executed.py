"""Executed notebooks as a reader wants them: each progress bar one line, no stray results.

The kit's long loops show plain-text tqdm bars (``tqdm``, not ``tqdm.auto``). tqdm redraws a
bar by writing ``"\\r"`` and the bar again; a bar left on screen (``leave=True``) ends with
``"\\n"``, one cleared at the end (``leave=False``: the GA's, the fit's, the episode's)
ends by overwriting itself with spaces; bars open at the same time take a row each and move
between them with ``"\\n"`` and cursor-up (``ESC[A``). In a notebook each redraw arrives as
its own stream output, so a thesis-budget run of notebook 01 stored thousands of outputs,
one a redraw. The terminal (``papermill --log-output``) still shows the bars live;
:func:`settle_notebook_file` rewrites the saved notebook after papermill ends (or fails,
:func:`thesis_lib.kit.notebooks.run_notebook`), and :func:`thesis_lib.kit.pages.notebook_page`
does the same for a page.

Decisions (:func:`settled_progress`):

* Adjacent stream outputs of the same stream (stdout or stderr) of a cell are joined first,
  as JupyterLab shows them; streams with other outputs between them stay apart.
* A line's redraws are replaced by the last one (tqdm pads a redraw to the length of the
  one before, so this is what a terminal shows), its trailing padding dropped.
* A bar a redraw of spaces cleared is kept at its last drawn state, not blanked as a
  terminal would: a ``leave=False`` bar's final line (e.g. a GA run's best fitness at its
  last generation) is the record of that run. The next bar on the same row starts a line of
  its own, so every bar keeps exactly one line, its final state.
* Text without ``"\\r"`` or cursor-up is left exactly as it is.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

_CONTROL = re.compile(r"\r|\n|\x1b\[(\d*)A")
_CURSOR_UP = re.compile(r"\x1b\[\d*A")


@dataclass
class _Row:
    """One terminal row: the bars finished on it (``done``) and what it shows now."""

    done: list[str] = field(default_factory=list)
    text: str = ""
    redrawn: bool = False
    cleared: bool = False

    def overwrite(self, text: str) -> None:
        if not text.strip():  # a bar clearing itself (leave=False), or padding
            self.cleared = self.cleared or bool(self.text.strip())
            return
        self._start_new_if_cleared()
        self.text, self.redrawn = text, True

    def append(self, text: str) -> None:
        self._start_new_if_cleared()
        self.text += text

    def _start_new_if_cleared(self) -> None:
        if self.cleared:
            self.done.append(self.text)
            self.text, self.cleared = "", False

    def lines(self) -> list[str]:
        shown = [*self.done, self.text]
        return [line.rstrip() for line in shown] if self.redrawn else shown


def settled_progress(text: str) -> str:
    """Stream text with each progress bar as one line, its final state (the module's
    decisions); text without carriage returns or cursor moves is returned unchanged."""
    if "\r" not in text and not _CURSOR_UP.search(text):
        return text
    rows, row, overwrite, start = [_Row()], 0, False, 0
    for control in _CONTROL.finditer(text):
        chunk = text[start : control.start()]
        start = control.end()
        if chunk:
            (rows[row].overwrite if overwrite else rows[row].append)(chunk)
            overwrite = False
        if control.group() == "\r":
            overwrite = True
        elif control.group() == "\n":
            row += 1
            overwrite = row < len(rows)  # back on a row already written: column 0
            if row == len(rows):
                rows.append(_Row())
        else:
            row, overwrite = max(0, row - int(control.group(1) or 1)), False
    if text[start:]:
        (rows[row].overwrite if overwrite else rows[row].append)(text[start:])
    return "\n".join(line for r in rows for line in r.lines())


def settled_outputs(outputs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A cell's outputs with adjacent same-stream outputs joined and settled
    (:func:`settled_progress`); every other output is kept as it is, in its place."""
    kept: list[dict[str, Any]] = []
    for output in outputs:
        previous = kept[-1] if kept else None
        if (
            output.get("output_type") == "stream"
            and previous is not None
            and previous.get("output_type") == "stream"
            and previous.get("name") == output.get("name")
        ):
            previous["text"] = _text(previous["text"]) + _text(output["text"])
        else:
            kept.append(output)
    for output in kept:
        if output.get("output_type") == "stream":
            output["text"] = settled_progress(_text(output["text"]))
    return kept


def _text(value: str | list[str]) -> str:
    return "".join(value) if isinstance(value, list) else value


def settle_notebook(notebook: Any) -> int:
    """Settle every code cell's outputs of a notebook (an ``nbformat`` node, in place);
    returns how many outputs the joining removed."""
    removed = 0
    for cell in notebook.cells:
        if cell.get("cell_type") == "code" and cell.get("outputs"):
            before = len(cell.outputs)
            cell.outputs = settled_outputs(cell.outputs)
            removed += before - len(cell.outputs)
    return removed


def settle_notebook_file(path: str | Path) -> int:
    """:func:`settle_notebook` on a saved notebook, rewritten only when something changed;
    returns how many outputs were removed."""
    import nbformat

    notebook = nbformat.read(path, as_version=4)
    before = nbformat.writes(notebook)
    removed = settle_notebook(notebook)
    if nbformat.writes(notebook) != before:
        nbformat.write(notebook, path)
    return removed


STRAY_RESULTS = ("True", "False", "None")
"""A cell whose last line is an expression shows its value as ``Out:``; a bare bool or None
there is a check's return value or a function's that the cell did not mean to show."""


def stray_results(notebook: Any) -> list[tuple[int, str]]:
    """The ``(cell index, value)`` of each ``execute_result`` of an executed notebook (an
    ``nbformat`` node) that shows only :data:`STRAY_RESULTS`."""
    found = []
    for index, cell in enumerate(notebook.cells):
        for output in cell.get("outputs", []):
            if output.get("output_type") != "execute_result":
                continue
            shown = _text(output.get("data", {}).get("text/plain", "")).strip()
            if shown in STRAY_RESULTS and set(output.get("data", {})) == {"text/plain"}:
                found.append((index, shown))
    return found
