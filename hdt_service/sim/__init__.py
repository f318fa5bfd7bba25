"""hdt_service.sim: the UR3 + worker simulation of the HRC tasks and the MuJoCo twin.

Importing the package registers the Gymnasium environments (cheap: the env
module loads on ``gymnasium.make``):

* ``hdt/PickPlace-v0``, ``hdt/ButtonPress-v0``, ``hdt/DrawerOpen-v0`` - kwargs
  of :class:`hdt_service.sim.env.HRCEnv` (``human``, ``predictability``,
  ``stop_and_go``, ``hmm_path``, ``clip_path``, ``noise_sigma_m``, ``max_steps``, ``config``).
"""

from __future__ import annotations

import gymnasium

ENV_IDS = {"hdt/PickPlace-v0": "pick_place", "hdt/ButtonPress-v0": "button_press", "hdt/DrawerOpen-v0": "drawer_open"}

for _env_id, _task in ENV_IDS.items():
    if _env_id not in gymnasium.registry:
        gymnasium.register(id=_env_id, entry_point="hdt_service.sim.env:HRCEnv", kwargs={"task": _task})
