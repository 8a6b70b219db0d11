"""The executed notebooks as self-contained HTML pages whose equations show offline.

:func:`notebook_page` writes an executed notebook as one HTML page (nbconvert's ``basic``
template, images embedded, progress bars settled by :mod:`thesis_lib.kit.executed`), its
markdown's LaTeX written as MathML (:mod:`thesis_lib.kit.mathml`), so the page needs no
script and no network. The kit's reference keeps its executed notebooks as such pages
(:mod:`thesis_lib.kit.reference`).

Which ``$`` opens an equation in markdown is decided by the parser nbconvert uses for its own
pages (``$`` inside code spans and code blocks, and an escaped ``\\$``, stay text), with
inline ``$…$`` by :data:`thesis_lib.kit.mathml.INLINE_MATH` (so "$5 to $10" stays text).
:func:`unconvertible_math` lists the equations of a notebook the converter cannot read, before
it runs.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import ClassVar

import nbformat
from jinja2 import pass_context
from nbconvert import HTMLExporter
from nbconvert.filters.markdown_mistune import IPythonRenderer, MarkdownWithMath, MathInlineParser

from thesis_lib.kit.executed import settle_notebook
from thesis_lib.kit.mathml import INLINE_MATH, UnconvertedMath, first_line, math_html


class _InlineParser(MathInlineParser):
    """nbconvert's inline math parser, with :data:`INLINE_MATH` as the ``$…$`` rule."""

    SPECIFICATION: ClassVar[dict[str, str]] = {
        **MathInlineParser.SPECIFICATION,
        "inline_math_tex": f"(?s:{INLINE_MATH})",
    }


class _MathMLRenderer(IPythonRenderer):
    """nbconvert's markdown renderer, writing equations as MathML (:func:`math_html`) and
    keeping each equation's LaTeX in :attr:`found`."""

    def __init__(self, problems: list[UnconvertedMath], where: str, **options) -> None:
        super().__init__(**options)
        self.problems, self.where, self.found = problems, where, []

    def _math(self, latex: str, display: bool) -> str:
        self.found.append(latex)
        return math_html(latex, display, self.problems, self.where)

    def block_math(self, body: str) -> str:
        return self._math(body, True)

    def inline_math(self, body: str) -> str:
        return self._math(body, False)

    def latex_environment(self, name: str, body: str) -> str:
        return self._math(f"\\begin{{{name}}}{body}\\end{{{name}}}", True)


def _render(source: str, problems: list[UnconvertedMath], **options) -> tuple[str, list[str]]:
    """The HTML of a markdown text and the LaTeX of each equation in it."""
    renderer = _MathMLRenderer(problems, first_line(source), escape=False, **options)
    parser = MarkdownWithMath(renderer=renderer, inline=_InlineParser(hard_wrap=False))
    return parser.render(source), renderer.found


def markdown_html(source: str, problems: list[UnconvertedMath], **options) -> str:
    """A markdown cell as HTML, its equations as MathML; ``options`` go to nbconvert's
    renderer (anchor links, attachments)."""
    return _render(source, problems, **options)[0]


def markdown_math(source: str) -> list[str]:
    """The equations (LaTeX, without dollars) a markdown text holds, as the pages read it."""
    return _render(source, [])[1]


class MathMLExporter(HTMLExporter):
    """nbconvert's HTML exporter with the markdown cells' equations as MathML; the equations
    it could not convert are in :attr:`unconverted` after an export."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.unconverted: list[UnconvertedMath] = []

    @pass_context
    def markdown2html(self, context, source: str) -> str:
        # the options of nbconvert's own markdown2html, which this replaces
        cell = context.get("cell", {})
        return markdown_html(
            source,
            self.unconverted,
            attachments=cell.get("attachments", {}),
            embed_images=self.embed_images,
            path=context.get("resources", {}).get("metadata", {}).get("path", ""),
            anchor_link_text=self.anchor_link_text,
            exclude_anchor_links=self.exclude_anchor_links,
            **self.lexer_options,
        )


def unconvertible_math(notebook: str | Path) -> list[UnconvertedMath]:
    """The equations of a notebook's markdown cells that would stay LaTeX on its page."""
    problems: list[UnconvertedMath] = []
    for cell in nbformat.read(notebook, as_version=4).cells:
        if cell.cell_type == "markdown":
            markdown_html(cell.source, problems)
    return problems


_PAGE_STYLE = (
    "body{font-family:sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#1f2328}"
    "pre{background:#f6f8fa;padding:6px;overflow-x:auto}img{max-width:100%}"
    "table{border-collapse:collapse}td,th{border:1px solid #d0d7de;padding:2px 6px}"
    "math{font-size:1.1em}math[display=block]{margin:0.6em 0}"
    ".unconverted-math{color:#cf222e}"
)


def notebook_page(source: Path, target: Path) -> list[UnconvertedMath]:
    """An executed notebook as one self-contained HTML page (code, text and every output,
    images embedded), its progress bars settled (:func:`thesis_lib.kit.executed.settled_outputs`)
    and its equations as MathML (:mod:`thesis_lib.kit.mathml`), so the page shows them with
    no script and no network.

    The reference keeps executed notebooks as pages, not ``.ipynb`` files: the kit's
    notebooks are committed without outputs, and a page opens in any browser. Returns the
    equations left as LaTeX (the converter could not read them; each is also printed).
    """
    notebook = nbformat.read(source, as_version=4)
    settle_notebook(notebook)
    for cell in notebook.cells:
        for output in cell.get("outputs", []):
            gif = output.get("data", {}).pop("image/gif", None)
            if gif is not None:  # nbconvert drops GIFs; keep the animation as an <img>
                output["data"]["text/html"] = f"<img src='data:image/gif;base64,{gif}'>"
    exporter = MathMLExporter(template_name="basic")
    body, _ = exporter.from_notebook_node(notebook)
    target.write_text(
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{source.name}</title>"
        f"<style>{_PAGE_STYLE}</style></head><body>\n{body}\n</body></html>\n"
    )
    for problem in exporter.unconverted:
        print(f"{target.name}: {problem}", file=sys.stderr)
    return exporter.unconverted
