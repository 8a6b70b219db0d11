"""Settings changed by name are sorted into their groups, and a misspelt one is refused."""

import pytest

from thesis_lib.experiments.variants import settings_label, split_settings

GROUPS = {"GA": {"elitism", "seed"}, "car": {"runoff_drag", "seed"}}


def test_names_go_to_their_group_and_shared_names_to_the_first():
    split = split_settings({"runoff_drag": 0.0, "elitism": 1, "seed": 3}, GROUPS)
    assert split == {"GA": {"elitism": 1, "seed": 3}, "car": {"runoff_drag": 0.0}}
    assert split_settings({}, GROUPS) == {"GA": {}, "car": {}}


def test_a_misspelt_name_is_refused_with_what_each_group_accepts():
    with pytest.raises(ValueError, match=r"unknown setting\(s\) \['elitsm'\]. GA: \['elitism'"):
        split_settings({"elitsm": 1}, GROUPS)


def test_the_label_names_the_changes_in_order():
    assert settings_label({}) == "baseline"
    assert settings_label({"seed": 3, "elitism": 1}) == "elitism=1, seed=3"
