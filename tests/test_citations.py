"""The kit cites only files a user who clones it has.

Notebooks, docstrings, comments and READMEs point to documents (``*.md``) and to
files in the kit's own folders (``thesis_lib/...``, ``data/...``). Every such
reference must name a file or folder in the repository; a user never has the
developers' notes folder beside their clone (:data:`DEVELOPERS_FOLDER`). Files the kit
generates when it runs (``REPORT.md`` and everything under ``results/``) are not
in the repository and are allowed.
"""

import json
import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DEVELOPERS_FOLDER = "../" + "shared"
"""The developers' notes beside a clone; spelled in two parts so this file cites nothing."""
GENERATED = {"REPORT.md"}
"""Documents the kit writes when it runs (``thesis_lib.kit.report``)."""

_SUFFIXES = "md|py|ipynb|toml|json|csv|npz|txt|png|gif|html|yaml|yml|cfg|zip"
_PATH = re.compile(rf"(?<![\w/.<>-])((?:\.\./|[\w.-]+/)*[\w.-]*[\w-]\.(?:{_SUFFIXES}))(?![\w/])")
_DIR_PATH = re.compile(
    r"(?<![\w/.-])((?:notebooks|thesis_lib|environment|data|tests|benchmarks)/[\w./-]*)"
)


def _tracked() -> list[str]:
    listed = subprocess.run(
        ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=False
    )
    if listed.returncode != 0:
        pytest.skip(f"not a git checkout: {listed.stderr.strip()}")
    return listed.stdout.split()


def _text(path: Path) -> str:
    text = path.read_text(errors="replace")
    if path.suffix == ".ipynb":
        return "\n".join("".join(c["source"]) for c in json.loads(text)["cells"])
    return text


def _exists(ref: str, citing: Path) -> bool:
    ref = ref.rstrip("/.")
    return any((base / ref).exists() for base in (REPO, citing.parent, REPO / "notebooks")) or any(
        ch in ref for ch in "*<>{}"
    )


def broken_citations() -> list[str]:
    files = _tracked()
    names = {Path(f).name for f in files}
    found = []
    for name in files:
        path = REPO / name
        if path.suffix not in (".py", ".md", ".ipynb", ".toml") and path.name != "Makefile":
            continue
        if path == Path(__file__):  # its own examples of broken references
            continue
        text = _text(path)
        if DEVELOPERS_FOLDER in text:
            found.append(f"{name}: cites {DEVELOPERS_FOLDER}, which users do not have")
        for match in _PATH.finditer(text):
            ref = match.group(1)
            if not ref.endswith(".md") or Path(ref).name in GENERATED:
                continue
            if not (_exists(ref, path) or ("/" not in ref and ref in names)):
                found.append(f"{name}: cites {ref}, which is not in the repository")
        for match in _DIR_PATH.finditer(text):
            if not _exists(match.group(1), path):
                found.append(f"{name}: cites {match.group(1)}, which is not in the repository")
    return sorted(set(found))


def test_every_cited_document_and_kit_path_exists():
    broken = broken_citations()
    assert not broken, "references to files a user does not have:\n" + "\n".join(broken)


def test_the_check_finds_a_missing_document():
    missing = "DEVELOPER" + "_NOTES.md"
    assert _PATH.search(f"see {missing}, section 2").group(1) == missing
    assert _DIR_PATH.search("in `thesis_lib/nowhere.py`").group(1) == "thesis_lib/nowhere.py"
    assert not _exists("thesis_lib/nowhere.py", REPO / "README.md")
    assert _exists("thesis_lib/rcnfq/fit.py", REPO / "README.md")
