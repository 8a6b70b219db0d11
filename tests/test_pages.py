"""The kit's pages show their equations offline, and executed copies keep one line per
progress bar (issue 28): the LaTeX-to-MathML conversion, the settling of tqdm's redraws and
the stray-result finder on small synthetic cases, every notebook's LaTeX against the
converter, and a small page in headless Chromium. The executed notebooks' own pages are
rendered by the quick-run test of tests/test_notebooks.py, which reuses its run."""

import io
import os
from glob import glob

import nbformat
import pytest
from tqdm import tqdm

from thesis_lib.kit import browser
from thesis_lib.kit.executed import settle_notebook, settled_progress, stray_results
from thesis_lib.kit.mathml import MathConversionError, latex_to_mathml, text_with_math
from thesis_lib.kit.pages import markdown_html, notebook_page, unconvertible_math
from thesis_lib.paths import NOTEBOOKS_DIR

BELLMAN = r"Q^*(s, a) = \mathbb{E}\big[r_{t+1} + \gamma \max_{a'} Q^*(s_{t+1}, a')\big]"


def test_latex_becomes_mathml_with_limits_underneath_in_display_equations():
    block = latex_to_mathml(BELLMAN, display=True)
    assert block.startswith("<math") and 'display="block"' in block
    assert "<munder><mo>max</mo>" in block and "\\" not in block
    inline = latex_to_mathml(r"G_t = r_{t+1} + \gamma G_{t+1}")
    assert 'display="inline"' in inline and "<msub>" in inline
    assert "<msub><mo>max</mo>" in latex_to_mathml(r"\max_a Q(s, a)")  # inline: beside
    assert "<mo>arg</mo><munder>" in latex_to_mathml(r"\arg\max_a Q", True)  # \arg it lacks


@pytest.mark.parametrize(
    "latex, why",
    [(r"\frac{1}{", "a syntax error"), (r"\E[G_t]", "a macro of one's own, shown as \\E")],
)
def test_latex_the_converter_cannot_read_raises(latex, why):
    with pytest.raises(MathConversionError):
        latex_to_mathml(latex)


def test_markdown_converts_equations_and_leaves_code_escapes_and_currency_alone():
    problems = []
    page = markdown_html(
        "The return $G_t$ and\n\n$$" + BELLMAN + "$$\n\n"
        "code `$x$` and `$$y$$`, escaped \\$3, and $5 to $10.\n\n```\n$$z$$\n```\n",
        problems,
    )
    assert page.count("<math") == 2 and page.count('display="block"') == 1
    assert "<code>$x$</code>" in page and "<code>$$y$$</code>" in page
    assert "escaped $3" in page and "$5 to $10." in page and "$$z$$" in page
    assert problems == []


def test_an_equation_the_converter_cannot_read_stays_visible_as_code_and_is_reported():
    problems = []
    page = markdown_html("### Head\n\nwell $x^2$, badly $\\frac{1}{$.", problems)
    assert page.count("<math") == 1
    assert "<code class='unconverted-math'" in page and "$\\frac{1}{$" in page
    assert [p.latex for p in problems] == ["\\frac{1}{"] and problems[0].where == "### Head"


def test_plain_text_is_escaped_around_its_equations():
    html = text_with_math("Figure 8.2: $\\alpha_{lr}$ <and> $$\\gamma^k$$, at $5 to $10")
    assert html.count("<math") == 2 and "&lt;and&gt;" in html and "$5 to $10" in html


NOTEBOOKS = sorted(
    glob(str(NOTEBOOKS_DIR / "*.ipynb")) + glob(str(NOTEBOOKS_DIR / "solutions/*.ipynb"))
)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[os.path.basename(p) for p in NOTEBOOKS])
def test_every_equation_of_the_kits_notebooks_converts(path):
    """Each notebook's LaTeX is read by the converter, so its page shows no raw LaTeX."""
    problems = unconvertible_math(path)
    assert not problems, "\n".join(map(str, problems))


def _tqdm_text(**bars) -> str:
    out = io.StringIO()
    for name, leave in bars.items():
        for _ in tqdm(range(4), file=out, desc=name, leave=leave, mininterval=0, ascii=True):
            pass
    return out.getvalue()


def test_each_progress_bar_settles_to_one_line_its_final_state():
    text = _tqdm_text(gen_a=False, gen_b=False, kept=True)  # two cleared bars, one left
    assert text.count("\r") > 12  # every redraw is in the stream
    lines = settled_progress(text).split("\n")
    assert [line.split(":")[0] for line in lines] == ["gen_a", "gen_b", "kept", ""]
    assert all("4/4" in line for line in lines[:3])  # each one's final state, not its first
    assert settled_progress(settled_progress(text)) == settled_progress(text)
    assert settled_progress("plain\ntext\n") == "plain\ntext\n"


def test_bars_open_together_keep_their_rows():
    out = io.StringIO()
    for _ in tqdm(range(2), file=out, desc="outer", mininterval=0, ascii=True):
        for _ in tqdm(range(3), file=out, desc="inner", leave=False, mininterval=0, ascii=True):
            pass
    lines = settled_progress(out.getvalue()).split("\n")
    assert lines[0].startswith("outer: 100%") and "2/2" in lines[0]
    assert [line[:5] for line in lines[1:]] == ["inner", "inner"]  # one per inner bar


def _executed(*outputs_per_cell):
    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_markdown_cell("# T\n\n$$\\gamma^k$$ and $Q^*$")]
    for outputs in outputs_per_cell:
        cell = nbformat.v4.new_code_cell("run()")
        cell.outputs = outputs
        nb.cells.append(cell)
    return nb


def _stream(name, text):
    return nbformat.v4.new_output("stream", name=name, text=text)


def test_a_cells_redraws_join_into_one_output_and_other_outputs_keep_their_place():
    redraws = [_stream("stderr", f"\rrun: {i}/3") for i in range(4)]
    figure = nbformat.v4.new_output("display_data", data={"text/plain": "<Figure>"})
    nb = _executed([*redraws, _stream("stdout", "done\n"), figure, _stream("stderr", "\rnext 1")])
    assert settle_notebook(nb) == 3
    outputs = nb.cells[1].outputs
    assert [o.get("name", o.output_type) for o in outputs] == [
        "stderr",
        "stdout",
        "display_data",
        "stderr",
    ]
    assert outputs[0].text == "run: 3/3" and outputs[3].text == "next 1"


def test_stray_results_are_bare_bools_and_nones_only():
    def result(text):
        return nbformat.v4.new_output(
            "execute_result", data={"text/plain": text}, execution_count=1
        )

    nb = _executed([result("False")], [result("0.93")], [result("None")], [result("True ")])
    assert stray_results(nb) == [(1, "False"), (3, "None"), (4, "True")]


def _need_chromium():
    if browser.chromium() is None:
        if os.environ.get("CI"):
            pytest.fail(f"CI renders the pages in headless Chromium: {browser.INSTALL}")
        pytest.skip(f"Chromium is not installed: {browser.INSTALL}")


def test_a_page_shows_its_equations_as_mathml_in_headless_chromium(tmp_path):
    _need_chromium()
    nb = _executed([_stream("stderr", "\rbar 1/2\rbar 2/2")])
    nbformat.write(nb, tmp_path / "09_x.ipynb")
    assert notebook_page(tmp_path / "09_x.ipynb", tmp_path / "09_x.html") == []
    page = browser.read_rendered(browser.rendered_dom(tmp_path / "09_x.html", timeout_s=120))
    assert page.math_elements == 2 and "bar 2/2" in page.text and "bar 1/2" not in page.text
    assert browser.page_problems(page, expects_math=True) == []
    # A page written without the conversion (raw "$$") is caught.
    raw = tmp_path / "raw.html"
    raw.write_text(
        "<html><body><p>$$\\gamma^k$$ and $Q^\\ast$</p><pre>$$ in code</pre></body></html>"
    )
    problems = browser.page_problems(browser.read_rendered(browser.rendered_dom(raw)), True)
    assert [p.split(":")[0] for p in problems] == [
        "raw $$ in the visible text",
        "raw inline LaTeX",
        "its markdown has equations, but the page has no <math> element",
    ]
