"""Environments registered with gymnasium on import of `policysearch`.

- `psuite/LQR-v0`       `LQREnv` (kwargs: problem=LQRProblem)
- `psuite/GridWorld-v0` `GridWorldEnv` (kwargs: size, macro, success, weights, horizon, weights_seed)
- `psuite/ArmReach-v0`  `ArmReachEnv` (kwargs: robot=planar2|planar3|panda, horizon, ctrl_cost,
                        mass_scale, damping_scale, render_mode)
"""

from __future__ import annotations

import gymnasium as gym

_REGISTERED = {
    "psuite/LQR-v0": "policysearch.envs.lqr:LQREnv",
    "psuite/GridWorld-v0": "policysearch.envs.gridworld:GridWorldEnv",
    "psuite/ArmReach-v0": "policysearch.envs.arm:ArmReachEnv",
}


def register_envs() -> None:
    """Register the suite's envs with gymnasium (idempotent)."""
    for env_id, entry_point in _REGISTERED.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point)


register_envs()
