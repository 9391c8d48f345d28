"""The last line of ``train`` and ``sweep`` says what this command did and what was
already there."""

from __future__ import annotations

import re

from torchnav.cli import main


def _last_line(capsys, *argv: str) -> str:
    assert main(list(argv)) == 0
    captured = capsys.readouterr()
    return captured.out.splitlines()[-1]


def test_train_resume_says_which_epochs_it_trained(capsys, tmp_path):
    out = str(tmp_path / "run")
    line = _last_line(capsys, "train", "--epochs", "2", "--quiet", "--out", out)
    assert re.match(r"trained 1 seed x 2 epochs in \d+\.\d s; mean path", line), line
    line = _last_line(capsys, "train", "--resume", "--epochs", "3", "--quiet", "--out", out)
    assert re.match(r"trained epochs 2-2 of 1 seed in \d+\.\d s \(2 already there\); ", line)
    line = _last_line(capsys, "train", "--resume", "--quiet", "--out", out)
    assert line.startswith("nothing to train: 1 seed x 3 epochs already there; "), line


def test_a_finished_sweep_rerun_says_all_cells_were_done(capsys, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text("epochs = 1\nseeds = 1\n[grid]\n'env.turn_deg' = [20.0, 30.0]\n")
    argv = ["sweep", str(spec), "--out", str(tmp_path / "sw"), "--quiet", "--workers", "1"]
    line = _last_line(capsys, *argv)
    assert re.match(r"swept 2 of 2 cells x 1 seeds x 1 epochs in \d+\.\d s \(local, 1 at "
                    r"once; 0 already done\); wrote ", line), line  # fmt: skip
    line = _last_line(capsys, *argv)
    assert line.startswith("all 2 cells already done (1 seeds x 1 epochs each); wrote "), line
    assert " in 0.0 s" not in line
