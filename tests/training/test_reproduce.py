"""The six experiments end to end at a tiny budget, Table 2's examples, Fig. 3 panels."""

from __future__ import annotations

import json

import pytest

from torchnav.cli import main
from training.experiments import TrainConfig, read_metrics, train
from training.reproduce import EXPERIMENTS, summarize


def test_reproduce_tiny_outputs(tmp_path):
    out = tmp_path / "res"
    assert main(["reproduce", "--out", str(out), "--epochs", "2", "--seeds", "1", "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["epochs"] == 2 and summary["seeds"] == 1
    assert set(summary["experiments"]) == {f"{s}/{t}" for s, t in EXPERIMENTS}
    for scene, sensor in EXPERIMENTS:
        item = summary["experiments"][f"{scene}/{sensor}"]
        rows = read_metrics(out / f"{scene}_{sensor}" / "metrics.csv")
        assert len(rows) == 2
        assert item["mean_path_last100_cm"] == pytest.approx(
            sum(r["path_length_cm"] for r in rows) / 2
        )
        assert {"first_epoch_mean20_5m", "wall_time_s", "env_steps"} <= set(item)
    assert (out / "fig4.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (out / "table2.md").read_text()
    assert table.count("\n| ") == 28  # header + 27 states
    # Rerunning reuses the finished experiments (same configuration) instead of retraining.
    before = (out / "simple_gt" / "metrics.csv").stat().st_mtime_ns
    assert main(["reproduce", "--out", str(out), "--epochs", "2", "--seeds", "1", "--quiet"]) == 0
    assert (out / "simple_gt" / "metrics.csv").stat().st_mtime_ns == before
    # ... and refuses a folder holding another configuration.
    assert main(["reproduce", "--out", str(out), "--epochs", "3", "--seeds", "1", "--quiet"]) == 2


def test_summarize_known_values():
    rows = [
        {"seed": 0, "epoch": e, "path_length_cm": 100.0 * e, "steps": 1, "collided": 1}
        for e in range(30)
    ]
    s = summarize(rows, 30)
    assert s["mean_path_last100_cm"] == pytest.approx(1450.0)
    # The window ending at t has mean 100 (t - 9.5) >= 500 from t = 15 on, but the first
    # full 20-epoch window ends at t = 19.
    assert s["first_epoch_mean20_5m"] == 19
    assert s["collision_rate_last100"] == 1.0


def test_table2_examples(tmp_path):
    """Table 2: state (40, 10, 10) -> clockwise, (10, 10, 40) -> counter-clockwise."""
    result = train(
        TrainConfig("simple", "gt", epochs=20, seeds=2, seed=0), tmp_path / "t2", progress=False
    )
    cw_state = 9 * 2 + 3 * 0 + 0  # d1 far (right), d2 and d3 near
    ccw_state = 9 * 0 + 3 * 0 + 2  # d3 far (left)
    assert result.policy[:, cw_state].tolist() == [1, 1]
    assert result.policy[:, ccw_state].tolist() == [2, 2]


def test_figure3_cli(tmp_path):
    assert main(["figure3", "--out", str(tmp_path / "f3")]) == 0
    names = sorted(p.name for p in (tmp_path / "f3").glob("*.png"))
    assert "figure3.png" in names and len(names) == 12


def test_reproduce_takes_the_experiments_configuration_from_config_and_set(
    tmp_path, capsys
) -> None:
    import tomllib

    common = ["--epochs", "2", "--seeds", "1", "--quiet"]
    out = tmp_path / "far"
    assert main(["reproduce", "--out", str(out), *common, "--set", "flow.no_ground=far",
                 "--set", "env.turn_deg=20"]) == 0  # fmt: skip
    for scene, sensor in EXPERIMENTS:
        cfg = tomllib.loads((out / f"{scene}_{sensor}" / "config.toml").read_text())
        assert (cfg["scene"], cfg["sensor"]) == (scene, sensor)  # each experiment's own
        assert cfg["flow"]["no_ground"] == "far" and cfg["env"]["turn_deg"] == 20.0
    again = tmp_path / "file"  # the same through a run's config.toml
    assert main(["reproduce", "--out", str(again), *common,
                 "--config", str(out / "simple_flow" / "config.toml")]) == 0  # fmt: skip
    for scene, sensor in EXPERIMENTS:
        name = f"{scene}_{sensor}/metrics.csv"
        assert (again / name).read_bytes() == (out / name).read_bytes()
    capsys.readouterr()
    assert main(["reproduce", "--out", str(tmp_path / "bad"), *common, "--set", "flow.nope=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "flow.nope: unknown key" in err[0]
    assert not (tmp_path / "bad").exists()
