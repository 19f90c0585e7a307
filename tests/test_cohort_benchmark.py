"""benchmarks/cohort.py: a stopped run continues on the next subjects of the same cohort
(``--first-subject``) and the parts summarize together."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from hardware.sim import population as pop

ROOT = Path(__file__).resolve().parents[1]


def test_first_subject_continues_the_same_cohort(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    spec = importlib.util.spec_from_file_location("cohort_benchmark", ROOT / "benchmarks" / "cohort.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    common = ["--subjects", "1", "--population-seed", "5", "--presets", "paper", "--theta0-deg", "0",
              "--seeds", "0", "--duration-s", "1", "--json"]
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert mod.main([*common, "--out", str(a)]) == 0
    assert mod.main([*common, "--first-subject", "2", "--out", str(b)]) == 0
    drawn = pop.sample_profiles(3, 5)
    (ra,), (rb,) = mod.read_rows(a), mod.read_rows(b)
    assert ra["subject"] == drawn[0]["name"] and rb["subject"] == drawn[2]["name"]
    assert rb["height_cm"] == pytest.approx(pop.key_parameters(drawn[2])["height_cm"])
    assert rb["height_cm"] != pytest.approx(ra["height_cm"])
    capsys.readouterr()
    assert mod.main(["--summarize", f"{a},{b}", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["trials"] == 2 and summary["subjects"] == 2
    assert mod.main([*common, "--first-subject", "-1"]) == 2
