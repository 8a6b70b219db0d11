"""The report lists every registry item, embeds what was produced and flags the rest."""

import json

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
import pytest

from thesis_lib.artefacts import save_figure, save_table
from thesis_lib.registry import REGISTRY, item
from thesis_lib.report import write_report


def test_report_marks_produced_and_missing_items(tmp_path):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [1, 0])
    save_figure("Figure 7.2", fig, tmp_path, status="differs", verdict="Quick run: 3 generations.")
    plt.close(fig)
    table = pd.DataFrame({"episode": [1], "kit": [-0.4], "thesis": [-0.476]})
    save_table("Table 8.4", table, tmp_path, status="reproduced", verdict="Same order as thesis.")
    (tmp_path / "run_metadata.json").write_text(
        json.dumps(
            {
                "budget": "quick",
                "seed": 0,
                "cpu_count": 2,
                "cpu_model": "x",
                "platform": "p",
                "python": "3.11",
                "notebooks": {"01_cnn_compressor_evolution.ipynb": {"seconds": 1.0}},
            }
        )
    )
    md_path, html_path, items = write_report(tmp_path)
    assert len(items) == len(REGISTRY)
    produced = {i.item.key for i in items if i.produced}
    assert produced == {"Figure 7.2", "Table 8.4"}
    md = md_path.read_text()
    for key in REGISTRY:
        assert f"## {key}." in md, f"{key} silently omitted"
    assert md.count('<span style="color:red">**MISSING') == len(REGISTRY) - 2
    assert "Quick run: 3 generations." in md and "-0.476" in md
    page = html_path.read_text()
    assert "data:image/png;base64," in page  # self-contained
    assert page.count("color:#cf222e") >= len(REGISTRY) - 2
    assert "01_cnn_compressor_evolution.ipynb" in page and "torch" in page


def test_artefacts_need_a_known_key_a_status_and_a_verdict(tmp_path):
    with pytest.raises(KeyError, match="Figure 9.9"):
        item("Figure 9.9")
    frame = pd.DataFrame({"a": [1]})
    with pytest.raises(ValueError, match="status"):
        save_table("Table 8.4", frame, tmp_path, status="fine", verdict="x")
    with pytest.raises(ValueError, match="verdict"):
        save_table("Table 8.4", frame, tmp_path, status="differs", verdict=" ")
