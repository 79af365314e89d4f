"""`tombo-gs bench fidelity --quick`: the reduced fidelity report, run as a user runs it. It asserts the
orderings the seed reports (on rows nothing was fitted to) and that every parameter is classified; the
figures themselves are in docs/fidelity.md, from the full run."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from emulators.physics import params, provenance


def test_every_parameter_says_where_it_comes_from() -> None:
    rows = provenance.parameters()
    assert len({p.name for p in rows}) == len(rows)
    for p in rows:
        assert p.origin in (provenance.SEED, provenance.FITTED, provenance.CHOSEN), p
        assert p.source.strip() and p.value.strip(), p
        if p.origin == provenance.SEED:
            assert re.search(r"Table|section|eq\.|\d\.\d", p.source), p  # cites where in the seed
    fitted = {p.name for p in rows if p.origin == provenance.FITTED}
    assert {"arena air force sigma", "Tombo k_F wander sigma", "bench contact k_c"} <= fitted
    # the value shown is the code's, not a copy
    assert next(p for p in rows if p.name == "bench contact k_c").value.startswith(f"{params.CONTACT.k_c:g}")


def test_the_quick_report_holds_the_seeds_orderings(tombo_gs: list[str], tmp_path: Path) -> None:
    out = tmp_path / "fidelity.md"
    run = subprocess.run(
        [*tombo_gs, "bench", "fidelity", "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    lines = run.stdout.splitlines()
    for prefix in ("parameters:", "table 3.5:", "section 4.2.3:", "table 4.3:", "chapter 3 foam->carbon:", "4.3.2.2:"):
        assert any(line.startswith(prefix) for line in lines), (prefix, run.stdout)
    # The full ordering of the four configurations is reported, not asserted: the full run shows where it
    # fails on a held-out bar (docs/fidelity.md). The orderings asserted are the predicted ones.
    orderings = [line for line in lines if line.startswith("ordering ") and "recovery ordering" not in line]
    assert len(orderings) >= 7, run.stdout
    assert all(line.startswith("ordering holds:") for line in orderings), run.stdout
    report = out.read_text()
    # the fit is done by the command, on cases 1-3 only, and the code carries its result
    assert "k_c fitted on cases 1-3" in run.stdout and "NOT the fit" not in report
    table = [row for row in report.splitlines() if re.match(r"\| [1-5] \| \d+ \|", row)]
    assert [("fitted" in row, "predicted" in row) for row in table] == [(True, False)] * 3 + [(False, True)] * 2
    # recovery is censored: every chapter-3 row gives a Kaplan-Meier median and a restricted mean
    ch3 = [row for row in report.splitlines() if row.startswith("| carbon |")]
    assert len(ch3) == 4 and all("predicted" in row for row in ch3)
    assert "Kaplan-Meier" in report
