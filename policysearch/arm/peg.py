"""Peg insertion with the Panda: `psuite/PegInsertion-v0`, after the peg task of Levine & Abbeel
2014 (GPS under unknown dynamics) and the GPS code's MuJoCo peg example.

The scene is `data/robots/panda_peg/model.xml` (generated with the arms): the Panda with a
cylindrical peg (20 mm diameter, 100 mm long, 0.1 kg) welded to its hand, and a block 82 mm
square (nothing else under the peg) with a square hole of side 22 mm (clearance 2 mm: 1 mm each
side when centred) and depth 50 mm, its top face at z = 0.20 m, with a 45-degree funnel 15 mm
high around the hole's edge. MuJoCo simulates contacts and friction (0.5) between peg and block,
and nothing else touches. Gravity is zero in both engines: the Panda's torque interface commands
torques on top of its own gravity compensation (arm and load), and nothing in the scene is free.
The planning model (Pinocchio, from the same file) has the peg's mass but no contacts, so a plan
made on it passes through the block: tracked in MuJoCo it jams (`tests/policysearch/arm/test_peg.py`
shows it, and that a path over the hole first goes in).

    condition    the hole's centre (x, y); training, validation and test positions are disjoint
                 (`hole_positions`): training the 4 corners of a 12 cm x 20 cm rectangle (or a
                 finer k x k grid over it, or over a rectangle of another inset) inside
                 the region x in [0.40, 0.60], y in [-0.15, 0.15], validation and test drawn
                 uniformly in the region from their own fixed seeds
    points       the peg's tip and the point on its axis 30 cm from the tip (held rigidly by the
                 hand, 20 cm beyond the peg's hand end), world frame; their targets the hole's
                 bottom centre and the point 30 cm above it (the peg upright, fully in). The GPS
                 code's peg example spaces its two points 30 cm apart (the ends of its peg); with
                 this peg's own ends, 10 cm apart, a tilt, which jams the peg, would cost a third
                 of the offset
    observation  [q, v, p - p*, dp/dt] (7 + 7 + 6 + 6 = 26): joint state, the two points' offsets
                 from their targets and their velocities (the state of the GPS code's peg example)
    action       a in [-1, 1]^7, torque a * tau_max, held for dt = 0.05 s (10 MuJoCo steps of 5 ms)
    cost         c = w_l2 / 2 |d|^2 + w_log log(|d|^2 + alpha) + w_u / 2 |a|^2, d = p - p* stacked (6,)
                 (the quadratic-plus-log distance cost of the GPS peg task; w_l2 = 10 and
                 alpha = 1e-5 are the GPS code's, w_log = 1 and w_u = 1e-2 the suite's, on actions
                 normalised to [-1, 1]; |d|^2 optionally weighted per axis, `PegCost.axis_weights`,
                 and the last step's distance terms by `PegCost.final_weight`, 1 by default);
                 reward = -c after the step
    episode      60 control steps (3 s) from q_home + U(-0.02, 0.02) per joint, v = 0; q_home puts
                 the peg upright with its tip 10 cm above the block's top at the region's centre
    success      the peg tip within 1 cm of the hole's bottom centre at the final step
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
import pinocchio as pin
from gymnasium import spaces

from policysearch.arm.model import Robot, custom_numeric, custom_text, load_robot

SCENE = "panda_peg"
SPLITS = ("train", "validation", "test")
_SPLIT_SEEDS = {"validation": 20140, "test": 20141}
"""Fixed seeds of the validation and test hole positions (never drawn from a run's seed)."""
TRAIN_INSET = (0.04, 0.05)
"""How far (x, y, m) the training grid lies in from the region's edges by default: a 12 cm x 20 cm
rectangle, so that some validation and test holes lie outside it."""


OUTCOMES = ("in", "short", "mouth", "top", "edge", "air")
"""How a peg episode ends (`PegTask.outcome`), by where the peg's tip is at the final step:

    in     success: the tip within the success distance (1 cm) of the hole's bottom centre
    short  in the hole (inside its walls, below the block's top) but not within the success
           distance of the bottom
    mouth  over the hole, in or on its funnel (inside the funnel's rim, below its top plus
           `OUTCOME_RESTING`), not in the hole
    top    on the block's top face beside the funnel (inside the block's footprint, below the top
           plus `OUTCOME_RESTING`)
    edge   beside the block, outside its footprint, lower than the top plus `OUTCOME_RESTING`:
           caught on the block's edge (the peg's side on it) or gone down beside it
    air    anywhere else: more than `OUTCOME_RESTING` above the block, not over the hole"""
OUTCOME_RESTING = 0.02
"""How far (m) above the block's top (or the funnel's) the tip may be and still count as resting
on it: twice the peg's radius, so a peg that lies tilted on the edge counts as on it."""
OUTCOME_SLACK = 0.001
"""How far (m) beyond the hole's inner half-side the tip may be and count as in the hole (a tilted
peg's tip at the wall)."""


def check_inset(inset: tuple[float, float], region: np.ndarray) -> tuple[float, float]:
    """The training grid's inset (x, y) as floats, refused unless each is at least 0 and leaves a
    rectangle of positive size inside the region (x_lo, x_hi, y_lo, y_hi)."""
    try:
        dx, dy = (float(v) for v in inset)
    except (TypeError, ValueError):
        raise ValueError(f"the training grid's inset is a pair (x, y) in metres, got {inset!r}") from None
    half = ((region[1] - region[0]) / 2, (region[3] - region[2]) / 2)
    if not all(0.0 <= d < h for d, h in zip((dx, dy), half, strict=True)):
        raise ValueError(f"the training grid's inset (x, y) must lie in [0, {half[0]:g}) x [0, {half[1]:g}) m "
                         f"(half the region's size), got {inset!r}")
    return dx, dy


@dataclass(frozen=True)
class PegCost:
    """c = w_l2 / 2 |d|^2 + w_log log(|d|^2 + alpha) + w_u / 2 |a|^2 (module docstring)."""

    w_l2: float = 10.0
    w_log: float = 1.0
    alpha: float = 1e-5
    w_u: float = 1e-2
    axis_weights: tuple[float, float, float] = (1.0, 1.0, 1.0)
    """Weights w of the x, y, z components of each point's offset: |d|^2 is sum_i w_i d_i^2 (the
    GPS code's `wp`; its MDGPS peg example weights the horizontal components twice the vertical)."""
    final_weight: float = 1.0
    """Multiplier of the distance terms at the episode's last step, where success is judged (1: no
    emphasis; the GPS code's peg examples add a last-step distance cost, `RAMP_FINAL_ONLY`)."""

    def __post_init__(self) -> None:
        for name in ("w_l2", "w_log", "alpha", "w_u"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"PegCost.{name} must be a finite non-negative number, got {v}")
        if self.alpha <= 0:
            raise ValueError(f"PegCost.alpha must be positive (the log's floor), got {self.alpha}")
        if not (np.isfinite(self.final_weight) and self.final_weight > 0):
            raise ValueError(f"PegCost.final_weight must be finite and positive, got {self.final_weight}")
        w = np.asarray(self.axis_weights, dtype=np.float64)
        if w.shape != (3,) or not (np.all(np.isfinite(w)) and np.all(w > 0)):
            raise ValueError(f"PegCost.axis_weights must be three finite positive weights (x, y, z), "
                             f"got {self.axis_weights!r}")

    @property
    def scale(self) -> np.ndarray:
        """sqrt(w) for the stacked offsets (6,): the weighted offset is scale * d."""
        return np.sqrt(np.tile(np.asarray(self.axis_weights, dtype=np.float64), 2))

    def __call__(self, d: np.ndarray, a: np.ndarray, *, final: bool = False) -> np.ndarray:
        """Shapes: d (..., 6) point offsets, a (..., 7) actions -> (...); `final`: the step that
        ends the episode (its distance terms times `final_weight`)."""
        d2 = np.sum(np.square(d * self.scale), axis=-1)
        a = np.clip(a, -1.0, 1.0)
        distance = 0.5 * self.w_l2 * d2 + self.w_log * np.log(d2 + self.alpha)
        return (self.final_weight if final else 1.0) * distance + 0.5 * self.w_u * np.sum(a * a, axis=-1)

    @property
    def floor(self) -> float:
        """The cost with the peg exactly in place and no action: w_log log(alpha) (negative)."""
        return float(self.w_log * np.log(self.alpha))


@dataclass(frozen=True)
class PegTask:
    """The scene's geometry, conditions, observation and cost."""

    robot: Robot
    cost: PegCost = PegCost()

    @classmethod
    def load(cls, cost: PegCost | None = None) -> PegTask:
        return cls(load_robot(SCENE), cost or PegCost())

    def _num(self, key: str) -> np.ndarray:
        return custom_numeric(self.robot.mj_model, key)

    @cached_property
    def geometry(self) -> dict[str, float]:
        """peg_radius, peg_length, peg_point_spacing, hole_clearance, hole_depth, hole_top_z [m], from
        the scene file."""
        return {k: float(self._num(k)[0]) for k in ("peg_radius", "peg_length", "peg_point_spacing",
                                                    "hole_clearance", "hole_depth", "hole_top_z")}

    @cached_property
    def region(self) -> np.ndarray:
        """x_lo, x_hi, y_lo, y_hi of the hole centre across conditions, (4,)."""
        return self._num("hole_region")

    @cached_property
    def point_sites(self) -> tuple[int, int]:
        """MuJoCo site ids of the peg's tip and its axis point."""
        tip, axis = custom_text(self.robot.mj_model, "peg_sites").split()
        return self.robot.mj_model.site(tip).id, self.robot.mj_model.site(axis).id

    @cached_property
    def point_frames(self) -> tuple[int, int]:
        """Pinocchio frame ids of the same two points (the planning model's)."""
        tip, axis = custom_text(self.robot.mj_model, "peg_sites").split()
        return self.robot.pin_model.getFrameId(tip), self.robot.pin_model.getFrameId(axis)

    @property
    def obs_dim(self) -> int:
        return 2 * self.robot.spec.nq + 12

    def hole_positions(self, split: str, n: int | None = None, *,
                       inset: tuple[float, float] = TRAIN_INSET) -> np.ndarray:
        """Hole centres (n, 2) of a split: training a k x k grid (n = k^2, k >= 2; default 4, its
        corners) over the rectangle `inset` (x, y; by default 4 cm and 5 cm) in from the region's
        edges (0, 0: the grid spans the region), validation and test n points (default 4 and 8)
        drawn uniformly in the region from their own fixed seeds (`inset` is the training grid's
        alone)."""
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        x_lo, x_hi, y_lo, y_hi = self.region
        if split == "train":
            dx, dy = check_inset(inset, self.region)
            n = 4 if n is None else n
            whole = isinstance(n, int | np.integer) and not isinstance(n, bool) and n > 0
            k = math.isqrt(int(n)) if whole else 0
            if k < 2 or k * k != n:
                raise ValueError(f"the training split is a k x k grid of hole positions (n = 4, 9, 16, ...), "
                                 f"got n={n!r}")
            xs, ys = np.linspace(x_lo + dx, x_hi - dx, k), np.linspace(y_lo + dy, y_hi - dy, k)
            return np.array([[x, y] for x in xs for y in ys])
        n = n if n is not None else (4 if split == "validation" else 8)
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
            raise ValueError(f"n must be a positive number of hole positions, got {n!r}")
        rng = np.random.default_rng(_SPLIT_SEEDS[split])
        return np.column_stack([rng.uniform(x_lo, x_hi, n), rng.uniform(y_lo, y_hi, n)])

    def check_hole(self, hole: np.ndarray) -> np.ndarray:
        h = np.asarray(hole, dtype=np.float64)
        if h.shape != (2,) or not np.all(np.isfinite(h)):
            raise ValueError(f"a hole position is a finite (x, y) pair, got {hole!r}")
        x_lo, x_hi, y_lo, y_hi = self.region
        if not (x_lo <= h[0] <= x_hi and y_lo <= h[1] <= y_hi):
            raise ValueError(f"hole position {h.tolist()} lies outside the task's region x in [{x_lo}, {x_hi}], "
                             f"y in [{y_lo}, {y_hi}]")
        return h

    def targets(self, hole: np.ndarray) -> np.ndarray:
        """The tip's and the axis point's targets (2, 3): the hole's bottom centre and the point
        the points' spacing above it."""
        g = self.geometry
        bottom = np.array([hole[0], hole[1], g["hole_top_z"] - g["hole_depth"]])
        return np.stack([bottom, bottom + np.array([0.0, 0.0, g["peg_point_spacing"]])])

    def observe(self, q: np.ndarray, v: np.ndarray, points: np.ndarray, point_vel: np.ndarray,
                targets: np.ndarray) -> np.ndarray:
        """Shapes: q, v (..., 7), points, point_vel, targets (..., 2, 3) -> (..., 26)."""
        lead = np.shape(q)[:-1]
        return np.concatenate([q, v, (points - targets).reshape(*lead, 6), point_vel.reshape(*lead, 6)], axis=-1)

    def offsets(self, obs: np.ndarray) -> np.ndarray:
        """The point offsets d = p - p* (..., 6) inside observations (..., 26)."""
        n = self.robot.spec.nq
        return obs[..., 2 * n : 2 * n + 6]

    def tip_distance(self, obs: np.ndarray) -> np.ndarray:
        return np.linalg.norm(self.offsets(obs)[..., :3], axis=-1)

    @cached_property
    def block(self) -> dict[str, float]:
        """The block's half-width (m, its square footprint's) and its funnel's height (m, equal to
        its overhang: 45 degrees), from the scene's geoms."""
        m = self.robot.mj_model
        wall = m.geom("wall_px")
        return {"half_width": float(wall.pos[0] + wall.size[0]),
                "funnel": float(m.geom("funnel_px").size[2] * math.sqrt(2))}

    def outcome(self, obs: np.ndarray) -> np.ndarray:
        """How episodes ended (`OUTCOMES`), from their final observations (..., 26) -> (...,) names:
        the first rule that holds, on the tip's offset d from the hole's bottom centre, its
        horizontal part's larger component |d_xy| (the hole is square) and the block's top at d_z = depth."""
        g, b = self.geometry, self.block
        d = self.offsets(np.asarray(obs, dtype=np.float64))[..., :3]
        side, z = np.max(np.abs(d[..., :2]), axis=-1), d[..., 2]
        depth, inner = g["hole_depth"], g["peg_radius"] + g["hole_clearance"] / 2
        low = z < depth + OUTCOME_RESTING
        rules = [
            np.linalg.norm(d, axis=-1) < self.robot.spec.success_distance,  # in
            (side <= inner + OUTCOME_SLACK) & (z < depth),  # short
            (side <= inner + b["funnel"]) & (z < depth + b["funnel"] + OUTCOME_RESTING),  # mouth
            (side <= b["half_width"]) & low,  # top
            (side > b["half_width"]) & low,  # edge
        ]
        names = np.asarray(OUTCOMES)
        return names[np.select(rules, np.arange(len(rules)), default=len(OUTCOMES) - 1)]

    # -- the planning model ------------------------------------------------------------------------
    def planned_points(self, q: np.ndarray) -> np.ndarray:
        """Tip and axis point on the planning model (Pinocchio) at joint positions q (7,) -> (2, 3)."""
        pm = self.robot.pin_model
        d = pm.createData()
        pin.framesForwardKinematics(pm, d, q)
        return np.stack([d.oMf[f].translation for f in self.point_frames])

    def inverse_kinematics(self, tip: np.ndarray, q0: np.ndarray, *, iters: int = 300,
                           tol: float = 1e-6) -> np.ndarray:
        """Joint positions (7,) putting the peg's tip at `tip` (3,) with the peg upright and the
        hand's roll of q_home: damped least squares on the planning model from q0, inside the
        joint limits. ValueError if it does not converge to `tol` (position, m; angle, rad)."""
        pm, s = self.robot.pin_model, self.robot.spec
        d = pm.createData()
        fid = self.point_frames[0]
        pin.framesForwardKinematics(pm, d, s.q_home)
        R_des = d.oMf[fid].rotation.copy()
        q = np.asarray(q0, dtype=np.float64).copy()
        err = np.inf
        for _ in range(iters):
            pin.framesForwardKinematics(pm, d, q)
            oMf = d.oMf[fid]
            e = np.concatenate([tip - oMf.translation, pin.log3(R_des @ oMf.rotation.T)])
            err = float(np.max(np.abs(e)))
            if err < tol:
                return q
            J = pin.computeFrameJacobian(pm, d, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(6), e)
            q = np.clip(q + dq, s.q_low + 1e-3, s.q_high - 1e-3)
        raise ValueError(f"inverse kinematics for the tip at {np.round(tip, 4).tolist()} did not converge "
                         f"(residual {err:.2e} after {iters} iterations)")


def approach_path(task: PegTask, hole: np.ndarray, *, over_the_hole: bool = True, horizon: int | None = None,
                  q0: np.ndarray | None = None) -> np.ndarray:
    """A plan on the planning model (kinematics only, no contacts): joint positions (T + 1, 7) from
    q0 (default q_home) to the pose with the peg's tip at the hole's bottom. With `over_the_hole`
    the tip first goes 5 cm above the hole's top (40 % of the horizon), then straight down its
    axis (to 80 %), then holds, each point by inverse kinematics; without, a straight line in
    joint space (reached at 70 %), which passes through the block."""
    s = task.robot.spec
    T = int(horizon if horizon is not None else s.horizon)
    q0 = s.q_home if q0 is None else np.asarray(q0, dtype=np.float64)
    bottom = task.targets(task.check_hole(hole))[0]
    q_goal = task.inverse_kinematics(bottom, q0)
    if not over_the_hole:
        return np.array([q0 + (q_goal - q0) * min(1.0, t / (0.7 * T)) for t in range(T + 1)])
    above = bottom + np.array([0.0, 0.0, task.geometry["hole_depth"] + 0.05])
    q_above = task.inverse_kinematics(above, q0)
    n1, n2 = int(0.4 * T), int(0.8 * T)
    path, q = [], q_above
    for t in range(T + 1):
        if t <= n1:
            path.append(q0 + (q_above - q0) * (t / n1))
        elif t <= n2:
            q = task.inverse_kinematics(above + (bottom - above) * ((t - n1) / (n2 - n1)), q)
            path.append(q)
        else:
            path.append(q_goal)
    return np.array(path)


def tracking_law(task: PegTask, path: np.ndarray, *, kp: float = 100.0, kd: float = 20.0
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Computed torque along a joint path (T + 1, 7) on the planning model, linearised at the path:
    tau_t = rnea(q, v, a_ref + kp (q_ref - q) + kd (v_ref - v)) + D v with the reference the next
    path point (velocities and accelerations by finite differences), as
    tau_t ~ tau0_t + Jq_t (q - q_ref) + Jv_t (v - v_ref) from Pinocchio's RNEA derivatives.
    Returns tau0 (T, 7), Jq, Jv (T, 7, 7) and the references (q_ref, v_ref) folded into tau0's
    offset: tau_t(q, v) = tau0_t + Jq_t q + Jv_t v."""
    s, pm = task.robot.spec, task.robot.pin_model
    pd = pm.createData()
    path = np.asarray(path, dtype=np.float64)
    v_ref = np.gradient(path, s.dt, axis=0)
    a_ref = np.gradient(v_ref, s.dt, axis=0)
    T = len(path) - 1
    off, Jq, Jv = np.empty((T, s.nq)), np.empty((T, s.nq, s.nq)), np.empty((T, s.nq, s.nq))
    for t in range(T):
        k = t + 1
        q, v, a = path[k], v_ref[k], a_ref[k]
        dq, dv, M = pin.computeRNEADerivatives(pm, pd, q, v, a)
        M = np.triu(M) + np.triu(M, 1).T
        tau0 = pin.rnea(pm, pd, q, v, a) + s.damping * v
        Jq[t] = dq - kp * M
        Jv[t] = dv - kd * M + np.diag(s.damping)
        off[t] = tau0 - Jq[t] @ q - Jv[t] @ v
    return off, Jq, Jv


class PegInsertionEnv(gym.Env[np.ndarray, np.ndarray]):
    """`psuite/PegInsertion-v0` (module docstring). Each reset draws a hole position from
    `split`'s positions (or takes options["hole"] / options["condition"]); info carries the tip's
    distance to the hole bottom, the number of peg-block contacts, and at the final step
    `success`.

    Args:
        split: "train", "validation" or "test": where reset draws hole positions from.
        cost: the cost's weights (`PegCost`).
        horizon: control steps per episode (default: the scene's 60).
        n_holes: the split's number of hole positions (`PegTask.hole_positions`; default 4 for
            training and validation, 8 for test).
        train_inset: the training grid's inset from the region's edges (x, y, m; `TRAIN_INSET`);
            the training split's alone.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 20}  # noqa: RUF012

    def __init__(self, split: str = "train", *, cost: PegCost | None = None, horizon: int | None = None,
                 n_holes: int | None = None, train_inset: tuple[float, float] = TRAIN_INSET,
                 render_mode: str | None = None, width: int = 480, height: int = 360) -> None:
        self.task = PegTask.load(cost)
        self.holes = self.task.hole_positions(split, n_holes, inset=train_inset)
        self.split = split
        s = self.task.robot.spec
        self.horizon = int(horizon if horizon is not None else s.horizon)
        if self.horizon < 1:
            raise ValueError(f"horizon must be positive, got {horizon}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.model = self.task.robot.mj_model
        self.data = mujoco.MjData(self.model)
        self._mocap = int(self.model.body("hole").mocapid[0])
        self._peg_geom = self.model.geom("peg").id
        self.action_space = spaces.Box(-1.0, 1.0, shape=(s.nq,), dtype=np.float64)
        hi = np.concatenate([s.q_high + np.pi, np.full(self.task.obs_dim - s.nq, np.inf)])
        lo = np.concatenate([s.q_low - np.pi, np.full(self.task.obs_dim - s.nq, -np.inf)])
        self.observation_space = spaces.Box(lo, hi, dtype=np.float64)
        self._targets = self.task.targets(self.holes[0])
        self._hole = self.holes[0].copy()
        self._t = 0
        self._size = (height, width)
        self._renderer: mujoco.Renderer | None = None
        self._jac = np.zeros((3, s.nq))

    @property
    def dt(self) -> float:
        return self.task.robot.spec.dt

    @property
    def hole(self) -> np.ndarray:
        return self._hole.copy()

    def _points(self) -> tuple[np.ndarray, np.ndarray]:
        pts = np.stack([self.data.site_xpos[i] for i in self.task.point_sites])
        vel = np.empty((2, 3))
        for k, i in enumerate(self.task.point_sites):
            mujoco.mj_jacSite(self.model, self.data, self._jac, None, i)
            vel[k] = self._jac @ self.data.qvel
        return pts, vel

    def _obs(self) -> np.ndarray:
        pts, vel = self._points()
        return self.task.observe(self.data.qpos.copy(), self.data.qvel.copy(), pts, vel, self._targets)

    def contacts(self) -> int:
        """Active contacts between the peg and the block."""
        c = self.data.contact[: self.data.ncon]
        return int(np.sum((c.geom1 == self._peg_geom) | (c.geom2 == self._peg_geom)))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Options: `hole` ((x, y), inside the region) or `condition` (an index into this split's
        positions); `q`, `v` (joint state) override the sampled start."""
        super().reset(seed=seed)
        options = options or {}
        s = self.task.robot.spec
        if "hole" in options:
            hole = self.task.check_hole(options["hole"])
        elif "condition" in options:
            k = options["condition"]
            if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < len(self.holes):
                raise ValueError(f"condition must index this split's {len(self.holes)} hole positions, got {k!r}")
            hole = self.holes[int(k)]
        else:
            hole = self.holes[int(self.np_random.integers(len(self.holes)))]
        q = options.get("q")
        q = self.task.robot.sample_initial_q(self.np_random, 1)[0] if q is None else np.asarray(q, dtype=np.float64)
        v = np.asarray(options.get("v", np.zeros(s.nq)), dtype=np.float64)
        if q.shape != (s.nq,) or v.shape != (s.nq,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise ValueError(f"q and v must be finite arrays of shape ({s.nq},), got {q.shape} and {v.shape}")
        self._hole = np.array(hole, dtype=np.float64)
        self._targets = self.task.targets(self._hole)
        mujoco.mj_resetData(self.model, self.data)
        self.data.mocap_pos[self._mocap] = [self._hole[0], self._hole[1], self.task.geometry["hole_top_z"]]
        self.data.qpos[:], self.data.qvel[:] = q, v
        mujoco.mj_forward(self.model, self.data)
        self._t = 0
        obs = self._obs()
        return obs, {"tip_distance": float(self.task.tip_distance(obs)), "hole": self._hole.copy()}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._t >= self.horizon:
            raise RuntimeError("step() called after the episode was truncated; call reset()")
        s = self.task.robot.spec
        a = np.asarray(action, dtype=np.float64)
        if a.size != s.nq or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be {s.nq} finite values (one per joint), got {a}")
        a = np.clip(a.reshape(s.nq), -1.0, 1.0)
        self.data.ctrl[:] = a * s.tau_max
        mujoco.mj_step(self.model, self.data, nstep=s.frame_skip)
        mujoco.mj_forward(self.model, self.data)  # positions, contacts and Jacobians at the new state
        self._t += 1
        obs = self._obs()
        dist = float(self.task.tip_distance(obs))
        truncated = self._t >= self.horizon
        cost = float(self.task.cost(self.task.offsets(obs), a, final=truncated))
        info: dict[str, Any] = {"tip_distance": dist, "contacts": self.contacts(), "cost": cost}
        if truncated:
            info["success"] = dist < s.success_distance
        return obs, -cost, False, truncated, info

    def render(self) -> np.ndarray | None:
        """An RGB frame of arm, peg and block from the front quarter."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, *self._size)
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [self._hole[0], self._hole[1], 0.25]
        cam.distance, cam.azimuth, cam.elevation = 1.2, 150.0, -25.0
        self._renderer.update_scene(self.data, camera=cam)
        for i in range(self._renderer.scene.nlight):  # the model has no lights; brighten the headlight
            self._renderer.scene.lights[i].ambient[:] = 0.35
            self._renderer.scene.lights[i].diffuse[:] = 0.8
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
