"""The audit of the study: printed-precision tolerances, the full list of inconsistencies it finds in the
study's tables, and the ``warpdem audit paper`` command."""

import json

import pytest

from warpdem.calibration.audit import AGREES, DISAGREES, audit_paper, printed_agrees, printed_tolerance

# Every inconsistency between the study's printed results and its own data tables (see the audit's notes).
EXPECTED = {
    # Table 8: F-values use a residual mean square of 29.9; the data give 26.9 (effects, SS and p agree)
    *(("Table 8", f"X{i}", "F-value") for i in range(1, 9)),
    # Table 9: X5 / X7 headers swapped against Table 6 ranges and against Table 10's centre
    ("Table 9", "column X5_ff_rolling", "values inside the Table 6 range of X5 [0.05, 0.55]"),
    ("Table 9", "column X7_fPA_static", "values inside the Table 6 range of X7 [0.1, 0.9]"),
    ("Table 9", "X5", "Table 9 run 2"),
    ("Table 9", "X7", "Table 9 run 2"),
    # Table 11: "Mean square" and "Sum of squares" columns swapped; Table 10's headers contradict Eq. 8
    *(("Eq. 8 and Table 11", s, q) for s in ("Model", "Residual", "Lack of Fit", "Pure Error")
      for q in ("mean square", "sum of squares")),
    ("Eq. 8 and Table 11", "Cor Total", "mean square"),
    ("Eq. 8 and Table 11", "Table 10 column 2", "factor named by the header vs by Eq. 8"),
    # Calibrated repose point misses 22.57° on Eq. 8; t and t-critical do not follow from the three runs
    ("Repose optimum and verification t-test", "calibrated point A 0.402, B 0.276, C 0.177",
     "Eq. 8 prediction vs the 22.57° target"),
    ("Repose optimum and verification t-test", "verification runs 22.1, 22.34, 22.77", "one-sample t vs 22.57°"),
    ("Repose optimum and verification t-test", "verification runs", "critical t"),
    # Tables 17 and 19: the "Mean square" column holds SS for the Model and Lack-of-fit rows
    ("Eq. 12 and Table 17", "Model", "mean square"), ("Eq. 12 and Table 17", "Lack of Fit", "mean square"),
    ("Eq. 14 and Table 19", "Model", "mean square"), ("Eq. 14 and Table 19", "Lack of Fit", "mean square"),
    # Eq. 14 drops the C term and shifts AB/AC
    ("Eq. 14 and Table 19", "C", "coefficient"), ("Eq. 14 and Table 19", "AB", "coefficient"),
    ("Eq. 14 and Table 19", "AC", "coefficient"),
    # Optima: neither printed optimum is its model's minimum
    ("Optimum of Eq. 13", "printed optimum", "minimum of the fitted model inside the bounds"),
    ("Optimum of Eq. 13", "printed optimum", "lead_angle of the minimum"),
    ("Optimum of Eq. 15", "printed optimum at working_length 31, shaft_speed 28, flap_angle -1",
     "predicted value by the printed Eq. 14"),
    ("Optimum of Eq. 15", "printed optimum", "minimum of the fitted model inside the bounds"),
    ("Optimum of Eq. 15", "printed optimum", "working_length of the minimum"),
    ("Optimum of Eq. 15", "printed optimum", "shaft_speed of the minimum"),
    # the centre points agree ~9 x better than independent runs, each a CVFU read from five cells, can
    *(("Tables 16 and 18", f"Table {t} centre runs 13–17 ({r})", "their SD vs that of five independent five-cell "
       "CVFU readings") for t, r in ((16, "8.43–9.23 %"), (18, "12.08–13.36 %"))),
}


@pytest.fixture(scope="module")
def report():
    return audit_paper()


def _key(title, f):
    return (title.split(":")[0].split(" (")[0], f.item, f.quantity.split(" (")[0])


def test_printed_precision_tolerance():
    assert printed_tolerance("0.2485") == pytest.approx(5e-5)
    assert printed_tolerance("318.1") == pytest.approx(0.05)
    assert printed_tolerance("37") == pytest.approx(0.5)
    assert printed_tolerance("1e-7") == pytest.approx(0.5e-7)
    assert printed_agrees("0.7487", 0.74875)  # exactly half a unit: rounds either way
    assert not printed_agrees("0.7487", 0.74876)
    assert printed_agrees("<0.0001", 8e-5) and not printed_agrees("< 0.0001", 2e-4)


def test_audit_lists_exactly_the_known_inconsistencies(report):
    found = {_key(t, f) for t, f in report.disagreements}
    assert found == EXPECTED
    for _, f in report.disagreements:  # each shows the recomputed value beside the printed one (or why not)
        assert f.recomputed is not None or f.note


def test_audit_agrees_where_the_paper_is_consistent(report):
    by = {s.title.split(":")[0]: s for s in report.sections}
    t8 = {(f.item, f.quantity): f for f in by["Table 8"].findings}
    assert all(t8[(f"X{i}", q)].status == AGREES for i in range(1, 9) for q in ("effect", "sum of squares", "p-value"))
    eq12 = [f for f in by["Eq. 12 and Table 17"].findings if f.quantity == "coefficient"]
    assert len(eq12) == 10 and all(f.status == AGREES for f in eq12)
    eq8 = [f for f in by["Eq. 8 and Table 11"].findings if f.quantity == "coefficient"]
    assert len(eq8) == 10 and all(f.status == AGREES for f in eq8)
    for title in ("Eq. 12 and Table 17", "Eq. 14 and Table 19"):
        for f in by[title].findings:
            if f.quantity.startswith(("F-value", "p-value", "significance mark", "R²", "order")):
                assert f.status == AGREES, (title, f)
    ap = next(f for f in by["Eq. 8 and Table 11"].findings if f.quantity == "adequate precision")
    assert ap.status == AGREES and ap.recomputed == pytest.approx(27.8298, abs=5e-5)


def test_audit_recomputed_values_beside_printed(report):
    f = {(_key(t, x)): x for t, x in report.disagreements}
    c = f[("Eq. 14 and Table 19", "C", "coefficient")]
    assert c.printed == "1.2" and c.recomputed == pytest.approx(2.73) and "AB" in c.note
    t = f[("Repose optimum and verification t-test", "verification runs 22.1, 22.34, 22.77", "one-sample t vs 22.57°")]
    assert t.printed == "-1.442" and t.recomputed == pytest.approx(-0.8504, abs=1e-4)
    m = f[("Optimum of Eq. 13", "printed optimum", "minimum of the fitted model inside the bounds")]
    assert m.recomputed == pytest.approx(7.757, abs=1e-3)
    assert "matches the recomputed sum of squares" in f[("Eq. 8 and Table 11", "Model", "mean square")].note


def test_centre_points_cannot_be_independent_runs(report):
    # the SD of a CVFU read from five cells is 0.341 x the CV between independent runs (normal cells; the Monte
    # Carlo check of that is in test_gap_bounds); Table 16's centre points scatter by 0.321 points about 8.66 %,
    # Table 18's by 0.524 about 12.9 %: P(so little) ~ 3e-4 each, so the lack-of-fit tests mean nothing
    sec = next(s for s in report.sections if s.title.startswith("Tables 16 and 18: are"))
    by = {(f.item.split(" (")[0], f.quantity.split(" (")[0]): f for f in sec.findings}
    t16 = by[("Table 16 centre runs 13–17", "their SD vs that of five independent five-cell CVFU readings")]
    t18 = by[("Table 18 centre runs 13–17", "their SD vs that of five independent five-cell CVFU readings")]
    assert t16.printed == "0.321" and t16.recomputed == pytest.approx(0.341 * 8.664, rel=2e-3)
    assert t18.printed == "0.524" and t18.recomputed == pytest.approx(0.341 * 12.932, rel=2e-3)
    for f in (t16, t18):
        p_mc = float(f.tolerance.split("= ")[1].split(" ")[0])
        assert f.status == DISAGREES and 0 < p_mc < 1e-3
    for table, printed in (("17", "0.5127"), ("19", "0.2049")):
        lof = by[(f"Table {table}", "lack-of-fit test")]
        assert lof.printed == printed and "means nothing" in lof.note and lof.status == "note"
    res = by[("Table 16 all 17 runs", "residual SD of the quadratic model")]
    assert res.recomputed < 0.5 and "smoother than independent five-cell readings" in res.note


def test_cli_audit_paper_writes_json(tmp_path, capsys):
    from warpdem.cli import main

    out = tmp_path / "audit.json"
    assert main(["audit", "paper", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["summary"][DISAGREES] == len(EXPECTED)
    assert "Total:" in capsys.readouterr().out
    assert main(["audit", "paper", "--json", str(tmp_path / "missing" / "a.json")]) == 2  # clear user error
