"""A run's sittings (thesis_lib.kit.sittings): each stretch of a long run is recorded, a
killed one included, and the notebooks' wall times add up across sittings."""

import json
import time

import pytest

from thesis_lib.kit.sittings import SITTINGS_NAME, Sitting, read_sittings, wall_time_per_notebook


def test_a_sitting_records_its_commit_notebooks_and_outcome(tmp_path):
    with Sitting(tmp_path, "abc123") as sitting:
        sitting.notebook_started("00_environments.ipynb")
        sitting.notebook_ended("00_environments.ipynb", 12.34)
    (entry,) = read_sittings(tmp_path)
    assert entry["commit"] == "abc123"
    assert entry["outcome"] == "finished"
    assert entry["ended"] is not None
    assert entry["cpu_model"]
    assert "torch_dispatch" in entry["cpu"]
    assert entry["notebooks"] == [
        {
            "name": "00_environments.ipynb",
            "started": entry["notebooks"][0]["started"],
            "seconds": 12.3,
            "outcome": "finished",
        }
    ]


def test_an_error_marks_the_sitting_failed_and_the_next_one_is_appended(tmp_path):
    with pytest.raises(RuntimeError), Sitting(tmp_path, "first"):
        raise RuntimeError("a notebook failed")
    with Sitting(tmp_path, "second"):
        pass
    sittings = read_sittings(tmp_path)
    assert [s["commit"] for s in sittings] == ["first", "second"]
    assert [s["outcome"] for s in sittings] == ["failed", "finished"]


def test_the_heartbeat_keeps_last_seen_fresh_while_the_sitting_runs(tmp_path):
    with Sitting(tmp_path, "abc", heartbeat_s=0.05):
        first = json.loads((tmp_path / SITTINGS_NAME).read_text())[0]["last_seen"]
        time.sleep(1.2)
        later = json.loads((tmp_path / SITTINGS_NAME).read_text())[0]["last_seen"]
        assert later > first
        assert json.loads((tmp_path / SITTINGS_NAME).read_text())[0]["ended"] is None


def test_a_killed_sitting_counts_up_to_its_last_heartbeat(tmp_path):
    killed = {
        "commit": "abc",
        "started": "2026-12-17T09:00:00+00:00",
        "last_seen": "2026-12-17T11:30:00+00:00",
        "ended": None,
        "notebooks": [
            {"name": "02.ipynb", "started": "2026-12-17T09:00:00+00:00", "seconds": 1800.0},
            {"name": "03.ipynb", "started": "2026-12-17T09:30:00+00:00", "outcome": None},
        ],
    }
    resumed = {
        "commit": "abc",
        "started": "2026-12-18T10:00:00+00:00",
        "last_seen": "2026-12-18T11:00:00+00:00",
        "ended": "2026-12-18T11:00:00+00:00",
        "outcome": "finished",
        "notebooks": [
            {"name": "03.ipynb", "started": "2026-12-18T10:00:00+00:00", "seconds": 3600}
        ],
    }
    (tmp_path / SITTINGS_NAME).write_text(json.dumps([killed, resumed]))
    sittings = read_sittings(tmp_path)
    assert [s["outcome"] for s in sittings] == ["interrupted", "finished"]
    assert [s["seconds"] for s in sittings] == [9000.0, 3600.0]
    assert wall_time_per_notebook(sittings) == {"02.ipynb": 1800.0, "03.ipynb": 7200.0 + 3600.0}


def test_a_damaged_sittings_file_is_a_clear_error(tmp_path):
    (tmp_path / SITTINGS_NAME).write_text("[{")
    with pytest.raises(ValueError, match="sittings"):
        read_sittings(tmp_path)
