"""The simulated world: a PyBullet shelf, a Kinova Gen3-style arm with a wrist depth camera,
SE(2) path execution with contact checks, a kinematic drone, headless video.

Main entry points::

    scene = robots.default_scene()            # or robots.generate_scene(seed)
    scn = scene.to_scenario()                 # the 2D planning problem
    with robots.Simulation(scene) as sim:
        obs = sim.observe(640, 480)           # depth, rgb, segmentation, K, camera pose
        report = sim.execute_se2_path(poses, video="run.mp4")

Layout numbers and their reasons: :mod:`robots._world`; arm: :mod:`robots._urdf`; grasp and
camera conventions: :mod:`robots._sim`; exit check: :mod:`robots._generate`.

Light root: PyBullet, OpenCV and imageio are imported only inside the functions that need them.
"""

from robots._camera import PinholeCamera, ViewCamera, look_at_pose
from robots._default import build_default_scene, default_scene
from robots._drone import DroneSimulation, FlightReport
from robots._generate import ExitCheck, check_exit, generate_scene, narrow_passages
from robots._report import ExecutionReport, Observation
from robots._scene import OBJECT_KINDS, SceneObject, ShelfScene, ShelfSpec, load_scene, save_scene
from robots._sim import SIDE_VIEWS, Simulation
from robots._video import VideoSpec

__all__ = [
    "SceneObject",
    "ShelfSpec",
    "ShelfScene",
    "OBJECT_KINDS",
    "load_scene",
    "save_scene",
    "default_scene",
    "build_default_scene",
    "generate_scene",
    "check_exit",
    "ExitCheck",
    "narrow_passages",
    "Simulation",
    "SIDE_VIEWS",
    "Observation",
    "ExecutionReport",
    "DroneSimulation",
    "FlightReport",
    "VideoSpec",
    "PinholeCamera",
    "ViewCamera",
    "look_at_pose",
]
