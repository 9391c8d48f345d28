"""Every exception class the packages define derives from ``layers.checks.TorchnavError``.

Every module of ``layers``, ``torchnav`` and ``training`` is found with
``pkgutil.walk_packages`` (``__main__`` modules, which run the program when imported, are
left out) and imported; every class it defines (``cls.__module__`` is that module) that
derives from ``Exception`` is checked, so a new error root cannot appear unnoticed.

Exempt by rule, and only these:

- control-flow signals that derive from ``BaseException`` but not from ``Exception`` (for
  example the CLI's ``Terminated`` and the runs' ``Interrupted``, a ``KeyboardInterrupt``):
  they are not errors and must not be caught by ``except Exception``;
- ``Warning`` subclasses (``SceneWarning``): warnings, not errors.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
from types import ModuleType

import pytest

from layers.checks import TorchnavError

PACKAGES = ("layers", "torchnav", "training")


def _modules() -> list[ModuleType]:
    """Every module of the packages, the packages themselves included, ``__main__`` aside."""
    modules = []
    for package in PACKAGES:
        root = importlib.import_module(package)
        modules.append(root)
        for info in pkgutil.walk_packages(root.__path__, f"{package}."):
            if info.name.rpartition(".")[2] != "__main__":
                modules.append(importlib.import_module(info.name))
    return modules


MODULES = _modules()


def _defined_errors(module: ModuleType) -> list[type[Exception]]:
    """The ``Exception`` subclasses ``module`` defines, warnings aside."""
    return [
        obj
        for _, obj in inspect.getmembers(module, inspect.isclass)
        if issubclass(obj, Exception)
        and not issubclass(obj, Warning)
        and obj.__module__ == module.__name__
    ]


ERRORS = sorted(
    (f"{cls.__module__}.{cls.__qualname__}", cls) for m in MODULES for cls in _defined_errors(m)
)


@pytest.mark.parametrize("cls", [pytest.param(cls, id=name) for name, cls in ERRORS])
def test_every_error_derives_from_torchnav_error(cls: type[Exception]) -> None:
    assert issubclass(cls, TorchnavError), [base.__name__ for base in cls.__mro__]


def test_the_walk_finds_every_module_and_error() -> None:
    names = {module.__name__ for module in MODULES}
    assert {"layers.checks", "torchnav.cli.app", "torchnav.envs.navigation"} <= names
    assert {"training.runs", "training.qlearning"} <= names
    assert not any(name.endswith(".__main__") for name in names)
    found = {name.rpartition(".")[2] for name, _ in ERRORS}
    assert {"KinematicsError", "LearnerConfigError", "OutputError", "SceneError"} <= found
    assert {"SamplingError", "TextureError", "TorchnavError", "RunError", "CliError"} <= found


def test_control_flow_signals_and_warnings_are_exempt() -> None:
    from torchnav.cli.app import Terminated
    from torchnav.scene import SceneWarning
    from training.runs import Interrupted

    assert not issubclass(Terminated, Exception) and not issubclass(Interrupted, Exception)
    assert issubclass(SceneWarning, Warning)
    assert {cls for _, cls in ERRORS}.isdisjoint({Terminated, Interrupted, SceneWarning})


def test_stdlib_bases_kept() -> None:
    from torchnav.io import OutputError
    from torchnav.scene import SceneError
    from torchnav.textures import TextureError
    from training.qlearning import LearnerConfigError
    from training.runs import RunError

    assert issubclass(OutputError, OSError)
    assert issubclass(SceneError, ValueError) and issubclass(TextureError, ValueError)
    assert issubclass(LearnerConfigError, ValueError) and issubclass(LearnerConfigError, RunError)
    err = OutputError("a.txt", "cannot write a.txt: No space left on device")
    assert isinstance(err, TorchnavError) and err.path == "a.txt" and str(err).endswith("device")
