"""Closed-form verification (Chung & Ooi 2011 tests 1-8, rolling laws, cohesion, conservation): the same cases
that ``warpdem verify`` runs. Each case returns simulated vs reference quantities with their tolerance; every law
of the registry has its cases (LAW_CASES)."""

import pytest

from warpdem.kernels.contact_law import LAWS
from warpdem.tools.verify import CASES, LAW_CASES


@pytest.mark.parametrize("name", sorted(CASES))
def test_verification_case(name):
    results = CASES[name]("cpu")
    assert results, name
    failed = [r for r in results if not r.passed]
    assert not failed, "\n".join(
        f"{r.quantity}: simulated {r.simulated:.6g}, reference {r.reference:.6g}, error {r.rel_error:.3g} > "
        f"{r.tolerance:g}" for r in failed)


LAW_MEMBERS = [(kind, member) for kind in LAWS for member in kind]


@pytest.mark.parametrize("kind, member", LAW_MEMBERS, ids=[f"{k.__name__}.{m.name}" for k, m in LAW_MEMBERS])
def test_every_law_has_a_closed_form_case(kind, member):
    """Every member of every law enum of the registry has at least one case of CASES (so a law cannot be added
    without its closed-form check, and ``warpdem verify`` runs it)."""
    cases = LAW_CASES[kind][member]
    assert cases and all(name in CASES for name in cases), (kind.__name__, member.name, cases)


def test_law_cases_cover_the_registry_exactly():
    assert list(LAW_CASES) == list(LAWS)
    assert all(list(LAW_CASES[kind]) == list(kind) for kind in LAWS)
