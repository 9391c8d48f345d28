"""The batched navigation environment of ``docs/model.md`` §5, natively in torch.

``N`` independent point robots move in one scene: each step every robot takes one of three
actions, is checked for a collision (which terminates its epoch; the step limit truncates
it) and senses three wall distances, binned into one of 27 states. Finished robots are
reset at once (auto-reset), the observation returned for them the first of their new
epoch; what they saw last is in ``StepResult.final_state``.

Each robot owns a :class:`torch.Generator` from its own seed for its start poses (and, under
signal perturbations, one stream per cue, :class:`torchnav.perturb.PerturbStreams`), kept in
:meth:`NavigationEnv.state_dict`: robot ``k`` follows the same trajectory alone or among
others.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple, NoReturn

import torch
from torch import Tensor

from layers import checks
from layers.backends import BACKENDS
from layers.checks import InputError, InputTypeError, TorchnavError
from layers.native import CStruct
from torchnav.caster import native_library
from torchnav.config import EnvConfig, SensingConfig
from torchnav.kinematics import (
    TWO_PI,
    advance,
    sample_free_poses,
    step_collides,
    step_poses,
    straight_collides,
    wall_boxes,
)
from torchnav.perturb import PerturbStreams
from torchnav.rig import Rig
from torchnav.rng import make_generator
from torchnav.scene import Scene, load_scene
from torchnav.sensors import SENSOR_NAMES, GroundTruthSensor, SensorMemory, make_sensor

__all__ = [
    "ACTION_NAMES", "NUM_ACTIONS", "NUM_STATES", "SENSING_SECTIONS", "EnvStateError",
    "NavigationEnv", "Observation", "StepResult", "distance_bins", "state_index"
]  # fmt: skip

#: Action indices: 0 forward, 1 clockwise (heading increases), 2 counter-clockwise.
ACTION_NAMES: tuple[str, str, str] = ("forward", "cw", "ccw")
NUM_ACTIONS = 3
NUM_STATES = 27

#: The keywords of :class:`NavigationEnv` that replace a section of its sensing
#: configuration, and the section each replaces (``config`` is the former name of ``env``).
SENSING_SECTIONS: dict[str, str] = {
    "camera": "camera", "env": "env", "config": "env", "stereo": "stereo", "flow": "flow",
    "perturb": "perturb", "images": "images",
}  # fmt: skip


class EnvStateError(TorchnavError, RuntimeError):
    """The environment is used before :meth:`NavigationEnv.reset`."""


#: The task's default bin edges (:attr:`torchnav.config.EnvConfig.bin_edges`).
_BIN_EDGES: tuple[float, ...] = tuple(EnvConfig().bin_edges)


def distance_bins(distances: Tensor, edges: Sequence[float] = _BIN_EDGES) -> Tensor:
    """Bin each distance: ``(0, e0]`` -> 0, ``(e0, e1]`` -> 1, beyond -> 2 (``docs/model.md`` §5).

    The top edge (40 cm) is the top of the scale: farther counts as the last bin, and so does
    a direction with no estimate ("far").

    Shape:
        distances ``(..., 3)`` -> ``(..., 3)`` long.

    >>> distance_bins(torch.tensor([[5.0, 10.0, 10.5], [20.0, 40.0, 1000.0]])).tolist()
    [[0, 0, 1], [1, 2, 2]]
    """
    boundaries = torch.tensor(edges[:2], dtype=distances.dtype, device=distances.device)
    return torch.bucketize(distances, boundaries, right=False)


def state_index(distances: Tensor, edges: Sequence[float] = _BIN_EDGES) -> Tensor:
    """State ``9 b1 + 3 b2 + b3`` in ``0..26`` of three distances ``(d1, d2, d3)``.

    Shape:
        distances ``(N, 3)`` -> ``(N,)`` long.

    >>> state_index(torch.tensor([[40.0, 10.0, 10.0], [10.0, 10.0, 40.0]])).tolist()
    [18, 2]
    """
    b = distance_bins(distances, edges)
    return 9 * b[..., 0] + 3 * b[..., 1] + b[..., 2]


class Observation(NamedTuple):
    """What the robots sense.

    Attributes:
        distances: ``(N, 3)`` sensed distances (cm), order ``beta = (+60, 0, -60)``.
        state: ``(N,)`` state index in ``0..26``.
        true_distances: ``(N, 3)`` ground-truth ranges (cm) at the same poses.
    """

    distances: Tensor
    state: Tensor
    true_distances: Tensor

    def with_rows(self, rows: Tensor, fresh: Observation) -> Observation:
        """This observation with the robots ``rows`` (an ``(N,)`` mask) replaced by
        ``fresh``'s (one row per robot of ``rows``), as new tensors."""
        return Observation(*(_replace_rows(o, rows, f) for o, f in zip(self, fresh, strict=True)))


class StepResult(NamedTuple):
    """One environment step for all robots.

    Attributes:
        observation: Observation after the step (the new epoch's first for reset robots).
        reward: ``(N,)`` float64: ``-100`` collision, ``-5`` rotation, summed.
        terminated: ``(N,)`` bool: the step collided (no bootstrap).
        truncated: ``(N,)`` bool: the epoch reached ``max_steps`` without collision.
        final_state: ``(N,)`` long: the state sensed after the step, before any reset
            (equal to ``observation.state`` for robots that were not reset).
        path_length: ``(N,)`` float64: the epoch's odometer (forward steps executed, the
            colliding step excluded) — for finished robots the finished epoch's total.
        steps: ``(N,)`` long: steps taken in the epoch (for finished robots, its total).
    """

    observation: Observation
    reward: Tensor
    terminated: Tensor
    truncated: Tensor
    final_state: Tensor
    path_length: Tensor
    steps: Tensor


def _replace_rows(values: Tensor, rows: Tensor, new: Tensor) -> Tensor:
    out = values.clone()
    out[rows] = new
    return out


def _bad_actions(actions: Tensor) -> NoReturn:
    raise InputError(f"actions: expected values in 0..{NUM_ACTIONS - 1}, got {actions.tolist()}")


@dataclass
class _RobotState:
    poses: Tensor  # [N,3]
    odometer: Tensor  # [N]
    steps: Tensor  # [N]
    epochs: Tensor  # [N] finished epochs
    finished: Tensor  # [N] the epoch ended and the robot awaits its reset
    generators: list[torch.Generator] = field(default_factory=list)
    streams: PerturbStreams | None = None  # the sensors' noise, under signal perturbations
    memory: SensorMemory | None = None  # a stateful sensor's per-robot memory


def _float32(value: float) -> float:
    """``value`` rounded to float32, as ``torch.where(mask, value, 0.0)`` holds it."""
    return float(torch.tensor(value, dtype=torch.float32))


class _NativeStep:
    """The environment's step in one C call (:file:`torchnav/_env.c`), for a camera that
    turns in place in a scene whose ground truth the C renderer casts.

    It computes what :meth:`NavigationEnv.step`'s torch path computes, to the bit: the
    headings' sines and cosines come from torch, the rest is the same arithmetic in the
    same order. Built on first use (cffi structures do not pickle).
    """

    def __init__(self, env: NavigationEnv, lib: tuple[Any, Any], caster: Any) -> None:
        self.ffi, self.lib = lib
        self.caster = caster
        cfg = env.config
        lo, hi = env._wall_boxes
        values = {
            "nwalls": env._walls.shape[0], "walls": env._walls, "box_lo": lo, "box_hi": hi,
            "eps": 1e-9, "table": env.action_table, "two_pi": TWO_PI,
            "turn_reward": _float32(cfg.turn_reward),
            "collision_reward": _float32(cfg.collision_reward), "max_steps": cfg.max_steps,
            "beta": env.truth.beta, "bin0": float(env._bounds[0]),
            "bin1": float(env._bounds[1]),
        }  # fmt: skip
        self.struct = CStruct(self.ffi, "tn_env", values)

    def step(
        self, r: _RobotState, actions: Tensor, states: bool
    ) -> tuple[tuple[Tensor, ...], Tensor | None] | None:
        """``((poses, odometer, steps, reward, collided, truncated, forward, turn, truth),
        state)`` after ``actions`` (``(N,)`` int64, contiguous) from ``r``; ``state`` only
        with ``states`` (else ``None``). ``None`` if an action is out of range."""
        p, odometer, steps = r.poses.contiguous(), r.odometer.contiguous(), r.steps.contiguous()
        n = p.shape[0]
        h = p[:, 2]
        sin_h, cos_h = torch.sin(h), torch.cos(h)
        f64, long = torch.float64, torch.long
        out = (
            torch.empty((n, 3), dtype=f64), torch.empty(n, dtype=f64),
            torch.empty(n, dtype=long), torch.empty(n, dtype=f64),
            torch.empty(n, dtype=torch.bool), torch.empty(n, dtype=torch.bool),
            torch.empty(n, dtype=f64), torch.empty(n, dtype=f64),
            torch.empty((n, 3), dtype=f64),
        )  # fmt: skip
        state = torch.empty(n, dtype=long) if states else None
        cast = self.ffi.cast
        d, i, u = "double *", "int64_t *", "uint8_t *"
        code = self.lib.tn_env_step(
            self.struct.ptr, self.caster, n, cast(i, actions.data_ptr()),
            cast(d, p.data_ptr()), cast(d, sin_h.data_ptr()), cast(d, cos_h.data_ptr()),
            cast(d, odometer.data_ptr()), cast(i, steps.data_ptr()),
            *(cast(k, t.data_ptr()) for k, t in zip((d, d, i, d, u, u, d, d, d), out, strict=True)),
            self.ffi.NULL if state is None else cast(i, state.data_ptr()),
        )  # fmt: skip
        return None if code else (out, state)

    def states(self, distances: Tensor) -> Tensor:
        """State indices ``(N,)`` of sensed distances ``(N, 3)`` (float64, contiguous)."""
        state = torch.empty(distances.shape[0], dtype=torch.long)
        cast = self.ffi.cast
        self.lib.tn_states(self.struct.ptr, distances.shape[0],
                           cast("double *", distances.data_ptr()),
                           cast("int64_t *", state.data_ptr()))  # fmt: skip
        return state


def _seed_list(num_envs: object, seed: object, seeds: Sequence[int] | None) -> list[int]:
    """The robots' seeds: ``seeds``, or ``seed, seed + 1, ...`` for ``num_envs`` robots.

    Raises:
        InputError: a bad ``num_envs`` or ``seed``, or no seeds.
    """
    if seeds is None:
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise InputError(f"num_envs: expected a positive integer, got {num_envs!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise InputError(f"seed: expected a non-negative integer, got {seed!r}")
        seeds = [seed + k for k in range(num_envs)]
    if len(seeds) == 0:
        raise InputError("seeds: expected at least one seed, got none")
    return [int(s) for s in seeds]


def _sensing(sensing: SensingConfig | None, sections: dict[str, Any]) -> SensingConfig:
    """``sensing`` (default :class:`SensingConfig`) with the named ``sections`` replaced.

    Raises:
        InputTypeError: ``sensing`` of another type, or an unknown section name.
    """
    if sensing is None:
        sensing = SensingConfig()
    elif not isinstance(sensing, SensingConfig):
        raise InputTypeError(
            f"sensing: expected a torchnav.config.SensingConfig, got {type(sensing).__name__}"
        )
    unknown = sorted(set(sections) - set(SENSING_SECTIONS))
    if unknown:
        raise InputTypeError(
            f"NavigationEnv: unexpected keyword {unknown[0]!r}; expected one of "
            f"{sorted(SENSING_SECTIONS)} (sections of sensing)"
        )
    given = {SENSING_SECTIONS[k]: v for k, v in sections.items() if v is not None}
    return dataclasses.replace(sensing, **given) if given else sensing


class NavigationEnv:
    """``N`` robots learning collision avoidance in one scene (``docs/model.md`` §5).

    Args:
        scene: A :class:`~torchnav.scene.Scene`, a fixed scene name or a scene file path.
        sensor: Where the distances come from, one of
            :data:`torchnav.sensors.SENSOR_NAMES` (``"gt"``, ``"stereo"``, ``"fused"``, ...).
        num_envs: Number of robots ``N``.
        seed: Seed of robot 0; robot ``k`` uses ``seed + k`` (or pass ``seeds``).
        seeds: One seed per robot (overrides ``seed`` and ``num_envs``).
        sensing: The sensing configuration (:class:`torchnav.config.SensingConfig`;
            default: all defaults).
        auto_reset: Reset finished robots inside :meth:`step` (default). With ``False`` a
            finished robot keeps its last pose until :meth:`reset_where` is called (the
            TorchRL and Gymnasium adapters use this).
        backend: The sensors' backend (:mod:`layers.backends`, or ``auto``). With ``auto``
            or ``native`` the whole step is one C call where the C renderer runs and the
            camera turns in place (:file:`torchnav/_env.c`, equal to the torch path to the
            bit).
        **sections: Sections of ``sensing`` replaced by name (:data:`SENSING_SECTIONS`):
            ``camera=``, ``env=`` (or ``config=``), ``stereo=``, ``flow=``, ``perturb=``,
            ``images=``; ``None`` keeps the section.

    Raises:
        InputError: a bad ``num_envs``, ``seed``, ``seeds``, ``sensor`` or ``backend``.
        InputTypeError: ``sensing`` that is not a :class:`~torchnav.config.SensingConfig`,
            or an unknown keyword.
        ConfigError: sections that do not fit together (a mount height error that puts
            the camera below the floor).

    Example:
        >>> env = NavigationEnv("simple", "gt", num_envs=2, seed=0)
        >>> obs = env.reset()
        >>> out = env.step(torch.tensor([0, 1]))
        >>> tuple(out.observation.distances.shape), out.reward.tolist()
        ((2, 3), [0.0, -5.0])
    """

    def __init__(
        self,
        scene: Scene | str = "simple",
        sensor: str = "gt",
        num_envs: int = 1,
        seed: int = 0,
        seeds: Sequence[int] | None = None,
        sensing: SensingConfig | None = None,
        *,
        auto_reset: bool = True,
        backend: str = "auto",
        **sections: Any,
    ) -> None:
        self.auto_reset = bool(auto_reset)
        self.seeds = _seed_list(num_envs, seed, seeds)
        self.num_envs = len(self.seeds)
        if sensor not in SENSOR_NAMES:
            raise InputError(
                f"sensor: unknown name {sensor!r}; expected one of {list(SENSOR_NAMES)}"
            )
        checks.check_choice("backend", backend, (*BACKENDS, "auto"))
        self.sensing = _sensing(sensing, sections)
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.camera = self.sensing.camera
        self.config = self.sensing.env
        self.stereo_config = self.sensing.stereo
        self.flow_config = self.sensing.flow
        self.perturb = self.sensing.perturb
        self.rig = Rig.of(self.camera, self.stereo_config, self.flow_config,
                          self.config.directions_deg)  # fmt: skip
        self.sensor_name = sensor
        native = None if backend in ("auto", "native") else False
        self.truth = GroundTruthSensor(self.scene, self.camera, self.rig.directions_deg, native)
        self.sensor = make_sensor(
            sensor, self.scene, self.camera, self.rig.directions_deg, self.stereo_config,
            self.flow_config, backend=backend, images=self.sensing.images, perturb=self.perturb,
        )  # fmt: skip
        #: Whether the sensor draws noise (then every robot has its perturbation streams).
        self._noisy = self.sensor_name != "gt" and self.perturb.signal_noise
        cfg = self.config
        turn = math.radians(cfg.turn_deg)
        # [3,2]: per action (forward cm, turn rad)
        self.action_table = torch.tensor(
            [[cfg.step_cm, 0.0], [0.0, turn], [0.0, -turn]], dtype=torch.float64
        )
        self.arm = self.rig.arm if cfg.mounted_camera else 0.0
        self._robots: _RobotState | None = None
        # Per-scene data for the step's fast path (the sensors cache their own).
        self._walls = self.scene.walls.to(torch.float64)
        self._wall_boxes = wall_boxes(self._walls)
        self._bounds = torch.tensor(tuple(cfg.bin_edges)[:2], dtype=torch.float64)
        self._state_weights = torch.tensor([9, 3, 1])
        #: Whether the step may run in C (built on first use: :meth:`_native_step`).
        n_dirs = len(self.rig.directions_deg)
        self._use_native = native is None and self.arm == 0 and n_dirs == 3
        self._stepper: _NativeStep | None = None

    def __getstate__(self) -> dict[str, Any]:
        state = dict(self.__dict__)
        state["_stepper"] = None  # C structures do not pickle: a copy builds its own
        return state

    def _native_step(self) -> _NativeStep | None:
        """The C step, or ``None`` where the step runs in torch."""
        if self._stepper is None and self._use_native:
            lib = native_library()
            caster = self.truth.caster.ground_truth_struct() if lib is not None else None
            if caster is None:
                self._use_native = False
            else:
                self._stepper = _NativeStep(self, lib, caster)  # type: ignore[arg-type]
        return self._stepper

    def _sense(
        self, poses: Tensor, actions: Tensor, motion: Tensor | None = None,
        rows: list[int] | None = None,
    ) -> Observation:  # fmt: skip
        """Sense at trusted float64 poses with the sensors' fast paths (``docs/model.md`` §5);
        ``rows``: the robots sensing (default all), whose perturbation streams are drawn."""
        if motion is None:
            motion = self.action_table[actions]  # [N,2] velocities of the action just taken
        with checks.disabled():  # poses built here
            true = self.truth(poses)
        if self.sensor_name == "gt":
            sensed = true
        else:
            sensed = self._read(poses, motion[:, 0].contiguous(), motion[:, 1].contiguous(), rows)
        # state_index(sensed, bin_edges), with the edges cached
        state = (torch.bucketize(sensed, self._bounds) * self._state_weights).sum(dim=1)
        return Observation(sensed, state, true)

    def _read(self, poses: Tensor, v: Tensor, om: Tensor, rows: list[int] | None) -> Tensor:
        """The sensor's distances at trusted poses after the motion ``(v, om)``; ``rows``:
        the robots sensing (default all), whose perturbation streams are drawn."""
        kw: dict[str, Any] = {}
        memory = self._robot_state.memory
        if memory is not None:
            kw["memory"] = memory if rows is None else memory.select(rows)
        with checks.disabled():  # poses and motions built here
            if self._noisy:
                streams = self._robot_state.streams
                assert streams is not None
                if rows is not None:
                    streams = streams.select(rows)
                return self.sensor(poses, v, om, streams=streams, **kw)
            return self.sensor(poses, v, om, **kw)

    def _spawn(self, index: list[int]) -> Tensor:
        r = self._robot_state
        gens = [r.generators[k] for k in index]
        return sample_free_poses(self.scene, len(index), gens, clearance=self.config.clearance)

    @property
    def _robot_state(self) -> _RobotState:
        if self._robots is None:
            raise EnvStateError("NavigationEnv: call reset() before step()")
        return self._robots

    @property
    def poses(self) -> Tensor:
        """``(N, 3)`` current poses ``(x, z, heading rad)``."""
        return self._robot_state.poses

    @property
    def epochs(self) -> Tensor:
        """``(N,)`` number of finished epochs per robot."""
        return self._robot_state.epochs

    def reset(self, seed: int | None = None) -> Observation:
        """Start a new epoch for every robot; ``seed`` re-seeds robot ``k`` with ``seed + k``.

        Right after a reset the sensor sees the forward motion (``docs/model.md`` §5).
        """
        if seed is not None:
            self.seeds = [int(seed) + k for k in range(self.num_envs)]
        n = self.num_envs
        self._robots = _RobotState(
            poses=torch.zeros(n, 3, dtype=torch.float64),
            odometer=torch.zeros(n, dtype=torch.float64),
            steps=torch.zeros(n, dtype=torch.long),
            epochs=torch.zeros(n, dtype=torch.long),
            finished=torch.zeros(n, dtype=torch.bool),
            generators=[make_generator(s, "env") for s in self.seeds],
            streams=self._new_streams(),
            memory=self._new_memory(),
        )
        self._robots.poses = self._spawn(list(range(n)))
        return self._sense(self._robots.poses, torch.zeros(n, dtype=torch.long))

    def step(self, actions: Tensor) -> StepResult:
        """Advance every robot by one action (``0`` forward, ``1`` cw, ``2`` ccw).

        Shape:
            actions ``(N,)`` integer in ``0..2``.
        """
        r = self._robot_state
        actions = torch.as_tensor(actions)
        if actions.shape != (self.num_envs,) or actions.dtype.is_floating_point:
            raise InputError(
                f"actions: expected an integer tensor of shape ({self.num_envs},), "
                f"got {actions.dtype} {tuple(actions.shape)}"
            )
        if self._native_step() is None and ((actions < 0) | (actions >= NUM_ACTIONS)).any():
            _bad_actions(actions)
        actions = actions.long()
        stepper = self._stepper
        if stepper is not None:
            return self._step_native(stepper, r, actions.contiguous())
        cfg = self.config
        move = self.action_table[actions]  # [N,2]
        if self.arm == 0:
            # Turns stay in place; a forward step collides when its straight segment
            # touches a wall (step_collides without arc sub-segments, on trusted inputs).
            new_poses = advance(r.poses, move[:, 0], move[:, 1], 0.0)
            moved = (new_poses[:, :2] != r.poses[:, :2]).any(dim=1)
            collided = (
                straight_collides(r.poses, move[:, 0], self._walls, boxes=self._wall_boxes) & moved
            )
        else:
            new_poses = step_poses(r.poses, move[:, 0], move[:, 1], arm=self.arm)
            moved = (new_poses[:, :2] != r.poses[:, :2]).any(dim=1)
            collided = torch.zeros(self.num_envs, dtype=torch.bool)
            if moved.any():  # a swing on the arm can collide
                collided[moved] = step_collides(
                    r.poses[moved], move[moved, 0], move[moved, 1], self.scene.walls, arm=self.arm
                )
        turning = actions != 0
        reward = torch.where(turning, cfg.turn_reward, 0.0).to(torch.float64)
        reward = reward + torch.where(collided, cfg.collision_reward, 0.0)
        # A colliding robot does not move through the wall.
        r.poses = torch.where(collided[:, None], r.poses, new_poses)
        r.odometer = r.odometer + torch.where(collided, 0.0, move[:, 0])
        r.steps = r.steps + 1
        observation = self._sense(r.poses, actions, move)
        terminated = collided
        truncated = ~collided & (r.steps >= cfg.max_steps)
        final_state = observation.state
        path_length = r.odometer.clone()
        steps = r.steps.clone()
        done = terminated | truncated
        r.finished = r.finished | done
        if self.auto_reset and bool(done.any()):
            fresh = self.reset_where(done)
            observation = observation.with_rows(done, fresh)
        return StepResult(
            observation, reward, terminated, truncated, final_state, path_length, steps
        )

    def _step_native(self, stepper: _NativeStep, r: _RobotState, actions: Tensor) -> StepResult:
        """:meth:`step` in one C call (and the sensor's, for sensors other than ``gt``)."""
        gt = self.sensor_name == "gt"
        out = stepper.step(r, actions, states=gt)
        if out is None:
            _bad_actions(actions)
        (poses, odometer, steps, reward, collided, truncated, fwd, turn, true), state = out
        r.poses, r.odometer, r.steps = poses, odometer, steps
        if gt:
            sensed = true
        else:
            sensed = self._read(poses, fwd, turn, None)
            state = stepper.states(sensed.contiguous())
        assert state is not None  # the C step's with gt
        observation = Observation(sensed, state, true)
        done = collided | truncated
        r.finished = r.finished | done
        if self.auto_reset and bool(done.any()):
            fresh = self.reset_where(done)
            observation = observation.with_rows(done, fresh)
        return StepResult(observation, reward, collided, truncated, state, odometer, steps)

    def reset_where(self, mask: Tensor) -> Observation:
        """Start a new epoch for the robots where ``mask`` is true (new random start poses).

        Returns:
            The observation of the reset robots only (``mask.sum()`` rows), sensed with the
            forward motion.
        """
        r = self._robot_state
        mask = torch.as_tensor(mask, dtype=torch.bool)
        if mask.shape != (self.num_envs,):
            raise InputError(f"mask: expected shape ({self.num_envs},), got {tuple(mask.shape)}")
        index = torch.nonzero(mask).flatten().tolist()
        r.poses[mask] = self._spawn(index)
        # new tensors: a step's path_length and steps may be these (the C step's are)
        r.odometer = r.odometer.masked_fill(mask, 0.0)
        r.steps = r.steps.masked_fill(mask, 0)
        r.epochs[mask] += r.finished[mask].long()
        r.finished[mask] = False
        if r.memory is not None:
            r.memory.forget(index)
        return self._sense(r.poses[mask], torch.zeros(len(index), dtype=torch.long), rows=index)

    def _new_streams(self) -> PerturbStreams | None:
        return PerturbStreams(self.seeds, self.perturb.seed) if self._noisy else None

    def _new_memory(self) -> SensorMemory | None:
        fields = getattr(self.sensor, "memory_fields", ())
        return SensorMemory(self.num_envs, fields) if fields else None

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly where the robots are (for checkpoints)."""
        r = self._robot_state
        return {
            "seeds": list(self.seeds),
            "poses": r.poses.clone(),
            "odometer": r.odometer.clone(),
            "steps": r.steps.clone(),
            "epochs": r.epochs.clone(),
            "finished": r.finished.clone(),
            "generators": [g.get_state() for g in r.generators],
            **({"perturb_streams": r.streams.state_dict()} if r.streams is not None else {}),
            **({"sensor_memory": r.memory.state_dict()} if r.memory is not None else {}),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        if list(state["seeds"]) != self.seeds:
            raise InputError(f"state: expected seeds {self.seeds}, got {list(state['seeds'])}")
        gens = [make_generator(s, "env") for s in self.seeds]
        for g, s in zip(gens, state["generators"], strict=True):
            g.set_state(s)
        streams = self._new_streams()
        if streams is not None:
            if "perturb_streams" not in state:
                raise InputError("state: holds no perturbation streams; it is not this env's")
            streams.load_state_dict(state["perturb_streams"])
        memory = self._new_memory()
        if memory is not None:
            if "sensor_memory" not in state:
                raise InputError("state: holds no sensor memory; it is not this env's")
            memory.load_state_dict(state["sensor_memory"])
        self._robots = _RobotState(
            poses=state["poses"].clone(),
            odometer=state["odometer"].clone(),
            steps=state["steps"].clone(),
            epochs=state["epochs"].clone(),
            finished=state["finished"].clone(),
            generators=gens,
            streams=streams,
            memory=memory,
        )

    def observe(self, actions: Tensor | None = None) -> Observation:
        """Sense at the current poses (with the forward motion unless ``actions`` given)."""
        r = self._robot_state
        if actions is None:
            actions = torch.zeros(self.num_envs, dtype=torch.long)
        return self._sense(r.poses, actions)
