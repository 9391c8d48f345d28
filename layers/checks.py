"""Argument checks and the error hierarchy of every torchnav package.

Each check names the argument, what was expected (with the sizes bound so far) and what was
given: ``disparity: expected shape (B, H, W) = (B, 50, 50), got (2, 40, 50)``. Every error
derives from :class:`TorchnavError` and is also a :class:`ValueError` (:class:`InputError`
and its subclasses) or a :class:`TypeError` (:class:`InputTypeError`, :class:`DTypeError`).
The tensor checks can be switched off with :func:`disabled`; parameter objects are
validated when built either way.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence

import torch
from torch import Tensor

__all__ = [
    "ConfigError", "DTypeError", "InputError", "InputTypeError", "ShapeError", "TorchnavError",
    "as_scalar", "as_tensor", "check_bool_mask", "check_choice", "check_floating", "check_grid",
    "check_int", "check_number", "check_positive", "check_positive_or_nan", "check_shape",
    "check_tensor", "disabled", "enabled",
]  # fmt: skip


class TorchnavError(Exception):
    """Base class of every error torchnav raises on bad input or an unusable state."""


class InputError(TorchnavError, ValueError):
    """An argument's value is invalid: out of range, malformed, or inconsistent."""


class ShapeError(InputError):
    """A tensor argument has the wrong number of dimensions or the wrong sizes."""


class ConfigError(InputError):
    """A configuration value, key or file is invalid."""


class InputTypeError(TorchnavError, TypeError):
    """An argument has the wrong type (e.g. a list where a tensor is required)."""


class DTypeError(InputTypeError):
    """A tensor argument has the wrong dtype (e.g. an integer map, or a float mask)."""


# float16/bfloat16 are not supported: their range is too narrow for the tunings' exponents.
_FLOATING = (torch.float32, torch.float64)
_state = {"enabled": True}


def enabled() -> bool:
    """Whether the tensor checks run (see :func:`disabled`)."""
    return _state["enabled"]


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Skip the tensor checks (shapes, dtypes, masks, grids) inside the block, for callers
    that built their inputs themselves (a wrong input then fails in torch, or is wrong)."""
    before = _state["enabled"]
    _state["enabled"] = False
    try:
        yield
    finally:
        _state["enabled"] = before


def _fmt(spec: Sequence[int | str]) -> str:
    if len(spec) == 1:
        return f"({spec[0]},)"
    return "(" + ", ".join(str(s) for s in spec) + ")"


def check_shape(
    name: str, value: object, spec: Sequence[int | str], dims: dict[str, int] | None = None
) -> Tensor:
    """``value`` after checking that it is a tensor of shape ``spec``.

    ``spec``: an ``int`` is a fixed size, a ``str`` a named size, bound on first use in
    ``dims`` (updated in place; ``None``: nothing bound across calls). Raises
    :class:`InputTypeError` for a non-tensor, :class:`ShapeError` for another shape.

    Example:
        >>> dims = {}
        >>> _ = check_shape("flow", torch.zeros(4, 2, 5, 6), ("B", 2, "H", "W"), dims)
        >>> dims
        {'B': 4, 'H': 5, 'W': 6}
        >>> check_shape("valid", torch.zeros(4, 5, 7), ("B", "H", "W"), dims)
        Traceback (most recent call last):
        ...
        layers.checks.ShapeError: valid: expected shape (B, H, W) = (4, 5, 6), got (4, 5, 7)
    """
    if not isinstance(value, Tensor):
        raise InputTypeError(
            f"{name}: expected a torch.Tensor of shape {_fmt(spec)}, got {type(value).__name__}"
        )
    if not _state["enabled"]:
        return value
    if dims is None:
        dims = {}
    shape = tuple(value.shape)
    ok = len(shape) == len(spec)
    if ok:
        new: dict[str, int] = {}
        for s, n in zip(spec, shape, strict=True):
            if isinstance(s, str):
                want = dims.get(s, new.get(s))
                if want is None:
                    new[s] = n
                elif want != n:
                    ok = False
            elif s != n:
                ok = False
        if ok:
            dims.update(new)
            return value
    bound = [dims.get(s, s) if isinstance(s, str) else s for s in spec]
    expected = _fmt(spec)
    if bound != list(spec):
        expected += " = " + _fmt(bound)
    raise ShapeError(f"{name}: expected shape {expected}, got {_fmt(shape)}")


def check_tensor(name: str, value: object) -> Tensor:
    """``value`` after checking that it is a tensor (of any shape)."""
    if not isinstance(value, Tensor):
        raise InputTypeError(f"{name}: expected a torch.Tensor, got {type(value).__name__}")
    return value


def check_floating(name: str, value: Tensor) -> Tensor:
    """Raise :class:`DTypeError` unless ``value`` is float32 or float64."""
    if _state["enabled"] and value.dtype not in _FLOATING:
        raise DTypeError(
            f"{name}: expected a floating dtype (float32 or float64), got {value.dtype}"
        )
    return value


def check_bool_mask(
    name: str, mask: object, like_name: str, like_shape: Sequence[int], spec: Sequence[int | str]
) -> Tensor:
    """``mask`` after checking that it is a bool tensor of the shape ``like_shape`` of the
    argument ``like_name`` (``spec``: that shape's symbols, for the message).

    Raises:
        InputTypeError, DTypeError, ShapeError: not a tensor, not bool, another shape.
    """
    if not isinstance(mask, Tensor):
        raise InputTypeError(f"{name}: expected a bool torch.Tensor, got {type(mask).__name__}")
    if not _state["enabled"]:
        return mask
    if mask.dtype != torch.bool:
        raise DTypeError(f"{name}: expected dtype torch.bool, got {mask.dtype}")
    if tuple(mask.shape) != tuple(like_shape):
        raise ShapeError(
            f"{name}: expected shape {_fmt(spec)} = {_fmt(like_shape)} (the shape of "
            f"{like_name}), got {_fmt(tuple(mask.shape))}"
        )
    return mask


def check_number(name: str, value: object) -> float:
    """``value`` as a float, after checking that it is a finite real number (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise InputError(f"{name}: expected a finite number, got {value!r}")
    return float(value)


def check_positive(name: str, value: object, *, allow_zero: bool = False) -> float:
    """``value`` (a number or one-element tensor) as a float, after checking that it is a
    finite positive (with ``allow_zero``: non-negative) number."""
    what = "non-negative" if allow_zero else "positive"
    if isinstance(value, Tensor) and value.numel() == 1:
        number = float(value)
    elif isinstance(value, int | float) and not isinstance(value, bool):
        number = float(value)
    else:
        raise InputError(f"{name}: expected a finite {what} number, got {value!r}")
    if not math.isfinite(number) or number < 0 or (number == 0 and not allow_zero):
        raise InputError(f"{name}: expected a finite {what} number, got {value!r}")
    return number


def check_positive_or_nan(name: str, value: Tensor) -> Tensor:
    """``value``, after checking that every entry is NaN (none) or finite and positive."""
    bad = (value <= 0) | torch.isinf(value)
    if bool(bad.any()):
        raise InputError(f"{name}: expected NaN (none) or finite positive values, got "
                         f"{value[bad][0].item()!r}")  # fmt: skip
    return value


def check_int(name: str, value: object, minimum: int = 0) -> int:
    """``value`` after checking that it is an integer (not a bool) of at least ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise InputError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    return value


def check_choice(name: str, value: object, choices: Sequence[str]) -> str:
    """``value`` after checking that it is one of ``choices`` (listed in the error)."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name}: unknown {value!r}; expected one of {list(choices)}")
    return value


def check_grid(x: object, y: object) -> tuple[Tensor, Tensor]:
    """``(x, y)`` as float64 after checking an image grid of one shape ``(H, W)``,
    ``H, W >= 3``: ``x`` constant down each column and increasing along a row, ``y``
    constant along each row and increasing down a column (row 0 at the top). Only shapes and
    dtypes are checked on the ``meta`` device."""
    xt = check_shape("x", x, ("H", "W"))
    dims = {"H": xt.shape[0], "W": xt.shape[1]}
    yt = check_shape("y", y, ("H", "W"), dims)
    check_floating("x", xt)
    check_floating("y", yt)
    if xt.shape[0] < 3 or xt.shape[1] < 3:
        raise ShapeError(f"x: expected an image grid of at least 3 x 3, got {tuple(xt.shape)}")
    xt = xt.detach().to(torch.float64)
    yt = yt.detach().to(torch.float64)
    if xt.is_meta or yt.is_meta or not _state["enabled"]:
        return xt, yt
    if not (torch.isfinite(xt).all() and torch.isfinite(yt).all()):
        raise InputError("x, y: the image grid must be finite")
    if not torch.equal(xt, xt[:1].expand_as(xt)) or not bool((xt.diff(dim=1) > 0).all()):
        raise InputError(
            "x: expected the image x coordinate constant down each column and strictly "
            "increasing along each row"
        )
    if not torch.equal(yt, yt[:, :1].expand_as(yt)) or not bool((yt.diff(dim=0) > 0).all()):
        raise InputError(
            "y: expected the image y coordinate constant along each row and strictly "
            "increasing down each column (row 0 at the top)"
        )
    return xt, yt


def as_scalar(name: str, value: object, like: Tensor, *, allow_zero: bool = False) -> Tensor:
    """A positive scalar as a 0-dim tensor of ``like``'s dtype and device: numbers are
    checked, a one-element tensor (a module's buffer, checked when built) is cast without a
    device synchronisation; a module and its function then agree bit for bit."""
    if isinstance(value, Tensor):
        if value.numel() != 1:
            raise ShapeError(f"{name}: expected a scalar, got shape {tuple(value.shape)}")
        return value.reshape(()).to(dtype=like.dtype, device=like.device)
    number = check_positive(name, value, allow_zero=allow_zero)
    return torch.tensor(number, dtype=like.dtype, device=like.device)


def as_tensor(
    name: str, value: object, dtype: torch.dtype | None = None,
    device: torch.device | str | None = None, *, floating: bool = True,
) -> Tensor:  # fmt: skip
    """``value`` (a tensor, number or nested sequence) as a tensor of ``dtype`` and
    ``device`` (``None``: a tensor's own; sequences become float64 when ``floating``);
    ``floating`` requires a floating-point tensor.

    Raises:
        InputError: the value cannot be converted.
        DTypeError: it is not floating-point where that is required."""
    if isinstance(value, Tensor):
        t = value
    else:
        try:
            t = torch.as_tensor(value, dtype=torch.float64 if floating else None)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InputError(f"{name}: expected a tensor or numbers, got {value!r}") from exc
    if floating and dtype is None and not t.is_floating_point():
        raise DTypeError(f"{name}: expected a floating-point tensor, got dtype {t.dtype}")
    if dtype is not None or device is not None:
        t = t.to(dtype=dtype if dtype is not None else t.dtype, device=device)
    return t
