"""Regression comparison: a metric worse than its tolerance, or missing, fails by name."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest

from animepipe.errors import InputError
from animepipe.evaluation.regress import compare, failures, gather, read_reference


def _ref(tmp_path):
    p = tmp_path / "ref.tsv"
    p.write_text("metric\treference\ttolerance\tbetter\n"
                 "lip_rmse_mm\t1.0\t0.1\tlower\n"
                 "accuracy\t0.9\t0.05\thigher\n")
    return p


def test_compare_judges_each_direction(tmp_path):
    ref = read_reference(_ref(tmp_path))
    ok = pd.DataFrame({"metric": ["lip_rmse_mm", "accuracy"], "value": [1.05, 0.86]})
    assert list(compare(ok, ref)["status"]) == ["ok", "ok"]
    bad = pd.DataFrame({"metric": ["lip_rmse_mm", "accuracy"], "value": [1.2, 0.8]})
    judged = compare(bad, ref)
    assert list(judged["status"]) == ["worse", "worse"]
    msgs = failures(judged)
    assert msgs[0].startswith("lip_rmse_mm: 1.2 is worse") and msgs[1].startswith("accuracy: 0.8")
    missing = compare(ok.iloc[:1], ref)
    assert list(missing["status"]) == ["ok", "missing"]


def test_gather_json_and_tsv_and_duplicates(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps({"accuracy": 0.95, "name": "x"}))
    (tmp_path / "b.tsv").write_text("metric\tvalue\nlip_rmse_mm\t0.9\n")
    df = gather([tmp_path / "a.json", tmp_path / "b.tsv"])
    assert dict(zip(df["metric"], df["value"])) == {"accuracy": 0.95, "lip_rmse_mm": 0.9}
    (tmp_path / "c.tsv").write_text("metric\tvalue\naccuracy\t0.5\n")
    with pytest.raises(InputError, match="accuracy"):
        gather([tmp_path / "a.json", tmp_path / "c.tsv"])


def test_cli_fails_naming_the_metric(tmp_path):
    (tmp_path / "m.tsv").write_text("metric\tvalue\nlip_rmse_mm\t2.0\naccuracy\t0.95\n")
    out = tmp_path / "judged.tsv"
    r = subprocess.run([sys.executable, "-m", "animepipe", "regress", str(tmp_path / "m.tsv"),
                        "--reference", str(_ref(tmp_path)), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 1
    assert "regression: lip_rmse_mm: 2 is worse" in r.stderr and "accuracy" not in r.stderr
    assert out.exists()


def test_table1_rows_become_metrics(tmp_path):
    (tmp_path / "table1.tsv").write_text("setting\tkernel\tn_cepstrum\taccuracy\tn_train\tn_test\n"
                                         "half_half\tlinear\t500\t0.97\t45\t45\n")
    df = gather([tmp_path / "table1.tsv"])
    assert dict(zip(df["metric"], df["value"])) == {"classify_half_half_linear_500": 0.97}
