"""The kit's pages as a browser shows them: headless Chromium, offline.

``make browser`` installs Debian's ``chromium``. :func:`rendered_dom` loads a page and
returns the DOM after rendering; :func:`screenshot` saves a picture of it;
:func:`page_problems` reads a rendered DOM for what a reader should never see: LaTeX left
as text (the pages write equations as MathML, :mod:`thesis_lib.kit.mathml`).

Every call starts Chromium with a new, empty profile and the flags of :data:`FLAGS` (no
network services, no first-run work), in a process group that is killed when the call runs
over its time limit.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path

INSTALL = "make browser (as root: apt-get update && apt-get install -y chromium)"
"""How to install what :func:`chromium` looks for."""

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
)
"""Chromium's flags for a page on disk, on a machine without a network (as root, so no
sandbox)."""


def chromium() -> str | None:
    """The Chromium executable (``chromium`` on the PATH, or Debian's /usr/bin/chromium)."""
    found = shutil.which("chromium") or shutil.which("chromium-browser")
    if found is None and Path("/usr/bin/chromium").exists():
        found = "/usr/bin/chromium"
    return found


def _run(page: Path, options: list[str], timeout_s: float, anchor: str = "") -> str:
    binary = chromium()
    if binary is None:
        raise FileNotFoundError(f"Chromium is not installed; {INSTALL}")
    with tempfile.TemporaryDirectory(prefix="chromium-profile-") as profile:
        url = page.as_uri() + (f"#{anchor}" if anchor else "")
        command = [binary, *FLAGS, f"--user-data-dir={profile}", *options, url]
        proc = subprocess.Popen(
            command,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
            raise TimeoutError(f"Chromium took over {timeout_s:.0f} s on {page}") from None
    if proc.returncode != 0:
        raise RuntimeError(f"Chromium failed on {page} (exit {proc.returncode}):\n{err[-2000:]}")
    return out


def rendered_dom(page: str | Path, timeout_s: float = 180) -> str:
    """The DOM of a page on disk after Chromium rendered it (``--dump-dom``)."""
    return _run(Path(page).resolve(), ["--dump-dom"], timeout_s)


def screenshot(
    page: str | Path,
    png: str | Path,
    size: tuple[int, int] = (1200, 1600),
    anchor: str = "",
    timeout_s: float = 180,
) -> Path:
    """A PNG of ``size`` (width, height in pixels) of a page on disk: its top, or with
    ``anchor`` (an element's id, e.g. a heading's) the window scrolled to that element."""
    png = Path(png).resolve()
    options = [f"--screenshot={png}", f"--window-size={size[0]},{size[1]}"]
    _run(Path(page).resolve(), options, timeout_s, anchor)
    if not png.exists():
        raise RuntimeError(f"Chromium wrote no screenshot of {page} to {png}")
    return png


@dataclass
class RenderedPage:
    """What a reader sees of a rendered page: its visible text (``text``), that text outside
    code and preformatted blocks (``prose``: markdown, headings, tables), how many
    ``<math>`` elements it has and how many equations were left as code."""

    text: str = ""
    prose: str = ""
    math_elements: int = 0
    unconverted_math: int = 0


class _Reader(HTMLParser):
    HIDDEN = frozenset({"head", "style", "script", "title", "template"})
    CODE = frozenset({"pre", "code", "samp", "kbd"})

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.page, self.hidden, self.code = RenderedPage(), 0, 0
        self.text: list[str] = []
        self.prose: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.hidden += tag in self.HIDDEN
        self.code += tag in self.CODE
        self.page.math_elements += tag == "math"
        self.page.unconverted_math += ("class", "unconverted-math") in attrs

    def handle_endtag(self, tag: str) -> None:
        self.hidden -= tag in self.HIDDEN and self.hidden > 0
        self.code -= tag in self.CODE and self.code > 0

    def handle_data(self, data: str) -> None:
        if self.hidden:
            return
        self.text.append(data)
        if not self.code:
            self.prose.append(data)


def read_rendered(dom: str) -> RenderedPage:
    """A rendered DOM (:func:`rendered_dom`) as a :class:`RenderedPage`."""
    reader = _Reader()
    reader.feed(dom)
    reader.close()
    page = reader.page
    page.text, page.prose = "".join(reader.text), "".join(reader.prose)
    return page


_RAW_INLINE = re.compile(r"(?<!\$)\$(?!\$)[^$\n]*\\[A-Za-z]+[^$\n]*(?<!\$)\$(?!\$)")


def page_problems(page: RenderedPage, expects_math: bool) -> list[str]:
    """What is wrong with a rendered page: ``$$`` or inline LaTeX (``$…\\command…$``) in the
    visible text outside code and outputs (a code cell or a printed line may hold a ``$``), an
    equation left as code, or (``expects_math``: its source has equations) no ``<math>``."""
    problems = [
        f"raw $$ in the visible text: {line.strip()[:120]!r}"
        for line in page.prose.splitlines()
        if "$$" in line
    ]
    problems += [f"raw inline LaTeX: {m!r}" for m in _RAW_INLINE.findall(page.prose)]
    if page.unconverted_math:
        problems.append(f"{page.unconverted_math} equation(s) left as code (unconverted-math)")
    if expects_math and page.math_elements == 0:
        problems.append("its markdown has equations, but the page has no <math> element")
    return problems
