"""The stability suite (stability_cases.py): scenes where Monte Carlo methods fail, each case asserting its
expected outcome and that no path or pixel came out NaN or Inf."""
from __future__ import annotations

import pytest

import stability_cases as stability

# Every case renders images of a few hundred pixels: the whole suite takes seconds, so none is marked slow.
@pytest.mark.parametrize("name", list(stability.CASES))
def test_stability_case(name):
    result = stability.CASES[name]()
    assert result.checks, "a case must check something"
    assert result.nonfinite == 0, result.report()
    assert result.passed, result.report()


def test_a_failed_check_fails_the_case():
    result = stability.CaseResult("control")
    result.check("holds", True)
    assert result.passed
    result.check("does not hold", False, "detail")
    assert not result.passed and "FAILED" in result.report() and "detail" in result.report()
    nan_only = stability.CaseResult("control", nonfinite=1, checks={"holds": True})
    assert not nan_only.passed
