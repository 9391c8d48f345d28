"""torchnav: the simulated world of Raudies et al. 2014 — camera, scenes, ray-traced depth,
analytic stereo disparity and optic flow, kinematics, environments and the CLI."""

from torchnav.camera import Camera
from torchnav.scene import SCENES, Scene, SceneError, get_scene, load_scene

__all__ = ["SCENES", "Camera", "Scene", "SceneError", "get_scene", "load_scene"]


def _installed_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("torchnav")
    except PackageNotFoundError:  # a source tree that was never installed
        return "unknown (not installed)"


#: The installed distribution's version (``pyproject.toml``'s).
__version__ = _installed_version()
