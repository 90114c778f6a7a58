"""Closed-form verification (Chung & Ooi 2011 tests 1-8, rolling laws, conservation): the same cases that
``warpdem verify`` runs. Each case returns simulated vs reference quantities with their tolerance."""

import pytest

from warpdem.tools.verify import CASES


@pytest.mark.parametrize("name", sorted(CASES))
def test_verification_case(name):
    results = CASES[name]("cpu")
    assert results, name
    failed = [r for r in results if not r.passed]
    assert not failed, "\n".join(
        f"{r.quantity}: simulated {r.simulated:.6g}, reference {r.reference:.6g}, error {r.rel_error:.3g} > "
        f"{r.tolerance:g}" for r in failed)
