"""benchmarks/peers/peer_table.py: the side-by-side table, its #31 target lines, the curve and the speed ratio,
from hand-made rows of known values."""

import json
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks", "peers"))

import peer_table  # noqa: E402


def row(tool, scene, psnr, mae=None, label="specular", iteration=None, date="2026-12-24T00:00:00+00:00"):
    return dict(date=date, device="x", options=dict(tool=tool, scene=scene, label=label, settings="s", iteration=iteration),
                metrics=dict(psnr=psnr, ssim=0.9, normal_mae_deg=mae, views=25))  # fmt: skip


def write(path, rows):
    with open(path, "w") as f:
        for r in rows:
            f.write(json.dumps(r) + "\n")
    return str(path)


def test_table_targets(tmp_path, capsys):
    rows = [row("warpgs", "a", 30.0, 2.0), row("3dgs-dr", "a", 29.0, 3.0), row("3dgs", "a", 28.5),
            row("warpgs", "b", 31.0, 4.0), row("3dgs-dr", "b", 31.5, 3.5), row("3dgs", "b", 29.0),
            row("warpgs", "d", 40.0, label="diffuse"), row("3dgs-dr", "d", 45.0, label="diffuse"),
            row("3dgs-dr", "a", 20.0, iteration=3000), row("3dgs-dr", "a", 10.0, date="2026-12-01T00:00:00+00:00")]  # fmt: skip
    speed = write(tmp_path / "speed.jsonl", [dict(date="d", device="H100", options=dict(at=10000, authors_run="/r/dr_a"),
                                                  metrics=dict(ratio=5.5, authors_seconds=220.0, warpgs_seconds=40.0))])  # fmt: skip
    assert peer_table.main(["table", "--results", write(tmp_path / "r.jsonl", rows), "--speed-results", speed]) == 0
    out = capsys.readouterr().out
    assert "| a | specular | 3dgs-dr | s | 29.00 |" in out  # the final, latest row: not the iteration-3000 or older one
    assert "| warpgs | 2 | 30.50 |" in out  # mean over the two specular scenes; d is diffuse
    assert "+0.25 dB over 2 scenes | yes |" in out  # (1.0 - 0.5) / 2
    assert "worst b -0.50 dB (a +1.00, b -0.50) | NO |" in out
    assert "worst b -0.50 deg (a +1.00, b -0.50) | NO |" in out  # MAE: 3.5 - 4.0 on b
    assert "worst a +1.50 dB (a +1.50, b +2.00) | yes |" in out
    assert "| worst a 5.50x (a 5.50x (220 vs 40 s to iteration 10000, H100)) | yes |" in out
    assert "(xN)" not in out
    # one row per scene, the latest of each (a row from before the scene option names it by its authors' run)
    more = [dict(date="e", device="H200", options=dict(at=10000, authors_run="/r/dr_lego_10k"),
                 metrics=dict(ratio=3.1, authors_seconds=169.0, warpgs_seconds=54.3)),
            dict(date="a", device="H200", options=dict(at=10000, scene="a"),
                 metrics=dict(ratio=9.0, authors_seconds=90.0, warpgs_seconds=10.0))]  # fmt: skip
    speed2 = write(tmp_path / "speed2.jsonl", json.loads("[" + open(speed).read().strip() + "]") + more)
    assert peer_table.main(["table", "--results", write(tmp_path / "r.jsonl", rows), "--speed-results", speed2]) == 0
    assert ("| worst lego 3.10x (a 5.50x (220 vs 40 s to iteration 10000, H100), lego 3.10x (169 vs 54 s to "
            "iteration 10000, H200)) | NO |") in capsys.readouterr().out
    # a longer span of a scene (its whole schedule) is what the target reads; every span is listed, notes too
    full = dict(date="b", device="H100", options=dict(at=61000, scene="lego", note="two machines"),
                metrics=dict(ratio=7.2, authors_seconds=1487.0, warpgs_seconds=207.4))
    speed3 = write(tmp_path / "speed3.jsonl", peer_table.read_rows(speed2) + [full])
    assert peer_table.main(["table", "--results", write(tmp_path / "r.jsonl", rows), "--speed-results", speed3]) == 0
    out = capsys.readouterr().out
    assert "| worst a 5.50x (a 5.50x (220 vs 40 s to iteration 10000, H100), lego 7.20x (1487 vs 207 s" in out
    assert "lego to iteration 10000 3.10x (169 vs 54.3 s, H200); lego to iteration 61000 7.20x" in out
    assert "lego to iteration 61000: two machines" in out
    rows[0]["metrics"].update(train_seconds=546.0, it_per_s=111.7)
    rows[0]["options"]["shared_card"] = 8
    rows[3]["metrics"].update(train_seconds=300.0)  # alone: shared_card absent
    assert peer_table.main(["table", "--results", write(tmp_path / "r.jsonl", rows), "--speed-results", speed]) == 0
    out = capsys.readouterr().out
    assert "| 546 (x8) | 111.7 (x8) |" in out and "| 300 | - |" in out
    assert "(xN): trained while N trainings shared the card" in out
    rows[0]["options"]["gt_hash"], rows[1]["options"]["gt_hash"] = "aaaa", "bbbb"
    assert peer_table.main(["table", "--results", write(tmp_path / "r.jsonl", rows), "--speed-results", speed]) == 0
    assert "| a | WARNING | the rows were scored against 2 different ground truths (gt_hash aaaa, bbbb)" in capsys.readouterr().out


def test_curve_and_speed(tmp_path, capsys):
    rows = [row("3dgs-dr", "lego", p, label=None, iteration=i) for i, p in ((3000, 25.0), (6000, 28.0))]
    run = tmp_path / "wg"
    run.mkdir()
    write(run / "metrics.jsonl", [{"event": "eval", "iteration": 3000, "psnr": 26.0},
                                  {"event": "train", "iteration": 10000, "elapsed": 40.0}])  # fmt: skip
    png = tmp_path / "curve.png"
    assert peer_table.main(["curve", "lego", "--results", write(tmp_path / "r.jsonl", rows), "--warpgs-run", str(run),
                            "--plot", str(png)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "| 3000 | 25.00 | 26.00 |" in out and "| 6000 | 28.00 | - |" in out
    sub = row("3dgs-dr", "lego", 30.0, label=None, iteration=9000)
    sub["options"]["first_views"] = 13  # a curve's point on 13 views: its own series, never the final row
    assert peer_table.final_rows(rows + [sub])[("3dgs-dr", "lego")]["options"]["iteration"] == 6000
    assert peer_table.curve_points(rows + [sub], "lego", None)["3dgs-dr (first 13 test views)"] == {9000: 30.0}
    whole = row("3dgs-dr", "lego", 30.0, label=None, iteration=9000)
    whole["metrics"]["views"] = 13  # the final row on a split of 13 views: the curve's point already shows it
    assert peer_table.curve_points(rows + [sub, whole], "lego", None)["3dgs-dr"] == {3000: 25.0, 6000: 28.0}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"curve: {png}" in out
    dr = tmp_path / "dr"
    dr.mkdir()
    (dr / "timing.json").write_text(json.dumps({"elapsed_at": {"10000": 230}, "iterations": 61000, "gpu": "H100"}))
    res = str(tmp_path / "speed.jsonl")
    assert peer_table.main(["speed", "--authors", str(dr), "--warpgs", str(run), "--results", res]) == 0
    r = json.loads(open(res).read())
    assert r["metrics"]["ratio"] == 230 / 40 and r["device"] == "H100" and r["options"]["at"] == 10000
    assert r["options"]["scene"] == "dr"  # (the folder is not named dr_SCENE: its whole name)
    assert peer_table.main(["speed", "--authors", str(dr), "--warpgs", str(run), "--at", "20000", "--results", res]) == 2
    assert capsys.readouterr().err.startswith("warpgs: error: ")


def test_speed_and_curve_of_a_run_that_rewound(tmp_path, capsys):
    """`auto` dropped reflection at 60 and went back to 30: the time at 100 is that of the kept path, trial
    included; the trial's own iterations are compared with the authors' over the same count."""
    run = tmp_path / "wg"
    run.mkdir()
    recs = [{"event": "train", "iteration": i, "elapsed": i / 10} for i in range(10, 60, 10)]  # 1 s / 10 it
    recs += [{"event": "rewind", "iteration": 60, "to": 30}, {"event": "eval", "iteration": 60, "psnr": 20.0}]
    recs += [{"event": "train", "iteration": i, "elapsed": 8.0 + (i - 30) / 20} for i in range(40, 110, 10)]
    write(run / "metrics.jsonl", [{"event": "eval", "iteration": 30, "psnr": 18.0}] + recs)
    dr = tmp_path / "dr"
    dr.mkdir()
    (dr / "timing.json").write_text(json.dumps({"elapsed_at": {"40": 20, "100": 50}, "gpu": "H200"}))
    m, _, _ = peer_table.speed(str(dr), str(run), 100)
    assert m["warpgs_seconds"] == 8.0 + 70 / 20 and m["ratio"] == 50 / 11.5
    t = m["trial"]
    assert (t["rewound_from"], t["rewound_to"], t["reflective_at"]) == (60, 30, 40)
    assert t["reflective_seconds"] == 4.0 and t["reflective_ratio"] == 5.0
    assert abs(t["seconds"] - (8.5 - 3.0 - 0.5)) < 1e-9  # up to the first kept record, less its 10 iterations
    rewind, trial, kept = peer_table.warpgs_records(str(run))
    evals = [peer_table.by_iteration(r, "eval", "psnr") for r in (trial, kept)]
    assert peer_table.kept_path(rewind, *evals)[1] == {60: 20.0}
    assert "discovery trial" in peer_table.trial_text(t)
