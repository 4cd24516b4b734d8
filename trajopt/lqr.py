"""Time-varying LQR tracking of a planned trajectory, executed in MuJoCo.

Linearise the discrete dynamics along the plan (x*_t, u*_t): dx_{t+1} = A_t dx_t + B_t du_t, and
solve the finite-horizon Riccati recursion of the tracking cost sum_t dx'Q dx + du'R du +
dx_T' Q_T dx_T:

    P_T = Q_T,  K_t = -(R + B_t' P_{t+1} B_t)^-1 B_t' P_{t+1} A_t,
    P_t = Q + K_t' R K_t + (A_t + B_t K_t)' P_{t+1} (A_t + B_t K_t)

The controller u_t = u*_t + K_t (x_t - x*_t) (clipped to the torque limits) runs in the
simulator; with no model error it reproduces the plan, with one (mass, damping) the feedback
keeps the end-effector on target where the open-loop torques drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from policysearch.data import Dataset, DatasetMeta
from policysearch.envs.arm import ArmBatch, ReachTask
from policysearch.robots import Robot


def tvlqr(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, Q_T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gains K (T, nu, nx) and cost-to-go matrices P (T + 1, nx, nx). Shapes: A (T, nx, nx), B (T, nx, nu)."""
    T, nx, nu = B.shape[0], B.shape[1], B.shape[2]
    P = np.empty((T + 1, nx, nx))
    K = np.empty((T, nu, nx))
    P[T] = Q_T
    for t in range(T - 1, -1, -1):
        Pn = P[t + 1]
        K[t] = -np.linalg.solve(R + B[t].T @ Pn @ B[t], B[t].T @ Pn @ A[t])
        F = A[t] + B[t] @ K[t]
        P[t] = Q + K[t].T @ R @ K[t] + F.T @ Pn @ F
        P[t] = 0.5 * (P[t] + P[t].T)
    return K, P


@dataclass(frozen=True)
class TrackingWeights:
    position: float = 100.0
    """Q on joint-position error (per rad^2)."""
    velocity: float = 1.0
    """Q on joint-velocity error."""
    torque: float = 1.0
    """R on torque, normalised by the limits."""
    terminal: float = 10.0
    """Q_T = terminal * Q."""

    def matrices(self, robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = robot.spec
        Q = np.diag(np.concatenate([np.full(s.nq, self.position), np.full(s.nq, self.velocity)]))
        R = np.diag(self.torque / s.tau_max**2)
        return Q, R, self.terminal * Q


class TrackingController:
    """The actor u_t = u*_t + K_t (x_t - x*_t) for a batch of plans, as normalised actions.

    Shapes: xs (B, T + 1, nx), us (B, T, nu), K (B, T, nu, nx). With `feedback=False` it replays
    the planned torques open loop.
    """

    def __init__(self, robot: Robot, xs: np.ndarray, us: np.ndarray, K: np.ndarray, *, feedback: bool = True) -> None:
        self.tau_max = robot.spec.tau_max
        self.nq = robot.spec.nq
        self.xs, self.us, self.K = np.asarray(xs), np.asarray(us), np.asarray(K)
        self.feedback = feedback

    def torque(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        i = np.arange(len(obs))
        tt = np.asarray(t, dtype=np.int64)
        u = self.us[i, tt].copy()
        if self.feedback:
            x = obs[:, : 2 * self.nq]
            u += np.einsum("bij,bj->bi", self.K[i, tt], x - self.xs[i, tt])
        return np.clip(u, -self.tau_max, self.tau_max)

    def __call__(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self.torque(obs, t) / self.tau_max


def execute(
    robot: Robot,
    controller: TrackingController,
    targets: np.ndarray,
    *,
    mass_scale: float = 1.0,
    damping_scale: float = 1.0,
    task: ReachTask | None = None,
    meta: DatasetMeta | None = None,
) -> Dataset:
    """Run the controller's plans in MuJoCo (optionally with a perturbed arm) from their start states."""
    model = robot.perturbed_mj_model(mass_scale=mass_scale, damping_scale=damping_scale) \
        if (mass_scale, damping_scale) != (1.0, 1.0) else robot.mj_model
    batch = ArmBatch(robot, task=task, mj_model=model)
    x0 = controller.xs[:, 0]
    nq = robot.spec.nq
    return batch.closed_loop(controller, x0[:, :nq], x0[:, nq:], targets, horizon=controller.us.shape[1], meta=meta)


def final_distances(data: Dataset, task: ReachTask) -> np.ndarray:
    """||ee_T - target|| on the task axes per episode (from the observations' target - ee part)."""
    return np.array([float(np.linalg.norm(task.split_obs(tr.obs[-1])[3])) for tr in data])


class PlanOracle:
    """The trajectory optimiser as a DAgger expert (`irl.dagger.Expert`): the feedback law
    u*_t + K_t (x - x*_t) of the plan whose target the observation names.

    The target is read back from the observation (ee + (target - ee)) and matched to the nearest
    planned target; an observation whose target is farther than `match_tolerance` from every plan
    is an error (the oracle only knows the conditions it planned). Labels are normalised actions.
    Built from a `trajopt.demos` dataset (infos x_ref, u_ref, K) with `from_demos`.

    With a `tube` (rad) the oracle also says where it takes the controls from the learner
    (`takes_over`, which `irl.dagger.MixtureActor` honours): wherever a joint is farther than
    `tube` from the plan at that step. The feedback law is a linearisation about its plan; far
    from it, its labels ask for a return to the plan, not for what reaches the target from there.
    """

    def __init__(self, robot: Robot, targets: np.ndarray, xs: np.ndarray, us: np.ndarray, K: np.ndarray,
                 *, match_tolerance: float = 1e-6, tube: float | None = None) -> None:
        if tube is not None and not tube > 0:
            raise ValueError(f"tube must be a positive joint-position distance (rad), got {tube}")
        self.tube = tube
        self.asked = self.took_over = 0
        """Steps `takes_over` was asked about, and those it took."""
        self.robot = robot
        self.task = ReachTask(robot.spec)
        self.targets = np.atleast_2d(targets)
        self.tracker = TrackingController(robot, xs, us, K)
        self.match_tolerance = match_tolerance
        if not len(self.targets) == len(xs) == len(us) == len(K):
            raise ValueError(f"one plan per target: {len(self.targets)} targets, {len(xs)} plans")

    @classmethod
    def from_demos(cls, robot: Robot, demos: Dataset, *, tube: float | None = None) -> PlanOracle:
        if not len(demos) or "K" not in demos[0].infos:
            raise ValueError("PlanOracle.from_demos needs trajopt demos (infos K, x_ref, u_ref)")
        return cls(robot, np.stack([tr.episode_info["target"] for tr in demos]),
                   np.stack([tr.infos["x_ref"] for tr in demos]), np.stack([tr.infos["u_ref"] for tr in demos]),
                   np.stack([tr.infos["K"] for tr in demos]), tube=tube)

    def plan_index(self, obs: np.ndarray) -> np.ndarray:
        _, _, ee, diff = self.task.split_obs(np.atleast_2d(obs))
        tg = ee + diff
        planned = self.task.task_pos(self.targets)
        d = np.linalg.norm(tg[:, None, :] - planned[None], axis=-1)
        idx = np.argmin(d, axis=1)
        far = d[np.arange(len(idx)), idx] > self.match_tolerance
        if far.any():
            raise ValueError(f"{int(far.sum())} observations name a target that no plan reaches "
                             f"(nearest plan {float(d[np.arange(len(idx)), idx].max()):.3g} m away)")
        return idx

    def _deviation(self, obs: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x - x*_t of each observation from its plan (B, nx), the plan indices and the steps."""
        obs = np.atleast_2d(obs)
        idx = self.plan_index(obs)
        tt = np.minimum(np.asarray(t, dtype=np.int64), self.tracker.us.shape[1] - 1)
        return obs[:, : 2 * self.tracker.nq] - self.tracker.xs[idx, tt], idx, tt

    def label(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        dx, idx, tt = self._deviation(obs, t)
        tr = self.tracker
        u = tr.us[idx, tt] + np.einsum("bij,bj->bi", tr.K[idx, tt], dx)
        return np.clip(u, -tr.tau_max, tr.tau_max) / tr.tau_max

    def takes_over(self, obs: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(B,) bool: the state has left the plan's tube (never, without a `tube`)."""
        if self.tube is None:
            return np.zeros(len(np.atleast_2d(obs)), dtype=bool)
        dx, _, _ = self._deviation(obs, t)
        out = np.abs(dx[:, : self.tracker.nq]).max(axis=1) > self.tube
        self.asked += len(out)
        self.took_over += int(out.sum())
        return out
