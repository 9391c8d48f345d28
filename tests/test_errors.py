"""Every exception class the packages define derives from ``layers.checks.TorchnavError``.

Warnings (``SceneWarning``) are not errors and are left out.
"""

from __future__ import annotations

import importlib
import inspect

import pytest

from layers.checks import TorchnavError

MODULES = (
    "torchnav.accuracy",
    "torchnav.audit",
    "torchnav.camera",
    "torchnav.io",
    "torchnav.kinematics",
    "torchnav.rng",
    "torchnav.robustness",
    "torchnav.scene",
    "torchnav.textures",
    "training.baselines",
    "training.dqn",
    "training.dqn_model",
    "training.experiments",
    "training.perturbed",
    "training.qlearning",
    "training.reproduce",
)


def _defined_errors(module_name: str) -> list[type[BaseException]]:
    module = importlib.import_module(module_name)
    return [
        obj
        for _, obj in inspect.getmembers(module, inspect.isclass)
        if issubclass(obj, BaseException)
        and not issubclass(obj, Warning)
        and obj.__module__ == module_name
    ]


@pytest.mark.parametrize("module_name", MODULES)
def test_every_error_derives_from_torchnav_error(module_name: str) -> None:
    outside = [
        cls.__name__ for cls in _defined_errors(module_name) if not issubclass(cls, TorchnavError)
    ]
    assert outside == []


def test_the_errors_of_the_modules_are_found() -> None:
    found = {cls.__name__ for name in MODULES for cls in _defined_errors(name)}
    assert {"KinematicsError", "LearnerConfigError", "OutputError", "SceneError"} <= found
    assert {"SamplingError", "TextureError"} <= found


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
