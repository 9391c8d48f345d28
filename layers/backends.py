"""Distance-only inference: one operation, three named backends, one rule to choose.

:meth:`layers.StereoPerception.distances` and :meth:`layers.FlowPerception.distances` run on
one of :data:`BACKENDS` (``docs/model.md`` §4): ``reference``, the full pipeline (every map,
autograd, any device: the definition); ``torch``, the same composition in its distance-only
mode (column crop, windowed curves, eq. 9 by rows for analytic flow; no autograd);
``native``, that mode's arithmetic in C on the CPU (:mod:`layers.native`), reading the same
plan. ``auto`` picks ``reference`` for inputs that require gradients, else ``native`` on the
CPU where it is built and supports the parameters (uniform banks), else ``torch``. Every
backend equals the reference to rounding (``tests/layers/test_backends.py``).
"""

from __future__ import annotations

from torch import Tensor

from layers.checks import InputError, check_choice
from layers.stereo import crop_columns

__all__ = ["BACKENDS", "crop_columns", "resolve"]  # crop_columns: kept from 0.2.0

#: The backends of distance-only inference (``auto`` chooses among them).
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
