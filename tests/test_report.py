"""The report lists every registry item, embeds what was produced and flags the rest."""

import json
import math

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import pandas as pd
import pytest

from thesis_lib.kit import compare
from thesis_lib.kit.report import write_report
from thesis_lib.results.artefacts import save_figure, save_table
from thesis_lib.results.registry import REGISTRY, item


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


def _run(folder, budget="thesis", seed=0):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "run_metadata.json").write_text(
        json.dumps({"budget": budget, "seed": seed, "commit": "abc", "notebooks": {}})
    )
    return folder


def _figure_7_2(folder, best, sd=0.02, mutpb=0.05):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, best])
    values = {"best_fitness": best, "best_mutpb": mutpb, "seed_mean_best": 0.93, "seed_sd": sd}
    save_figure("Figure 7.2", fig, folder, status="differs", verdict="v", values=values)
    plt.close(fig)


def _table_4_1(folder, value):
    save_table("Table 4.1", pd.DataFrame({"a": [value]}), folder, status="regenerated", verdict="v")


def _matches(run, ref):
    _, _, items = write_report(run, reference_dir=ref)
    return {i.item.key: i.match for i in items}


def test_a_rerun_is_compared_with_the_reference_by_numbers_tolerance_or_file(tmp_path, monkeypatch):
    # the items' own rules alone: no measured table (data/tolerances/thesis.json has one)
    monkeypatch.setattr(compare, "TOLERANCE_DIR", tmp_path / "no_tolerances")
    ref, run = _run(tmp_path / "ref"), _run(tmp_path / "run")
    _figure_7_2(ref, 0.958)
    _table_4_1(ref, 1)
    _figure_7_2(run, 0.958)
    _table_4_1(run, 1)
    got = _matches(run, ref)
    assert got["Figure 7.2"].label == "bit-identical"
    assert got["Table 4.1"].label == "bit-identical" and got["Table 4.1"].detail == "CSV"
    assert got["Table 8.4"].label == "not compared"  # in neither

    _figure_7_2(run, 0.958 + 0.039)  # within 2 x sd = 0.04 of the reference
    _table_4_1(run, 2)
    got = _matches(run, ref)
    assert got["Figure 7.2"].label == "within tolerance", got["Figure 7.2"]
    assert "±0.04" in got["Figure 7.2"].detail
    assert got["Table 4.1"].label == "differs"

    _figure_7_2(run, 0.958 + 0.041)
    assert _matches(run, ref)["Figure 7.2"].label == "differs"
    _figure_7_2(run, 0.958, mutpb=0.20)  # a number outside the tolerance's keys must be equal
    assert _matches(run, ref)["Figure 7.2"].label == "differs"


def test_a_quick_run_shows_the_three_values_but_is_not_compared(tmp_path):
    ref, run = _run(tmp_path / "ref"), _run(tmp_path / "run", budget="quick")
    _figure_7_2(ref, 0.958)
    _figure_7_2(run, 0.61)
    md_path, html_path, items = write_report(run, reference_dir=ref)
    match = {i.item.key: i.match for i in items}["Figure 7.2"]
    assert match.label == "not compared" and "budget is quick" in match.detail
    row = next(
        line for line in md_path.read_text().splitlines() if line.startswith("| Figure 7.2 | best")
    )
    thesis, reference, this = row.split(" | ")[1:4]
    assert "best_fitness 1.3" in thesis
    assert "best_fitness 0.958" in reference and "best_fitness 0.61" in this
    assert "this run vs the reference" in html_path.read_text()
    # The reference's own report says so instead of comparing with itself.
    _, _, own = write_report(ref, reference_dir=ref)
    assert {i.match.label for i in own} == {"this is the reference"}
    # No reference folder: every item says so.
    _, _, alone = write_report(run, reference_dir=tmp_path / "nowhere")
    assert all(i.match is None for i in alone)


def _figure_7_4(folder, best, configuration="0.20/2", driver=275.87):
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, best])
    values = {"best": best, "best_configuration": configuration, "driver": driver, "seeds": 1}
    save_figure("Figure 7.4", fig, folder, status="reproduced", verdict="v", values=values)
    plt.close(fig)


def test_measured_tolerances_hold_a_rerun_to_the_spread_of_seeds_and_dispatch_levels(
    tmp_path, monkeypatch
):
    runs = [_run(tmp_path / f"seed{k}", budget="quick", seed=k) for k in (1, 2, 3)]
    for folder, best, configuration in zip(
        runs, (240.0, 250.0, 244.0), ("0.20/2", "0.02/2", "0.20/2")
    ):
        _figure_7_4(folder, best, configuration)
    table = compare.measure_tolerances(runs, note="three seeds")
    rule = table["items"]["Figure 7.4"]
    assert rule["best"] == {"width": [20.0], "range": [10.0]}  # 2 x (250 - 240)
    assert rule["driver"] == {"width": [0.0], "range": [0.0]}  # the same in every run
    assert rule["seeds"]["width"] == [0.0]
    assert rule["best_configuration"] == {"varies": ["0.20/2", "0.02/2"]}
    assert "3 quick-budget runs" in table["how"]
    monkeypatch.setattr(compare, "TOLERANCE_DIR", tmp_path / "tolerances")
    (tmp_path / "tolerances").mkdir()
    (tmp_path / "tolerances" / "quick.json").write_text(json.dumps(table))

    ref = _run(tmp_path / "ref", budget="quick")
    run = _run(tmp_path / "run", budget="quick")
    _figure_7_4(ref, 244.0)
    _figure_7_4(run, 244.0 + 19.0, configuration="0.02/2")
    match = _matches(run, ref)["Figure 7.4"]
    assert match.label == "within tolerance", match
    assert "best by 19 of ±20" in match.detail and "best_configuration" in match.detail
    assert match.verdicts_agree and "verdicts agree (reproduced)" in str(match)
    _figure_7_4(run, 244.0 + 21.0)
    assert _matches(run, ref)["Figure 7.4"].label == "differs"
    _figure_7_4(run, 244.0, driver=275.88)  # the same in every measured run: must be identical
    match = _matches(run, ref)["Figure 7.4"]
    assert match.label == "differs" and "driver" in match.detail
    _figure_7_4(run, 244.0)
    assert _matches(run, ref)["Figure 7.4"].label == "bit-identical"
    with pytest.raises(ValueError, match="at least 2 finished runs of one budget"):
        compare.measure_tolerances([runs[0], _run(tmp_path / "t", budget="thesis")])


def test_a_missing_number_is_held_to_a_missing_number(tmp_path, monkeypatch):
    """NaN marks a value a run did not have (Figure 8.6's mean Q of an episode with no Q): NaN
    matches NaN, but NaN against a number, or a number where every measured run had NaN, is
    no match, however wide the tolerance."""

    def figure(folder, q):
        fig, _ = plt.subplots()
        values = {"episode_mean_q": q}
        save_figure("Figure 8.6", fig, folder, status="differs", verdict="v", values=values)
        plt.close(fig)

    runs = [_run(tmp_path / f"seed{k}", budget="quick", seed=k) for k in (1, 2)]
    for folder, q in zip(runs, (-0.1, -0.6)):
        figure(folder, [float("nan"), q, q])
    table = compare.measure_tolerances(runs)
    width = table["items"]["Figure 8.6"]["episode_mean_q"]["width"]
    assert math.isnan(width[0]) and width[1:] == pytest.approx([1.0, 1.0])
    monkeypatch.setattr(compare, "TOLERANCE_DIR", tmp_path / "tolerances")
    (tmp_path / "tolerances").mkdir()
    (tmp_path / "tolerances" / "quick.json").write_text(json.dumps(table))
    ref, run = _run(tmp_path / "ref", budget="quick"), _run(tmp_path / "run", budget="quick")
    figure(ref, [float("nan"), -0.3, -0.3])
    figure(run, [float("nan"), -0.2, -0.3])
    assert _matches(run, ref)["Figure 8.6"].label == "within tolerance"
    figure(run, [-0.3, -0.3, -0.3])  # a number where every measured run had none
    match = _matches(run, ref)["Figure 8.6"]
    assert match.label == "differs" and "NaN against a number" in match.detail
    figure(run, [float("nan"), float("nan"), -0.3])
    assert _matches(run, ref)["Figure 8.6"].label == "differs"


def test_every_item_states_its_tolerance_in_the_report(tmp_path, monkeypatch):
    """Issue 29: the report says, per item, how a rerun's numbers are held to the reference's:
    the item's own seed spread, the budget's measured table (and how it was measured), "must
    be identical" when none was measured, or by its file when it has no numbers."""
    runs = [_run(tmp_path / f"seed{k}", seed=k) for k in (1, 2)]
    for folder, best in zip(runs, (240.0, 250.0)):
        _figure_7_4(folder, best)
    table = compare.measure_tolerances(runs)
    monkeypatch.setattr(compare, "TOLERANCE_DIR", tmp_path / "tolerances")
    (tmp_path / "tolerances").mkdir()
    (tmp_path / "tolerances" / "thesis.json").write_text(json.dumps(table))
    ref, run = _run(tmp_path / "ref"), _run(tmp_path / "run")
    for folder in (ref, run):
        _figure_7_2(folder, 0.958)
        _figure_7_4(folder, 244.0)
        _table_4_1(folder, 1)
    fig, _ = plt.subplots()
    save_figure("Figure 7.3", fig, ref, status="reproduced", verdict="v", values={"mean": 0.5})
    plt.close(fig)
    md_path, html_path, items = write_report(run, reference_dir=ref)
    rules = {i.item.key: i.tolerance for i in items}
    assert rules["Figure 7.2"].startswith("best_fitness, seed_mean_best within 2 x seed_sd")
    assert rules["Figure 7.4"].startswith("best ±20; identical: best_configuration, driver, seeds")
    assert "2 x the range of each number over 2 thesis-budget runs" in rules["Figure 7.4"]
    assert rules["Figure 7.3"] == (
        "none measured for the thesis budget: every number must be identical"
    )
    assert rules["Table 4.1"].startswith("no numbers: compared by its file")
    _, comparison_row = (
        line for line in md_path.read_text().splitlines() if line.startswith("| Figure 7.4 | ")
    )
    assert comparison_row.endswith(f"| {rules['Figure 7.4']} |")
    assert "<th>tolerance</th>" in html_path.read_text()
    assert "Tolerance: best ±20" in md_path.read_text()


def test_the_report_lists_the_sittings_of_a_run_that_resumed(tmp_path):
    run = _run(tmp_path / "run")
    meta = json.loads((run / "run_metadata.json").read_text())
    sitting = {
        "commit": "1de76ec9",
        "started": "2026-12-17T10:06:12+00:00",
        "seconds": 7200.0,
        "outcome": "interrupted",
        "cpu_model": "AMD EPYC",
        "cpu": {"torch_dispatch": "AVX2"},
        "notebooks": [{"name": "03_rcnfq.ipynb"}],
    }
    meta["sittings"] = [sitting, {**sitting, "outcome": "finished", "seconds": 3600.0}]
    meta["wall_time_per_notebook"] = {"03_rcnfq.ipynb": 10800.0}
    (run / "run_metadata.json").write_text(json.dumps(meta))
    md_path, html_path, _ = write_report(run, reference_dir=None)
    text = md_path.read_text()
    assert "- sitting 1: 2026-12-17T10:06:12+00:00, 120 min, interrupted, commit 1de76ec9" in text
    assert "AMD EPYC at AVX2, notebooks 03" in text
    assert "- sitting 2: 2026-12-17T10:06:12+00:00, 60 min, finished" in text
    assert "wall time across the sittings: 03_rcnfq.ipynb 180 min" in text
    assert "sitting 2:" in html_path.read_text()
