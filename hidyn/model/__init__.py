"""hidyn.model: robot descriptions and models.

* :func:`load_robot` / :func:`available_robots` / :class:`Robot` / :class:`ContactSurface`:
  the public entry point (``hidyn.model.robots``);
* :mod:`hidyn.model.description`: the parametric link/joint tree, exported by
  :mod:`hidyn.model.export_urdf` (controller model) and :mod:`hidyn.model.export_mjcf` (plant);
* :mod:`hidyn.model.sarcos`: the paper's Sarcos humanoid from :class:`SarcosParameters`;
* ``hidyn/model/data/*.json``: third-party robots from example-robot-data;
* :mod:`hidyn.model.state`: the per-tick dynamics state.
"""

from hidyn.model.robots import ContactSurface, Robot, available_robots, load_robot
from hidyn.model.sarcos import SarcosParameters

__all__ = ["ContactSurface", "Robot", "SarcosParameters", "available_robots", "load_robot"]
