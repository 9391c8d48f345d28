"""Tests of the ``torchnav`` command line (``torchnav.cli``).

Good input: ``estimate`` (the Fig. 3 ground truth, the stereo/flow keys, ``--poses`` batches
equal to single poses) and ``render`` (the ``.npz`` arrays and the PNG). Bad input: one
table (:data:`BAD_INPUT`) of cases across every subcommand, each of which must exit with
status 2, print exactly one line ``torchnav: error: ...`` naming the problem on stderr,
print nothing on stdout, show no traceback and leave no output file behind.

The CLI runs in-process through :func:`torchnav.cli.main` (fast); one test runs the
installed console script in a subprocess to prove the entry point and its exit status.
"""

from __future__ import annotations

import argparse
import io
import json
import math
import os
import re
import shlex
import stat
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from torchnav.cli import main

FIG3_TRUTH = (20.0, 20.0 / math.sqrt(3.0), 20.0 / math.sqrt(3.0))
BOX_WALLS = "[[-30, -15, 30, -15], [30, -15, 30, 15], [30, 15, -30, 15], [-30, 15, -30, -15]]"


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    """Run ``torchnav argv`` in-process; return (exit status, stdout, stderr)."""
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse's --help; never expected on bad input
        code = exc.code if isinstance(exc.code, int) else 1
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def json_lines(text: str) -> list[dict]:
    return [json.loads(line) for line in text.splitlines() if line.strip()]


# ------------------------------------------------------------------------- estimate


def test_estimate_fig3_ground_truth_json(capsys):
    code, out, err = run_cli(capsys, "estimate", "--scene", "fig3", "--sensor", "gt", "--json")
    assert code == 0 and err == ""
    (res,) = json_lines(out)
    assert res["directions_deg"] == [60.0, 0.0, -60.0]
    assert res["ground_truth"] == pytest.approx(FIG3_TRUTH, abs=1e-3)
    assert res["pose"] == [10.0, 5.0, 30.0] and res["motion"] == [0.0, 30.0]
    assert "stereo" not in res and "flow" not in res


def _console_script() -> list[str]:
    script = Path(sys.executable).with_name("torchnav")
    if script.is_file() and os.access(script, os.X_OK):
        return [str(script)]
    return [sys.executable, "-m", "torchnav.cli"]


def test_console_script_entry_point(tmp_path):
    """The installed ``torchnav`` script: JSON on stdout, exit 0, nothing on stderr."""
    proc = subprocess.run(
        [*_console_script(), "estimate", "--scene", "fig3", "--sensor", "gt", "--json"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stderr.strip() == ""
    (res,) = json_lines(proc.stdout)
    assert res["ground_truth"] == pytest.approx(FIG3_TRUTH, abs=1e-3)
    assert res["directions_deg"] == [60.0, 0.0, -60.0]


@pytest.mark.parametrize(
    ("sensor", "keys"),
    [
        ("stereo", {"stereo"}),
        ("flow", {"flow"}),
        ("fused", {"fused"}),
        ("all", {"stereo", "flow", "fused"}),
    ],
)
def test_estimate_sensor_keys(capsys, sensor, keys):
    code, out, err = run_cli(capsys, "estimate", "--scene", "fig3", "--sensor", sensor, "--json")
    assert code == 0 and err == ""
    (res,) = json_lines(out)
    assert {"pose", "motion", "directions_deg", "ground_truth"} <= set(res)
    assert keys == set(res) & {"stereo", "flow", "fused"}
    if "fused" in keys:
        assert res["fused"]["distances"] == pytest.approx(FIG3_TRUTH, abs=1.0)
    if "stereo" in keys:
        assert len(res["stereo"]["distances"]) == 3
        assert res["stereo"]["distances"] == pytest.approx(FIG3_TRUTH, abs=1.0)
    if "flow" in keys:
        flow = res["flow"]
        assert {"distances", "omega_deg", "v", "v_trans"} <= set(flow)
        assert len(flow["distances"]) == 3
        assert all(isinstance(flow[k], float) for k in ("omega_deg", "v", "v_trans"))
        assert flow["omega_deg"] == pytest.approx(30.0, abs=1.0)  # the Fig. 3 motion
        assert flow["distances"] == pytest.approx(FIG3_TRUTH, abs=1.0)
    values = json.dumps(res)
    assert "NaN" not in values and "Infinity" not in values


def test_estimate_plain_text_output(capsys):
    code, out, err = run_cli(capsys, "estimate", "--scene", "fig3", "--sensor", "all")
    assert code == 0 and err == ""
    assert "ground truth" in out and "stereo" in out and "flow" in out
    assert "20.000" in out and "11.547" in out


def _cells(line: str) -> list[tuple[str, int]]:
    """A table row's cells (runs of words with single spaces) and the column each ends at."""
    return [(m.group(), m.end()) for m in re.finditer(r"\S+(?: \S+)*", line)]


def test_estimate_text_table_aligned_with_units_and_confidence(capsys):
    """Every column of the table ends at the same place in every row, the header's too;
    distances say cm, the flow's motion deg/frame and cm/frame; each sensor shows its
    confidence, and the numbers are the JSON's."""
    argv = ["estimate", "--scene", "simple", "--pose", "3", "2", "30", "--motion", "2", "5"]
    code, out, err = run_cli(capsys, *argv)
    assert code == 0 and err == ""
    code, js, _ = run_cli(capsys, *argv, "--json")
    (res,) = json_lines(js)
    header, *rows = [_cells(line) for line in out.splitlines()[1:9]]
    assert [c for c, _ in header] == ["d1 (+60 deg)", "d2 (+0 deg)", "d3 (-60 deg)"]
    table = {row[0][0]: row[1:] for row in rows}
    assert list(table) == ["ground truth (cm)", "stereo (cm)", "stereo confidence",
                           "flow (cm)", "flow confidence", "fused (cm)",
                           "fused confidence"]  # fmt: skip
    for name, cells in table.items():
        assert [end for _, end in cells] == [end for _, end in header], name
    for name, values in (
        ("ground truth (cm)", res["ground_truth"]),
        ("stereo (cm)", res["stereo"]["distances"]),
        ("stereo confidence", res["stereo"]["confidence"]),
        ("flow (cm)", res["flow"]["distances"]),
        ("flow confidence", res["flow"]["confidence"]),
        ("fused (cm)", res["fused"]["distances"]),
        ("fused confidence", res["fused"]["confidence"]),
    ):
        assert [float(c) for c, _ in table[name]] == pytest.approx(values, abs=5e-4), name
    assert out.splitlines()[0] == (
        "pose x=3 cm, z=2 cm, heading=30 deg; motion v=2 cm/frame, omega=5 deg/frame"
    )
    motion = out.splitlines()[9]
    assert f"omega={res['flow']['omega_deg']:.3f} deg/frame" in motion
    assert f"v_trans={res['flow']['v_trans']:.3f} cm/frame" in motion


def test_estimate_obj_without_floor_warns_once_and_shows_confidence(capsys, tmp_path):
    """A mesh without a floor: one warning line on stderr for the whole batch, and the
    flow's zero confidence shows in the text table (not only in the JSON)."""
    obj = tmp_path / "nofloor.obj"
    obj.write_text(OBJ_BOX.rsplit("f 1 2 3 4", 1)[0])  # the box without its floor face
    csv = tmp_path / "p.csv"
    csv.write_text("x,z,heading_deg\n0,0,0\n1,1,10\n")
    code, out, err = run_cli(capsys, "estimate", "--scene", str(obj), "--poses", str(csv))
    assert code == 0, err
    (line,) = err.splitlines()
    assert line.startswith(f"torchnav: warning: {obj}: the mesh has no floor")
    flow_conf = [ln.split()[-3:] for ln in out.splitlines() if "flow confidence" in ln]
    assert flow_conf == [["0.000"] * 3] * 2


POSES = [(10.0, 5.0, 30.0), (-20.0, -3.0, 200.0), (0.0, 0.0, 95.0), (25.0, 10.0, -45.0)]
MOTIONS = [(0.0, 30.0), (2.0, 0.0), (1.0, -30.0), (-2.0, 10.0)]


def _assert_same_result(batched: dict, single: dict) -> None:
    """Equal keys and numbers. The flow pipeline reduces over the batch with matrix
    products, so its floats may differ from a lone pose in the last bit: compare to 1e-9."""
    assert batched.keys() == single.keys()
    assert batched["pose"] == single["pose"] and batched["motion"] == single["motion"]
    assert batched["directions_deg"] == single["directions_deg"]
    assert batched["ground_truth"] == single["ground_truth"]
    for sensor in ("stereo", "flow"):
        for key, value in single[sensor].items():
            assert batched[sensor][key] == pytest.approx(value, rel=1e-9, abs=1e-9), (sensor, key)


@pytest.mark.parametrize("with_motion", [True, False], ids=["x,z,h,v,omega", "x,z,h"])
def test_estimate_poses_csv_batch_equals_single(capsys, tmp_path, with_motion):
    csv = tmp_path / "poses.csv"
    if with_motion:
        rows = ["x,z,heading_deg,v,omega_deg"]
        rows += [f"{x},{z},{h},{v},{w}" for (x, z, h), (v, w) in zip(POSES, MOTIONS, strict=True)]
    else:
        rows = ["x,z,heading_deg"] + [f"{x},{z},{h}" for x, z, h in POSES]
    csv.write_text("\n".join(rows) + "\n")
    code, out, err = run_cli(capsys, "estimate", "--scene", "simple", "--poses", str(csv), "--json")
    assert code == 0 and err == ""
    batched = json_lines(out)
    assert len(out.strip().splitlines()) == len(POSES) == len(batched)
    assert [r["pose"] for r in batched] == [list(p) for p in POSES]  # in order
    for k, pose in enumerate(POSES):
        argv = ["estimate", "--scene", "simple", "--pose", *map(str, pose), "--json"]
        if with_motion:
            argv += ["--motion", *map(str, MOTIONS[k])]
        code, out, err = run_cli(capsys, *argv)
        assert code == 0 and err == ""
        (single,) = json_lines(out)
        assert batched[k]["motion"] == (list(MOTIONS[k]) if with_motion else [2.0, 0.0])
        _assert_same_result(batched[k], single)


@pytest.mark.parametrize(("poses", "tty", "bar"), [(600, True, True), (600, False, False),
                                                    (499, True, False)])  # fmt: skip
def test_estimate_poses_progress_bar(capsys, tmp_path, monkeypatch, poses, tty, bar):
    """A progress bar on stderr for a large ``--poses`` file (500 poses or more), only where
    stderr is a terminal; stdout holds the results either way."""
    import torchnav.cli.estimate as cli

    csv = tmp_path / "many.csv"
    rows = [f"{(k % 50) - 25},{(k % 20) - 10},{k % 360}" for k in range(poses)]
    csv.write_text("x,z,heading_deg\n" + "\n".join(rows) + "\n")
    monkeypatch.setattr(sys.stderr, "isatty", lambda: tty)
    assert cli.PROGRESS_MIN_POSES == 500
    argv = ["estimate", "--scene", "simple", "--poses", str(csv), "--sensor", "gt", "--json"]
    code, out, err = run_cli(capsys, *argv)
    assert code == 0
    assert len(json_lines(out)) == poses
    if bar:
        assert "estimate:   0%" in err and f"0/{poses}" in err and "pose" in err
    else:
        assert err == ""


def test_estimate_poses_csv_uses_motion_option_without_motion_columns(capsys, tmp_path):
    csv = tmp_path / "poses.csv"
    csv.write_text("x,z,heading_deg\n10,5,30\n\n-20,-3,200\n")  # a blank line is skipped
    code, out, err = run_cli(
        capsys,
        "estimate",
        "--scene",
        "fig3",
        "--poses",
        str(csv),
        "--motion",
        "0",
        "30",
        "--sensor",
        "gt",
        "--json",
    )
    assert code == 0 and err == ""
    res = json_lines(out)
    assert [r["motion"] for r in res] == [[0.0, 30.0], [0.0, 30.0]]
    assert res[0]["ground_truth"] == pytest.approx(FIG3_TRUTH, abs=1e-3)


def test_estimate_heading_plus_turns_is_the_same_pose(capsys):
    """``--pose 0 0 30`` and ``--pose 0 0 30+360k``: the same numbers to the bit."""
    outs = []
    for heading in ("30", "360000030", "-330"):
        code, out, err = run_cli(capsys, "estimate", "--scene", "simple", "--pose", "3", "2",
                                 heading, "--json")  # fmt: skip
        assert code == 0 and err == ""
        (res,) = json_lines(out)
        outs.append({k: v for k, v in res.items() if k != "pose"})
    assert outs[1] == outs[0] and outs[2] == outs[0]


def test_estimate_negative_numbers_in_any_notation(capsys):
    """``-1e1`` and ``-.5`` are values, not options (argparse alone rejects ``-1e1``)."""
    code, out, err = run_cli(
        capsys,
        "estimate",
        "--scene",
        "fig3",
        "--pose",
        "-1e1",
        "-.5",
        "-30",
        "--sensor",
        "gt",
        "--json",
    )
    assert code == 0 and err == ""
    assert json_lines(out)[0]["pose"] == [-10.0, -0.5, -30.0]


# ------------------------------------------------------------------------- render


@pytest.mark.filterwarnings("error")  # a warning would reach the user's stderr
@pytest.mark.parametrize("motion", [None, ("2", "0"), ("0", "30")])
def test_render_writes_npz_and_png(capsys, tmp_path, motion):
    out, png = tmp_path / "signals.npz", tmp_path / "signals.png"
    argv = ["render", "--scene", "fig3", "--pose", "10", "5", "30", "--out", str(out)]
    argv += ["--png", str(png)] + (["--motion", *motion] if motion else [])
    code, _, err = run_cli(capsys, *argv)
    assert code == 0 and err == ""
    with np.load(out) as data:
        arrays = {k: data[k] for k in data.files}
    assert {"depth", "valid", "disparity", "flow"} <= set(arrays)
    h, w = 50, 50
    assert arrays["depth"].shape == (h, w) and arrays["depth"].dtype == np.float64
    assert arrays["valid"].shape == (h, w) and arrays["valid"].dtype == np.bool_
    assert arrays["disparity"].shape == (h, w)
    assert arrays["flow"].shape == (2, h, w)
    for key in ("depth", "disparity", "flow"):
        assert np.isfinite(arrays[key]).all(), key
    valid = arrays["valid"]
    assert valid.any() and (arrays["depth"][~valid] == 0).all()
    assert (arrays["depth"][valid] > 0).all()
    if motion is None:
        assert (arrays["flow"] == 0).all()  # no motion, no flow
    else:
        assert np.abs(arrays["flow"][:, valid]).max() > 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["signals.npz", "signals.png"]


@pytest.mark.parametrize("json_flag", [True, False], ids=["json", "text"])
def test_closed_pipe_ends_quietly(tmp_path, json_flag):
    """``torchnav estimate ... | head -1``: the reader closes the pipe after one line; the
    command ends with status 0 and says nothing on stderr (no BrokenPipeError)."""
    csv = tmp_path / "many.csv"
    rows = [f"{(k % 50) - 25},{(k % 20) - 10},{k % 360}" for k in range(3000)]
    csv.write_text("x,z,heading_deg\n" + "\n".join(rows) + "\n")
    argv = ["estimate", "--scene", "simple", "--poses", str(csv), "--sensor", "gt"]
    proc = subprocess.Popen(
        [*_console_script(), *argv, *(["--json"] if json_flag else [])],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        cwd=tmp_path,
    )
    assert proc.stdout is not None and proc.stderr is not None
    first = proc.stdout.readline()  # then close, as head -1 does: the rest cannot be written
    proc.stdout.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert err == b"" and first.startswith(b"{" if json_flag else b"pose x=")
    assert len(rows) * 100 > 2**16  # more than a pipe's buffer was to be written


def test_render_to_stdout(tmp_path):
    """``--out -`` writes the ``.npz`` to standard output (here a pipe)."""
    proc = subprocess.run(
        [*_console_script(), "render", "--scene", "fig3", "--pose", "10", "5", "30", "--out", "-"],
        capture_output=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 0 and proc.stderr == b"", proc.stderr
    with np.load(io.BytesIO(proc.stdout)) as data:
        assert data["depth"].shape == (50, 50)
    assert list(tmp_path.iterdir()) == []


def test_render_refuses_dev_null(capsys, tmp_path):
    """``/dev/null`` is left a device node. Only run where the writers' own check refuses it
    without writing, so that a broken build never replaces the real device (as root)."""
    from torchnav.io import OutputError, check_output_path

    with pytest.raises(OutputError):
        check_output_path("/dev/null")
    before = os.stat("/dev/null")
    argv = ["render", "--scene", "fig3", "--pose", "0", "0", "0", "--out", "/dev/null"]
    code, out, err = run_cli(capsys, *argv, "--png", str(tmp_path / "p.png"))
    assert code == 2 and out == ""
    assert err.startswith("torchnav: error: --out: /dev/null exists and is a character device")
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev
    assert (after.st_ino, after.st_dev) == (before.st_ino, before.st_dev)
    assert list(tmp_path.iterdir()) == []


def _limit_file_size(limit: int) -> None:
    """In the child: a file-size limit of ``limit`` bytes, SIGXFSZ ignored (so a write past
    it fails with EFBIG instead of killing the process)."""
    import resource
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


def test_render_file_size_limit_names_option_and_leaves_nothing(tmp_path):
    """``ulimit -f 20``: the one-line error names the option and the user's path, and
    neither output nor any temporary file is left behind."""
    proc = subprocess.run(
        [
            *_console_script(),
            *("render", "--scene", "simple", "--pose", "0", "0", "0"),
            *("--out", "lim.npz", "--png", "lim.png"),
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
        preexec_fn=lambda: _limit_file_size(20 * 1024),
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert re.fullmatch(
        r"torchnav: error: (--out: cannot write lim\.npz|--png: cannot write lim\.png): "
        r"File too large",
        lines[0],
    ), lines[0]
    assert sorted(os.listdir(tmp_path)) == []


_SIGTERM_BEFORE_RENAME = """
import os, signal, sys
import torchnav.io
from torchnav.cli import main

def replace(src, dst):  # SIGTERM arrives after the data is written, before the rename
    os.kill(os.getpid(), signal.SIGTERM)
    raise AssertionError("SIGTERM was not delivered")

torchnav.io.os.replace = replace
sys.exit(main(sys.argv[1:]))
"""


def test_render_sigterm_before_rename_leaves_nothing(tmp_path):
    """SIGTERM between writing and renaming: exit 143, no output and no temporary file."""
    argv = ["render", "--scene", "fig3", "--pose", "0", "0", "0", "--out", "out.npz"]
    proc = subprocess.run(
        [sys.executable, "-c", _SIGTERM_BEFORE_RENAME, *argv],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 143, proc.stderr
    assert proc.stderr == "torchnav: terminated\n"
    assert os.listdir(tmp_path) == []


# ------------------------------------------------------------------------- help, version


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from torchnav.cli import build_parser

    (sub,) = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_every_option_has_help_with_its_default():
    """Every argument of every subcommand explains itself; an optional one that takes a
    value names its default, and a required option says so (a positional one is required
    by its place)."""
    parsers = _subparsers()
    assert set(parsers) == set(SUBCOMMANDS)
    for command, parser in parsers.items():
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            name = f"{command} {(action.option_strings or [action.dest])[0]}"
            assert action.help and len(action.help) > 15, name
            if action.required:
                positional = not action.option_strings
                assert positional or "(required)" in action.help, name
            elif action.nargs != 0:  # not a flag: it has a default to name
                assert "default" in action.help, name
            if action.default not in (None, False):
                assert str(action.default) in action.help, (name, action.default)


def test_help_states_the_protocols_of_training_reproduce(capsys):
    """``reproduce --help`` names the protocols of :mod:`training.reproduce` (read from
    there, not copied)."""
    from training import reproduce

    code, out, _ = run_cli(capsys, "reproduce", "--help")
    assert code == 0
    text = " ".join(out.split())
    assert f"(default {reproduce.DEFAULT_EPOCHS}, or {reproduce.FULL_EPOCHS} with --full)" in text
    assert f"(default {reproduce.DEFAULT_SEEDS}, or {reproduce.FULL_SEEDS} with --full)" in text


def test_version_from_package_metadata(capsys):
    from importlib.metadata import version

    code, out, err = run_cli(capsys, "--version")
    assert code == 0 and err == ""
    assert out == f"torchnav {version('torchnav')}\n"


# ------------------------------------------------------------------------- reproduce


def _summary(epochs: int, seeds: int, first: int | None) -> dict:
    item = {"mean_path_last100_cm": 123.0, "first_epoch_mean20_5m": first, "wall_time_s": 2.0}
    return {"epochs": epochs, "seeds": seeds, "experiments": {"simple/gt": item}}


@pytest.mark.parametrize(
    ("argv", "summary", "expect"),
    [
        (("--epochs", "5"), _summary(5, 2, None), ["last 5 epochs", "n/a (needs 20 epochs)"]),
        (
            ("--epochs", "50"),
            _summary(50, 2, None),
            ["last 50 epochs", "5 m (20-epoch mean) never"],
        ),
        ((), _summary(100, 2, 42), ["last 100 epochs", "at epoch 42"]),
        (("--epochs", "300"), _summary(300, 2, 7), ["last 100 epochs", "at epoch 7"]),
        (
            ("--full", "--epochs", "5"),
            _summary(5, 4, None),
            ["5 epochs x 4 seeds", "--full overridden", "not the paper's 500 epochs x 4 seeds"],
        ),
    ],
)
def test_reproduce_summary_wording(capsys, tmp_path, monkeypatch, argv, summary, expect):
    """The printed summary fits the run: the window is min(100, epochs) epochs, an
    experiment that never reaches 5 m says "never" (not "None"), and --full overridden by
    --epochs says so."""
    import training.reproduce

    monkeypatch.setattr(training.reproduce, "reproduce", lambda out, **kw: summary)
    code, out, err = run_cli(capsys, "reproduce", "--quiet", "--out", str(tmp_path / "r"), *argv)
    assert code == 0, err
    for text in expect:
        assert text in out, (text, out)
    assert "None" not in out
    if summary["epochs"] < 100:
        assert "last 100 epochs" not in out
    if "--full" not in argv:
        assert "overridden" not in out


# ------------------------------------------------------------------------- threads

#: Each subcommand with the least arguments it needs (``{d}``: the test's folder).
SUBCOMMANDS = {
    "estimate": ("estimate", "--scene", "fig3"),
    "render": ("render", "--scene", "fig3", "--pose", "0", "0", "0", "--out", "{d}/o.npz"),
    "figure3": ("figure3", "--out", "{d}/figs"),
    "train": ("train", "--out", "{d}/run"),
    "reproduce": ("reproduce", "--out", "{d}/rep"),
    "accuracy": ("accuracy", "--poses", "1"),
    "bench": ("bench",),
    "audit": ("audit", "--steps", "2"),
    "robustness": ("robustness", "--out", "{d}/rob"),
    "learn-perturbed": ("learn-perturbed", "--out", "{d}/lp"),
    "sweep": ("sweep", "{d}/spec.toml", "--out", "{d}/sw"),
}


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
@pytest.mark.parametrize(
    ("option", "env", "expected"),
    [(("--threads", "3"), None, 3), ((), None, "default"), ((), "2", None)],
    ids=["option", "default", "OMP_NUM_THREADS"],
)
def test_threads_option_of_every_subcommand(
    capsys, tmp_path, monkeypatch, command, option, env, expected
):
    """``--threads N`` sets torch's threads before the command's work starts; without it
    the command's default applies (one thread, bench too), unless
    ``OMP_NUM_THREADS`` is set (then torch's own choice stays). The caller's setting is
    restored afterwards."""
    import torch

    import torchnav.cli as cli

    if expected == "default":
        expected = 1
        assert cli.DEFAULT_THREADS[command] == expected

    seen = []
    monkeypatch.setattr(
        cli.COMMANDS[command], "run", lambda args: seen.append(torch.get_num_threads()) or 0
    )
    if env is None:
        monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    else:
        monkeypatch.setenv("OMP_NUM_THREADS", env)
    before = torch.get_num_threads()
    argv = [a.replace("{d}", str(tmp_path)) for a in SUBCOMMANDS[command]]
    code, _, err = run_cli(capsys, *argv, *option)
    assert code == 0 and err == "", err
    assert seen == [before if expected is None else expected]
    assert torch.get_num_threads() == before


# ------------------------------------------------------------------------- bad input

OBJ_WALL = "v -5 0 -5\nv 5 0 -5\nv 5 20 -5\nv -5 20 -5\n"
OBJ_BOX = (
    "v -10 0 -10\nv 10 0 -10\nv 10 0 10\nv -10 0 10\n"
    "v -10 30 -10\nv 10 30 -10\nv 10 30 10\nv -10 30 10\n"
    "f 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\nf 1 2 3 4\n"
)


@dataclass(frozen=True)
class Node:
    """A special file for :attr:`Bad.files`: ``"fifo"`` (``os.mkfifo``), ``"chardev"`` (a
    twin of ``/dev/null`` made with ``os.mknod``, which needs root: skipped otherwise) or
    ``"link"`` (a symbolic link to ``target``)."""

    kind: str
    target: str = ""


FIFO, CHARDEV = Node("fifo"), Node("chardev")


@dataclass(frozen=True)
class Bad:
    """One bad-input case: files to create, the command line, what the message must say.

    ``{d}`` in the arguments is replaced by the test's temporary folder. ``absent`` lists
    paths (relative to it) that must not exist afterwards; ``untouched`` folders that must
    hold exactly the files they held before.
    """

    argv: tuple[str, ...]
    expect: str
    files: dict[str, str | bytes | Node] = field(default_factory=dict)
    absent: tuple[str, ...] = ()
    untouched: tuple[str, ...] = ()


def _est(scene: str, *rest: str) -> tuple[str, ...]:
    return ("estimate", "--scene", scene, *rest)


def _toml(name: str, text: str | bytes, expect: str) -> tuple[str, Bad]:
    return name, Bad(
        _est(f"{{d}}/{name}.toml", "--pose", "0", "0", "0"), expect, {f"{name}.toml": text}
    )


def _room(name: str, keys: str, expect: str) -> tuple[str, Bad]:
    """A :func:`_toml` case: the walls of a valid box room (``ON_TOML``), then ``keys``."""
    return _toml(name, ON_TOML + keys, expect)


def _obj(name: str, text: str, expect: str) -> tuple[str, Bad]:
    return name, Bad(
        _est(f"{{d}}/{name}.obj", "--pose", "0", "0", "0"), expect, {f"{name}.obj": text}
    )


def _csv(name: str, text: str | bytes, expect: str) -> tuple[str, Bad]:
    argv = _est("fig3", "--poses", f"{{d}}/{name}.csv", "--json")
    return name, Bad(argv, expect, {f"{name}.csv": text})


def _render(name: str, opts: str, expect: str, scene: str = "fig3") -> tuple[str, Bad]:
    """A ``torchnav render`` case: ``opts`` (split as a shell would) after ``--scene``."""
    argv = ("render", "--scene", scene, *shlex.split(opts))
    return name, Bad(argv, expect, absent=("out.npz", "out.png", ".out.npz.tmp", ".out.png.tmp"))


def _train(name: str, opts: str, expect: str, files=None, untouched=()) -> tuple[str, Bad]:
    """A ``torchnav train`` case: ``opts`` (split as a shell would), ``--out {d}/run`` unless
    they name one."""
    rest = tuple(shlex.split(opts))
    argv = ("train", "--epochs", "1", "--quiet", *rest)
    if "--out" not in rest:
        argv += ("--out", "{d}/run")
    return name, Bad(argv, expect, files or {}, absent=("run",), untouched=untouched)


def _set(name: str, assignment: str, expect: str) -> tuple[str, Bad]:
    """An ``estimate --scene fig3 --set KEY=VALUE`` case."""
    return name, Bad(_est("fig3", "--set", assignment), expect)


def _config(name: str, text: str, expect: str) -> tuple[str, Bad]:
    """An ``estimate --scene fig3 --config {d}/c.toml`` case, the file holding ``text``."""
    return name, Bad(_est("fig3", "--config", "{d}/c.toml"), expect, {"c.toml": text})


def _resume(name: str, files: dict[str, str | bytes], expect: str) -> tuple[str, Bad]:
    """A ``train --resume --out {d}/old`` case, ``{d}/old`` holding ``files`` (untouched)."""
    held = {f"old/{rel}": content for rel, content in files.items()} or {"old/": ""}
    return _train(name, "--resume --out {d}/old", expect, files=held, untouched=("old",))


def _robustness(name: str, opts: str, expect: str, out: str = "rob") -> tuple[str, Bad]:
    """A ``torchnav robustness --out {d}/OUT`` case: nothing left of ``OUT``'s first part."""
    argv = ("robustness", "--out", f"{{d}}/{out}", *shlex.split(opts))
    return name, Bad(argv, expect, absent=(out.split("/")[0],))


def _checkpoint_bytes(obj: object) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


POSE = ("--pose", "0", "0", "0")
ON_TOML = f"walls = {BOX_WALLS}\n"
GRID = '[grid]\nsensor = ["gt"]\n'


def _sweep(
    name: str, spec: str | bytes, expect: str, opts: str = "", files=None
) -> tuple[str, Bad]:
    """A ``torchnav sweep`` case: the spec ``{d}/spec.toml`` (``epochs`` and ``seeds``
    first unless the text starts with ``!``), the options ``opts`` (split as a shell would),
    nothing left in ``{d}/sw``."""
    rest = shlex.split(opts)
    if isinstance(spec, str):
        spec = spec[1:] if spec.startswith("!") else "epochs = 1\nseeds = 1\n" + spec
    argv = ("sweep", "{d}/spec.toml", "--out", "{d}/sw", "--quiet", *rest)
    return name, Bad(argv, expect, {"spec.toml": spec, **(files or {})}, absent=("sw",))


BAD_INPUT: list[tuple[str, Bad]] = [
    # --- scene names and files
    ("unknown-scene-name", Bad(_est("nowhere", *POSE), "unknown name 'nowhere'")),
    ("scene-name-typo", Bad(_est("Simple", *POSE), "expected one of")),
    ("missing-toml-file", Bad(_est("{d}/missing.toml", *POSE), "no such scene file")),
    ("missing-obj-file", Bad(_est("{d}/missing.obj", *POSE), "no such scene file")),
    ("unknown-extension", Bad(_est("{d}/room.txt", *POSE), "extension", {"room.txt": "x"})),
    (
        "scene-is-a-folder",
        Bad(_est("{d}/sub.toml", *POSE), "not a regular file", {"sub.toml/": ""}),
    ),
    # --- TOML
    _toml("truncated", "walls = [[-30, -15, 30, -15], [30, -15, 30", "not valid TOML"),
    _toml("empty", "", "missing the required key 'walls'"),
    _toml("missing-walls", "wall_height = 50\n", "missing the required key 'walls'"),
    _toml("wall-3-numbers", "walls = [[-30, -15, 30], [30, -15, 30, 15]]\n", "exactly 4 numbers"),
    _toml("wall-5-numbers", "walls = [[-30, -15, 30, -15, 1]]\n", "exactly 4 numbers"),
    _room("negative-height", "wall_height = -5\n", "'wall_height' must be a positive"),
    _room("zero-height", "wall_height = 0\n", "'wall_height' must be a positive"),
    _room("nan-height-string", 'wall_height = "nan"\n', "'wall_height' must be a posit"),
    _room("nan-height-literal", "wall_height = nan\n", "'wall_height' must be a positi"),
    _room("inf-height", "wall_height = inf\n", "'wall_height' must be a positive"),
    _toml("nan-wall-string", 'walls = [[-30, -15, "nan", -15]]\n', "must hold numbers only"),
    _toml("nan-wall-literal", "walls = [[nan, -15, 30, -15]]\n", "must hold finite numbers"),
    _toml("walls-a-string", 'walls = "abc"\n', "'walls' must be a non-empty list"),
    _toml("walls-empty", "walls = []\n", "'walls' must be a non-empty list"),
    _toml("walls-flat", "walls = [-30, -15, 30, -15]\n", "'walls[0]' must be a list"),
    _room("height-bool", "wall_height = true\n", "'wall_height' must be a positive"),
    _room("name-not-string", "name = 3\n", "'name' must be a non-empty string"),
    _room("spawn-3-numbers", "spawn = [1, 2, 3]\n", "'spawn' must have exactly 4"),
    _room("spawn-inverted", "spawn = [5, 0, 1, 1]\n", "xmin < xmax"),
    _room("spawn-outside", "spawn = [100, 100, 200, 200]\n", "spawn"),
    _room("unknown-key", "wal_height = 3\n", "unknown key 'wal_height'"),
    _toml("zero-length-wall", "walls = [[0, 0, 0, 0], [1, 0, 2, 0]]\n", "two distinct end points"),
    _toml("collinear-walls", "walls = [[0, 0, 1, 0], [1, 0, 2, 0]]\n", "spanning an area"),
    _toml("not-utf8", b"\xff\xfe\x00walls", "not a UTF-8 text file"),
    # --- OBJ
    _obj("no-faces", OBJ_WALL, "no faces"),
    _obj("empty-obj", "", "no faces"),
    _obj("index-out-of-range", OBJ_WALL + "f 1 2 5\n", "vertex index 5 out of range"),
    _obj("negative-index-out-of-range", OBJ_WALL + "f -1 -2 -9\n", "out of range"),
    _obj("index-zero", OBJ_WALL + "f 0 1 2\n", "vertex index 0 is invalid"),
    _obj("degenerate-triangle", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "zero-area triangle"),
    _obj("repeated-vertex", OBJ_WALL + "f 1 1 2\n", "zero-area triangle"),
    _obj("face-2-vertices", OBJ_WALL + "f 1 2\n", "at least 3 vertices"),
    _obj("face-not-integer", OBJ_WALL + "f 1 2 x\n", "integer vertex indices"),
    _obj("vertex-2-numbers", "v 0 0\n" + OBJ_WALL + "f 2 3 4\n", "three numbers"),
    _obj("vertex-nan", "v 0 0 nan\n" + OBJ_WALL + "f 2 3 4\n", "finite vertex coordinates"),
    _obj("floor-only", "v -9 0 -9\nv 9 0 -9\nv 9 0 9\nf 1 2 3\n", "no wall of the mesh crosses"),
    # --- poses and motions
    ("pose-outside-room", Bad(_est("fig3", "--pose", "100", "0", "0"), "outside the room")),
    (
        "pose-outside-obj-room",
        Bad(
            _est("{d}/box.obj", "--pose", "50", "0", "0"), "outside the room", {"box.obj": OBJ_BOX}
        ),
    ),
    ("pose-on-box-wall", Bad(_est("fig3", "--pose", "30", "0", "0"), "lies on a wall")),
    ("pose-on-inner-wall", Bad(_est("complex", "--pose", "35", "5", "0"), "lies on a wall")),
    ("pose-nan", Bad(_est("fig3", "--pose", "nan", "0", "0"), "--pose: expected a finite")),
    (
        "pose-huge-heading",
        Bad(_est("simple", "--pose", "0", "0", "1e300"), "--pose: heading 1e+300 deg is too large"),
    ),
    (
        "pose-huge-negative-heading",
        Bad(_est("simple", "--pose", "0", "0", "-2e9"), "expected |heading| <= 1e+09 deg"),
    ),
    ("pose-inf", Bad(_est("fig3", "--pose", "0", "-inf", "0"), "--pose: expected a finite")),
    ("pose-minus-nan", Bad(_est("fig3", "--pose", "0", "0", "-nan"), "--pose: expected a finite")),
    ("pose-not-a-number", Bad(_est("fig3", "--pose", "a", "0", "0"), "--pose: expected a number")),
    (
        "pose-missing-value",
        Bad(_est("fig3", "--pose", "1", "2"), "--pose: expected 3 values, got fewer"),
    ),
    ("pose-required", Bad(_est("simple"), "--pose: required")),
    ("motion-nan", Bad(_est("fig3", *POSE, "--motion", "nan", "0"), "--motion: expected a fin")),
    ("motion-missing-value", Bad(_est("fig3", *POSE, "--motion", "1"), "--motion: expected 2")),
    (
        "unknown-sensor",
        Bad(
            _est("fig3", "--sensor", "lidar"),
            "--sensor: expected one of gt, stereo, flow, fused, stereo-image, flow-image, "
            "fused-image, all, got 'lidar'",
        ),
    ),
    (
        "pose-and-poses",
        Bad(
            _est("fig3", *POSE, "--poses", "{d}/p.csv"),
            "give one of them",
            {"p.csv": "x,z,heading_deg\n0,0,0\n"},
        ),
    ),
    ("scene-required", Bad(("estimate", *POSE), "--scene")),
    # --- --poses CSV
    _csv("csv-missing-column", "x,z\n1,2\n", "expected x,z,heading_deg[,v,omega_deg]"),
    _csv("csv-wrong-header", "a,b,c\n1,2,3\n", "has header 'a,b,c'"),
    _csv("csv-no-header", "1,2,3\n", "has header '1,2,3'"),
    _csv("csv-half-motion", "x,z,heading_deg,v\n1,2,3,4\n", "expected x,z,heading_deg"),
    _csv("csv-nan", "x,z,heading_deg\n1,nan,3\n", "line 2: expected finite numbers"),
    _csv("csv-inf-motion", "x,z,heading_deg,v,omega_deg\n1,2,3,inf,0\n", "line 2: expected fin"),
    _csv("csv-empty", "", "is empty"),
    _csv("csv-header-only", "x,z,heading_deg\n", "holds no poses"),
    _csv("csv-non-numeric", "x,z,heading_deg\n1,abc,3\n", "line 2: expected numbers"),
    _csv("csv-short-row", "x,z,heading_deg\n0,0,0\n1,2\n", "line 3: expected 3 values, got 2"),
    _csv("csv-long-row", "x,z,heading_deg\n1,2,3,4\n", "line 2: expected 3 values, got 4"),
    _csv("csv-pose-outside", "x,z,heading_deg\n0,0,0\n100,0,0\n", "line 3: (100, 0) is outside"),
    _csv(
        "csv-pose-outside-after-blank-lines",
        "x,z,heading_deg\n0,0,0\n\n\n100,0,0\n",
        "csv line 5: (100, 0) is outside",
    ),
    _csv(
        "csv-pose-on-wall-line", "x,z,heading_deg\n0,0,0\n30,0,0\n", "csv line 3: (30, 0) lies on"
    ),
    _csv("csv-huge-heading", "x,z,heading_deg\n0,0,0\n0,0,1e300\n", "line 3: heading 1e+300 deg"),
    _csv("csv-pose-on-wall", "x,z,heading_deg\n30,0,0\n", "lies on a wall"),
    _csv("csv-not-utf8", b"x,z,heading_deg\n\xff\xfe,0,0\n", "--poses"),
    ("csv-missing-file", Bad(_est("fig3", "--poses", "{d}/nope.csv"), "--poses: cannot read")),
    # --- render
    _render("render-out-no-folder", "--pose 0 0 0 --out {d}/no/out.npz", expect="--out: folder"),
    _render(
        "render-png-no-folder",
        "--pose 0 0 0 --out {d}/out.npz --png {d}/no/out.png",
        expect="--png: folder",
    ),
    _render("render-out-is-folder", "--pose 0 0 0 --out {d}", expect="is a folder"),
    _render(
        "render-pose-outside",
        "--pose 100 0 0 --out {d}/out.npz --png {d}/out.png",
        expect="--pose: (100, 0) is outside the room",
    ),
    _render("render-pose-on-wall", "--pose -30 3 0 --out {d}/out.npz", expect="lies on a wall"),
    _render(
        "render-huge-heading",
        "--pose 0 0 1e300 --out {d}/out.npz",
        expect="--pose: heading 1e+300 deg is too large",
    ),
    _render(
        "render-pose-nan", "--pose 0 0 nan --out {d}/out.npz", expect="--pose: expected a finite"
    ),
    _render(
        "render-motion-inf",
        "--pose 0 0 0 --motion inf 0 --out {d}/out.npz",
        expect="--motion: expected a finite",
    ),
    _render(
        "render-unknown-scene",
        "--pose 0 0 0 --out {d}/out.npz --png {d}/out.png",
        expect="unknown name 'atlantis'",
        scene="atlantis",
    ),
    _render("render-missing-out", "--pose 0 0 0", expect="--out"),
    # --- outputs that exist and are not regular files are never replaced
    *(
        (
            f"render-{option[2:]}-{node.kind}",
            Bad(
                ("render", "--scene", "fig3", *POSE, "--out", "{d}/x.npz", option, "{d}/out"),
                expect=f"{option}: {{d}}/out exists and is a {what}",
                files={"out": node},
                absent=("x.npz",),
                untouched=(".",),
            ),
        )
        for option in ("--out", "--png")
        for node, what in ((FIFO, "FIFO"), (CHARDEV, "character device"))
    ),
    (
        "render-out-link-to-fifo",
        Bad(
            ("render", "--scene", "fig3", *POSE, "--out", "{d}/link.npz"),
            "--out: {d}/link.npz exists and is a FIFO",
            {"fifo": FIFO, "link.npz": Node("link", "fifo")},
            untouched=(".",),
        ),
    ),
    (
        "render-out-in-proc",
        Bad(
            ("render", "--scene", "fig3", *POSE, "--out", "/proc/self/f.npz"),
            "--out: cannot write /proc/self/f.npz: No such file or directory",
        ),
    ),
    (
        "render-out-and-png-both-stdout",
        Bad(("render", "--scene", "fig3", *POSE, "--out", "-", "--png", "-"), "only one of them"),
    ),
    *(
        (
            f"figure3-panel-is-{node.kind}",
            Bad(
                ("figure3", "--out", "{d}/figs"),
                f"--out: {{d}}/figs/{panel} exists and is a {what}",
                {f"figs/{panel}": node},
                untouched=(".",),
            ),
        )
        for panel, node, what in (
            ("fig3_f_flow.png", CHARDEV, "character device"),
            ("figure3.png", FIFO, "FIFO"),
        )
    ),
    (
        "figure3-out-is-fifo",
        Bad(("figure3", "--out", "{d}/p"), "--out: {d}/p exists and is not a folder", {"p": FIFO}),
    ),
    (
        "reproduce-out-is-fifo",
        Bad(
            ("reproduce", "--epochs", "1", "--quiet", "--out", "{d}/p"),
            "--out: {d}/p exists and is not a folder",
            {"p": FIFO},
            untouched=(".",),
        ),
    ),
    _train("train-out-is-fifo", "--out {d}/p", expect="not a folder", files={"p": FIFO}),
    (
        "bench-out-is-fifo",
        Bad(
            ("bench", "--full", "--out", "{d}/plot.png"),
            "--out: {d}/plot.png exists and is a FIFO",
            {"plot.png": FIFO},
            untouched=(".",),
        ),
    ),
    _render("render-missing-pose", "--out {d}/out.npz", expect="--pose"),
    # --- figure3
    (
        "figure3-out-under-a-file",
        Bad(("figure3", "--out", "{d}/f.txt/a/figs"), "is not a folder", {"f.txt": "keep"}),
    ),
    (
        "figure3-out-is-file",
        Bad(
            ("figure3", "--out", "{d}/f.txt"),
            "is not a folder",
            {"f.txt": "keep"},
            untouched=(".",),
        ),
    ),
    # --- train
    _train("train-out-under-a-file", "--out {d}/f/run", expect="is not a folder", files={"f": "x"}),
    _train("train-epochs-negative", "--epochs -1", expect="--epochs: expected a positive"),
    _train("train-epochs-zero", "--epochs 0", expect="--epochs: expected a positive"),
    _train("train-epochs-not-int", "--epochs 2.5", expect="--epochs: expected a positive"),
    _train("train-seeds-zero", "--seeds 0", expect="--seeds: expected a positive"),
    _train("train-seed-negative", "--seed -3", expect="--seed: expected a non-negative"),
    _train("train-resume-nothing", "--resume", expect="nothing to resume"),
    _resume("train-resume-empty-folder", {}, "nothing to resume"),
    _resume("train-resume-corrupt", {"checkpoint.pt": b"\x00garbage"}, "truncated or corrupt"),
    _resume(
        "train-resume-bad-config",
        {"checkpoint.pt": b"x", "config.toml": "epochs = ["},
        "config.toml",
    ),
    _resume(
        "train-resume-incomplete",
        {"checkpoint.pt": _checkpoint_bytes({"version": 1})},
        "incomplete",
    ),
    _resume(
        "train-resume-foreign", {"checkpoint.pt": _checkpoint_bytes([1, 2, 3])}, "not a torchnav"
    ),
    _train(
        "train-existing-run",
        "--out {d}/old",
        expect="already holds a run",
        files={"old/metrics.csv": "seed,epoch\n"},
        untouched=("old",),
    ),
    _train(
        "train-out-is-file",
        "--out {d}/f.txt",
        expect="not a folder",
        files={"f.txt": "keep"},
        untouched=(".",),
    ),
    _train("train-unknown-scene", "--scene atlantis", expect="unknown name 'atlantis'"),
    _train(
        "train-bad-scene-file",
        "--scene {d}/bad.toml",
        expect="not valid TOML",
        files={"bad.toml": "walls = ["},
    ),
    _train(
        "train-spawn-outside",
        "--scene {d}/s.toml",
        expect="spawn",
        files={"s.toml": ON_TOML + "spawn = [100, 100, 200, 200]\n"},
    ),
    _train("train-unknown-sensor", "--sensor sonar", expect="--sensor: expected one of gt,"),
    # --- --threads, an option of every subcommand
    *(
        (
            f"{command}-threads-{label}",
            Bad(
                (*SUBCOMMANDS[command], "--threads", value),
                f"--threads: expected a positive integer, got {shown}",
                absent=("o.npz", "figs", "run", "rep"),
            ),
        )
        for command in SUBCOMMANDS
        for label, value, shown in (("zero", "0", "0"), ("text", "two", "'two'"))
    ),
    ("threads-negative", Bad((*SUBCOMMANDS["estimate"], "--threads", "-1"), "--threads: exp")),
    ("audit-steps-zero", Bad(("audit", "--steps", "0"), "--steps: expected a positive")),
    (
        "audit-bad-sensor",
        Bad(
            ("audit", "--sensor", "sonar"),
            "--sensor: expected one of gt, stereo, flow, fused, all, got",
        ),
    ),
    ("audit-bad-scene", Bad(("audit", "--scene", "nowhere"), "--scene:")),
    # --- --config FILE.toml and --set KEY=VALUE (estimate, render, robustness)
    _set("set-unknown-section", "perturbs.dropout=0.1", "perturbs: unknown key"),
    _set("set-unknown-key", "perturb.drop=0.1", "perturb.drop: unknown key"),
    _set("set-no-equals", "perturb.dropout", "expected KEY=VALUE"),
    _set("set-empty-key-part", "perturb..dropout=1", "expected KEY=VALUE"),
    _set(
        "set-wrong-type",
        "perturb.flow_sigma_px=abc",
        "perturb.flow_sigma_px: expected a number like 0.0, got abc",
    ),
    _set("set-bool-for-number", "perturb.pitch_deg=true", "perturb.pitch_deg: expected a number"),
    _set(
        "set-dropout-one",
        "perturb.dropout=1",
        "perturb.dropout: expected a value in [0, 1), got 1.0",
    ),
    _set(
        "set-negative-sigma",
        "perturb.disparity_sigma_px=-0.5",
        "perturb.disparity_sigma_px: expected a value in [0, inf]",
    ),
    _set(
        "set-pitch-too-large",
        "perturb.pitch_deg=45",
        "perturb.pitch_deg: expected a value in [-30, 30]",
    ),
    _set(
        "set-height-below-floor",
        "perturb.height_error_cm=-10",
        "perturb.height_error_cm: expected more than -10 cm",
    ),
    _set("set-seed-negative", "perturb.seed=-1", "perturb.seed: expected a non-negative integer"),
    _set("set-seed-float", "perturb.seed=1.5", "perturb.seed: expected an integer like 0, got 1.5"),
    _set("set-table", "perturb=1", "perturb: is a table"),
    _set("set-training-key", "epochs=3", "epochs: unknown key"),
    _set("set-camera-width", "camera.width=2", "camera.width: expected an integer"),
    (
        "config-missing",
        Bad(_est("fig3", "--config", "{d}/none.toml"), "--config: cannot read {d}/none.toml"),
    ),
    _config("config-not-toml", "perturb = [", "--config: {d}/c.toml is not valid TOML"),
    _config("config-unknown-key", "[perturb]\nnoise = 1\n", "perturb.noise: unknown key"),
    _config("config-wrong-type", '[perturb]\ndropout = "a"\n', "perturb.dropout: expected"),
    _config(
        "config-out-of-range",
        "[perturb]\ndropout = 2.0\n",
        "perturb.dropout: expected a value in [0, 1)",
    ),
    _config("config-unknown-top-key", "scenery = 1\n", "scenery: unknown key"),
    _render(
        "render-set-unknown",
        "--pose 0 0 0 --out {d}/out.npz --set perturb.blur=1",
        expect="perturb.blur: unknown key",
    ),
    _render(
        "render-config-missing",
        "--pose 0 0 0 --out {d}/out.npz --config {d}/x.toml",
        expect="--config: cannot read",
    ),
    _robustness("robustness-set-bad", "--set camera.fov_deg=200", "camera.fov_deg: expected"),
    _robustness("robustness-bad-scene", "--scene nowhere", "--scene:"),
    _robustness("robustness-out-parent-made-then-removed", "--scene nowhere", "--scene:", "no/rob"),
    _robustness("robustness-poses-zero", "--poses 0", "expected a positive integer"),
    ("robustness-out-file", Bad(("robustness", "--out", "{d}/f"), "is not a folder", {"f": "x"})),
    # --- sweep: the spec file and its top level
    (
        "sweep-spec-missing",
        Bad(("sweep", "{d}/no.toml", "--out", "{d}/sw"), "cannot read the spec", absent=("sw",)),
    ),
    _sweep("sweep-spec-not-toml", "[grid\n", "not valid TOML"),
    _sweep("sweep-spec-not-utf8", b"epochs = 1\xff\n", "not a UTF-8 text file"),
    _sweep("sweep-unknown-top-key", "epoch = 3\n" + GRID, "epoch: unknown key"),
    _sweep("sweep-no-epochs", "!seeds = 1\n" + GRID, "epochs: missing"),
    _sweep("sweep-no-seeds", "!epochs = 1\n" + GRID, "seeds: missing"),
    _sweep("sweep-epochs-zero", "!epochs = 0\nseeds = 1\n" + GRID, "epochs: expected a positi"),
    _sweep("sweep-seeds-text", '!epochs = 1\nseeds = "2"\n' + GRID, "seeds: expected a positive"),
    _sweep("sweep-late-epochs-zero", "late_epochs = 0\n" + GRID, "late_epochs: expected a pos"),
    _sweep("sweep-seed-negative", "seed = -1\n" + GRID, "seed: expected a non-negative"),
    _sweep("sweep-x-not-a-key", 'x = "env.step_cm"\n' + GRID, "x: 'env.step_cm' is not a grid"),
    # --- sweep: the grid
    _sweep("sweep-no-grid", "", "grid: empty"),
    _sweep("sweep-empty-grid", "[grid]\n", "grid: empty"),
    _sweep("sweep-grid-not-table", "grid = 3\n", "grid: expected a table"),
    _sweep("sweep-value-not-list", '[grid]\nsensor = "gt"\n', "sensor: expected a list"),
    _sweep("sweep-empty-list", "[grid]\nsensor = []\n", "sensor: empty list"),
    _sweep("sweep-repeated-value", '[grid]\nsensor = ["gt", "gt"]\n', "'gt' is given twice"),
    _sweep("sweep-mistyped-key", '[grid]\n"env.turn" = [20.0]\n', "env.turn: unknown key"),
    _sweep("sweep-unknown-section", '[grid]\n"enviro.turn_deg" = [1.0]\n', "enviro: unknown"),
    _sweep(
        "sweep-wrong-type",
        '[grid]\n"env.turn_deg" = ["20"]\n',
        "env.turn_deg: expected a number like 30.0",
    ),
    _sweep(
        "sweep-out-of-range",
        '[grid]\n"env.turn_deg" = [-5.0]\n',
        "env.turn_deg: expected a positive number",
    ),
    _sweep("sweep-unknown-sensor", '[grid]\nsensor = ["sonar"]\n', "sensor: unknown name"),
    _sweep("sweep-unknown-learner", '[grid]\nlearner = ["sarsa"]\n', "learner: unknown 'sars"),
    _sweep("sweep-table-key", "[grid]\nenv = [1]\n", "env: is a table"),
    _sweep("sweep-grid-seeds", "[grid]\nseeds = [1, 2]\n", "seeds: set it at the spec's top"),
    _sweep(
        "sweep-learning-for-dqn",
        '[grid]\nlearner = ["tabular", "dqn"]\n"learning.alpha" = [0.1]\n',
        "grid (dqn cells): learning: unknown key",
    ),
    _sweep("sweep-unknown-scene", '[grid]\nscene = ["nowhere"]\n', "unknown name 'nowhere'"),
    _sweep("sweep-missing-scene-file", '[grid]\nscene = ["room.toml"]\n', "no such scene file"),
    _sweep("sweep-folder-unknown-key", 'folder = "{scene}"\n' + GRID, "folder: {scene} is not"),
    _sweep("sweep-folder-outside", 'folder = "../x{sensor}"\n' + GRID, "not a relative folder"),
    _sweep(
        "sweep-folder-collision",
        'folder = "one"\n[grid]\nsensor = ["gt", "flow"]\n',
        "share the folder 'one'",
    ),
    _sweep("sweep-folder-is-output", 'folder = "sweep.csv"\n' + GRID, "the sweep's own files"),
    _sweep("sweep-base-missing", 'base = "nope.toml"\n' + GRID, "base: cannot read nope.toml"),
    _sweep("sweep-base-bad-key", "[base]\nturn_deg = 3.0\n" + GRID, "base: turn_deg: unknown"),
    _sweep("sweep-base-not-table", "base = 3\n" + GRID, "base: expected a table"),
    # --- sweep: the options
    _sweep(
        "sweep-unknown-backend",
        GRID,
        "--backend: unknown 'dask'; expected one of ['local'",
        "--backend dask",
    ),
    _sweep(
        "sweep-address-without-ray",
        GRID,
        "--ray-address: only with --backend ray",
        "--ray-address 127.0.0.1:1",
    ),
    _sweep(
        "sweep-address-malformed",
        GRID,
        "--ray-address: expected HOST:PORT",
        "--backend ray --ray-address nowhere",
    ),
    _sweep(
        "sweep-address-unreachable",
        GRID,
        "--ray-address: cannot reach 127.0.0.1:1",
        "--backend ray --ray-address 127.0.0.1:1",
    ),
    _sweep("sweep-workers-zero", GRID, "--workers: expected a positive integer", "--workers 0"),
    (
        "sweep-out-under-a-file",
        Bad(
            ("sweep", "{d}/spec.toml", "--out", "{d}/f/no/sw"),
            "is not a folder",
            {"spec.toml": "epochs = 1\nseeds = 1\n" + GRID, "f": "x"},
        ),
    ),
    (
        "sweep-out-file",
        Bad(
            ("sweep", "{d}/spec.toml", "--out", "{d}/f"),
            "is not a folder",
            {"spec.toml": "epochs = 1\nseeds = 1\n" + GRID, "f": "x"},
        ),
    ),
    (
        "sweep-output-is-folder",
        Bad(
            ("sweep", "{d}/spec.toml", "--out", "{d}/sw"),
            "sweep.csv exists and is a folder",
            {"spec.toml": "epochs = 1\nseeds = 1\n" + GRID, "sw/sweep.csv/": ""},
            untouched=("sw",),
        ),
    ),
    # --- the command itself
    ("unknown-subcommand", Bad(("frobnicate",), "command: expected one of estimate, render,")),
    ("no-arguments", Bad((), "command: required")),
    ("unknown-option", Bad(("estimate", "--scene", "fig3", "--frob"), "--frob: unknown argument")),
]


def _make_files(root: Path, files: dict[str, str | bytes | Node]) -> None:
    for rel, content in files.items():
        path = root / rel
        if rel.endswith("/"):
            path.mkdir(parents=True, exist_ok=True)
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        if content == FIFO:
            os.mkfifo(path)
        elif isinstance(content, Node) and content.kind == "link":
            os.symlink(content.target, path)
        elif content == CHARDEV:
            if os.geteuid() != 0:
                pytest.skip("os.mknod of a device node needs root")
            os.mknod(path, stat.S_IFCHR | 0o666, os.makedev(1, 3))
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            assert isinstance(content, str)
            path.write_text(content)


def _entry(path: Path) -> bytes:
    """A file's bytes, or what the entry is (a FIFO or device is never opened)."""
    mode = os.lstat(path).st_mode
    if stat.S_ISREG(mode):
        return path.read_bytes()
    return f"<{stat.S_IFMT(mode):o}>".encode()


def _listing(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): _entry(p) for p in sorted(folder.rglob("*"))}


def test_bad_input_table_is_large_and_unique():
    names = [name for name, _ in BAD_INPUT]
    assert len(names) == len(set(names))
    assert len(BAD_INPUT) >= 100, len(BAD_INPUT)


@pytest.mark.parametrize(("name", "case"), BAD_INPUT, ids=[name for name, _ in BAD_INPUT])
def test_bad_input(capsys, tmp_path, name, case):
    _make_files(tmp_path, case.files)
    before = {rel: _listing(tmp_path / rel) for rel in case.untouched}
    argv = [a.replace("{d}", str(tmp_path)) for a in case.argv]
    code, out, err = run_cli(capsys, *argv)
    assert code == 2, (code, err)
    assert "Traceback" not in err and "Traceback" not in out
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("torchnav: error: "), err
    assert not lines[0].startswith(("torchnav: error: argument ", "torchnav: error: out: ")), err
    expect = case.expect.replace("{d}", str(tmp_path))
    assert expect in lines[0], (expect, lines[0])
    assert ".tmp" not in lines[0], "the message names a temporary file"
    assert out == ""
    for rel in case.absent:
        assert not (tmp_path / rel).exists(), f"{rel} left behind"
    for rel, listing in before.items():
        assert _listing(tmp_path / rel) == listing, f"{rel} changed"
    assert not list(tmp_path.rglob("*.tmp")), "temporary file left behind"


def test_train_setup_failure_leaves_no_folder(capsys, tmp_path, monkeypatch):
    """A run that fails after its arguments passed validation (here: no start pose can be
    drawn) must not leave a half-made output folder behind."""
    from torchnav.envs.navigation import NavigationEnv

    def fail(self, *args, **kwargs):
        raise ValueError("sample_free_poses: found 0 of 1 poses (simulated)")

    monkeypatch.setattr(NavigationEnv, "reset", fail)
    out = tmp_path / "run"
    code, stdout, err = run_cli(capsys, "train", "--epochs", "1", "--quiet", "--out", str(out))
    assert code == 2 and stdout == ""
    assert err.startswith("torchnav: error: ") and len(err.splitlines()) == 1
    assert not out.exists()


def test_audit_reports_the_near_bin_share_per_sensor(capsys):
    """``torchnav audit --json``: one object per sensor with the near-wall shares."""
    code, out, err = run_cli(capsys, "audit", "--steps", "40", "--robots", "4", "--json")
    assert code == 0 and err == ""
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["sensor"] for r in rows] == ["gt", "stereo", "flow", "fused"]
    for r in rows:
        assert {"near_samples", "near_bin", "far", "far_by_distance", "false_near"} <= set(r)
        assert 0.0 <= r["near_bin"] <= 1.0 and 0.0 <= r["far"] <= 1.0
    assert rows[0]["far"] == 0.0 and rows[0]["false_near"] == 0.0  # ground truth


def test_audit_takes_the_flow_rule_from_set(capsys):
    """``--set flow.no_ground=far`` audits the paper's rule: the same robots and actions
    (the same near-wall samples) and, near walls, more far readings."""
    argv = ("audit", "--steps", "150", "--robots", "8", "--sensor", "flow", "--json")
    code, bound, err = run_cli(capsys, *argv)
    assert code == 0 and err == ""
    code, far, err = run_cli(capsys, *argv, "--set", "flow.no_ground=far")
    assert code == 0 and err == ""
    b, f = json.loads(bound), json.loads(far)
    assert b["near_samples"] == f["near_samples"] > 0
    assert f["far"] > b["far"]  # 150 steps of 8 robots meet frames without ground
    code, _, err = run_cli(capsys, *argv, "--set", "flow.no_ground=near")
    assert code == 2 and "flow.no_ground" in err


# ------------------------------------------------------------- --config, --set, robustness


def test_estimate_config_file_of_a_run_and_set_overrides(capsys, tmp_path):
    """A training run's config.toml is accepted (its learning keys ignored); its perturb
    section changes the sensed distances, and --set applies after the file."""
    from training.qlearning import TrainConfig
    from training.runs import config_toml_text

    cfg = tmp_path / "config.toml"
    text = config_toml_text(TrainConfig(epochs=3))
    cfg.write_text(text.replace("flow_sigma_px = 0.0", "flow_sigma_px = 0.5"))
    base = ("estimate", "--scene", "fig3", "--json", "--sensor", "all")
    code, clean, err = run_cli(capsys, *base)
    assert code == 0 and err == ""
    code, noisy, err = run_cli(capsys, *base, "--config", str(cfg))
    assert code == 0 and err == ""
    (a,), (b,) = json_lines(clean), json_lines(noisy)
    assert a["stereo"] == b["stereo"]  # the flow's noise alone
    assert a["flow"]["distances"] != b["flow"]["distances"]
    code, again, err = run_cli(
        capsys, *base, "--config", str(cfg), "--set", "perturb.flow_sigma_px=0"
    )
    assert code == 0 and json_lines(again) == json_lines(clean)


def test_estimate_set_noise_is_reproducible_from_its_seed(capsys):
    base = ("estimate", "--scene", "fig3", "--json", "--sensor", "stereo", "--set",
            "perturb.disparity_sigma_px=1.0")  # fmt: skip
    outs = [run_cli(capsys, *base, "--set", f"perturb.seed={s}")[1] for s in (0, 0, 1)]
    assert outs[0] == outs[1] != outs[2]


def test_render_set_pitch_changes_depth_and_zero_does_not(capsys, tmp_path):
    arrays = {}
    for name, extra in (("level", ()), ("zero", ("--set", "perturb.pitch_deg=0")),
                        ("pitched", ("--set", "perturb.pitch_deg=5"))):  # fmt: skip
        out = tmp_path / f"{name}.npz"
        code, _, err = run_cli(capsys, "render", "--scene", "fig3", "--pose", "10", "5", "30",
                               "--out", str(out), *extra)  # fmt: skip
        assert code == 0 and err == ""
        arrays[name] = dict(np.load(out))
    assert all(np.array_equal(arrays["level"][k], arrays["zero"][k]) for k in arrays["level"])
    assert not np.array_equal(arrays["level"]["depth"], arrays["pitched"]["depth"])


def test_audit_pitch_trace_writes_its_figure(capsys, tmp_path):
    png = tmp_path / "trace.png"
    code, out, err = run_cli(capsys, "audit", "--pitch-trace", str(png), "--scene", "simple")
    assert code == 0 and err == ""
    assert png.read_bytes().startswith(b"\x89PNG")
    assert re.search(r"simple: 260 frames, 260 with an estimate, largest error 0\.\d+ deg", out)
    code, _, err = run_cli(capsys, "audit", "--pitch-trace", str(tmp_path))
    assert code == 2 and err.strip().endswith("is a folder, expected a file name")


def test_robustness_quick_writes_its_outputs(capsys, tmp_path):
    out = tmp_path / "rob"
    code, stdout, err = run_cli(capsys, "robustness", "--out", str(out), "--quick", "--quiet",
                                "--poses", "12")  # fmt: skip
    assert code == 0 and err == ""
    names = {"robustness.csv", "robustness.png", "robustness.md", "fusion_rules.csv"}
    assert {p.name for p in out.iterdir()} == names
    assert stdout.split() == [
        str(out / n)
        for n in ("robustness.csv", "robustness.png", "robustness.md", "fusion_rules.csv")
    ]
    import csv as csv_module

    rows = list(csv_module.DictReader((out / "robustness.csv").open()))
    assert list(rows[0]) == [
        "perturbation", "level", "poses", "sensor", "within_10pct", "bin_accuracy"
    ]  # fmt: skip
    from torchnav.robustness import QUICK_LEVELS, SENSORS

    levels, k = sum(len(v) for v in QUICK_LEVELS.values()), len(SENSORS)
    assert "noise_both" in {r["perturbation"] for r in rows}
    assert {"stereo-cal", "flow-cal", "fused-cal"} <= {r["sensor"] for r in rows}
    assert [r["poses"] for r in rows[: 2 * k]] == ["free"] * k + ["near"] * k
    assert len(rows) == 2 * k * levels  # 12 free and 12 near poses
    rules = list(csv_module.DictReader((out / "fusion_rules.csv").open()))
    assert list(rules[0])[:3] == ["perturbation", "level", "poses"]
    gt = [r for r in rows if r["sensor"] == "gt"]
    assert all(float(r["within_10pct"]) == 1.0 and float(r["bin_accuracy"]) == 1.0 for r in gt)
    assert (out / "robustness.png").read_bytes()[:4] == b"\x89PNG"


def test_learn_perturbed_runs_and_reuses_finished_runs(tmp_path):
    """Two epochs of one seed per run: every run's metrics, the summary and the figure;
    a second call reuses the finished runs (same curves)."""
    from training.perturbed import MODERATE, learn_perturbed

    levels = {"flow_sigma_px": MODERATE["flow_sigma_px"]}
    first = learn_perturbed(tmp_path / "lp", epochs=2, seeds=1, levels=levels,
                            scenes=("simple",), jobs=1, progress=False)  # fmt: skip
    runs = sorted(p.parent.name for p in (tmp_path / "lp").rglob("metrics.csv"))
    assert runs == ["simple_flow", "simple_fused", "simple_stereo"]
    assert (tmp_path / "lp" / "fig4_perturbed.png").read_bytes()[:4] == b"\x89PNG"
    assert "flow_sigma_px | 0.2 | simple" in (tmp_path / "lp" / "summary.md").read_text()
    again = learn_perturbed(tmp_path / "lp", epochs=2, seeds=1, levels=levels,
                            scenes=("simple",), jobs=1, progress=False)  # fmt: skip
    assert again == first


def test_learn_perturbed_report_reads_the_finished_runs(capsys, tmp_path):
    """``--report`` trains nothing: the study the folder records, its finished runs printed,
    the others "not run"."""
    from training.perturbed import learn_perturbed

    lp = tmp_path / "lp"
    learn_perturbed(lp, epochs=2, seeds=2, levels={"pitch_deg": 5.0}, scenes=("simple",),
                    sensors=("stereo", "fused"), jobs=1, progress=False)  # fmt: skip
    (lp / "summary.md").unlink()
    (lp / "pitch_deg" / "simple_fused" / "run.json").unlink()  # as if still running
    before = {p.relative_to(lp) for p in lp.rglob("*")}
    code, out, err = run_cli(capsys, "learn-perturbed", "--out", str(lp), "--report")
    assert code == 0, err
    assert out.splitlines()[0].startswith("pitch_deg            simple   stereo  mean path")
    assert len(out.splitlines()) == 2  # the one finished run, then "wrote"
    summary = (lp / "summary.md").read_text()
    assert "(2 epochs x 2 seeds)" in summary and summary.count("not run |") == 1
    assert {p.relative_to(lp) for p in lp.rglob("*")} == {*before, Path("summary.md")}
    code, out, err = run_cli(capsys, "learn-perturbed", "--out", str(tmp_path / "x"), "--report")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "out: expected a folder of learn-perturbed runs" in err
