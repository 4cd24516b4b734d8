"""Reaching with the shipped arms in MuJoCo: a gymnasium env and batched rollouts.

Task (`ReachTask`, shared by the env and the batched simulator so the two cannot drift):
    action      a in [-1, 1]^nq, torque tau = clip(a, -1, 1) * tau_max
    observation [q, v, ee, target - ee] with ee, target on the arm's task axes
                (x, z for the planar arms; x, y, z for the Panda); (2 nq + 2 k,);
                with `time_feature=True` also the fraction of the episode left, (T - t) / T
                (the task has a fixed horizon, so the optimal action depends on the time left:
                without it the same state asks for different actions; Pardo et al. 2018)
    reward      r = -||ee' - target|| - ctrl_cost * ||a||^2   (ee' after the step)
    success     ||ee - target|| < success_distance (info["success"] every step)
    episode     `horizon` control steps of dt = timestep * frame_skip, then truncated
Initial joint positions are q_home + U(-spread, spread), v = 0; targets are end-effector
positions at uniformly sampled joint configurations, so every target is reachable. Both come
from the env's seeded generator.

`ArmBatch` runs many episodes at once through `mujoco.rollout` (C threads, one call per control
step for the whole batch), for evaluation and data collection where the gymnasium loop's
per-step overhead would dominate.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import mujoco
import mujoco.rollout
import numpy as np
from gymnasium import spaces

from policysearch.data import Dataset, DatasetMeta, Trajectory
from policysearch.robots import Robot, RobotSpec, load_robot

DEFAULT_CTRL_COST = 1e-3


@dataclass(frozen=True)
class ReachTask:
    """Observation, reward and success of reaching, batched over a leading axis."""

    spec: RobotSpec
    ctrl_cost: float = DEFAULT_CTRL_COST
    time_feature: bool = False
    """Append (horizon - t) / horizon to the observation."""
    horizon: int | None = None
    """Episode length for the time feature (default: the robot's)."""

    @property
    def n_task(self) -> int:
        return len(self.spec.task_axes)

    @property
    def obs_dim(self) -> int:
        return 2 * self.spec.nq + 2 * self.n_task + int(self.time_feature)

    @property
    def T(self) -> int:
        return int(self.horizon if self.horizon is not None else self.spec.horizon)

    def task_pos(self, p3: np.ndarray) -> np.ndarray:
        """Cartesian positions (..., 3) -> task coordinates (..., k)."""
        return np.asarray(p3)[..., list(self.spec.task_axes)]

    def observe(self, q: np.ndarray, v: np.ndarray, ee3: np.ndarray, target3: np.ndarray,
                t: int | np.ndarray | None = None) -> np.ndarray:
        """Shapes: q, v (..., nq), ee3, target3 (..., 3), t () or (...) steps taken -> obs (..., obs_dim)."""
        ee, tg = self.task_pos(ee3), self.task_pos(target3)
        parts = [q, v, ee, tg - ee]
        if self.time_feature:
            if t is None:
                raise ValueError("this task observes the time left: pass the step t")
            left = (self.T - np.asarray(t, dtype=np.float64)) / self.T
            parts.append(np.broadcast_to(left, np.shape(q)[:-1])[..., None])
        return np.concatenate(parts, axis=-1)

    def distance(self, ee3: np.ndarray, target3: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.task_pos(ee3) - self.task_pos(target3), axis=-1)

    def reward(self, ee3_next: np.ndarray, target3: np.ndarray, a: np.ndarray) -> np.ndarray:
        a = np.clip(a, -1.0, 1.0)
        return -self.distance(ee3_next, target3) - self.ctrl_cost * np.sum(a * a, axis=-1)

    def torque(self, a: np.ndarray) -> np.ndarray:
        return np.clip(a, -1.0, 1.0) * self.spec.tau_max

    # Observation layout, for code that reads states back out of observations.
    def split_obs(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """obs (..., obs_dim) -> q, v, ee (task axes), target - ee (task axes)."""
        n, k = self.spec.nq, self.n_task
        return obs[..., :n], obs[..., n : 2 * n], obs[..., 2 * n : 2 * n + k], obs[..., 2 * n + k : 2 * n + 2 * k]


@dataclass(frozen=True)
class ArmState:
    """The raw simulator state of a reaching episode (what trajectory optimisation starts from)."""

    q: np.ndarray
    v: np.ndarray
    target: np.ndarray
    """Target position, (3,) Cartesian."""
    t: int
    """Control steps taken in this episode."""


class ArmReachEnv(gym.Env[np.ndarray, np.ndarray]):
    """`psuite/ArmReach-v0`: torque-controlled reaching with a shipped arm (see module docstring).

    Args:
        robot: planar2, planar3 or panda.
        horizon: control steps per episode (default: the robot's).
        ctrl_cost: weight c of the action penalty.
        mass_scale, damping_scale: perturb the simulated arm (not the planner's model).
        time_feature: append the fraction of the episode left to the observation.
        render_mode: None or "rgb_array" (needs an offscreen GL backend, e.g. MUJOCO_GL=egl).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    def __init__(
        self,
        robot: str = "planar2",
        *,
        horizon: int | None = None,
        ctrl_cost: float = DEFAULT_CTRL_COST,
        mass_scale: float = 1.0,
        damping_scale: float = 1.0,
        time_feature: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 360,
    ) -> None:
        self.robot: Robot = load_robot(robot)
        s = self.robot.spec
        self.horizon = int(horizon if horizon is not None else s.horizon)
        if self.horizon < 1:
            raise ValueError(f"horizon must be positive, got {horizon}")
        self.task = ReachTask(s, ctrl_cost, time_feature, self.horizon)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.model = (
            self.robot.perturbed_mj_model(mass_scale=mass_scale, damping_scale=damping_scale)
            if (mass_scale, damping_scale) != (1.0, 1.0)
            else self.robot.mj_model
        )
        self.data = mujoco.MjData(self.model)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(s.nq,), dtype=np.float64)
        # Joint limits bound q only softly in MuJoCo (constraint forces), so allow a margin.
        hi = np.concatenate([s.q_high + np.pi, np.full(s.nq + 2 * self.task.n_task, np.inf), [1.0] * time_feature])
        lo = np.concatenate([s.q_low - np.pi, np.full(s.nq + 2 * self.task.n_task, -np.inf), [0.0] * time_feature])
        self.observation_space = spaces.Box(lo, hi, dtype=np.float64)
        self._target = np.zeros(3)
        self._t = 0
        self._width, self._height = width, height
        self._renderer: mujoco.Renderer | None = None
        self._target_site = self.model.site("target").id

    # -- state -----------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        """Control step (s)."""
        return self.robot.spec.dt

    @property
    def state(self) -> ArmState:
        return ArmState(self.data.qpos.copy(), self.data.qvel.copy(), self._target.copy(), self._t)

    def set_state(self, q: np.ndarray, v: np.ndarray, target: np.ndarray | None = None) -> np.ndarray:
        """Put the arm in (q, v) (and move the target); returns the observation."""
        n = self.robot.spec.nq
        q, v = np.asarray(q, dtype=np.float64), np.asarray(v, dtype=np.float64)
        if q.shape != (n,) or v.shape != (n,):
            raise ValueError(f"q and v must have shape ({n},), got {q.shape} and {v.shape}")
        if target is not None:
            t3 = np.asarray(target, dtype=np.float64)
            if t3.shape != (3,):
                raise ValueError(f"target must be a Cartesian position of shape (3,), got {t3.shape}")
            self._target = t3.copy()
        self.data.qpos[:] = q
        self.data.qvel[:] = v
        self.data.ctrl[:] = 0.0
        self.data.time = 0.0
        mujoco.mj_forward(self.model, self.data)
        return self._obs()

    def ee(self) -> np.ndarray:
        return self.data.site_xpos[self.robot.ee_site_id].copy()

    def _obs(self) -> np.ndarray:
        return self.task.observe(self.data.qpos, self.data.qvel, self.ee(), self._target, self._t)

    # -- gymnasium API ---------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Options: `q`, `v` (joint state), `target` ((3,) Cartesian) override the sampled ones."""
        super().reset(seed=seed)
        options = options or {}
        s = self.robot.spec
        q = options.get("q")
        if q is None:
            q = self.robot.sample_initial_q(self.np_random, 1)[0]
        target = options.get("target")
        if target is None:
            target = self.robot.sample_targets(self.np_random, 1)[0]
        v = options.get("v", np.zeros(s.nq))
        self._t = 0
        obs = self.set_state(q, v, target)
        return obs, {"distance": float(self.task.distance(self.ee(), self._target))}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._t >= self.horizon:
            raise RuntimeError("step() called after the episode was truncated; call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(self.robot.spec.nq)
        self.data.ctrl[:] = self.task.torque(a)
        mujoco.mj_step(self.model, self.data, nstep=self.robot.spec.frame_skip)
        # mj_step leaves positions (site_xpos) from before its last integration: refresh them.
        mujoco.mj_kinematics(self.model, self.data)
        self._t += 1
        ee = self.ee()
        dist = float(self.task.distance(ee, self._target))
        rew = float(self.task.reward(ee, self._target, a))
        info = {"distance": dist, "success": dist < self.robot.spec.success_distance}
        return self._obs(), rew, False, self._t >= self.horizon, info

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(self.model, self._height, self._width)
            except Exception as exc:  # no GL context on this machine
                raise RuntimeError(
                    f"offscreen rendering is unavailable ({exc}); set MUJOCO_GL=egl where EGL exists"
                ) from exc
        self.model.site_pos[self._target_site] = self._target
        self._renderer.update_scene(self.data)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class ArmBatch:
    """Many reaching episodes at once with `mujoco.rollout` (threads in C).

    Shapes: q0, v0 (B, nq), targets (B, 3), taus (B, T, nq) torques.
    """

    def __init__(
        self,
        robot: Robot | str,
        *,
        task: ReachTask | None = None,
        mj_model: mujoco.MjModel | None = None,
        n_threads: int | None = None,
    ) -> None:
        self.robot = load_robot(robot) if isinstance(robot, str) else robot
        self.task = task or ReachTask(self.robot.spec)
        self.model = mj_model if mj_model is not None else self.robot.mj_model
        self.n_threads = int(n_threads or min(os.cpu_count() or 1, 8))
        self._datas = [mujoco.MjData(self.model) for _ in range(self.n_threads)]
        self._spec = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._nstate = nstate = mujoco.mj_stateSize(self.model, self._spec)
        nq, nv = self.model.nq, self.model.nv
        if nstate != 1 + nq + nv:
            raise ValueError(f"unexpected state layout: size {nstate} != 1 + nq + nv for this model")
        self._scratch = mujoco.MjData(self.model)

    def _cold(self, B: int) -> np.ndarray:
        """Zero constraint-solver warm starts. Without them each rollout call starts from whatever
        episode its thread's MjData simulated last (threads take chunks dynamically), so results
        depended on the call history and thread timing; a cold start makes every call a function
        of its inputs alone (the change is at the solver-tolerance level)."""
        return np.zeros((B, self.model.nv))

    def _states(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        B = len(q)
        return np.concatenate([np.zeros((B, 1)), q, v], axis=1)

    def ee_positions(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo forward kinematics of the end-effector for joint positions (B, nq) -> (B, 3)."""
        out = np.empty((len(q), 3))
        for i, qi in enumerate(q):
            self._scratch.qpos[:] = qi
            mujoco.mj_kinematics(self.model, self._scratch)
            out[i] = self._scratch.site_xpos[self.robot.ee_site_id]
        return out

    def open_loop(
        self, q0: np.ndarray, v0: np.ndarray, taus: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Apply torque sequences (each held for one control step) from (q0, v0).

        Returns q (B, T + 1, nq), v (B, T + 1, nv), ee (B, T + 1, 3) at the control steps.
        """
        q0, v0, taus = np.atleast_2d(q0), np.atleast_2d(v0), np.asarray(taus, dtype=np.float64)
        B, T, _nu = taus.shape
        fs = self.robot.spec.frame_skip
        control = np.repeat(taus, fs, axis=1)
        state = np.empty((B, T * fs, self._nstate))
        sens = np.empty((B, T * fs, self.model.nsensordata))
        with mujoco.rollout.Rollout(nthread=self.n_threads) as pool:
            pool.rollout([self.model] * B, self._datas, self._states(q0, v0), control, nstep=T * fs,
                         skip_checks=True, state=state, sensordata=sens, initial_warmstart=self._cold(B))
        nq = self.model.nq
        idx = np.arange(fs - 1, T * fs, fs)
        q = np.concatenate([q0[:, None], state[:, idx, 1 : 1 + nq]], axis=1)
        v = np.concatenate([v0[:, None], state[:, idx, 1 + nq :]], axis=1)
        ee = self.ee_positions(q.reshape(-1, nq)).reshape(B, T + 1, 3)
        return q, v, ee

    def closed_loop(
        self,
        actor: Callable[[np.ndarray, np.ndarray], np.ndarray],
        q0: np.ndarray,
        v0: np.ndarray,
        targets: np.ndarray,
        *,
        horizon: int | None = None,
        meta: DatasetMeta | None = None,
        record_torques: bool = False,
    ) -> Dataset:
        """Run `actor(obs (B, obs_dim), t (B,)) -> actions (B, nq)` in [-1, 1] for `horizon` steps.

        Returns a `Dataset` with the same observations, rewards and `success` infos as
        `ArmReachEnv` would record; episodes are truncated (`terminated=False`).
        """
        q0, v0, targets = np.atleast_2d(q0), np.atleast_2d(v0), np.atleast_2d(targets)
        B = len(q0)
        T = int(horizon or self.robot.spec.horizon)
        fs, nq = self.robot.spec.frame_skip, self.model.nq
        state = self._states(q0, v0)
        ee = self.ee_positions(q0)
        obs = np.empty((B, T + 1, self.task.obs_dim))
        acts = np.empty((B, T, nq))
        rews = np.empty((B, T))
        success = np.empty((B, T), dtype=bool)
        obs[:, 0] = self.task.observe(q0, v0, ee, targets, 0)
        sens = np.empty((B, fs, self.model.nsensordata))
        states = np.empty((B, fs, self._nstate))
        models = [self.model] * B
        with mujoco.rollout.Rollout(nthread=self.n_threads) as pool:
            for t in range(T):
                a = np.asarray(actor(obs[:, t], np.full(B, t)), dtype=np.float64).reshape(B, nq)
                control = np.repeat(self.task.torque(a)[:, None], fs, axis=1)
                pool.rollout(models, self._datas, state, control, nstep=fs, skip_checks=True,
                             state=states, sensordata=sens, initial_warmstart=self._cold(B))
                state = states[:, -1].copy()
                ee = self.ee_positions(state[:, 1 : 1 + nq])
                acts[:, t] = a
                rews[:, t] = self.task.reward(ee, targets, a)
                success[:, t] = self.task.distance(ee, targets) < self.robot.spec.success_distance
                obs[:, t + 1] = self.task.observe(state[:, 1 : 1 + nq], state[:, 1 + nq :], ee, targets, t + 1)
        if meta is None:
            meta = DatasetMeta(env_id="psuite/ArmReach-v0", robot=self.robot.spec.name, dt=self.robot.spec.dt,
                               source="rollout", provenance={"simulator": f"mujoco {mujoco.__version__}"})
        trajs = []
        for i in range(B):
            infos: dict[str, np.ndarray] = {"success": success[i]}
            if record_torques:
                infos["tau"] = self.task.torque(acts[i])
            trajs.append(Trajectory(obs=obs[i], acts=acts[i], rews=rews[i], terminated=False, infos=infos,
                                    episode_info={"target": targets[i]}))
        return Dataset(tuple(trajs), meta)


def reset_batch(robot: Robot, n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n initial states and targets drawn as the env draws them: (q0 (n, nq), v0 (n, nq), targets (n, 3))."""
    rng = np.random.default_rng(seed)
    q0 = robot.sample_initial_q(rng, n)
    targets = robot.sample_targets(rng, n)
    return q0, np.zeros_like(q0), targets


def reaching_distances(
    robot: Robot,
    actor: Callable[[np.ndarray, np.ndarray], np.ndarray],
    q0s: np.ndarray,
    targets: np.ndarray,
    *,
    mass_scale: float = 1.0,
    damping_scale: float = 1.0,
    horizon: int | None = None,
    task: ReachTask | None = None,
) -> np.ndarray:
    """Final end-effector distances (B,) of `actor` (actions clipped to [-1, 1]) from the given
    starts (v = 0) to the given targets in MuJoCo, optionally on a perturbed arm."""
    model = robot.perturbed_mj_model(mass_scale=mass_scale, damping_scale=damping_scale) \
        if (mass_scale, damping_scale) != (1.0, 1.0) else robot.mj_model
    batch = ArmBatch(robot, mj_model=model, task=task)
    data = batch.closed_loop(lambda o, t: np.clip(actor(o, t), -1.0, 1.0), q0s, np.zeros_like(q0s), targets,
                             horizon=horizon)
    return np.array([float(np.linalg.norm(batch.task.split_obs(tr.obs[-1])[3])) for tr in data])


def evaluate_reaching(robot: Robot, actor: Callable[[np.ndarray, np.ndarray], np.ndarray], q0s: np.ndarray,
                      targets: np.ndarray, **kwargs: Any) -> dict[str, float]:
    """Success rate, mean and median final distance (m) of `reaching_distances`."""
    dist = reaching_distances(robot, actor, q0s, targets, **kwargs)
    return {"success": float(np.mean(dist < robot.spec.success_distance)), "final_distance": float(np.mean(dist)),
            "median_distance": float(np.median(dist))}
