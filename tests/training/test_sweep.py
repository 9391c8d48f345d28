"""``torchnav sweep`` (training.sweep): the spec, cells that are ordinary runs, the results
computed again from the cells' own metrics, rerun and resume, a failing cell, the local and
Ray backends, and ``reproduce`` and ``learn-perturbed`` through the engine.

The bad-input cases of the command are in the CLI's table (tests/torchnav/test_cli.py), a
driver killed mid-sweep in tests/training/test_interrupts.py.
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from torchnav.cli import main
from torchnav.config import ConfigError, EnvConfig
from torchnav.perturb import PerturbConfig
from training.dqn import DQNConfig, DQNTrainConfig
from training.qlearning import QLearningConfig, TrainConfig, train
from training.runs import RunError, config_toml_text, read_metrics
from training.sweep import (
    BACKENDS,
    Spec,
    SweepResult,
    difference_ci,
    field_doc,
    get_backend,
    key_unit,
    load_spec,
    native_stderr_to,
    run_sweep,
    sweep_figure,
    t_quantile,
)

#: The issue's example, as written.
EXAMPLE = """\
epochs = 4
seeds = 2
[grid]
scene = ["simple"]
sensor = ["gt", "stereo"]
"env.turn_deg" = [20.0, 30.0]
"""
FOLDERS = [
    f"scene=simple,sensor={s},env.turn_deg={t}" for s in ("gt", "stereo") for t in (20.0, 30.0)
]


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    """The example spec swept once on the local backend: (spec path, sweep folder)."""
    root = tmp_path_factory.mktemp("sweep")
    spec = root / "example.toml"
    spec.write_text(EXAMPLE)
    out = root / "local"
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    return spec, out


def _files(folder: Path, names=("metrics.csv", "policy.csv", "config.toml")) -> dict[str, bytes]:
    return {f"{c}/{n}": (folder / c / n).read_bytes() for c in FOLDERS for n in names}


# ---------------------------------------------------------------------------- the spec
def test_example_spec_cells(tmp_path):
    path = tmp_path / "example.toml"
    path.write_text(EXAMPLE)
    cells = load_spec(path).cells()
    assert [c.folder for c in cells] == FOLDERS
    for cell in cells:
        sensor, turn = cell.keys["sensor"], cell.keys["env.turn_deg"]
        assert cell.config == TrainConfig(
            scene="simple", sensor=sensor, epochs=4, seeds=2, env=EnvConfig(turn_deg=turn)
        )


def test_dotted_keys_as_tables_are_the_same_spec():
    nested = EXAMPLE.replace('"env.turn_deg" = [20.0, 30.0]\n', "env.turn_deg = [20, 30]\n")
    tables = EXAMPLE.replace('"env.turn_deg" = [20.0, 30.0]\n', "[grid.env]\nturn_deg = [20, 30]\n")
    configs = [c.config for c in Spec.from_toml_text(EXAMPLE).cells()]
    for text in (nested, tables):
        assert [c.config for c in Spec.from_toml_text(text).cells()] == configs


def test_union_of_grids_base_file_learners_and_scene_files(tmp_path):
    """A base from a run's config.toml (its epochs give way to the spec's), two grids (the
    second with the DQN and a dqn. key), folder templates, a scene file beside the spec."""
    sub = tmp_path / "study"
    sub.mkdir()
    (sub / "room.toml").write_text("walls = [[-40, -20, 40, -20], [40, -20, 40, 20], "
                                   "[40, 20, -40, 20], [-40, 20, -40, -20]]\n")  # fmt: skip
    base = TrainConfig(epochs=77, env=EnvConfig(step_cm=3.0), learning=QLearningConfig(alpha=0.1))
    (sub / "base.toml").write_text(config_toml_text(base))
    (sub / "spec.toml").write_text(
        'epochs = 2\nseeds = 1\nseed = 5\nbase = "base.toml"\n'
        '[[grid]]\nfolder = "tab/{scene}_{learning.alpha}"\nscene = ["simple", "room.toml"]\n'
        '"learning.alpha" = [0.2]\n'
        '[[grid]]\nlearner = ["dqn"]\n"dqn.lr" = [0.01]\n[grid.env]\nturn_deg = [15]\n'
    )
    spec = load_spec(sub / "spec.toml")
    cells = spec.cells()
    assert [c.folder for c in cells] == [
        "tab/simple_0.2",
        "tab/room_0.2",
        "learner=dqn,dqn.lr=0.01,env.turn_deg=15",
    ]
    common = {"epochs": 2, "seeds": 1, "seed": 5}
    assert cells[0].config == TrainConfig(
        **common, env=EnvConfig(step_cm=3.0), learning=QLearningConfig(alpha=0.2)
    )
    assert cells[1].config.scene == str((sub / "room.toml").resolve())
    assert cells[2].config == DQNTrainConfig(
        **common, env=EnvConfig(step_cm=3.0, turn_deg=15.0), dqn=DQNConfig(lr=0.01)
    )
    # A grid key of the other learner is refused, naming the grid and the key.
    text = (sub / "spec.toml").read_text().replace('"dqn.lr"', '"learning.alpha"')
    with pytest.raises(ConfigError, match=r"grid 2 \(dqn cells\): learning: unknown key"):
        Spec.from_toml_text(text, "spec.toml", sub).cells()


def test_spec_round_trips_through_its_record():
    import tomli_w

    spec = Spec.from_toml_text('x = "env.turn_deg"\nlate_epochs = 3\n' + EXAMPLE)
    again = Spec.from_toml_text(tomli_w.dumps(spec.to_dict()))
    assert again == spec and again.cells() == spec.cells()


# ---------------------------------------------------------------------------- statistics
def _t_by_integration(p: float, df: int) -> float:
    """Student's t quantile from its density, integrated numerically (Simpson's rule)."""
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)

    def cdf(t: float, n: int = 4000) -> float:
        h = t / n
        f = [c * (1 + (i * h) ** 2 / df) ** (-(df + 1) / 2) for i in range(n + 1)]
        return 0.5 + h / 3 * (f[0] + f[-1] + 4 * sum(f[1:-1:2]) + 2 * sum(f[2:-1:2]))

    lo, hi = 0.0, 100.0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if cdf(mid) < p else (lo, mid)
    return (lo + hi) / 2


@pytest.mark.parametrize("df", [1, 2, 3, 4, 7, 10, 31])
def test_t_quantile_equals_the_integrated_density(df):
    assert t_quantile(0.975, df) == pytest.approx(_t_by_integration(0.975, df), abs=1e-5)
    assert t_quantile(0.9, df) == pytest.approx(_t_by_integration(0.9, df), abs=1e-5)


def test_t_quantile_refuses_bad_arguments():
    with pytest.raises(ValueError, match="df: expected a positive integer"):
        t_quantile(0.975, 0)
    with pytest.raises(ValueError, match=r"p: expected a probability in \[0.5, 1\)"):
        t_quantile(1.0, 3)


# ---------------------------------------------------------------------------- results
def test_sweep_csv_and_summary_from_the_cells_metrics(example):
    """Every number of sweep.csv and summary.md computed again from the cells' metrics.csv
    (read with the csv module), the interval from the integrated t density."""
    _, out = example
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert list(rows[0]) == ["cell", "scene", "sensor", "env.turn_deg", "seed", "epochs",
                             "final_path_cm", "late_mean_path_cm", "steps", "collisions",
                             "late_collision_rate"]  # fmt: skip
    assert [r["cell"] for r in rows] == [f for f in FOLDERS for _ in (0, 1)]
    summary = (out / "summary.md").read_text()
    assert "Fixed: scene = simple" in summary and "Student's t" in summary
    t = _t_by_integration(0.975, 1)
    for folder in FOLDERS:
        metrics = list(csv.DictReader((out / folder / "metrics.csv").open()))
        lates = []
        for seed in (0, 1):
            mine = [m for m in metrics if m["seed"] == str(seed)]
            row = next(r for r in rows if r["cell"] == folder and r["seed"] == str(seed))
            paths = [float(m["path_length_cm"]) for m in mine]
            assert len(mine) == int(row["epochs"]) == 4
            assert float(row["final_path_cm"]) == paths[-1]
            assert float(row["late_mean_path_cm"]) == pytest.approx(sum(paths) / 4, abs=1e-6)
            assert int(row["steps"]) == sum(int(m["steps"]) for m in mine)
            assert int(row["collisions"]) == sum(int(m["collided"]) for m in mine)
            assert row["sensor"] == folder.split(",")[1].split("=")[1]
            lates.append(sum(paths) / 4 / 100)
        mean = sum(lates) / 2
        half = t * abs(lates[0] - lates[1]) / math.sqrt(2) / math.sqrt(2)
        line = next(x for x in summary.splitlines() if x.startswith(f"| {folder} |"))
        assert f"| {mean:.2f} | [{mean - half:.2f}, {mean + half:.2f}] |" in line, line
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "failures.txt").exists()


def test_the_sweep_folder_is_one_hparams_view(example):
    """What TensorBoard's HParams plugin reads from ``--logdir SWEEP_DIR`` (per run, per
    tag, the plugin's content): one session per cell and seed, with the cell's keys and
    the seed, against sweep.csv's late-epoch mean path; every run describes the same
    experiment (so whichever TensorBoard picks, the view lists every key)."""
    from tensorboard.backend.event_processing.event_multiplexer import EventMultiplexer
    from tensorboard.plugins.hparams import metadata

    spec, out = example
    mux = EventMultiplexer().AddRunsFromDirectory(str(out))
    mux.Reload()
    content = mux.PluginRunToTagToContent(metadata.PLUGIN_NAME)
    start_tag = metadata.SESSION_START_INFO_TAG
    starts = {run: metadata.parse_session_start_info_plugin_data(tags[start_tag])
              for run, tags in content.items() if start_tag in tags}  # fmt: skip
    expected = {f"{c}/tb/seed_{s}" for c in FOLDERS for s in (0, 1)}
    assert set(starts) == expected
    late = {f"{r['cell']}/tb/seed_{r['seed']}": float(r["late_mean_path_cm"])
            for r in csv.DictReader((out / "sweep.csv").open())}  # fmt: skip
    for run, start in starts.items():
        cell, seed = run.split("/tb/seed_")
        keys = dict(part.split("=") for part in cell.split(","))
        assert {k: v.WhichOneof("kind") for k, v in start.hparams.items()} == {
            "cell": "string_value", "scene": "string_value", "sensor": "string_value",
            "env.turn_deg": "number_value", "seed": "number_value",
        }  # fmt: skip
        assert start.hparams["cell"].string_value == cell
        assert start.hparams["sensor"].string_value == keys["sensor"]
        assert start.hparams["env.turn_deg"].number_value == float(keys["env.turn_deg"])
        assert start.hparams["seed"].number_value == int(seed)
        (metric,) = mux.Scalars(run, "hparam/late_mean_path_cm")
        assert metric.value == pytest.approx(late[run], rel=1e-6)
    experiments = {content[run][metadata.EXPERIMENT_TAG] for run in starts}
    assert len(experiments) == 1
    experiment = metadata.parse_experiment_plugin_data(experiments.pop())
    assert [h.name for h in experiment.hparam_infos] == [
        "cell", "scene", "sensor", "env.turn_deg", "seed"
    ]  # fmt: skip
    turn = next(h for h in experiment.hparam_infos if h.name == "env.turn_deg")
    assert [v.number_value for v in turn.domain_discrete.values] == [20.0, 30.0]
    assert [m.name.tag for m in experiment.metric_infos] == ["hparam/late_mean_path_cm"]
    # A rerun leaves the finished cells' events as they were.
    events = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.glob("*/tb/*/*")}
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.glob("*/tb/*/*")} == events


def _result(spec: Spec, late_m: dict[str, list[float]]) -> SweepResult:
    """A finished sweep of ``spec`` whose cells' seeds had these late mean paths (m)."""
    cells = spec.cells()
    rows = [{"cell": c.folder, "seed": s, "late_mean_path_cm": 100 * v, "final_path_cm": 0.0,
             "collisions": 0} for c in cells for s, v in enumerate(late_m[c.folder])]  # fmt: skip
    infos = {c.folder: {} for c in cells}
    return SweepResult(Path("sw"), cells, infos, {}, rows, "local", 1, 0.0)


def _whiskers(ax) -> list[float]:
    """The lower and upper ends of every interval drawn."""
    from matplotlib.collections import LineCollection

    ends = [y for c in ax.collections if isinstance(c, LineCollection)
            for seg in c.get_segments() for _, y in seg]  # fmt: skip
    return ends


def test_sweep_figure_of_a_categorical_key_draws_points_with_clipped_intervals():
    import matplotlib.pyplot as plt

    spec = Spec.from_toml_text('epochs = 5\nseeds = 3\n[grid]\nsensor = ["gt", "stereo"]\n')
    late = {"sensor=gt": [0.1, 0.1, 3.0], "sensor=stereo": [2.0, 2.1, 2.2]}
    fig = sweep_figure(spec, _result(spec, late))
    ax = fig.axes[0]
    (line,) = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert line.get_linestyle() == "None"  # points, not a line between sensors
    assert [t.get_text() for t in ax.get_xticklabels()] == ["gt", "stereo"]
    assert "95 % CI" in ax.get_title()
    ends = _whiskers(ax)
    assert min(ends) == 0.0  # gt's interval reaches below 0 m: clipped there
    assert max(ends) > 3.0
    assert ax.get_xlabel() == "sensor"
    plt.close(fig)


def test_sweep_figure_of_a_numeric_key_draws_lines_and_names_the_unit():
    import matplotlib.pyplot as plt

    spec = Spec.from_toml_text('epochs = 5\nseeds = 1\n[grid]\n"env.turn_deg" = [20.0, 30.0]\n')
    late = {"env.turn_deg=20.0": [1.0], "env.turn_deg=30.0": [2.0]}
    fig = sweep_figure(spec, _result(spec, late))
    ax = fig.axes[0]
    (line,) = [ln for ln in ax.get_lines() if ln.get_marker() == "o"]
    assert line.get_linestyle() == "-"
    assert ax.get_xlabel() == "env.turn_deg (deg)"
    assert "CI" not in ax.get_title()  # one seed: no interval drawn, none named
    plt.close(fig)


def test_key_units_come_from_the_field_and_its_documentation():
    config = TrainConfig()
    assert key_unit(config, "env.turn_deg") == "deg"
    assert key_unit(config, "env.clearance") == "cm"  # "Minimum distance ..., cm."
    assert key_unit(config, "learning.alpha") == ""
    assert key_unit(config, "sensor") == ""
    assert field_doc(config, "env.clearance").startswith("Minimum distance of a start pose")


def test_cells_are_ordinary_runs(example, tmp_path):
    """A cell's folder is what torchnav train writes for its configuration, and it can be
    rerun from its config.toml and resumed alone."""
    spec, out = example
    cell = load_spec(spec).cells()[3]
    folder = out / cell.folder
    train(cell.config, tmp_path / "direct", progress=False)
    for name in ("metrics.csv", "policy.csv", "config.toml"):
        assert (folder / name).read_bytes() == (tmp_path / "direct" / name).read_bytes()
    argv = ["train", "--config", str(folder / "config.toml"), "--out", str(tmp_path / "again")]
    assert main([*argv, "--quiet"]) == 0
    again = (tmp_path / "again" / "metrics.csv").read_bytes()
    assert again == (folder / "metrics.csv").read_bytes()
    shutil.copytree(folder, tmp_path / "copy")
    assert main(["train", "--out", str(tmp_path / "copy"), "--resume", "--epochs", "6",
                 "--quiet"]) == 0  # fmt: skip
    rows = read_metrics(tmp_path / "copy" / "metrics.csv")
    assert [r["epoch"] for r in rows if r["seed"] == 0] == list(range(6))


def test_rerun_skips_finished_cells_and_another_spec_is_refused(example, capsys):
    spec, out = example
    before = {p: p.stat().st_mtime_ns for p in out.rglob("metrics.csv")}
    assert len(before) == 4
    capsys.readouterr()
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.rglob("metrics.csv")} == before
    other = spec.with_name("other.toml")
    other.write_text(EXAMPLE.replace("epochs = 4", "epochs = 5"))
    files = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    capsys.readouterr()
    assert main(["sweep", str(other), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "holds a sweep of another spec (epochs: 4 there, 5 here)" in err
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == files


def test_a_failing_cell_is_reported_and_the_others_finish(tmp_path, capsys):
    """No start pose lies 1000 cm from every wall: that cell fails in its worker."""
    spec = tmp_path / "spec.toml"
    spec.write_text('epochs = 2\nseeds = 1\n[grid]\n"env.clearance" = [1000.0, 2.0]\n')
    out = tmp_path / "sw"
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert lines[0].startswith("torchnav: error: 1 of 2 cells failed")
    assert f"{out / 'env.clearance=1000.0'} (SamplingError: sample_free_poses" in lines[0]
    assert "Traceback" in (out / "failures.txt").read_text()
    good = out / "env.clearance=2.0"
    assert len(read_metrics(good / "metrics.csv")) == 2
    rows = list(csv.DictReader((out / "sweep.csv").open()))
    assert [r["cell"] for r in rows] == ["env.clearance=2.0"]
    assert "| env.clearance=1000.0 | 1000.0 | failed |" in (out / "summary.md").read_text()
    mtime = (good / "metrics.csv").stat().st_mtime_ns
    assert main(["sweep", str(spec), "--out", str(out), "--quiet"]) == 2
    assert (good / "metrics.csv").stat().st_mtime_ns == mtime


# ---------------------------------------------------------------------------- backends
def test_backends_table_names_the_valid_ones():
    assert list(BACKENDS) == ["local", "ray"]
    with pytest.raises(RunError, match=r"--backend: unknown 'dask'; expected one of \['local', "):
        get_backend("dask")


def test_ray_backend_without_the_extra_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    spec = tmp_path / "spec.toml"
    spec.write_text(EXAMPLE)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sw"), "--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "torchnav: error: --backend ray: Ray is not installed; install the extra: "
        "pip install 'torchnav[ray]'\n"
    )
    assert not (tmp_path / "sw").exists()


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ray_backend_equals_local(example, tmp_path):
    """A local Ray with 2 CPUs, started and shut down by the sweep: every cell's files and
    sweep.csv byte for byte as on the local backend."""
    ray = pytest.importorskip("ray")
    spec, local = example
    result = run_sweep(load_spec(spec), tmp_path / "ray", backend="ray", workers=2, progress=False)
    assert not ray.is_initialized()
    assert result.backend == "ray" and not result.failures
    assert _files(tmp_path / "ray") == _files(local)
    assert (tmp_path / "ray" / "sweep.csv").read_bytes() == (local / "sweep.csv").read_bytes()


def test_native_stderr_goes_to_the_log_not_the_terminal(tmp_path, capfd):
    """What C code writes on file descriptor 2 (as Ray's C++ logging does) ends up in the
    log, appended; the terminal does not see it."""
    log = tmp_path / "sw" / "ray.log"
    with native_stderr_to(log):
        os.write(2, b"native line\n")
    with native_stderr_to(log):
        os.write(2, b"second\n")
    assert capfd.readouterr().err == ""
    assert log.read_bytes() == b"native line\nsecond\n"
    print("after", file=sys.stderr)  # stderr is the terminal's again
    assert capfd.readouterr().err == "after\n"


def test_native_stderr_of_a_failed_start_writes_no_folder(tmp_path, capfd):
    log = tmp_path / "sw" / "ray.log"
    with pytest.raises(RuntimeError), native_stderr_to(log):
        os.write(2, b"cannot start\n")
        raise RuntimeError("no")
    assert not log.parent.exists() and capfd.readouterr().err == ""


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ray_sweep_prints_nothing_of_rays_own_in_an_empty_home(tmp_path):
    """Ray's first start in a new HOME logs from its C++ code on stderr (a new
    authentication token, ...): that goes to the sweep's ray.log, the terminal stays
    quiet under --quiet."""
    pytest.importorskip("ray")
    spec, home = tmp_path / "spec.toml", tmp_path / "home"
    spec.write_text('epochs = 2\nseeds = 1\n[grid]\nsensor = ["gt"]\n')
    home.mkdir()
    env = {**os.environ, "HOME": str(home), "OMP_NUM_THREADS": "1"}
    argv = ["sweep", str(spec), "--out", str(tmp_path / "sw"), "--backend", "ray", "--quiet"]
    cmd = [sys.executable, "-m", "torchnav.cli", *argv, "--workers", "1"]
    done = subprocess.run(cmd, env=env, capture_output=True, timeout=240)
    assert (done.returncode, done.stderr.decode()) == (0, "")
    assert (tmp_path / "sw" / "sensor=gt" / "run.json").is_file()


#: A tiny sweep for the multi-node cluster: three cells, one CPU each.
CLUSTER_SPEC = 'epochs = {epochs}\nseeds = 1\n[grid]\n"env.turn_deg" = [20.0, 25.0, 30.0]\n'
CLUSTER_FOLDERS = [f"env.turn_deg={t}" for t in (20.0, 25.0, 30.0)]


@pytest.fixture
def cluster(monkeypatch):
    """Ray's multi-node test cluster on this machine: a head without CPUs and two worker
    nodes of one CPU each (each its own raylet), so that every cell runs on a worker
    node. Its processes' temporary folder is a fresh one (``TMPDIR``), where the cells'
    Ray tasks lay out their folders. Yields (cluster, worker nodes, that folder)."""
    cluster_utils = pytest.importorskip("ray.cluster_utils")
    tmp = Path(tempfile.mkdtemp(prefix="tn", dir="/tmp"))  # short: Ray's sockets live here
    monkeypatch.setenv("TMPDIR", str(tmp))
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    cluster = cluster_utils.Cluster(
        initialize_head=True, head_node_args={"num_cpus": 0}, enable_token_auth=False
    )
    try:
        nodes = [cluster.add_node(num_cpus=1) for _ in range(2)]
        cluster.wait_for_nodes()
        yield cluster, nodes, tmp
    finally:
        cluster.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)


def _cell_files(folder: Path) -> dict[str, bytes]:
    names = ("metrics.csv", "policy.csv", "config.toml", "q_table.pt")
    files = {f"{c}/{n}": (folder / c / n).read_bytes() for c in CLUSTER_FOLDERS for n in names}
    files["sweep.csv"] = (folder / "sweep.csv").read_bytes()
    return files


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_ray_sweep_on_a_multi_node_cluster_equals_local(cluster, tmp_path):
    """A sweep driver connecting to the cluster's address: every cell's files and
    sweep.csv byte for byte as on the local backend."""
    ray = pytest.importorskip("ray")
    cluster, _, _ = cluster
    spec = load_spec(_write(tmp_path / "spec.toml", CLUSTER_SPEC.format(epochs=3)))
    result = run_sweep(spec, tmp_path / "ray", backend="ray", address=cluster.address,
                       progress=False)  # fmt: skip
    assert not ray.is_initialized()  # the driver's connection is closed, the cluster runs
    assert result.backend == "ray" and not result.failures
    run_sweep(spec, tmp_path / "local", workers=2, progress=False)
    assert _cell_files(tmp_path / "ray") == _cell_files(tmp_path / "local")


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_worker_node_killed_mid_sweep_has_its_cell_rerun_elsewhere(cluster, tmp_path):
    """Both worker nodes train a cell when one is killed (``Cluster.remove_node``): the
    cell it ran is retried on the other node, the sweep (a ``torchnav sweep`` driver
    given ``--ray-address``) finishes, and every cell equals a local run's."""
    cluster, nodes, tmp = cluster
    spec = _write(tmp_path / "spec.toml", CLUSTER_SPEC.format(epochs=20))
    out = tmp_path / "ray"
    argv = ["sweep", str(spec), "--out", str(out), "--backend", "ray", "--quiet",
            "--ray-address", cluster.address]  # fmt: skip
    driver = subprocess.Popen([sys.executable, "-m", "torchnav.cli", *argv], env=dict(os.environ),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    try:
        training = lambda: list(tmp.glob("torchnav-cell-*/cell/tb"))  # noqa: E731
        deadline = time.monotonic() + 90
        while len(training()) < 2:  # a cell on each node
            assert driver.poll() is None, driver.communicate()
            assert time.monotonic() < deadline, "no two cells training within 90 s"
            time.sleep(0.05)
        cluster.remove_node(nodes[0], allow_graceful=False)
        _, err = driver.communicate(timeout=120)
    finally:
        if driver.poll() is None:
            driver.kill()
    # Each node was training a cell when one was killed (the loop above); whether the killed
    # worker still removes its folder depends on how fast it dies, so nothing is read there.
    assert (driver.returncode, err.decode()) == (0, "")
    run_sweep(load_spec(spec), tmp_path / "local", workers=2, progress=False)
    assert _cell_files(out) == _cell_files(tmp_path / "local")


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


# ---------------------------------------------------------------------------- the engine's users
def test_reproduce_runs_its_spec_and_equals_direct_runs(tmp_path):
    from training.reproduce import SPEC, reproduce

    out = tmp_path / "rep"
    pairs = (("simple", "gt"), ("complex", "stereo"))
    reproduce(out, epochs=3, seeds=2, experiments=pairs, progress=False, jobs=2)
    for scene, sensor in pairs:
        direct = tmp_path / f"direct_{scene}_{sensor}"
        train(TrainConfig(scene=scene, sensor=sensor, epochs=3, seeds=2), direct, progress=False)
        for name in ("metrics.csv", "config.toml"):
            got = (out / f"{scene}_{sensor}" / name).read_bytes()
            assert got == (direct / name).read_bytes()
    import dataclasses
    import tomllib

    shipped = dataclasses.replace(load_spec(SPEC), epochs=3, seeds=2)
    assert tomllib.loads((out / "sweep.toml").read_text()) == shipped.to_dict()


def test_learn_perturbed_runs_are_ordinary_runs(tmp_path):
    from training.perturbed import learn_perturbed, perturbed_spec, report

    out = tmp_path / "lp"
    result = learn_perturbed(out, epochs=2, seeds=2, levels={"dropout": 0.15},
                             scenes=("simple",), sensors=("stereo", "fused"), jobs=2,
                             progress=False)  # fmt: skip
    assert set(result["runs"]) == {("dropout", "simple", "stereo"), ("dropout", "simple", "fused")}
    config = TrainConfig(sensor="fused", epochs=2, seeds=2, perturb=PerturbConfig(dropout=0.15))
    train(config, tmp_path / "direct", progress=False)
    for name in ("metrics.csv", "config.toml"):
        got = (out / "dropout" / "simple_fused" / name).read_bytes()
        assert got == (tmp_path / "direct" / name).read_bytes()
    summary = (out / "summary.md").read_text()
    assert "fused vs better cue" in summary and "| dropout | 0.15 | simple |" in summary
    assert (out / "fig4_perturbed.png").read_bytes()[:4] == b"\x89PNG"
    # the verdict is the interval of the difference of the per-seed means (here: 2 epochs)
    per_seed = {}
    for sensor in ("stereo", "fused"):
        rows = read_metrics(out / "dropout" / f"simple_{sensor}" / "metrics.csv")
        per_seed[sensor] = [
            sum(float(r["path_length_cm"]) for r in rows if int(r["seed"]) == s) / 200
            for s in (0, 1)
        ]  # fmt: skip
    diff, half = difference_ci(per_seed["fused"], per_seed["stereo"])
    verdict, got_diff, got_half = result["verdicts"][("dropout", "simple")]
    assert (got_diff, got_half) == pytest.approx((diff, half))
    assert verdict == ("better" if diff > half else "worse" if diff < -half else "equal")
    assert f"| {verdict} ({diff:+.2f} ± {half:.2f}) |" in summary
    with pytest.raises(RunError, match="levels: unknown perturbation 'fog'"):
        learn_perturbed(out, levels={"fog": 1.0})
    # a run not finished reads "not run", and the report is written all the same
    (out / "dropout" / "simple_fused" / "run.json").unlink()
    spec = perturbed_spec(2, 2, {"dropout": 0.15}, ("simple",), ("stereo", "fused"))
    partial = report(out, spec)
    assert set(partial["runs"]) == {("dropout", "simple", "stereo")} and not partial["verdicts"]
    assert "| not run |" in (out / "summary.md").read_text()
    with pytest.raises(RunError, match="out: expected a folder of learn-perturbed runs"):
        report(tmp_path / "direct", spec)


def test_difference_ci_is_antisymmetric_and_needs_two_values():
    a, b = [10.0, 12.0, 11.0, 13.0], [9.0, 9.5, 11.0]
    diff, half = difference_ci(a, b)
    assert difference_ci(b, a) == pytest.approx((-diff, half))
    assert diff == pytest.approx(11.5 - 9.833333333333334)
    assert difference_ci([1.0], a) == (1.0 - 11.5, None)


def test_the_shipped_specs_load_and_the_calibration_study_is_its_documented_grid():
    import itertools

    import training

    folder = Path(training.__file__).parent / "specs"
    names = {p.name for p in folder.glob("*.toml")}
    assert {"reproduce.toml", "learn-perturbed.toml", "calibrated-pitch.toml"} <= names
    for name in names:
        assert load_spec(folder / name).cells()
    spec = load_spec(folder / "calibrated-pitch.toml")
    cells = {
        (c.config.perturb.pitch_deg, c.config.stereo.calibration, c.config.flow.calibration,
         c.config.scene, c.config.sensor)
        for c in spec.cells()
    }  # fmt: skip
    rooms, cal = ("simple", "complex"), ("none", "ground-plane")
    grid = {(p, s, "none", r, n) for p, s, r, n in itertools.product(
        (0.0, 5.0), cal, rooms, ("stereo", "fused"))}  # fmt: skip
    grid |= {(p, "none", "none", r, "flow") for p in (0.0, 5.0) for r in rooms}
    grid |= {(5.0, "none", "ground-plane", r, "flow") for r in rooms}
    grid |= {(5.0, "ground-plane", "ground-plane", r, "fused") for r in rooms}
    assert cells == grid and len(spec.cells()) == 24
    assert (spec.epochs, spec.seeds, spec.late_epochs) == (100, 4, 50)  # docs/robustness.md
