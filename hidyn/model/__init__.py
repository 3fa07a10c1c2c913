"""hidyn.model: robot descriptions and models.

* :func:`load_robot` / :func:`available_robots` (:mod:`hidyn.model.loading`), :class:`Robot`
  (:mod:`hidyn.model.robot`), :class:`ContactSurface` (:mod:`hidyn.model.contact_surface`): the
  public entry point (also under ``hidyn.model.robots``);
* :mod:`hidyn.model.description`: the parametric link/joint tree, exported by
  :mod:`hidyn.model.export_urdf` (controller model) and :mod:`hidyn.model.export_mjcf` (plant);
* :mod:`hidyn.model.sarcos`: the paper's Sarcos humanoid from :class:`SarcosParameters`;
* ``hidyn/model/data/*.json``: third-party robots from example-robot-data;
* :mod:`hidyn.model.state`: the per-tick dynamics state;
* :mod:`hidyn.model.capturability`: the capture bounds on a push (no step, one step, N steps)
  from the support polygon and the robot's step limits.
"""

from hidyn.model.contact_surface import ContactSurface
from hidyn.model.loading import available_robots, load_robot
from hidyn.model.robot import Robot
from hidyn.model.sarcos import SarcosParameters

__all__ = ["ContactSurface", "Robot", "SarcosParameters", "available_robots", "load_robot"]
