"""The image sensors against the analytic ones: the accuracy study and its figure.

:func:`accuracy_study` draws seeded free poses of a room and one learning motion each, and
compares the distances of the image sensors (:mod:`torchnav.images`) and of the analytic
sensors (:mod:`torchnav.sensors`) with the ground truth: the share within 10 %, the share
in the right distance bin, and the per-pixel errors of the measured disparity and flow
against eq. 1's and eq. 3's (``torchnav accuracy``; ``docs/images.md`` holds the table).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor

from layers import FlowParams, StereoParams
from layers.checks import as_tensor, check_shape
from torchnav.camera import Camera
from torchnav.envs.navigation import distance_bins
from torchnav.images import F64, FlowImageSensor, FusedImageSensor, ImageParams, StereoImageSensor
from torchnav.kinematics import sample_free_poses
from torchnav.render import render_depth
from torchnav.rig import DIRECTIONS_DEG
from torchnav.rng import make_generator
from torchnav.scene import Scene
from torchnav.sensors import FusedSensor, GroundTruthSensor
from torchnav.signals import curvilinear_flow_kernel, disparity_kernel

__all__ = ["accuracy_figure", "accuracy_study", "format_accuracy"]


def _study_poses(scene: Scene, n: int, seed: int) -> tuple[Tensor, Tensor, Tensor]:
    """``n`` seeded free poses of ``scene`` and, for each, one of the three learning
    motions (forward 2 cm, 30 deg right, 30 deg left) drawn uniformly."""
    gens = [make_generator(seed * 100_003 + k, "accuracy") for k in range(n)]
    poses = sample_free_poses(scene, n, gens, clearance=2.0)
    pick = torch.randint(0, 3, (n,), generator=make_generator(seed, "accuracy motions"))
    table = torch.tensor([[2.0, 0.0], [0.0, math.radians(30)], [0.0, -math.radians(30)]],
                         dtype=F64)  # fmt: skip
    return poses, table[pick, 0].contiguous(), table[pick, 1].contiguous()


def _shares(est: Tensor, truth: Tensor) -> dict[str, Any]:
    """Within-10 % share and bin accuracy (10 / 20 cm edges) of ``est`` against ``truth``."""
    close = (est - truth).abs() <= 0.1 * truth
    same = distance_bins(est) == distance_bins(truth)
    return {
        "within10": float(close.double().mean()),
        "within10_by_direction": close.double().mean(dim=0).tolist(),
        "bins": float(same.double().mean()),
    }


def _pixel_errors(est: Tensor, est_valid: Tensor, ref: Tensor, ref_valid: Tensor) -> dict:
    """Per-pixel errors of an estimated map (``(B, H, W)`` or ``(B, 2, H, W)``) where both it
    and the analytic map are valid: median and 90th percentile of the absolute error
    (the vector's length for flow) in cm, its median relative to the analytic value, and
    the share of the analytic map's valid pixels that the estimate covers."""
    both = est_valid & ref_valid
    diff = est - ref
    if diff.dim() == 4:
        err = torch.linalg.vector_norm(diff, dim=1)[both]
        size = torch.linalg.vector_norm(ref, dim=1)[both]
    else:
        err, size = diff.abs()[both], ref.abs()[both]
    if err.numel() == 0:
        return {"median_abs": math.nan, "p90_abs": math.nan, "median_rel": math.nan,
                "coverage": 0.0}  # fmt: skip
    rel = err / size.clamp(min=1e-12)
    return {
        "median_abs": float(err.median()),
        "p90_abs": float(torch.quantile(err, 0.9)),
        "median_rel": float(rel.median()),
        "coverage": float(both.sum()) / max(1, int(ref_valid.sum())),
    }


def accuracy_study(
    scene: Scene,
    n_poses: int = 200,
    seed: int = 0,
    camera: Camera | None = None,
    stereo: StereoParams | None = None,
    flow: FlowParams | None = None,
    images: ImageParams | None = None,
    *,
    chunk: int = 8,
    progress: Any = None,
) -> dict[str, Any]:
    """The image sensors against the analytic ones over seeded random poses of ``scene``.

    ``n_poses`` free poses (2 cm from every wall) and one learning motion each are drawn
    from ``seed``; ground truth, the analytic sensors and the image sensors (reference
    pipelines) read each pose.

    Returns:
        ``scene``, ``poses``, ``seed`` and, for ``stereo``, ``stereo-image``, ``flow``,
        ``flow-image``, ``fused`` and ``fused-image``: ``within10`` (share of distances
        within 10 % of the ground truth), ``within10_by_direction``, ``bins`` (share in the
        ground truth's distance bin);
        ``ratio``: each image sensor's ``within10`` over its analytic twin's; ``pixels``:
        per-pixel errors on the template grid of the estimated disparity and flow against
        eq. 1's and eq. 3's (:func:`_pixel_errors`: cm and cm/step).

    Raises:
        ExtraMissingError: without OpenCV.
    """
    camera = camera or Camera()
    stereo = stereo or StereoParams()
    flow = flow or FlowParams()
    dirs = DIRECTIONS_DEG
    poses, v, om = _study_poses(scene, n_poses, seed)
    truth = GroundTruthSensor(scene, camera, dirs)(poses)
    fused_a = FusedSensor(scene, camera, dirs, stereo, flow).estimate(poses, v, om)
    fused_s = FusedImageSensor(scene, camera, dirs, stereo, flow, images)
    st_s, fl_s = fused_s.stereo, fused_s.flow
    x, y = camera.grid(F64)
    st_i, fl_i, fu_i = [], [], []
    maps: dict[str, list[Tensor]] = {k: [] for k in ("d", "dv", "da", "av", "f", "fv", "fa")}
    for s in range(0, n_poses, chunk):
        p, vs, oms = poses[s : s + chunk], v[s : s + chunk], om[s : s + chunk]
        d, dv = st_s.maps(p)
        sr = st_s.module(d, dv)
        fm, fv = fl_s.maps(p, vs, oms)
        fr = fl_s.module(fm, fv)  # from the images alone, as the fused-image sensor reads
        st_i.append(sr.distances)
        fl_i.append(fr.distances)
        measured = (sr.variance, fr.variance)
        fu_i.append(fused_s.fuse(sr.distances, sr.confidence, fr.distances, fr.confidence,
                                 measured)[0])  # fmt: skip
        depth, valid = render_depth(scene, p, camera)
        maps["d"].append(d)
        maps["dv"].append(dv)
        maps["da"].append(disparity_kernel(depth, valid, camera.focal_length * stereo.baseline))
        maps["av"].append(valid)
        maps["f"].append(fm)
        maps["fv"].append(fv)
        maps["fa"].append(
            curvilinear_flow_kernel(depth, valid, x, y, camera.focal_length, vs, oms, flow.offset)
        )
        if progress is not None:
            progress(p.shape[0])
    m = {k: torch.cat(t) for k, t in maps.items()}
    out: dict[str, Any] = {"scene": scene.name, "poses": n_poses, "seed": seed}
    for name, est in (
        ("stereo", fused_a.stereo.distances), ("stereo-image", torch.cat(st_i)),
        ("flow", fused_a.flow.distances), ("flow-image", torch.cat(fl_i)),
        ("fused", fused_a.distances), ("fused-image", torch.cat(fu_i)),
    ):  # fmt: skip
        out[name] = _shares(est, truth)
    out["ratio"] = {
        name: out[name]["within10"] / max(out[name[:-6]]["within10"], 1e-12)
        for name in ("stereo-image", "flow-image", "fused-image")
    }
    out["pixels"] = {
        "disparity_cm": _pixel_errors(m["d"], m["dv"], m["da"], m["av"]),
        "flow_cm_per_step": _pixel_errors(m["f"], m["fv"], m["fa"], m["av"]),
    }
    return out


def format_accuracy(rows: Sequence[dict[str, Any]]) -> str:
    """The results of :func:`accuracy_study` for some scenes as a Markdown table."""
    lines = [
        "| scene | poses | sensor | within 10 % | d1, d2, d3 | bins | image / analytic |",
        "|---|---:|---|---:|---|---:|---:|",
    ]
    for r in rows:
        for name in ("stereo", "stereo-image", "flow", "flow-image", "fused", "fused-image"):
            res = r[name]
            ratio = f"{r['ratio'][name]:.2f}" if name in r["ratio"] else ""
            by = ", ".join(f"{v:.2f}" for v in res["within10_by_direction"])
            lines.append(
                f"| {r['scene']} | {r['poses']} | {name} | {res['within10']:.3f} | {by} | "
                f"{res['bins']:.3f} | {ratio} |"
            )
    lines += [
        "",
        "| scene | map | median abs. error | 90th percentile | median rel. error | coverage |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for r in rows:
        for name, unit in (("disparity_cm", "cm"), ("flow_cm_per_step", "cm/step")):
            e = r["pixels"][name]
            lines.append(
                f"| {r['scene']} | {name.split('_')[0]} | {e['median_abs']:.2e} {unit} | "
                f"{e['p90_abs']:.2e} {unit} | {e['median_rel']:.3f} | {e['coverage']:.3f} |"
            )
    return "\n".join(lines)


def accuracy_figure(
    scene: Scene,
    pose: Tensor,
    forward_speed: float,
    yaw_rate: float,
    camera: Camera | None = None,
    images: ImageParams | None = None,
    title: str = "",
) -> Any:
    """Analytic and estimated disparity and flow side by side at one pose ``(1, 3)``.

    Rows: disparity (eq. 1, estimated, their difference) and flow (eq. 3, estimated,
    the length of their difference); the left image heads the first row. Returns a
    matplotlib figure.
    """
    import matplotlib.pyplot as plt

    from torchnav.plotting import image_panel, quiver

    camera = camera or Camera()
    p = check_shape("pose", as_tensor("pose", pose, dtype=F64), (1, 3))
    dirs = DIRECTIONS_DEG
    st = StereoImageSensor(scene, camera, dirs, None, images)
    fl = FlowImageSensor(scene, camera, dirs, None, images)
    v = torch.tensor([float(forward_speed)], dtype=F64)
    om = torch.tensor([float(yaw_rate)], dtype=F64)
    left = st.render(p)["left"][0].numpy()
    d, dv = st.maps(p)
    f, fv = fl.maps(p, v, om)
    depth, valid = render_depth(scene, p, camera)
    x, y = camera.grid(F64)
    da = disparity_kernel(depth, valid, camera.focal_length * st.params.baseline)
    fa = curvilinear_flow_kernel(depth, valid, x, y, camera.focal_length, v, om, fl.params.offset)
    fig, axes = plt.subplots(2, 4, figsize=(18, 8.4))
    axes[0, 0].imshow(left, cmap="gray", vmin=0, vmax=255, extent=(-0.5, 0.5, 0.5, -0.5))
    axes[0, 0].set_title("left image")
    ok_a, ok_e = valid[0].numpy(), dv[0].numpy()
    hi = float(da[0][valid[0]].max()) if bool(valid.any()) else 1.0
    for ax, values, ok, name in ((axes[0, 1], da[0], ok_a, "disparity, eq. 1"),
                                 (axes[0, 2], d[0], ok_e, "disparity, estimated")):  # fmt: skip
        image_panel(ax, np.clip(values.numpy(), 0, hi), ok, name, label="disparity (cm)")
    both = ok_a & ok_e
    image_panel(axes[0, 3], (d[0] - da[0]).numpy(), both, "estimated - eq. 1", "RdBu",
           "disparity error (cm)")  # fmt: skip
    quiver(axes[1, 0], fa[0].numpy(), ok_a, "optic flow, eq. 3", unit="cm/step")
    quiver(axes[1, 1], f[0].numpy(), fv[0].numpy(), "optic flow, estimated", unit="cm/step")
    fboth = ok_a & fv[0].numpy()
    err = torch.linalg.vector_norm(f[0] - fa[0], dim=0).numpy()
    image_panel(axes[1, 2], err, fboth, "|estimated - eq. 3|", "magma", "flow error (cm/step)")
    rel = err / np.maximum(np.hypot(*fa[0].numpy()), 1e-12)
    image_panel(axes[1, 3], np.clip(rel, 0, 0.5), fboth, "relative flow error (clipped at 0.5)",
           "magma", "relative error")  # fmt: skip
    if title:
        fig.suptitle(title)
    fig.text(0.5, 0.01, "Grey: invalid pixels (no surface, or no estimate). x, y: image-plane "
             "coordinates (cm); maps on the 50 x 50 template grid.", ha="center",
             fontsize=8)  # fmt: skip
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    return fig
