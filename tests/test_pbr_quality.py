"""benchmarks/pbr_quality.py: a ``--variant``'s overrides applied to the preset's config."""

import json
import os
import re
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))

import pbr_quality  # noqa: E402
from warpgs.config import preset  # noqa: E402


def test_variant_sets_group_fields_and_top_level_fields():
    cfg = pbr_quality.with_variant(preset("quick"), "v", {"reflection": {"fresnel": 0.1}, "sh_degree": 1})
    assert cfg.reflection.fresnel == 0.1 and cfg.sh_degree == 1
    assert cfg.reflection.mode == preset("quick").reflection.mode  # the group's other fields stay
    assert cfg.schedule == preset("quick").schedule


@pytest.mark.parametrize("overrides, says", [({"shdegree": 1}, "unknown config key shdegree (did you mean sh_degree?)"),
                                             ({"sh_degree": {"x": 1}}, "sh_degree is a config field"),
                                             ({"reflection": 0.1}, "reflection must be an object"),
                                             ({"reflection": {"fresnell": 0.1}},
                                              "unknown config key reflection.fresnell (did you mean reflection.fresnel?)")])
def test_variant_rejects_unknown_keys(overrides, says):
    with pytest.raises(SystemExit, match=re.escape(says)):
        pbr_quality.with_variant(preset("quick"), "v", overrides)


def test_a_kept_run_writes_no_second_row(tmp_path):
    """The second call finds the finished run, scores it again and leaves the rows file alone: a row carries the
    commit that trained its run (``--commit``, where the tree has no git)."""
    from warpgs.data_tools.synthetic import generate

    data = tmp_path / "tiny"
    generate(str(data), "reflective", width=24, height=24, n_train=3, n_test=2)
    rows = tmp_path / "rows.jsonl"
    args = ["--data", str(data), "--modes", "on", "--preset", "quick", "--iterations", "30", "--device", "cpu",
            "--work", str(tmp_path / "runs"), "--results", str(rows), "--commit", "0123abc"]  # fmt: skip
    pbr_quality.main(args)
    assert len(rows.read_text().splitlines()) == 1
    assert json.loads(rows.read_text())["options"]["variant"] is None
    assert json.loads(rows.read_text())["commit"] == "0123abc"
    pbr_quality.main(args)
    assert len(rows.read_text().splitlines()) == 1


def test_variants_only_trains_the_variant_alone(tmp_path, capsys):
    """``--variants-only`` trains the variant without its baseline (a shared baseline runs in another call), and
    refuses to run with no variant."""
    from warpgs.data_tools.synthetic import generate

    data = tmp_path / "tiny"
    generate(str(data), "reflective", width=24, height=24, n_train=3, n_test=2)
    rows = tmp_path / "rows.jsonl"
    args = ["--data", str(data), "--modes", "on", "--preset", "quick", "--iterations", "30", "--device", "cpu",
            "--work", str(tmp_path / "runs"), "--results", str(rows), "--variants-only"]  # fmt: skip
    with pytest.raises(SystemExit):
        pbr_quality.main(args)
    assert "--variants-only needs a --variant" in capsys.readouterr().err
    pbr_quality.main(args + ["--variant", 'sh1={"sh_degree": 1}'])
    (row,) = map(json.loads, rows.read_text().splitlines())
    assert row["options"]["variant"] == ["sh1", {"sh_degree": 1}]
    assert os.listdir(tmp_path / "runs") == ["tiny_on_s0_sh1"]


@pytest.mark.parametrize("name", sorted(f for f in os.listdir(os.path.join(ROOT, "benchmarks", "gpu"))
                                        if f.endswith(".json")))
def test_gpu_variant_files_name_real_config_fields(name):
    """The configurations the GPU periods pass as --config or VAL_VARIANT override fields the preset has."""
    with open(os.path.join(ROOT, "benchmarks", "gpu", name)) as f:
        overrides = json.load(f)
    cfg = pbr_quality.with_variant(preset("synthetic"), name, overrides)
    for group, fields in overrides.items():
        for key, value in fields.items():
            assert getattr(getattr(cfg, group), key) == value
