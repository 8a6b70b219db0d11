"""Equations on the kit's pages without a network: LaTeX written as MathML.

The notebooks' markdown writes equations as LaTeX between ``$…$`` (inline) and ``$$…$$``
(display), as JupyterLab shows them with MathJax. The kit's self-contained pages (the
executed notebooks' HTML pages, :mod:`thesis_lib.kit.pages`, and ``REPORT.html``,
:mod:`thesis_lib.kit.report`) load no script, so each equation is converted to MathML when
the page is written (``latex2mathml``), which browsers render natively.

Decisions:

* Inline ``$…$`` follows Pandoc's rule (:data:`INLINE_MATH`), so currency such as
  "$5 to $10" stays text. In markdown, nbconvert's parser decides the rest
  (:mod:`thesis_lib.kit.pages`: code spans, code blocks and an escaped ``\\$`` stay text).
* An equation the converter cannot read (a syntax error, or a command it does not know,
  which it would otherwise print as ``\\name`` inside the formula) does not stop the page: it
  stays visible as code between its dollars (:func:`math_html`), and is listed as an
  :class:`UnconvertedMath`.
* ``\\arg`` (:data:`OPERATOR_NAMES`) is read as ``\\operatorname{arg}``, and a display
  equation sets the subscript of ``\\max`` and its kin underneath (:data:`LIMIT_OPERATORS`).

This module needs only ``latex2mathml``; the report imports it, and so do the notebooks
that show their items' table.
"""

from __future__ import annotations

import html
import re
from dataclasses import dataclass
from xml.etree import ElementTree

from latex2mathml.converter import convert

INLINE_MATH = r"(?<![$\\])\$(?=[^\s$])(?P<math_inline_tex>(?:\\\$|[^$])+?)(?<=[^\s\\])\$(?!\d)"
"""An inline ``$…$`` equation: not empty, no space just inside either dollar, no digit just
after the closing one (so "$5 to $10" is text), and no ``\\$`` as a delimiter."""

DISPLAY_MATH = r"(?<!\\)\$\$(?P<display>.+?)(?<!\\)\$\$"
"""A display ``$$…$$`` equation (as nbconvert reads it)."""

MATHML_NAMESPACE = "http://www.w3.org/1998/Math/MathML"
_TEXT_MATH = re.compile(f"{DISPLAY_MATH}|{INLINE_MATH}", re.DOTALL)
_UNKNOWN_COMMAND = re.compile(r"\\[A-Za-z]+")

OPERATOR_NAMES = ("arg",)
"""LaTeX's standard operator names that latex2mathml 3.81.1 does not know (of the 32 of
LaTeX's log-like functions, only ``\\arg``); each is read as ``\\operatorname{name}``, which
it knows, so ``\\arg\\max_a`` shows as "arg max" with the ``a`` under "max"."""

_OPERATOR = re.compile(rf"\\({'|'.join(OPERATOR_NAMES)})(?![A-Za-z])")


@dataclass(frozen=True)
class UnconvertedMath:
    """An equation left as LaTeX on a page: its source, why, and where it was."""

    latex: str
    reason: str
    where: str = ""

    def __str__(self) -> str:
        where = f" in {self.where!r}" if self.where else ""
        return f"cannot convert ${self.latex}${where}: {self.reason}"


class MathConversionError(ValueError):
    """``latex2mathml`` could not turn an equation into MathML."""


def latex_to_mathml(latex: str, display: bool = False) -> str:
    """One LaTeX equation as a ``<math>`` element (``display="block"`` for display math).

    Raises :class:`MathConversionError` when the converter fails, or when its output still
    holds a ``\\command`` (a command it does not know, which it would show verbatim).
    """
    try:
        known = _OPERATOR.sub(r"\\operatorname{\1}", latex.strip())
        mathml = convert(known, display="block" if display else "inline")
    except Exception as exc:  # latex2mathml raises many types (its own, IndexError, StopIteration)
        raise MathConversionError(f"latex2mathml failed: {type(exc).__name__} {exc}") from exc
    unknown = sorted(set(_UNKNOWN_COMMAND.findall(mathml)))
    if unknown:
        raise MathConversionError(f"latex2mathml does not know {', '.join(unknown)}")
    return _limits_underneath(mathml) if display else mathml


LIMIT_OPERATORS = ("max", "min", "sup", "inf", "lim")
"""Operators whose subscript a display equation sets underneath (``\\max_{a'}`` with ``a'``
under "max", as in print), besides those latex2mathml marks ``movablelimits``: it writes
them all as ``<msub>`` (beside, as inline) in both modes, which Chromium keeps beside; it
sets limits underneath itself only for big operators such as ``\\sum``."""


def _limits_underneath(mathml: str) -> str:
    ElementTree.register_namespace("", MATHML_NAMESPACE)
    root = ElementTree.fromstring(mathml)
    changed = False
    for element in root.iter(f"{{{MATHML_NAMESPACE}}}msub"):
        base = element[0] if len(element) else None
        limits = base is not None and base.tag.endswith("}mo")
        if limits and (base.text in LIMIT_OPERATORS or base.get("movablelimits") == "true"):
            element.tag, changed = f"{{{MATHML_NAMESPACE}}}munder", True
    return ElementTree.tostring(root, encoding="unicode") if changed else mathml


def math_html(latex: str, display: bool, problems: list[UnconvertedMath], where: str = "") -> str:
    """``latex`` as MathML; when it cannot be converted, as visible code between its dollars,
    with the reason appended to ``problems``."""
    try:
        return latex_to_mathml(latex, display)
    except MathConversionError as exc:
        problems.append(UnconvertedMath(latex, str(exc), where))
        dollars = "$$" if display else "$"
        return (
            f"<code class='unconverted-math' title='{html.escape(str(exc))}'>"
            f"{html.escape(dollars + latex + dollars)}</code>"
        )


def text_with_math(text: str, problems: list[UnconvertedMath] | None = None) -> str:
    """Plain ``text`` as HTML: escaped, with its ``$$…$$`` and ``$…$`` equations as MathML
    (for the report's captions and verdicts, which are not markdown)."""
    problems = [] if problems is None else problems
    parts, start = [], 0
    for match in _TEXT_MATH.finditer(text):
        parts.append(html.escape(text[start : match.start()]))
        display = match.group("display") is not None
        latex = match.group("display") if display else match.group("math_inline_tex")
        parts.append(math_html(latex, display, problems, where=first_line(text)))
        start = match.end()
    parts.append(html.escape(text[start:]))
    return "".join(parts)


def first_line(text: str, limit: int = 60) -> str:
    """The first line of ``text``, cut to ``limit`` characters: where an equation was."""
    first = text.strip().splitlines()[0] if text.strip() else ""
    return first if len(first) <= limit else first[: limit - 1] + "…"
