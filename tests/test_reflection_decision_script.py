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


def test_evidence_ends_with_discovery(tmp_path):
    """Once discovery has ended (and decided) no probe can follow, so the script stops there rather than train on
    to --until."""
    from warpgs.data_tools.synthetic import generate

    data = tmp_path / "tiny"
    generate(str(data), "reflective", width=24, height=24, n_train=4, n_test=2)
    rows = tmp_path / "rows.jsonl"
    reflection_decision.main(["evidence", "--data", str(data), "--preset", "quick", "--iterations", "200",
                              "--until", "200", "--device", "cpu", "--results", str(rows)])
    (row,) = map(json.loads, rows.read_text().splitlines())
    probes = row["metrics"]["probes"]
    assert probes and probes[-1]["iteration"] <= row["metrics"]["steps"] < 150


def test_config_overrides_the_preset_and_a_bad_key_is_one_line(tmp_path):
    """--config takes what `warpgs train --config` takes (warpgs.config.with_overrides); a key the config lacks
    ends the script with one line naming it."""
    import argparse

    import pytest

    good, bad = tmp_path / "good.json", tmp_path / "bad.json"
    good.write_text(json.dumps({"reflection": {"envmap_resolution": 64}, "sh_degree": 1}))
    bad.write_text(json.dumps({"reflection": {"envmap_res": 64}}))
    args = argparse.Namespace(preset="synthetic", iterations=None, config=str(good))
    cfg = reflection_decision._config(args, "auto", 3)
    assert (cfg.reflection.envmap_resolution, cfg.reflection.envmap_refine_resolution) == (64, 128)
    assert cfg.sh_degree == 1 and cfg.seed == 3 and cfg.reflection.mode == "auto"
    args.config = str(bad)
    with pytest.raises(SystemExit, match=r"unknown config key reflection\.envmap_res \(did you mean"):
        reflection_decision._config(args, "auto", 0)
