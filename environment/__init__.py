"""The kit's simulated worlds, registered with Gymnasium on import.

* ``PixelRace-v0`` -- the pixel race-car simulator standing in for the modified
  TORCS of Chapter 5 (:mod:`environment.race`).
* ``RobotTrack-v0`` -- the robot-car testbed of Chapter 6 (:mod:`environment.robot`).

Entry points are strings, so importing this package stays cheap: a world's
module loads only when ``gymnasium.make`` asks for it.
"""

from gymnasium.envs.registration import register, registry

_ENVIRONMENTS = {
    "PixelRace-v0": {
        "entry_point": "environment.race.env:PixelRaceEnv",
        "vector_entry_point": "environment.race.vector:PixelRaceVectorEnv",
    },
    "RobotTrack-v0": {"entry_point": "environment.robot.env:RobotTrackEnv"},
}

for _env_id, _spec in _ENVIRONMENTS.items():
    if _env_id not in registry:
        register(id=_env_id, **_spec)
