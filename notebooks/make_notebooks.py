"""Write the tutorial notebooks of ``notebooks/`` from the cell sources below.

This file is the notebooks' source: edit a cell here, run

    .venv/bin/python notebooks/make_notebooks.py

and commit the regenerated ``.ipynb`` files. They are written without outputs or execution
counts (``tests/test_notebooks.py`` checks that, and that they match this file), so they
stay small and diff cleanly. Every notebook reads ``TORCHNAV_QUICK`` in its first cell:
``TORCHNAV_QUICK=1`` runs it at tiny settings (what the test suite does).
"""

# The cell sources below are indented by 8 spaces here; in the notebooks they are not.
# ruff: noqa: E501

from __future__ import annotations

import sys
from pathlib import Path
from textwrap import dedent

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}


def md(text: str) -> tuple[str, str]:
    return ("markdown", dedent(text).strip("\n"))


def code(text: str) -> tuple[str, str]:
    return ("code", dedent(text).strip("\n"))


# ============================================================================ 01
NB01 = [
    md(
        """
        # 01 — The template models on the paper's Fig. 3 scene

        Raudies et al. (2014) estimate the distance to the walls in three visual directions,
        `beta = (+60, 0, -60)` deg (positive to the camera's right), from stereo disparity and
        from optic flow, with **template models**: Gaussian tuning over a fixed bank of
        parameter values, read out by argmax. This notebook walks through every stage on the
        paper's Fig. 3 scene — a 60 x 30 cm box, the robot at `(10, 5)` cm heading 30 deg,
        turning right at 30 deg/frame without moving forward:

        1. depth, disparity (eq. 1) and the optic flow field (eq. 3);
        2. the stereo pipeline: segmentation (eqs. 4–7), distance tuning (eq. 8), read-out;
        3. the flow pipeline: yaw rate (eq. 9), per-pixel `|V|` (eq. 10), its segmentation,
           translational speed (eq. 11), distance tuning (eq. 12);
        4. ground truth beside both estimates — the numbers of
           `torchnav estimate --scene fig3 --json`;
        5. the same layers on a room of your own, loaded from a TOML file.

        Conventions (see `docs/model.md` §1): image `x` right, `y` down (row 0 on top, the ground at
        `y > 0`), cm and frames; a positive yaw rate turns right.
        """
    ),
    code(
        """
        import math
        import os
        import tempfile
        from pathlib import Path

        import matplotlib.pyplot as plt
        import numpy as np
        import torch
        from matplotlib.colors import ListedColormap

        from layers import FlowPerception, StereoPerception, gaussian_tuning, segment, tuning_readout
        from torchnav import Camera, get_scene, load_scene
        from torchnav.plotting import figure3, quiver, signals_figure
        from torchnav.render import ground_truth_distances, render_depth
        from torchnav.sensors import estimate_poses, render_signals
        from torchnav.signals import curvilinear_flow, disparity
        from training.plots import draw_scene

        # torchnav.plotting and training.plots select matplotlib's Agg backend when imported;
        # after them, switch the notebook to inline figures.
        %matplotlib inline

        QUICK = os.environ.get("TORCHNAV_QUICK", "0") not in ("", "0", "false", "False")
        print(f"quick mode: {QUICK}")
        torch.set_printoptions(precision=4)
        """
    ),
    md(
        """
        ## 1. The scene, the camera and the signals

        `Camera()` is Table 1's pinhole camera: 140 deg field of view, 50 x 50 pixels on a
        1 x 1 cm image plane, focal length `f = 0.5 / tan(70 deg) = 0.182 cm`, 10 cm above the
        floor. A pose is `(x, z, heading)` with the heading in **radians** (measured from `+z`
        toward `+x`); every function takes a batch `(B, 3)` of them.
        """
    ),
    code(
        """
        scene = get_scene("fig3")
        cam = Camera()
        x, y = cam.grid()                  # (50, 50) image coordinates in cm, float64
        f = cam.focal_length
        POSE_DEG = (10.0, 5.0, 30.0)       # x cm, z cm, heading deg (torchnav.scene.FIG3_POSE)
        V, OMEGA_DEG = 0.0, 30.0           # forward speed cm/frame, yaw rate deg/frame
        DIRECTIONS = (60.0, 0.0, -60.0)    # beta, positive to the right: d1, d2, d3

        pose = torch.tensor([[POSE_DEG[0], POSE_DEG[1], math.radians(POSE_DEG[2])]],
                            dtype=torch.float64)
        truth = ground_truth_distances(scene, pose, cam, DIRECTIONS)     # (1, 3) cm
        print("camera focal length f =", round(f, 6), "cm; image", cam.shape)
        print("walls (x1, z1, x2, z2) cm:", scene.walls.tolist())
        print("ground truth d1, d2, d3 =", [round(v, 3) for v in truth[0].tolist()], "cm")
        """
    ),
    code(
        """
        def top_view(ax, scene, pose_deg, distances, title):
            \"\"\"Walls, the robot and a ray per visual direction for each set of distances.\"\"\"
            draw_scene(ax, scene, title)
            px, pz, heading = pose_deg
            ax.plot([px], [pz], "o", color="tab:red")
            styles = {"ground truth": ("k", "-"), "stereo": ("tab:blue", "--"),
                      "flow": ("tab:orange", ":")}
            for name, dist in distances.items():
                color, ls = styles.get(name, ("tab:green", "-."))
                for k, beta in enumerate(DIRECTIONS):
                    a = math.radians(heading + beta)
                    d = float(dist[k])
                    ax.plot([px, px + d * math.sin(a)], [pz, pz + d * math.cos(a)],
                            color=color, ls=ls, lw=1.5, label=name if k == 0 else None)
            ax.legend(fontsize=7, loc="best")


        fig, ax = plt.subplots(figsize=(6, 3.4))
        top_view(ax, scene, POSE_DEG, {"ground truth": truth[0]},
                 "fig3 scene: rays at +60 (d1), 0 (d2), -60 (d3) deg")
        plt.show()
        """
    ),
    md(
        """
        `render_depth` casts one ray per pixel against the scene's triangles and returns the
        depth `Z` (camera frame, not the ray length) and a validity mask: pixels whose ray hits
        nothing — the "sky" above walls farther than about 33 cm — have no signal.
        Disparity is eq. 1, `d = f b / Z` with baseline `b = 10 cm`; the flow is eq. 3 for
        curvilinear motion (`v` forward, `omega` turning, nodal point `a = 10 cm` off the
        rotation axis). `render_signals` + `signals_figure` do all of this in one call.
        """
    ),
    code(
        """
        depth, valid = render_depth(scene, pose, cam)                        # (1, 50, 50)
        disp = disparity(depth, valid, f, 10.0)                              # eq. 1
        flow = curvilinear_flow(depth, valid, x, y, f,                       # eq. 3, (1, 2, 50, 50)
                                torch.tensor([V], dtype=torch.float64),
                                torch.tensor([math.radians(OMEGA_DEG)], dtype=torch.float64),
                                offset=10.0)
        print("depth", tuple(depth.shape), "valid pixels", int(valid.sum()), "of", valid.numel())
        print("flow", tuple(flow.shape), "max |flow| =", float(flow.norm(dim=1).max()), "cm/frame")

        arrays = render_signals(scene, POSE_DEG, (V, OMEGA_DEG), cam)         # the same, as numpy
        assert np.allclose(arrays["depth"], depth[0].numpy())
        signals_figure(arrays, "fig3: depth, disparity and optic flow (v = 0, omega = 30 deg/frame)")
        plt.show()
        """
    ),
    md(
        """
        ## 2. Stereo: segmentation (eqs. 4–7) and distances (eq. 8)

        `StereoPerception` is an `nn.Module` built for one pixel grid; its banks and widths
        are **buffers**, not parameters. Its result is a typed tuple: the three distances,
        their confidences, the averaged tuning curves `(B, 3, 99)`, and the segmentation
        (ground / wall masks and the two tuning maps `tune_x`, `tune_y`).

        Segmentation: the ground's disparity has no horizontal gradient (high `tune_x`), a
        wall's none vertically (high `tune_y`); a pixel is ground if `tune_x` wins and exceeds
        `eta = 0.4`, wall if `tune_y` exceeds `eta`, else junk (also every pixel next to an
        invalid one).
        """
    ),
    code(
        """
        stereo = StereoPerception(x, y, f)
        s_out = stereo(disp, valid)
        print(type(s_out).__name__, s_out._fields)
        print("buffers:", [name for name, _ in stereo.named_buffers()])
        print("parameters:", list(stereo.parameters()))


        def show_map(ax, values, mask, title, cmap="viridis"):
            im = ax.imshow(np.where(mask, values, np.nan), extent=(-0.5, 0.5, 0.5, -0.5), cmap=cmap)
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("x (cm)")
            ax.set_ylabel("y (cm)")
            ax.figure.colorbar(im, ax=ax, fraction=0.046)


        LABELS = ListedColormap(["#dddddd", "#4c72b0", "#55a868"])


        def show_segmentation(ax, ground, wall, title):
            lab = np.zeros(ground.shape)
            lab[wall] = 1
            lab[ground] = 2
            ax.imshow(lab, extent=(-0.5, 0.5, 0.5, -0.5), cmap=LABELS, vmin=0, vmax=2)
            ax.set_title(title + "\\ngrey junk, blue wall, green ground", fontsize=9)
            ax.set_xlabel("x (cm)")


        ok = np.ones(cam.shape, dtype=bool)
        fig, axes = plt.subplots(1, 3, figsize=(15, 4))
        show_map(axes[0], s_out.tune_x[0].numpy(), ok, "tune_x (eq. 5): ground tuning")
        show_map(axes[1], s_out.tune_y[0].numpy(), ok, "tune_y (eq. 6): wall tuning")
        show_segmentation(axes[2], s_out.ground[0].numpy(), s_out.wall[0].numpy(),
                          "stereo segmentation (eq. 7)")
        fig.tight_layout()
        plt.show()
        print("stereo: ground pixels", int(s_out.ground.sum()), " wall pixels", int(s_out.wall.sum()))
        """
    ),
    md(
        """
        For each direction the disparity column at `x = f tan(beta)` (interpolated between
        pixel columns) is taken over the wall pixels; each sample becomes a range
        `R = f b / (d cos beta)` and is tuned against 99 log-spaced distances in `[1, 100]` cm
        (`sd = 0.1` in natural-log units); the curve is the mean over the samples.

        **The read-out** (all template models): the argmax of the curve, then the
        response-weighted mean of the winner and its immediate neighbours (in log space for
        log-spaced banks). `layers.tuning_readout` does exactly that; below it is also done by
        hand.
        """
    ),
    code(
        """
        bank = stereo.distance_bank                        # (99,) cm, a buffer of the module
        names = ["d1 (+60 deg)", "d2 (0 deg)", "d3 (-60 deg)"]
        fig, axes = plt.subplots(1, 2, figsize=(13, 4))
        for k in range(3):
            line = axes[0].semilogx(bank, s_out.curves[0, k], label=names[k], lw=4 if k == 1 else 1.5)[0]
            axes[0].axvline(float(truth[0, k]), color=line.get_color(), ls=":", lw=1)
        axes[0].set_title("stereo distance tuning (eq. 8); d2 and d3 coincide; dotted: truth",
                          fontsize=10)
        axes[0].set_xlabel("distance (cm)")
        axes[0].set_ylabel("mean response")
        axes[0].legend(fontsize=8)

        # The read-out of d1, by hand: argmax, then the weighted mean over argmax +- 1 in log space.
        curve = s_out.curves[0, 0]
        win = int(curve.argmax())
        idx = torch.arange(win - 1, win + 2)
        by_hand = torch.exp((curve[idx] * bank[idx].log()).sum() / curve[idx].sum())
        readout = tuning_readout(s_out.curves, bank, 1, log_space=True)
        axes[1].plot(bank, curve, ".-", color="tab:blue", label="d1 curve")
        axes[1].plot(bank[idx], curve[idx], "o", ms=9, mfc="none", color="k",
                     label="argmax and its neighbours")
        axes[1].axvline(float(by_hand), color="tab:red", label=f"read-out {float(by_hand):.2f} cm")
        axes[1].axvline(float(truth[0, 0]), color="k", ls=":", label=f"truth {float(truth[0, 0]):.2f} cm")
        axes[1].set_xlim(float(bank[win - 8]), float(bank[win + 8]))
        axes[1].set_title("the read-out, zoomed on d1")
        axes[1].set_xlabel("distance (cm)")
        axes[1].legend(fontsize=8)
        fig.tight_layout()
        plt.show()

        print(f"d1 read-out by hand {float(by_hand):.4f}, tuning_readout {float(readout.value[0, 0]):.4f},"
              f" StereoPerception {float(s_out.distances[0, 0]):.4f} cm")
        assert torch.allclose(readout.value, s_out.distances)
        assert torch.allclose(by_hand, s_out.distances[0, 0])
        print("confidence (peak of each curve):", s_out.confidence[0].tolist())
        """
    ),
    md(
        """
        ## 3. Optic flow: yaw rate, `|V|`, speed and distances (eqs. 9–12)

        `FlowPerception` chains four template models:

        - **yaw rate** (eq. 9): translational flow is radial, so for the true `omega` the
          residual `(ydot + x y omega/f) x - (xdot + (f^2 + x^2) omega/f) y` vanishes; tuned
          over 101 yaw rates in `[-100, 100]` deg/frame and averaged over all valid pixels;
        - **per-pixel `|V|`** (eq. 10): the estimated rotation is removed and, at every pixel,
          `|(xt, yt)| / |(x, y)|` is tuned against 245 log-spaced values in `[1e-5, 100]`;
          the `|V|` map is then segmented exactly like the disparity;
        - **translational speed** (eq. 11) from the ground pixels, over a signed bank of 180
          speeds (`v_trans = v - a omega`; the forward speed is `v = v_trans + a omega`);
        - **wall distances** (eq. 12) from the wall pixels of each direction's column.
        """
    ),
    code(
        """
        flow_model = FlowPerception(x, y, f)
        f_out = flow_model(flow, valid)
        print(type(f_out).__name__, f_out._fields)
        print(f"omega = {float(f_out.yaw_rate_deg[0]):.2f} deg/frame, "
              f"v_trans = {float(f_out.v_trans[0]):.2f} cm/frame, v = {float(f_out.v[0]):.2f} cm/frame")

        seg_v = segment(f_out.reciprocal_depth, f_out.reciprocal_depth_valid)   # the functional twin
        assert torch.equal(seg_v.ground, f_out.ground) and torch.equal(seg_v.wall, f_out.wall)

        fig, axes = plt.subplots(1, 4, figsize=(20, 4))
        quiver(axes[0], flow[0].numpy(), valid[0].numpy(), "optic flow (eq. 3)")
        quiver(axes[1], f_out.translational_flow[0].numpy(), f_out.reciprocal_depth_valid[0].numpy(),
               "translational flow (rotation removed)")
        show_map(axes[2], f_out.reciprocal_depth[0].numpy(), f_out.reciprocal_depth_valid[0].numpy(),
                 "|V| map (eq. 10), 1/frame")
        show_segmentation(axes[3], f_out.ground[0].numpy(), f_out.wall[0].numpy(),
                          "flow segmentation of |V|")
        fig.tight_layout()
        plt.show()
        print("flow: ground pixels", int(f_out.ground.sum()), " wall pixels", int(f_out.wall.sum()))
        """
    ),
    md(
        """
        Every tuning curve of the flow pipeline. The per-pixel `|V|` model has one curve per
        pixel; two are shown (a ground and a wall pixel), rebuilt with
        `layers.gaussian_tuning` and read out with `layers.tuning_readout`. The exact value is
        `|v - a omega| / Z` from the rendered depth.
        """
    ),
    code(
        """
        yaw_bank_deg = torch.rad2deg(flow_model.yaw_bank)
        v_bank = flow_model.depth_bank
        speed_bank = flow_model.speed_bank
        dist_bank = flow_model.distance_bank
        a = 10.0
        true_vt = V - a * math.radians(OMEGA_DEG)

        # one ground pixel and one wall pixel near the image centre column
        col = cam.width // 2 + 3
        g_rows = torch.nonzero(f_out.ground[0, :, col]).flatten()
        w_rows = torch.nonzero(f_out.wall[0, :, col]).flatten()
        g_row, w_row = int(g_rows[len(g_rows) // 2]), int(w_rows[len(w_rows) // 2])
        ft = f_out.translational_flow[0]

        fig, axes = plt.subplots(2, 2, figsize=(13, 8))
        ax = axes[0, 0]
        ax.plot(yaw_bank_deg, f_out.yaw_curve[0], ".-")
        ax.axvline(OMEGA_DEG, color="k", ls=":")
        ax.set_title("yaw-rate tuning (eq. 9); dotted: true omega")
        ax.set_xlabel("omega (deg/frame)")
        ax.set_ylabel("mean response")

        ax = axes[0, 1]
        for row, label in ((g_row, "ground"), (w_row, "wall")):
            ratio = torch.hypot(ft[0, row, col], ft[1, row, col]) / torch.hypot(x[row, col], y[row, col])
            c = gaussian_tuning(ratio.reshape(1), v_bank, 1.0, log_space=True)[0]
            est = float(tuning_readout(c, v_bank, 1, log_space=True).value)
            exact = abs(V - a * math.radians(OMEGA_DEG)) / float(depth[0, row, col])
            line = ax.semilogx(v_bank, c, label=f"{label} pixel ({row}, {col}): "
                                                f"read-out {est:.4f}, exact {exact:.4f}")[0]
            ax.axvline(exact, color=line.get_color(), ls=":")
            assert abs(est - float(f_out.reciprocal_depth[0, row, col])) < 1e-6 * est
        ax.set_title("per-pixel |V| tuning (eq. 10)")
        ax.set_xlabel("|V| (1/frame)")
        ax.legend(fontsize=8)

        ax = axes[1, 0]
        ax.plot(speed_bank, f_out.vt_curve[0], ".-")
        ax.axvline(true_vt, color="k", ls=":")
        ax.set_xscale("symlog", linthresh=1e-2)
        ax.set_title("translational speed tuning (eq. 11), signed bank; dotted: v - a omega")
        ax.set_xlabel("v_trans (cm/frame)")
        ax.set_ylabel("mean response")

        ax = axes[1, 1]
        for k in range(3):
            line = ax.semilogx(dist_bank, f_out.distance_curves[0, k], label=names[k])[0]
            ax.axvline(float(truth[0, k]), color=line.get_color(), ls=":")
        ax.set_title("flow distance tuning (eq. 12); dotted: ground truth")
        ax.set_xlabel("distance (cm)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        plt.show()
        """
    ),
    md(
        """
        ## 4. Ground truth beside the estimates

        These are the numbers that `torchnav estimate --scene fig3 --json` prints (it calls
        `torchnav.sensors.estimate_poses`, checked here against the layers above). The paper's
        Fig. 3 reports `(20, 11.55, 11.55)` cm; with the `+-1`-neighbour read-out the speed
        reads 5.12 cm/frame against the exact `a omega = 5.24` (the paper printed 5.16).
        """
    ),
    code(
        """
        def row(label, values):
            return f"{label:<14}" + "".join(f"{v:>9.2f}" for v in values)


        print(f"{'distances cm':<14}{'d1':>9}{'d2':>9}{'d3':>9}")
        print(row("ground truth", truth[0].tolist()))
        print(row("stereo", s_out.distances[0].tolist()))
        print(row("flow", f_out.distances[0].tolist()))
        print(row("stereo conf.", s_out.confidence[0].tolist()))
        print(row("flow conf.", f_out.confidence[0].tolist()))
        print(f"omega   {float(f_out.yaw_rate_deg[0]):7.2f} deg/frame   (true {OMEGA_DEG:.2f})")
        print(f"v_trans {float(f_out.v_trans[0]):7.2f} cm/frame    (exact {true_vt:.2f})")
        print(f"v       {float(f_out.v[0]):7.2f} cm/frame    (true {V:.2f})")

        cli = estimate_poses(scene, [POSE_DEG], [(V, OMEGA_DEG)])[0]     # what the CLI prints
        assert np.allclose(cli["stereo"]["distances"], s_out.distances[0].tolist())
        assert np.allclose(cli["flow"]["distances"], f_out.distances[0].tolist())
        assert np.isclose(cli["flow"]["v_trans"], float(f_out.v_trans[0]))
        print("estimate_poses (the CLI) agrees:", {k: cli[k] for k in ("ground_truth", "stereo")})

        fig, ax = plt.subplots(figsize=(6, 3.4))
        top_view(ax, scene, POSE_DEG, {"ground truth": truth[0], "stereo": s_out.distances[0],
                                       "flow": f_out.distances[0]}, "fig3: truth and estimates")
        plt.show()
        """
    ),
    md(
        """
        `torchnav.plotting.figure3` draws all of the above as the paper's Fig. 3 panels, one
        PNG each plus a composite (`torchnav figure3 --out DIR` on the command line).
        """
    ),
    code(
        """
        from IPython.display import Image, display

        fig3_dir = Path(tempfile.mkdtemp(prefix="torchnav_fig3_"))
        written = figure3(fig3_dir)
        print(len(written), "files in", fig3_dir, ":", ", ".join(p.name for p in written[:3]), "...")
        display(Image(filename=str(fig3_dir / "figure3.png"), width=900))
        """
    ),
    md(
        """
        ## 5. The same layers in a room of your own (TOML)

        A scene file lists wall segments `[x1, z1, x2, z2]` in cm (and optionally a wall
        height, a spawn box and a name); `load_scene` turns them into vertical wall quads on
        a floor. The template modules built above depend only on the camera, so they run
        unchanged on the new room — here on three poses at once, each with its own motion
        (flow needs motion: forward, turning, or both).
        """
    ),
    code(
        """
        room_dir = Path(tempfile.mkdtemp(prefix="torchnav_room_"))
        room_file = room_dir / "l_room.toml"
        room_file.write_text(
            '''name = "l_room"
        # an 80 x 40 cm box with two internal walls (cm)
        walls = [[-40, -20, 40, -20], [40, -20, 40, 20], [40, 20, -40, 20], [-40, 20, -40, -20],
                 [0, -20, 0, 5], [15, 10, 30, 10]]
        wall_height = 60
        spawn = [-38, -18, 38, 18]
        '''
        )
        room = load_scene(room_file)
        print(room.name, "walls:", room.walls.shape[0], " triangles:", room.triangles.shape[0])

        poses_deg = [(-20.0, -5.0, 90.0), (22.0, -10.0, 0.0), (-30.0, 10.0, 135.0)]
        motions = [(2.0, 0.0), (0.0, 30.0), (2.0, -30.0)]      # (v cm/frame, omega deg/frame)
        poses = torch.tensor([[px, pz, math.radians(h)] for px, pz, h in poses_deg], dtype=torch.float64)
        mot = torch.tensor(motions, dtype=torch.float64)

        depth_r, valid_r = render_depth(room, poses, cam)                      # (3, 50, 50)
        s_room = stereo(disparity(depth_r, valid_r, f, 10.0), valid_r)
        f_room = flow_model(curvilinear_flow(depth_r, valid_r, x, y, f, mot[:, 0],
                                             torch.deg2rad(mot[:, 1]), offset=10.0), valid_r)
        truth_r = ground_truth_distances(room, poses, cam, DIRECTIONS)

        for k, (p, m) in enumerate(zip(poses_deg, motions, strict=True)):
            print(f"pose {p}, motion {m}")
            print("  " + row("ground truth", truth_r[k].tolist()))
            print("  " + row("stereo", s_room.distances[k].tolist()))
            print("  " + row("flow", f_room.distances[k].tolist())
                  + f"   omega {float(f_room.yaw_rate_deg[k]):.1f}, v {float(f_room.v[k]):.2f}")
        same = estimate_poses(room, poses_deg, motions)
        assert np.allclose([e["stereo"]["distances"] for e in same], s_room.distances.tolist())
        """
    ),
    code(
        """
        fig, axes = plt.subplots(1, 4, figsize=(20, 4.2))
        for k in range(2):
            top_view(axes[k], room, poses_deg[k], {"ground truth": truth_r[k],
                                                   "stereo": s_room.distances[k],
                                                   "flow": f_room.distances[k]},
                     f"{room.name}, pose {k}")
        show_segmentation(axes[2], s_room.ground[0].numpy(), s_room.wall[0].numpy(),
                          "pose 0, stereo segmentation")
        show_segmentation(axes[3], f_room.ground[0].numpy(), f_room.wall[0].numpy(),
                          "pose 0, flow segmentation")
        fig.tight_layout()
        plt.show()
        """
    ),
    md(
        """
        Where a direction has no wall samples (or, for flow, no ground pixels make the speed
        defined) the estimate reads "far" — the bank's end, 100 cm — with confidence 0, never
        NaN. Walls farther than 100 cm saturate at the bank's end too.
        """
    ),
]


# ============================================================================ 02
NB02 = [
    md(
        """
        # 02 — Learning to navigate: the paper's six experiments

        A point robot learns collision avoidance with tabular Q-learning over 27 states: each
        of the three distances `d1, d2, d3` (at +60, 0, -60 deg) falls in a bin `(0, 10]`,
        `(10, 20]` or beyond 20 cm. Actions: forward 2 cm, turn clockwise or
        counter-clockwise 30 deg; reward -100 for a collision (which ends the epoch) and -5
        per turn. The metric is the path length per epoch (the odometer). The paper's six
        experiments: the simple and the complex room, each with ground-truth, stereo and
        optic-flow distances (Fig. 4), and the greedy policy per state (Table 2).

        This notebook runs them at a small budget (`TORCHNAV_QUICK=1`: 3 epochs x 2 seeds —
        a smoke test, nothing is learned; otherwise 60 epochs x 2 seeds, about 5 minutes on
        2 CPU cores; the paper's protocol is `torchnav reproduce --full`, 500 epochs x 4
        seeds), plots Fig. 4-style curves with the spread over seeds, prints Table 2, compares
        with a DQN, and reads the TensorBoard logs back.
        """
    ),
    code(
        """
        import os
        import tempfile
        import time
        import warnings
        from pathlib import Path

        import matplotlib.pyplot as plt
        import numpy as np
        import torch
        from IPython.display import Markdown, display

        from torchnav import load_scene
        from torchnav.envs import ACTION_NAMES, NavigationEnv, state_index
        from training.experiments import read_metrics
        from training.plots import SENSOR_TITLES, fig4, path_curves, smooth, table2_markdown
        from training.reproduce import EXPERIMENTS, reproduce

        # training.plots selects matplotlib's Agg backend when imported; after it, switch the
        # notebook to inline figures.
        %matplotlib inline
        warnings.filterwarnings("ignore", message="IProgress not found")  # tqdm without ipywidgets

        QUICK = os.environ.get("TORCHNAV_QUICK", "0") not in ("", "0", "false", "False")
        EPOCHS, SEEDS = (3, 2) if QUICK else (60, 2)
        JOBS = 2 if QUICK else None            # worker processes; None: one per CPU core (<= 6)
        WINDOW = min(10, EPOCHS)               # smoothing window of the curves (epochs)
        print(f"quick mode: {QUICK}; {EPOCHS} epochs x {SEEDS} seeds per experiment")

        OUT = Path(tempfile.mkdtemp(prefix="torchnav_learning_"))
        print("runs go to", OUT)
        """
    ),
    md(
        """
        ## The environment in a few lines

        `NavigationEnv` simulates `N` robots at once; the observation holds the sensed
        distances, the state index `9 b1 + 3 b2 + b3` and the true distances. Robot `k`
        draws its start poses from its own seed, so it behaves the same alone or among others.
        """
    ),
    code(
        """
        env = NavigationEnv("simple", sensor="stereo", num_envs=4, seed=0)
        obs = env.reset()
        print("sensed distances (cm):\\n", obs.distances)
        print("true distances (cm):\\n", obs.true_distances)
        print("states:", obs.state.tolist(), "=", state_index(obs.distances).tolist())
        step = env.step(torch.tensor([0, 1, 2, 0]))       # forward, cw, ccw, forward
        print("actions:", [ACTION_NAMES[a] for a in (0, 1, 2, 0)])
        print("rewards:", step.reward.tolist(), " collided:", step.terminated.tolist())
        print("example states: (40, 10, 10) ->", int(state_index(torch.tensor([[40.0, 10.0, 10.0]]))),
              " (10, 10, 40) ->", int(state_index(torch.tensor([[10.0, 10.0, 40.0]]))))
        """
    ),
    md(
        """
        ## The six experiments

        `reproduce` trains each `(scene, sensor)` pair with `train()` in worker processes and
        writes one folder per experiment (`metrics.csv`, `policy.csv`, `q_table.pt`,
        `config.toml`, TensorBoard logs in `tb/seed_<s>/`, a checkpoint) plus `fig4.png`,
        `table2.md` and `summary.json`. Rerunning it on the same folder reuses finished runs
        and resumes interrupted ones. A single run is
        `train(TrainConfig(scene="simple", sensor="stereo", epochs=..., seeds=...), out)`.
        """
    ),
    code(
        """
        print("experiments:", EXPERIMENTS)
        t0 = time.perf_counter()
        summary = reproduce(OUT, epochs=EPOCHS, seeds=SEEDS, jobs=JOBS, progress=False)
        plt.close("all")                       # reproduce() drew fig4.png; it is redrawn below
        print(f"reproduce took {time.perf_counter() - t0:.1f} s with {summary['jobs']} workers")
        print(f"{'experiment':<16}{'mean path, last 100 ep.':>25}{'collision rate':>16}"
              f"{'5 m reached at':>16}{'train s':>9}")
        for name, item in summary["experiments"].items():
            print(f"{name:<16}{item['mean_path_last100_cm'] / 100:>23.2f} m"
                  f"{item['collision_rate_last100']:>16.2f}{item['first_epoch_mean20_5m']!s:>16}"
                  f"{item['wall_time_s']:>9.1f}")
        print(sorted(p.name for p in OUT.iterdir()))
        print(sorted(p.name for p in (OUT / "simple_gt").iterdir()))
        """
    ),
    md(
        """
        ## Fig. 4: path length per epoch, spread over seeds

        `read_metrics` reads a run's `metrics.csv`; `training.plots.fig4` draws the paper's
        layout — per room its top view and one panel per sensor, the seed mean (smoothed) and
        the min–max band over seeds. Below it the same data by hand with `path_curves` (a
        `(seeds, epochs)` array in metres) and `smooth`, as mean +- one standard deviation.
        """
    ),
    code(
        """
        results = {key: read_metrics(OUT / f"{key[0]}_{key[1]}" / "metrics.csv") for key in EXPERIMENTS}
        scenes = {name: load_scene(name) for name in ("simple", "complex")}
        fig = fig4(results, scenes, window=WINDOW)
        plt.show()

        fig, axes = plt.subplots(1, 2, figsize=(12, 3.6), sharey=True)
        for ax, scene_name in zip(axes, ("simple", "complex"), strict=True):
            for sensor in ("gt", "stereo", "flow"):
                seeds, curves = path_curves(results[(scene_name, sensor)])   # metres
                sm = smooth(curves, WINDOW)
                mean, sd = sm.mean(axis=0), sm.std(axis=0)
                t = np.arange(curves.shape[1])
                ax.plot(t, mean, label=f"{SENSOR_TITLES[sensor]} ({len(seeds)} seeds)")
                ax.fill_between(t, mean - sd, mean + sd, alpha=0.2)
            ax.set_title(f"{scene_name}: mean ± 1 sd over seeds")
            ax.set_xlabel("epoch")
            ax.grid(alpha=0.3)
        axes[0].set_ylabel(f"path length (m), {WINDOW}-epoch mean")
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        plt.show()
        """
    ),
    md(
        """
        ## Table 2: the greedy policy per state

        The greedy action of each seed's Q table in every one of the 27 states (ground truth,
        simple room), and the majority over seeds. In the paper a robot with a wall close
        ahead turns toward the open side: `(40, 10, 10)` -> clockwise,
        `(10, 10, 40)` -> counter-clockwise. With only a few epochs (quick mode) most states
        were never visited and the table is noise.
        """
    ),
    code(
        """
        q_state = torch.load(OUT / "simple_gt" / "q_table.pt", weights_only=False)
        policy = q_state["q"].argmax(dim=2)                     # (seeds, 27)
        title = f"Greedy policy after {EPOCHS} epochs, simple room, ground truth"
        display(Markdown(table2_markdown(policy, q_state["seeds"], title)))
        for state in ((40.0, 10.0, 10.0), (10.0, 10.0, 40.0)):
            s = int(state_index(torch.tensor([state])))
            print(f"state {state} (index {s}):", [ACTION_NAMES[int(a)] for a in policy[:, s]])
        """
    ),
    md(
        """
        ## DQN versus the tabular learner

        `training.dqn` trains a deep Q-network built from torchrl's parts (`QValueActor` over
        an MLP, `EGreedyModule`, a replay buffer, `DQNLoss` with a target network) on the same
        task, with the one-hot state as input — exactly the tabular learner's information —
        and writes the same files. Once it has learned, an epoch runs to the 10 000-step limit,
        so this cell trains on ground truth only and, outside quick mode, for 30 epochs;
        `torchnav reproduce --with-dqn` runs all three sensors in parallel workers. The cell is
        skipped, with a message, where `training.dqn` (or torchrl) is not available.
        """
    ),
    code(
        """
        # ---- DQN comparison: skipped if training.dqn is not importable -----------------------
        try:
            from training.dqn import DQNConfig, DQNTrainConfig, dqn_comparison_figure, train_dqn
        except ImportError as err:
            print(f"DQN comparison SKIPPED: training.dqn is not importable ({err})")
        else:
            DQN_SENSORS = ("gt",)            # add "stereo", "flow" for the whole comparison
            DQN_EPOCHS = EPOCHS if QUICK else 30
            DQN_SEEDS = 1 if QUICK else SEEDS
            # quick: a small buffer and early updates so that a few gradient steps happen
            dqn_config = DQNConfig(buffer_size=1_000, learning_starts=64) if QUICK else DQNConfig()
            dqn_results, tabular = {}, {}
            threads = torch.get_num_threads()
            torch.set_num_threads(1)   # a small network: one thread is fastest (as reproduce's workers)
            for sensor in DQN_SENSORS:
                key = ("simple", sensor)
                cfg = DQNTrainConfig(scene="simple", sensor=sensor, epochs=DQN_EPOCHS,
                                     seeds=DQN_SEEDS, dqn=dqn_config)
                res = train_dqn(cfg, OUT / f"dqn_simple_{sensor}", progress=False)
                dqn_results[key] = res.metrics
                tabular[key] = [r for r in results[key] if r["epoch"] < DQN_EPOCHS]
                tab = np.mean([r["path_length_cm"] for r in tabular[key]]) / 100
                dqn = np.mean([r["path_length_cm"] for r in res.metrics]) / 100
                print(f"DQN simple/{sensor}: {DQN_EPOCHS} epochs x {DQN_SEEDS} seed(s), "
                      f"{sum(res.env_steps)} frames in {res.wall_time:.1f} s; "
                      f"mean path {dqn:.2f} m (tabular, same epochs: {tab:.2f} m)")
            torch.set_num_threads(threads)
            fig = dqn_comparison_figure(tabular, dqn_results, window=WINDOW)
            plt.show()
        """
    ),
    md(
        """
        ## Reading the TensorBoard logs back

        Each seed logs to `OUT/<experiment>/tb/seed_<s>/` (view them with
        `tensorboard --logdir OUT/simple_stereo/tb`). TensorBoard's `EventAccumulator` reads
        the event files from Python: the tags, and per tag the `(step, value)` series — here
        the step is the epoch, and `charts/path_length_cm` equals the run's `metrics.csv`.
        """
    ),
    code(
        """
        from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

        run_dir = OUT / "simple_stereo" / "tb" / "seed_0"
        acc = EventAccumulator(str(run_dir))
        acc.Reload()
        tags = acc.Tags()
        print("scalar tags:", sorted(tags["scalars"]))
        print("image tags:", tags["images"])

        series = {tag: acc.Scalars(tag) for tag in ("charts/path_length_cm", "charts/sensor_error_cm",
                                                    "charts/steps", "losses/td_error")}
        tb_path = [e.value for e in series["charts/path_length_cm"]]
        csv_path = [r["path_length_cm"] for r in results[("simple", "stereo")] if r["seed"] == 0]
        print("charts/path_length_cm (first 5):",
              [(e.step, e.value) for e in series["charts/path_length_cm"][:5]])
        print("TensorBoard path lengths equal metrics.csv:", np.allclose(tb_path, csv_path))

        fig, axes = plt.subplots(1, 3, figsize=(15, 3.4))
        plotted = ("charts/path_length_cm", "charts/sensor_error_cm", "losses/td_error")
        for ax, tag in zip(axes, plotted, strict=True):
            events = series[tag]
            ax.plot([e.step for e in events], [e.value for e in events], ".-")
            ax.set_title(f"simple/stereo, seed 0: {tag}", fontsize=9)
            ax.set_xlabel("epoch")
            ax.grid(alpha=0.3)
        fig.tight_layout()
        plt.show()
        """
    ),
]


# ============================================================================ 03
NB03 = [
    md(
        """
        # 03 — The template layers inside your own model

        `layers` holds the paper's template models as ordinary `torch.nn.Module`s: pure torch,
        batched `(B, H, W)` inputs, float32 or float64, any device, with validity masks. Their
        parameter banks are registered **buffers** — they move with `.to()` and `.float()` but
        are not trained. This notebook

        1. puts `StereoPerception` in front of a small MLP inside one `nn.Module` and trains
           the MLP to predict the wall distances from the tuning curves `(B, 3, 99)`;
        2. runs both perception pipelines on a batch of random poses and times them;
        3. runs and plots the benchmark (`training.bench`), where it is available.
        """
    ),
    code(
        """
        import math
        import os
        import time

        import matplotlib.pyplot as plt
        import torch
        from torch import nn

        from layers import FlowPerception, StereoPerception
        from torchnav import Camera, get_scene
        from torchnav.kinematics import sample_free_poses
        from torchnav.render import ground_truth_distances, render_depth
        from torchnav.signals import curvilinear_flow, disparity

        %matplotlib inline

        QUICK = os.environ.get("TORCHNAV_QUICK", "0") not in ("", "0", "false", "False")
        N_TRAIN, N_TEST, N_BATCH, STEPS = (96, 32, 32, 150) if QUICK else (768, 256, 1024, 1500)
        REPEATS = 1 if QUICK else 2            # timing: best of REPEATS calls
        print(f"quick mode: {QUICK}; {N_TRAIN} training frames, {STEPS} steps, batch of {N_BATCH}")
        torch.manual_seed(0)
        print("torch", torch.__version__, "threads", torch.get_num_threads())
        """
    ),
    md(
        """
        ## 1. A template front end feeding a small network

        The model below owns a `StereoPerception` (fixed) and an MLP (trained). The front end
        turns a disparity map into three averaged tuning curves over 99 distances plus their
        confidences; the MLP maps those 300 numbers to `log` distances. Only the MLP's weights
        are parameters.
        """
    ),
    code(
        """
        class TemplateDistanceNet(nn.Module):
            \"\"\"Disparity (B, H, W) -> StereoPerception tuning curves -> MLP -> log distances (B, 3).\"\"\"

            def __init__(self, camera: Camera, hidden: int = 64):
                super().__init__()
                x, y = camera.grid(torch.float32)
                self.front = StereoPerception(x, y, camera.focal_length)     # buffers only
                self.head = nn.Sequential(
                    nn.Linear(3 * 99 + 3, hidden), nn.ReLU(), nn.Linear(hidden, 3)
                )

            def features(self, disparity, valid):
                out = self.front(disparity, valid)            # StereoResult
                return torch.cat([out.curves.flatten(1), out.confidence], dim=1)   # (B, 300)

            def forward(self, disparity, valid):
                return self.head(self.features(disparity, valid))


        cam = Camera()
        model = TemplateDistanceNet(cam)
        print("parameters:", [(name, tuple(p.shape)) for name, p in model.named_parameters()])
        print("buffers:   ", [(name, tuple(b.shape)) for name, b in model.named_buffers()])
        head_params = {id(p) for p in model.head.parameters()}
        assert all(id(p) in head_params for p in model.parameters())
        print(f"{sum(p.numel() for p in model.parameters())} trainable numbers, all in the MLP; "
              f"list(model.parameters()) has {len(list(model.parameters()))} tensors")
        """
    ),
    md(
        """
        Training data: random collision-free poses in the simple room
        (`torchnav.kinematics.sample_free_poses`), rendered in one batch, with the
        ground-truth ranges as targets. The front end is fixed, so its features are computed
        once (no gradient needed) and the MLP is trained on them; the full model is then
        evaluated end to end on held-out frames, next to the template read-out itself. With
        the full settings (768 frames) the MLP's median error ends below the read-out's; with
        quick mode's 96 frames it overfits.
        """
    ),
    code(
        """
        scene = get_scene("simple")


        def frames(n, seed):
            poses = sample_free_poses(scene, n, seed)                        # (n, 3) float64
            depth, valid = render_depth(scene, poses, cam)
            disp = disparity(depth, valid, cam.focal_length, 10.0).float()
            return disp, valid, ground_truth_distances(scene, poses, cam).float()


        t0 = time.perf_counter()
        disp_tr, valid_tr, gt_tr = frames(N_TRAIN, seed=1)
        disp_te, valid_te, gt_te = frames(N_TEST, seed=2)
        print(f"rendered {N_TRAIN + N_TEST} frames in {time.perf_counter() - t0:.2f} s; "
              f"disparity {tuple(disp_tr.shape)} {disp_tr.dtype}")

        with torch.no_grad():
            feats_tr = model.features(disp_tr, valid_tr)
        target_tr = gt_tr.log()
        opt = torch.optim.Adam(model.parameters(), lr=3e-3)
        losses = []
        threads = torch.get_num_threads()
        torch.set_num_threads(1)    # tiny matrices: one thread is fastest, and never waits on a busy core
        for _ in range(STEPS):
            opt.zero_grad()
            loss = nn.functional.mse_loss(model.head(feats_tr), target_tr)
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        torch.set_num_threads(threads)
        print(f"training loss {losses[0]:.3f} -> {losses[-1]:.4f} after {STEPS} steps")
        """
    ),
    code(
        """
        model.eval()
        with torch.no_grad():
            pred_te = model(disp_te, valid_te).exp()                       # end to end, (N_TEST, 3)
            template_te = model.front(disp_te, valid_te).distances


        def within(est, truth, tol=0.10):
            return float(((est - truth).abs() / truth <= tol).float().mean())


        print(f"held-out frames: MLP within 10 % of truth {within(pred_te, gt_te):.1%}, "
              f"template read-out {within(template_te, gt_te):.1%}")
        print(f"median relative error: MLP {float(((pred_te - gt_te).abs() / gt_te).median()):.3f}, "
              f"template {float(((template_te - gt_te).abs() / gt_te).median()):.3f}")

        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
        axes[0].semilogy(losses)
        axes[0].set_title("MLP training loss (MSE of log distance)")
        axes[0].set_xlabel("step")
        lim = float(gt_te.max()) * 1.1
        axes[1].plot(gt_te.flatten(), template_te.flatten(), ".", label="template read-out")
        axes[1].plot(gt_te.flatten(), pred_te.flatten(), "x", label="MLP on tuning curves")
        axes[1].plot([0, lim], [0, lim], "k:", lw=1)
        axes[1].set_xlabel("true range (cm)")
        axes[1].set_ylabel("estimate (cm)")
        axes[1].set_title("held-out frames, all three directions")
        axes[1].legend(fontsize=8)
        fig.tight_layout()
        plt.show()
        """
    ),
    md(
        """
        Gradients do flow through the template layers (they are finite everywhere; the argmax
        itself is piecewise constant), so the front end can also sit inside an end-to-end
        graph — for instance to ask which disparity pixels the prediction depends on:
        """
    ),
    code(
        """
        d = disp_te[:1].clone().requires_grad_(True)
        model(d, valid_te[:1]).sum().backward()
        g = d.grad[0]
        print("gradient w.r.t. the disparity map: finite", bool(torch.isfinite(g).all()),
              " non-zero pixels", int((g != 0).sum()), "of", g.numel())
        model.zero_grad()
        fig, ax = plt.subplots(figsize=(4.5, 3.8))
        im = ax.imshow(g.abs().numpy(), extent=(-0.5, 0.5, 0.5, -0.5), cmap="magma")
        ax.set_title("|d prediction / d disparity|", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
        plt.show()
        """
    ),
    md(
        """
        ## 2. Batched inference on many frames

        Every stage takes a batch: render `N` random poses in the complex room at once, run
        both pipelines on the whole batch (float64 and float32), and compare with one frame
        at a time. The flow sensor sees the robot's forward motion, 2 cm/frame.
        """
    ),
    code(
        """
        complex_room = get_scene("complex")
        x64, y64 = cam.grid(torch.float64)
        stereo64 = StereoPerception(x64, y64, cam.focal_length)
        flow64 = FlowPerception(x64, y64, cam.focal_length)
        stereo32 = StereoPerception(x64, y64, cam.focal_length).float()      # buffers -> float32
        print("float32 module buffers:", {b.dtype for b in stereo32.buffers()})


        def timed(fn, *args, repeats=REPEATS):
            \"\"\"The result and the best wall time of ``repeats`` calls.\"\"\"
            best = math.inf
            for _ in range(repeats):
                t = time.perf_counter()
                out = fn(*args)
                best = min(best, time.perf_counter() - t)
            return out, best


        poses = sample_free_poses(complex_room, N_BATCH, 7)
        (depth, valid), t_render = timed(render_depth, complex_room, poses, cam)
        disp = disparity(depth, valid, cam.focal_length, 10.0)
        v = torch.full((N_BATCH,), 2.0, dtype=torch.float64)
        flow = curvilinear_flow(depth, valid, x64, y64, cam.focal_length, v, torch.zeros_like(v))
        s_out, t_stereo = timed(stereo64, disp, valid)
        s32, t_stereo32 = timed(stereo32, disp.float(), valid)
        f_out, t_flow = timed(flow64, flow, valid)
        truth = ground_truth_distances(complex_room, poses, cam)

        n_loop = 4 if QUICK else 16
        t = time.perf_counter()
        for i in range(n_loop):
            stereo64(disp[i : i + 1], valid[i : i + 1])
        t_loop = (time.perf_counter() - t) / n_loop * N_BATCH

        print(f"batch of {N_BATCH} frames, {cam.shape[0]}x{cam.shape[1]} pixels:")
        for name, sec in (("render", t_render), ("stereo float64", t_stereo),
                          ("stereo float32", t_stereo32), ("flow float64", t_flow),
                          (f"stereo one at a time (x{n_loop}, scaled)", t_loop)):
            print(f"  {name:<34}{sec:8.3f} s  {N_BATCH / sec:9.0f} frames/s")
        near = truth <= 100.0                                # inside the distance bank
        print("within 10 % of truth (ranges <= 100 cm): "
              f"stereo {within(s_out.distances[near], truth[near]):.1%}, "
              f"flow {within(f_out.distances[near], truth[near]):.1%}")
        print("float32 vs float64 stereo distances, max |diff| =",
              float((s32.distances.double() - s_out.distances).abs().max()), "cm")
        """
    ),
    code(
        """
        sizes = sorted({1, 8 if QUICK else 16, N_BATCH})
        rates = {"stereo": [], "flow": []}
        for n in sizes:
            for name, module, signal in (("stereo", stereo64, disp), ("flow", flow64, flow)):
                _, sec = timed(module, signal[:n], valid[:n])
                rates[name].append(n / sec)
        fig, ax = plt.subplots(figsize=(5.5, 3.6))
        for name, r in rates.items():
            ax.loglog(sizes, r, "o-", label=name)
        ax.set_xlabel("batch size (frames)")
        ax.set_ylabel("frames / s")
        ax.set_title(f"perception throughput, {torch.get_num_threads()} threads")
        ax.grid(alpha=0.3, which="both")
        ax.legend()
        plt.show()
        print({name: [round(x) for x in r] for name, r in rates.items()}, "frames/s at", sizes)
        """
    ),
    md(
        """
        ## 3. The benchmark

        `torchnav bench` (`training.bench.run_bench`) measures rendering and both pipelines
        (frames/s per batch size, in the complex room at 50 x 50) on each backend of
        `layers.backends` — `reference` computes every map and curve, `torch` and `native`
        only the distances — the environment (robot steps/s), and the same work done one
        frame at a time with numpy (`baseline`: `vectorized`, whole-array numpy, and `loop`,
        the paper's pseudo-code with a Python loop over each bank). Quick mode passes its
        small-size options (two batch sizes, a few frames, no repeats). The cell is skipped,
        with a message, where `training.bench` is not available.
        """
    ),
    code(
        """
        # ---- benchmark plot: skipped if training.bench is not importable --------------------
        import inspect


        def plot_bench(result):
            \"\"\"Frames/s per batch on each backend (solid) beside the vectorized one-frame-at-
            a-time numpy baseline (dashed), and the environment's robot steps/s.\"\"\"
            fig, axes = plt.subplots(1, 3, figsize=(15, 4))
            for ax, key in zip(axes[:2], ("stereo", "flow")):
                for i, (backend, rates) in enumerate(result[key].items()):
                    sizes = sorted(int(b) for b in rates)
                    ax.loglog(sizes, [rates[str(b)] for b in sizes], "o-", color=f"C{i}",
                              label=backend)
                ax.axhline(result["baseline"]["vectorized"][key], color="grey", ls="--", lw=1,
                           label="numpy, vectorized, one frame at a time")
                ax.set_xticks(sizes, [str(b) for b in sizes])
                ax.minorticks_off()
                ax.set_xlabel("batch size (frames)")
                ax.set_ylabel("frames / s")
                ax.set_title(f"{key} distances, torch threads: {result.get('threads', '?')}")
                ax.grid(alpha=0.3, which="both")
                ax.legend(fontsize=7)
            ax = axes[2]
            env = result["env"][next(iter(result["env"]))]  # the fastest backend's table
            robots = sorted({int(n) for per in env.values() for n in per})
            width = 0.8 / max(1, len(robots))
            for j, n in enumerate(robots):
                ax.bar([i + j * width for i in range(len(env))],
                       [env[s].get(str(n), 0.0) for s in env], width, label=f"{n} robot(s)")
            ax.set_xticks([i + width * (len(robots) - 1) / 2 for i in range(len(env))], list(env))
            ax.set_yscale("log")
            ax.set_ylabel("robot steps / s")
            ax.set_title(f"environment (sensor), {next(iter(result['env']))} backend")
            ax.legend(fontsize=8)
            fig.tight_layout()
            plt.show()


        try:
            from training.bench import run_bench
        except ImportError as err:
            print(f"benchmark SKIPPED: training.bench is not importable ({err})")
        else:
            get_ipython().run_line_magic("matplotlib", "inline")   # in case it selected Agg
            small = dict(batches=(1, 8), env_sizes=(1, 4), env_steps=4, baseline_frames=1,
                         trimesh_frames=1, min_time=0.0)
            missing = set(small) - set(inspect.signature(run_bench).parameters)
            if QUICK and missing:
                print(f"benchmark SKIPPED in quick mode: run_bench lacks {sorted(missing)} "
                      "(its default run takes about 10 s); unset TORCHNAV_QUICK to run it")
            else:
                bench = run_bench(full=False, progress=False, **(small if QUICK else {}))
                print(f"torchnav bench: {bench['settings']['wall_time_s']:.1f} s, "
                      f"{bench['threads']} threads, {bench['machine']['cpu_count']} CPUs")
                for key in ("stereo", "flow"):
                    for backend, table in bench[key].items():
                        rates = {int(n): round(r) for n, r in table.items()}
                        print(f"  {key:<6} {backend:<9} frames/s by batch {rates}, "
                              f"{bench['ratio'][key][backend]:.1f}x numpy (vectorized)")
                if not bench["load"]["trusted"]:
                    print(f"  the machine was busy ({bench['load']['reason']}): "
                          "these ratios cannot be trusted")
                plot_bench(bench)
        """
    ),
]


NOTEBOOKS = {
    "01_template_models.ipynb": NB01,
    "02_learning.ipynb": NB02,
    "03_layers_in_your_model.ipynb": NB03,
}


def build(cells: list[tuple[str, str]]) -> nbformat.NotebookNode:
    """A v4 notebook of ``cells``, without outputs, with stable cell ids."""
    nb = new_notebook()
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    nb.metadata["language_info"] = {"name": "python"}
    for i, (kind, source) in enumerate(cells):
        cell = new_markdown_cell(source) if kind == "markdown" else new_code_cell(source)
        cell["id"] = f"cell-{i:02d}"
        nb.cells.append(cell)
    nbformat.validate(nb)
    return nb


def main(argv: list[str]) -> int:
    target = Path(argv[1]) if len(argv) > 1 else HERE
    for name, cells in NOTEBOOKS.items():
        path = target / name
        nbformat.write(build(cells), path)
        print("wrote", path)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
