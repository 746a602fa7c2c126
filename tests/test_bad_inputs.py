"""The damaged-input sweep (scripts/bad_inputs.py, docs/reliability.md) as tests: every case
through the real CLI must get a named error, a non-zero exit, no panic or abort, no hang,
under 5 s of refusal, nothing left beside --out (or, for the cases that expect success —
clamped weights, a repaired template cache — exit 0 and nothing left). The sweep runs once
for the module; each case is its own test, so a failure names the case."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
# The sweep's case count: a case that silently drops out (e.g. no template cache to damage)
# fails test_every_case_ran instead of passing unseen.
CASES = 64


@pytest.fixture(scope="module")
def sweep(binary, tmp_path_factory):
    out = tmp_path_factory.mktemp("bad-inputs") / "rows.json"
    p = subprocess.run([sys.executable, str(REPO / "scripts/bad_inputs.py"), "--bin", str(binary), "--json", str(out)],
                       capture_output=True, text=True, timeout=900)
    assert out.is_file(), f"the sweep wrote no rows:\n{p.stderr[-4000:]}"
    return json.loads(out.read_text())


def test_every_case_ran(sweep):
    assert len(sweep) == CASES >= 40, [r["case"] for r in sweep]


@pytest.mark.parametrize("i", range(CASES))
def test_damaged_input(sweep, i):
    assert i < len(sweep), f"case {i + 1} did not run"
    r = sweep[i]
    assert r["pass"], f"{r['group']}: {r['case']}: exit {r['exit']} in {r['seconds']} s, leftovers {r['leftovers']}: {r['message']}"
