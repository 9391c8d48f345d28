"""``training.plots.compare_runs``: image-sensor runs beside the analytic ones."""

from __future__ import annotations

from training.plots import compare_runs, main, mean_path


def _run(folder, seeds, paths):
    folder.mkdir()
    lines = ["seed,epoch,path_length_cm,steps,collided"]
    for s in range(seeds):
        for e, p in enumerate(paths):
            lines.append(f"{s},{e},{p},{max(1, int(p // 2))},1")
    (folder / "metrics.csv").write_text("\n".join(lines) + "\n")


def test_compare_runs_means_and_ratio(tmp_path, capsys):
    _run(tmp_path / "a", 2, [100.0] * 200 + [400.0] * 100)
    _run(tmp_path / "b", 2, [100.0] * 200 + [300.0] * 100)
    runs = {("simple", "stereo"): tmp_path / "a", ("simple", "stereo-image"): tmp_path / "b"}
    out = tmp_path / "fig.png"
    summary = compare_runs(runs, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert summary["simple/stereo"]["mean_path_200_299_m"] == 4.0
    assert summary["simple/stereo-image"]["ratio_to_analytic"] == 0.75
    assert summary["simple/stereo"]["seeds"] == 2 and summary["simple/stereo"]["epochs"] == 300
    code = main(["--run", f"simple:stereo={tmp_path / 'a'}", "--run",
                 f"simple:stereo-image={tmp_path / 'b'}", "--out", str(out)])  # fmt: skip
    assert (
        code == 0 and "| simple/stereo-image | 2 | 300 | 3.00 m | 0.75 |" in capsys.readouterr().out
    )


def test_mean_path_window():
    rows = [{"epoch": e, "path_length_cm": 100.0 * e} for e in range(300)]
    assert mean_path(rows, 0, 2) == 1.0
    assert mean_path(rows, 400, 500) != mean_path(rows, 400, 500)  # NaN: no such epochs
