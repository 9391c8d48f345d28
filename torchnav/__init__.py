"""torchnav: the simulated world of Raudies et al. 2014 — camera, scenes, ray-traced depth,
analytic stereo disparity and optic flow, kinematics, environments and the CLI."""

from torchnav.camera import Camera
from torchnav.scene import SCENES, Scene, SceneError, get_scene, load_scene

__all__ = ["SCENES", "Camera", "Scene", "SceneError", "get_scene", "load_scene"]
__version__ = "0.1.0"
