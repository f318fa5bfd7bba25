"""hdt_service.sim: the UR3 + worker simulation of the HRC tasks and the MuJoCo twin.

Importing the package registers the Gymnasium environments (cheap: the env
module loads on ``gymnasium.make``):

* ``hdt/PickPlace-v0``, ``hdt/ButtonPress-v0``, ``hdt/DrawerOpen-v0`` - kwargs
  of :class:`hdt_service.sim.env.HRCEnv` (``human``, ``predictability``,
  ``stop_and_go``, ``hmm_path``, ``clip_path``, ``noise_sigma_m``, ``max_steps``, ``config``).

From outside the project, ``gymnasium.make("hdt_service.sim:hdt/PickPlace-v0")`` (and SB3's
``make_vec_env`` with the same id) imports this package first.

It also makes ``MUJOCO_GL=egl`` the default on headless Linux, before MuJoCo is imported.
"""

from __future__ import annotations

import os
import sys

import gymnasium

# MuJoCo picks its OpenGL backend when it is first imported: default to headless EGL (works without a
# display; software rendering where there is no GPU) unless the user chose one or a display exists.
if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

ENV_IDS = {"hdt/PickPlace-v0": "pick_place", "hdt/ButtonPress-v0": "button_press", "hdt/DrawerOpen-v0": "drawer_open"}

for _env_id, _task in ENV_IDS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(id=_env_id, entry_point="hdt_service.sim.env:HRCEnv", kwargs={"task": _task})
