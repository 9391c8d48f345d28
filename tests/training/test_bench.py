"""The benchmark: its one-frame-at-a-time baseline does the same work, and a tiny run.

Timings are never asserted (the machines are noisy); only that the baseline computes what
the torch pipelines compute and that the report has its keys.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from layers import FlowParams, FlowPerception, StereoParams, StereoPerception
from torchnav.camera import Camera
from torchnav.kinematics import sample_free_poses
from torchnav.render import render_depth
from torchnav.scene import FIG3_POSE, get_scene
from torchnav.sensors import IMAGE_SENSOR_NAMES
from torchnav.signals import curvilinear_flow, disparity
from training.baselines import (
    BaselineFlow,
    BaselineStereo,
    VectorizedFlow,
    VectorizedStereo,
    render_frame,
)
from training.perturbed import MODERATE

CAM = Camera()
DIRS = (60.0, 0.0, -60.0)


def _frames(scene_name: str, n: int, seed: int):
    scene = get_scene(scene_name)
    poses = sample_free_poses(scene, n, seed)
    if scene_name == "simple":  # the Fig. 3 pose and motion too
        x, z, h = FIG3_POSE
        poses[0] = torch.tensor([x, z, math.radians(h)], dtype=torch.float64)
    a = torch.arange(n) % 3
    v = torch.where(a == 0, 2.0, 0.0).double()
    turn = math.radians(30.0)
    w = torch.where(a == 1, turn, torch.where(a == 2, -turn, 0.0)).double()
    v[0], w[0] = 0.0, turn
    depth, valid = render_depth(scene, poses, CAM, method="mesh")
    x, y = CAM.grid(torch.float64)
    flow = curvilinear_flow(depth, valid, x, y, CAM.focal_length, v, w)
    disp = disparity(depth, valid, CAM.focal_length, StereoParams().baseline)
    return scene, poses, depth, valid, disp, flow


@pytest.mark.parametrize("kind", ["loop", "vectorized"])
@pytest.mark.parametrize("scene_name", ["simple", "complex"])
def test_baselines_equal_the_torch_pipelines(scene_name: str, kind: str) -> None:
    _, _, _, valid, disp, flow = _frames(scene_name, 6, 4)
    x, y = CAM.grid(torch.float64)
    f = CAM.focal_length
    ref_s = StereoPerception(x, y, f)(disp, valid)
    ref_f = FlowPerception(x, y, f)(flow, valid)
    stereo_cls, flow_cls = (
        (BaselineStereo, BaselineFlow) if kind == "loop" else (VectorizedStereo, VectorizedFlow)
    )
    bs = stereo_cls(x.numpy(), f, StereoParams(), DIRS)
    bf = flow_cls(x.numpy(), y.numpy(), f, CAM.mount_height, FlowParams(), DIRS)
    for k in range(disp.shape[0]):
        s = bs(disp[k].numpy(), valid[k].numpy())
        np.testing.assert_allclose(s["distances"], ref_s.distances[k].numpy(), rtol=1e-9)
        np.testing.assert_allclose(
            s["confidence"], ref_s.confidence[k].numpy(), rtol=1e-9, atol=1e-15
        )
        f = bf(flow[k].numpy(), valid[k].numpy())
        np.testing.assert_allclose(f["distances"], ref_f.distances[k].numpy(), rtol=1e-9)
        np.testing.assert_allclose(
            f["confidence"], ref_f.confidence[k].numpy(), rtol=1e-9, atol=1e-15
        )
        assert f["omega"] == pytest.approx(float(ref_f.yaw_rate[k]), rel=1e-9, abs=1e-15)
        assert f["v_trans"] == pytest.approx(float(ref_f.v_trans[k]), rel=1e-9, abs=1e-15)
        assert f["v_trans_confidence"] == pytest.approx(
            float(ref_f.v_trans_confidence[k]), rel=1e-9, abs=1e-15
        )


def test_baseline_renderer_equals_the_mesh_path() -> None:
    scene, poses, depth, valid, _, _ = _frames("complex", 3, 9)
    x, y = CAM.grid(torch.float64)
    tri = scene.triangles.numpy()
    for k in range(poses.shape[0]):
        d, ok = render_frame(
            tri,
            poses[k].numpy(),
            x.numpy(),
            y.numpy(),
            CAM.focal_length,
            CAM.mount_height,
            CAM.max_range,
        )
        assert np.array_equal(ok, valid[k].numpy())
        np.testing.assert_allclose(d, depth[k].numpy(), rtol=1e-9, atol=1e-9)


def _tiny(run_bench=None, **kw):
    if run_bench is None:
        from training.bench import run_bench

    args = dict(
        progress=False,
        resolution=16,
        batches=(1, 2),
        env_sizes=(1, 2),
        env_steps=2,
        baseline_frames=1,
        trimesh_frames=1,
        min_time=0.0,
        image_sizes=(1,),
        image_steps=1,
        learner_epochs=1,
        dqn_robots=(1, 2),
    )
    args.update(kw)
    return run_bench(**args)


def test_run_bench_tiny_report_has_its_keys(tmp_path) -> None:
    r = _tiny(
        full=True,
        full_resolutions=(12,),
        full_batches=(3,),
        out=tmp_path / "s.png",
        bounded_batch=5,
        bounded_resolution=12,
        bounded_chunk_pixels=2 * 144,
    )
    json.dumps(r)  # JSON-ready
    native = r["native"]["layers"]["native"]
    backends = {"reference", "torch", "native"} if native else {"reference", "torch"}
    for key in ("render", "render_mesh"):
        assert set(r[key]) == {"1", "2", "3"} and all(v > 0 for v in r[key].values())
    for key in ("stereo", "flow"):
        assert set(r[key]) == backends
        assert all(set(v) == {"1", "2", "3"} and min(v.values()) > 0 for v in r[key].values())
        assert set(r["ratio"][key]) == backends
    assert set(r["env"]) == ({"native", "torch"} if native else {"torch"})
    if "skipped" not in r["image_sensors"]:  # OpenCV (the extra 'images') is there
        assert set(r["image_sensors"]) == set(IMAGE_SENSOR_NAMES)
        for costs in r["image_sensors"].values():
            assert set(costs) == {"1"} and all(v > 0 for v in costs.values())
    perturbed = r["perturbed"]
    assert set(perturbed["ms"]) == {"stereo", "flow", "fused"}
    for sensor, table in perturbed["ms"].items():
        assert set(table) == {"none", *MODERATE}
        assert all(set(v) == {"1", "2"} for v in table.values())
        for name, ratios in perturbed["ratio"][sensor].items():
            assert ratios == {n: table[name][n] / table["none"][n] for n in ("1", "2")}
    for rates in r["env"].values():
        assert set(rates) == {"gt", "stereo", "flow", "fused"}
        assert all(set(v) == {"1", "2"} for v in rates.values())
    learners = r["learners"]
    assert set(learners["dqn"]) == {"1", "2"}  # the tests run with torchrl
    for item in (learners["tabular"], *learners["dqn"].values()):
        assert item["steps"] >= 1 and item["steps_per_s"] > 0 and item["steps_per_cpu_s"] > 0
    assert learners["tabular"]["steps"] >= 4  # four seeds, one epoch each
    assert learners["dqn"]["2"]["steps"] % 2 == 0  # two robots a step
    assert set(r["baseline"]) == {"loop", "vectorized"}
    assert set(r["baseline"]["loop"]) == {"render", "stereo", "flow"}
    assert set(r["baseline"]["vectorized"]) == {"stereo", "flow"}
    assert r["ratio"]["batch"] == 2
    assert set(r["load"]) == {"load_before", "load_after", "median_repeat_spread", "trusted",
                              "reason"}  # fmt: skip
    assert {"exp_per_s", "stereo", "flow", "exps_per_frame", "flow_over_bound"} <= set(
        r["exp_bound"]
    )
    assert r["threads"] == torch.get_num_threads()
    assert r["machine"]["cpu_count"] >= 1 and r["machine"]["processor"]
    assert r["trimesh"]["rays"] == 16 * 16 and r["trimesh"]["ours_mesh"] > 0
    assert set(r["resolutions"]) == {"16x16", "12x12"}
    assert r["peak_rss_mb"] > 0
    assert (tmp_path / "s.png").stat().st_size > 1000
    b = r["bounded"]  # measured in its own process
    assert (b["batch"], b["resolution"], b["chunk_pixels"], b["chunk_frames"]) == (5, 12, 288, 2)
    assert b["stereo_fps"] > 0 and b["flow_fps"] > 0 and b["finite"]
    assert 0 < b["baseline_rss_mb"] <= b["stereo_peak_rss_mb"] <= b["peak_rss_mb"]
    assert b["threads"] == torch.get_num_threads()


def test_bounded_bad_chunk_pixels() -> None:
    from training.bench import measure_bounded

    with pytest.raises(ValueError, match="chunk_pixels"):
        measure_bounded("complex", 4, 12, 0, False)


def test_cli_bench_json(monkeypatch, capsys) -> None:
    import training.bench as bench
    from torchnav.cli import main

    seen = {}
    original = bench.run_bench

    def tiny(full: bool, progress: bool, **kw):
        seen["args"] = (full, progress, kw)
        return _tiny(original, env_sizes=(1,), **kw)

    monkeypatch.setattr(bench, "run_bench", tiny)
    assert main(["bench", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert seen["args"] == (False, False, {})
    assert {"render", "stereo", "flow", "env", "baseline", "exp_bound", "threads"} <= set(out)


def test_cli_bench_out_needs_full(capsys, tmp_path) -> None:
    from torchnav.cli import main

    assert main(["bench", "--out", str(tmp_path / "p.png")]) == 2
    assert "--full" in capsys.readouterr().err
    assert main(["bench", "--full", "--out", str(tmp_path / "no" / "p.png")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_load_report_says_when_ratios_cannot_be_trusted(monkeypatch) -> None:
    import training.bench as bench

    monkeypatch.setattr(bench, "_SPREADS", [1.02, 1.05, 1.01])
    quiet = bench._load_report(0.1)
    assert quiet["trusted"] and quiet["reason"] == ""
    busy = bench._load_report(1.7)
    assert not busy["trusted"] and "load average 1.70" in busy["reason"]
    monkeypatch.setattr(bench, "_SPREADS", [1.6, 2.0, 1.1])
    noisy = bench._load_report(None)
    assert not noisy["trusted"] and "repeats disagree by 60 %" in noisy["reason"]


def test_cli_bench_text_hides_ratios_on_a_busy_machine(monkeypatch, capsys) -> None:
    import training.bench as bench
    from torchnav.cli import main

    original = bench.run_bench

    def busy(full: bool, progress: bool, on_table):
        def report(name, result):
            if name == "done":
                result["load"] = {**result["load"], "trusted": False,
                                  "reason": "load average 3.00 before the run"}  # fmt: skip
            on_table(name, result)

        return _tiny(original, env_sizes=(1,), on_table=report)

    monkeypatch.setattr(bench, "run_bench", busy)
    assert main(["bench"]) == 0
    out = capsys.readouterr().out
    assert "machine busy (load average 3.00 before the run): ratios not shown" in out
    assert "x numpy" not in out


def test_cli_bench_prints_each_table_as_it_is_measured(monkeypatch, capsys) -> None:
    """Each part's table is on stdout when its measurement ends, not only at the end."""
    import training.bench as bench
    from torchnav.cli import main

    original = bench.run_bench
    parts: list[tuple[str, str]] = []

    def watched(full: bool, progress: bool, on_table):
        def report(name, result):
            on_table(name, result)
            parts.append((name, capsys.readouterr().out))

        return _tiny(original, env_sizes=(1,), on_table=report)

    monkeypatch.setattr(bench, "run_bench", watched)
    assert main(["bench"]) == 0
    out = dict(parts)
    assert [name for name, _ in parts] == [
        "start", "perception", "env", "perturbed", "image_sensors", "learners", "done"
    ]  # fmt: skip
    assert out["start"].startswith("threads 1, ")
    assert "render" in out["perception"] and "stereo numpy" in out["perception"]
    assert "robot steps/s" in out["env"] and "frames/s" not in out["env"]
    assert "env flow unperturbed" in out["perturbed"] and "pitch_deg" in out["perturbed"]
    assert "tabular, 4 seeds" in out["learners"]
    assert "ratios" in out["done"]


def test_cli_bench_says_first_that_the_machine_is_busy(monkeypatch, capsys) -> None:
    import training.bench as bench
    from torchnav.cli import main

    original = bench.run_bench
    reason = "load average 3.00 before the run (limit 0.5); 2 other processes running"
    busy = {"load_before": 3.0, "running_others": 2, "busy": True, "reason": reason}
    monkeypatch.setattr(bench, "early_load", lambda: busy)
    monkeypatch.setattr(bench, "run_bench", lambda full, progress, on_table: _tiny(
        original, env_sizes=(1,), on_table=on_table))  # fmt: skip
    assert main(["bench"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == (
        "machine busy (load average 3.00 before the run (limit 0.5); 2 other processes "
        "running): the rates will be low and may not compare"
    )
    assert "frames/s" in lines[2]


def test_early_load_reads_the_load_and_the_running_processes(monkeypatch) -> None:
    import training.bench as bench

    monkeypatch.setattr(bench, "_loadavg", lambda: 0.1)
    monkeypatch.setattr(bench, "_running_others", lambda: 0)
    assert bench.early_load() == {"load_before": 0.1, "running_others": 0, "busy": False,
                                  "reason": ""}  # fmt: skip
    monkeypatch.setattr(bench, "_loadavg", lambda: 1.7)
    monkeypatch.setattr(bench, "_running_others", lambda: 1)
    early = bench.early_load()
    assert early["busy"] and early["reason"] == (
        "load average 1.70 before the run (limit 0.5); 1 other process running"
    )
    assert bench._running_others() is None or bench._running_others() >= 0
