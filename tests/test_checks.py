"""The exercises' answer checks accept right answers, reject wrong ones, and never
raise on a student's bug (so a scaffold cell runs as it is)."""

import numpy as np
import pytest

from thesis_lib.checks import check_bellman_targets, check_discounted_return


def test_discounted_return_check(capsys):
    assert check_discounted_return(lambda r, g: sum(x * g**k for k, x in enumerate(r)))
    assert not check_discounted_return(lambda r, g: float(sum(r)))  # forgot the discount
    assert "expected 4.900500" in capsys.readouterr().out  # the hint's case is shown
    assert not check_discounted_return(lambda r, g: sum(x * g ** (k + 1) for k, x in enumerate(r)))


def test_bellman_targets_check(capsys):
    assert check_bellman_targets(lambda r, q, g: r + g * q.max(axis=1))
    assert not check_bellman_targets(lambda r, q, g: r + g * q[:, 0])  # Q̂(s', a) not max
    assert not check_bellman_targets(lambda r, q, g: r + g * q.max(axis=0)[: len(r)])
    assert not check_bellman_targets(lambda r, q, g: np.zeros((len(r), 1)))  # wrong shape
    assert "expected shape" in capsys.readouterr().out


def test_a_student_bug_is_reported_not_raised(capsys):
    assert not check_discounted_return(lambda r, g: 1 / 0)
    assert not check_bellman_targets(lambda r, q, g: None)
    assert "ZeroDivisionError" in capsys.readouterr().out
    with pytest.raises(TypeError, match="function itself"):
        check_discounted_return(0.0)
