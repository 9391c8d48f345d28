"""Distance-only inference: one operation, three named backends, one rule to choose.

:meth:`layers.StereoPerception.distances` and :meth:`layers.FlowPerception.distances` (and
the environment's per-step sensors, which call them) return only the ``(B, L)`` wall
distances. They run on one of the backends of :data:`BACKENDS`:

- ``reference`` — the full pipeline (:meth:`~layers.StereoPerception.forward`): every map
  and curve, autograd, any device and dtype. The definition the others are tested against.
- ``torch`` — the same composition (:func:`layers.perception.stereo_pipeline`,
  :func:`~layers.perception.flow_pipeline`) in its distance-only mode: stereo reads only the
  pixel columns its distances depend on (:func:`layers.stereo.crop_columns`), the averaged
  distance and speed curves are evaluated on the bank window their read-out needs
  (:func:`layers.tuning.window_curve`), and, for flow known to be eq. 3's analytic flow,
  eq. 9 is evaluated by image rows. Any device; no autograd.
- ``native`` — :mod:`layers.native`: the distance-only mode's arithmetic in C, one call per
  batch, on the CPU (float32 inputs are computed in float64), reading the same plan
  (:class:`layers.stereo.StereoPlan`, :class:`layers.flow.FlowPlan`); built on first use
  where a C compiler is found.

``auto`` (the default) picks, in this order: ``reference`` where an input requires
gradients; ``native`` for CPU inputs where it is available and supports the parameters
(uniformly spaced banks); ``torch`` otherwise. Every backend gives the reference's
distances to rounding (``tests/layers/test_backends.py`` checks it over the configuration
space); a wrong name raises :class:`layers.checks.InputError` listing the valid ones.
"""

from __future__ import annotations

from torch import Tensor

from layers.checks import InputError, check_choice
from layers.stereo import crop_columns

__all__ = ["BACKENDS", "crop_columns", "resolve"]

#: The backends of distance-only inference (``auto`` chooses among them, see the module).
BACKENDS: tuple[str, ...] = ("reference", "torch", "native")


def resolve(backend: str, inputs: tuple[Tensor, ...], native_ok: bool, why_not: str = "") -> str:
    """The backend that runs: ``backend`` itself, or the one ``auto`` picks.

    Args:
        backend: ``auto`` or one of :data:`BACKENDS`.
        inputs: The call's tensors (their device and ``requires_grad`` decide).
        native_ok: Whether the native backend can run this model's parameters.
        why_not: Why it cannot (for the error where it is asked for by name).

    Raises:
        InputError: an unknown name, ``torch`` or ``native`` for inputs that require
            gradients, or ``native`` where it cannot run.
    """
    check_choice("backend", backend, (*BACKENDS, "auto"))
    grad = any(t.requires_grad for t in inputs)
    if backend == "auto":
        if grad:
            return "reference"
        cpu = all(t.device.type == "cpu" for t in inputs)
        return "native" if native_ok and cpu else "torch"
    if grad and backend != "reference":
        raise InputError(
            f"backend: {backend!r} computes no gradients; use 'reference' for inputs that "
            "require them"
        )
    if backend == "native":
        if not native_ok:
            raise InputError(f"backend: 'native' is not available ({why_not})")
        if any(t.device.type != "cpu" for t in inputs):
            raise InputError("backend: 'native' runs on the CPU; move the inputs or use 'torch'")
    return backend
