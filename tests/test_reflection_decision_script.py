"""benchmarks/reflection_decision.py evidence: the probes of a short run and the row it writes."""

import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import reflection_decision  # noqa: E402


def test_evidence_row_holds_each_probe_and_the_given_commit(tmp_path):
    from warpgs.data_tools.synthetic import generate

    data = tmp_path / "tiny"
    generate(str(data), "reflective", width=24, height=24, n_train=4, n_test=2)
    rows = tmp_path / "rows.jsonl"
    reflection_decision.main(["evidence", "--data", str(data), "--preset", "quick", "--iterations", "200",
                              "--until", "90", "--device", "cpu", "--results", str(rows), "--commit", "0123abc"])
    (row,) = map(json.loads, rows.read_text().splitlines())
    assert row["commit"] == "0123abc" and row["options"]["until"] == 90 and row["metrics"]["label"] == "specular"
    probes = row["metrics"]["probes"]
    assert [p["iteration"] for p in probes] == [40, 80]  # the settled points of discovery before iteration 90
    for p in probes:
        assert p["judged"]["gain_db"] == p["judged"]["psnr_deferred"] - max(p["judged"]["psnr_folded"],
                                                                            p["judged"]["psnr_normal_indexed"])
