"""`psuite/PegInsertion-v0`: gymnasium's checker with contacts on, the stated geometry, disjoint
condition splits, the engines' agreement on the peg, the documented observation, cost and success,
and the reason the task exists: a plan made on the contact-free planning model reaches the hole's
bottom there, and jams on the block when MuJoCo's contacts are on, while a plan that comes down
over the hole goes in."""

from __future__ import annotations

import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pinocchio as pin
import pytest
from gymnasium.utils.env_checker import check_env

from policysearch.arm.model import load_robot, measure_agreement
from policysearch.arm.peg import SPLITS, PegCost, PegInsertionEnv, PegTask, approach_path, tracking_law
from trajopt.dynamics import PinocchioRK4


@pytest.fixture(scope="module")
def env() -> PegInsertionEnv:
    return PegInsertionEnv()


def test_check_env_with_contacts_on_and_seeded_resets(env: PegInsertionEnv) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # velocities and offsets are unbounded by design
        check_env(gym.make("psuite/PegInsertion-v0").unwrapped, skip_render_check=True)
    m = env.model
    colliding = {m.body(int(m.geom_bodyid[g])).name for g in range(m.ngeom)
                 if m.geom_contype[g] or m.geom_conaffinity[g]}
    assert colliding == {"peg", "hole"}
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT == 0
    a, ia = env.reset(seed=3)
    b, ib = env.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ia["hole"], ib["hole"])
    for seed in range(20):  # resets draw holes from the split's positions
        _, info = env.reset(seed=seed)
        assert np.min(np.linalg.norm(env.holes - info["hole"], axis=1)) == 0.0


def test_geometry_is_what_the_docs_state(env: PegInsertionEnv) -> None:
    """Clearance and depth measured on the compiled MuJoCo model, not read from the custom fields."""
    m, g = env.model, env.task.geometry
    peg = m.geom("peg")
    radius, half_len = peg.size[0], peg.size[1]
    inner_x = m.geom("wall_px").pos[0] - m.geom("wall_px").size[0]
    inner_y = m.geom("wall_py").pos[1] - m.geom("wall_py").size[1]
    assert inner_x == pytest.approx(inner_y, abs=1e-12)
    assert 2 * inner_x - 2 * radius == pytest.approx(0.002, abs=1e-12)  # clearance <= 2 mm: exactly 2 mm
    assert 2 * radius == pytest.approx(0.020, abs=1e-12) and 2 * half_len == pytest.approx(0.10, abs=1e-12)
    top = m.geom("wall_px").pos[2] + m.geom("wall_px").size[2]
    floor = m.geom("hole_bottom").pos[2] + m.geom("hole_bottom").size[2]
    assert top - floor == pytest.approx(0.05, abs=1e-12) == g["hole_depth"]
    assert g["hole_clearance"] == pytest.approx(0.002) and m.geom("peg").friction[0] == 0.5
    # the funnel: a 45-degree face from the hole's edge (1 mm outside the centred peg) up 15 mm
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    top_centre = d.xpos[m.body("hole").id]
    geom = np.zeros(1, np.int32)
    for axis in (0, 1):
        for sign in (1.0, -1.0):
            for r in (0.0115, 0.015, 0.02, 0.0255):
                p = top_centre + np.array([0.0, 0.0, 0.1])
                p[axis] += sign * r
                height = 0.1 - mujoco.mj_ray(m, d, p, np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
                assert height == pytest.approx(r - inner_x, abs=1e-9)
                assert m.geom(int(geom[0])).name.startswith("funnel")
    # the start: the peg upright, its tip 10 cm above the block's top at the region's centre
    task = env.task
    np.testing.assert_allclose(task.planned_points(task.robot.spec.q_home)[0], [0.50, 0.0, 0.30], atol=1e-5)
    # gravity is compensated by the arm's own torque interface: zero in both engines
    assert np.all(m.opt.gravity == 0) and np.all(task.robot.pin_model.gravity.linear == 0)


def test_splits_are_disjoint_fixed_and_inside_the_region(env: PegInsertionEnv) -> None:
    task = env.task
    sets = {s: task.hole_positions(s) for s in SPLITS}
    assert [len(v) for v in sets.values()] == [4, 4, 8]
    for s, holes in sets.items():
        np.testing.assert_array_equal(holes, task.hole_positions(s))  # never drawn from a run's seed
        for h in holes:
            task.check_hole(h)
    for i, a in enumerate(SPLITS):
        for b in SPLITS[i + 1 :]:
            gaps = np.linalg.norm(sets[a][:, None] - sets[b][None], axis=2)
            assert gaps.min() > 0.01, (a, b)
    # a finer training grid keeps the corners and its spacing, and stays apart from the others
    fine = task.hole_positions("train", 9)
    np.testing.assert_array_equal(fine[[0, 2, 6, 8]], sets["train"])
    np.testing.assert_allclose(fine[4], [0.50, 0.0], atol=1e-15)
    np.testing.assert_allclose(np.diff(fine[::3, 0]), [0.06, 0.06], atol=1e-12)
    for other in ("validation", "test"):
        assert np.linalg.norm(fine[:, None] - sets[other][None], axis=2).min() > 0.01, other
    assert len(PegInsertionEnv("train", n_holes=16).holes) == 16
    # no inset: the grid's corners are the region's; the other splits do not move
    x_lo, x_hi, y_lo, y_hi = task.region
    wide = PegInsertionEnv("train", train_inset=(0.0, 0.0)).holes
    np.testing.assert_array_equal(wide, [[x_lo, y_lo], [x_lo, y_hi], [x_hi, y_lo], [x_hi, y_hi]])
    np.testing.assert_array_equal(task.hole_positions("test", inset=(0.0, 0.0)), sets["test"])
    for other in ("validation", "test"):
        assert np.linalg.norm(wide[:, None] - sets[other][None], axis=2).min() > 0.01, other


def test_engines_agree_with_the_peg_on() -> None:
    """The planning model carries the peg's mass and its points: dynamics and the two points
    agree with MuJoCo to round-off at states inside the limits (the peg kept clear of the block)."""
    task = PegTask.load()
    ag = measure_agreement(task.robot, n_states=30, seed=1)
    assert max(ag.forward_dynamics, ag.mass_matrix, ag.bias, ag.gravity, ag.ee_position) < 1e-10
    bare = load_robot("panda")
    q = task.robot.spec.q_home
    d_peg, d_bare = task.robot.pin_model.createData(), bare.pin_model.createData()
    M_peg, M_bare = pin.crba(task.robot.pin_model, d_peg, q), pin.crba(bare.pin_model, d_bare, q)
    assert np.max(np.abs(M_peg - M_bare)) > 1e-3  # the 0.1 kg peg is in the planning model
    m, d = task.robot.mj_model, mujoco.MjData(task.robot.mj_model)
    rng = np.random.default_rng(0)
    s = task.robot.spec
    for qi in rng.uniform(s.q_low, s.q_high, size=(50, s.nq)):
        d.qpos[:] = qi
        mujoco.mj_kinematics(m, d)
        mj_points = np.stack([d.site_xpos[i] for i in task.point_sites])
        np.testing.assert_allclose(task.planned_points(qi), mj_points, atol=1e-12)


def test_observation_cost_and_success_are_what_the_docs_say(env: PegInsertionEnv) -> None:
    task = env.task
    obs, info = env.reset(seed=0, options={"condition": 2})
    hole = task.hole_positions("train")[2]
    np.testing.assert_array_equal(info["hole"], hole)
    tg = task.targets(hole)
    np.testing.assert_allclose(tg[1] - tg[0], [0, 0, 0.30])
    assert tg[0, 2] == pytest.approx(0.20 - 0.05)
    # the second point is on the peg's axis, 30 cm from the tip, beyond the peg's hand end
    tip, axis = (env.data.site_xpos[i] for i in task.point_sites)
    peg = env.model.body("peg").id  # its frame at the peg's hand end, z along the peg to the tip
    along = env.data.xmat[peg].reshape(3, 3)[:, 2]
    np.testing.assert_allclose(tip - axis, 0.30 * along, atol=1e-12)
    np.testing.assert_allclose(env.data.xpos[peg] - axis, 0.20 * along, atol=1e-12)
    a = np.linspace(-0.4, 0.4, 7)
    obs, rew, term, trunc, info = env.step(a)
    pts = np.stack([env.data.site_xpos[i] for i in task.point_sites])
    np.testing.assert_allclose(obs[:7], env.data.qpos)
    np.testing.assert_allclose(obs[7:14], env.data.qvel)
    np.testing.assert_allclose(obs[14:20], (pts - tg).reshape(6), atol=1e-15)
    # point velocities: the sites' finite-difference velocity over one 5 ms MuJoCo step
    d2 = mujoco.MjData(env.model)
    d2.qpos[:], d2.qvel[:], d2.mocap_pos[:] = env.data.qpos, env.data.qvel, env.data.mocap_pos
    d2.ctrl[:] = env.data.ctrl
    mujoco.mj_forward(env.model, d2)
    p0 = np.stack([d2.site_xpos[i] for i in task.point_sites]).copy()
    h = 1e-6
    d2.qpos[:] = env.data.qpos + h * env.data.qvel
    mujoco.mj_kinematics(env.model, d2)
    p1 = np.stack([d2.site_xpos[i] for i in task.point_sites])
    np.testing.assert_allclose(obs[20:26], ((p1 - p0) / h).reshape(6), atol=1e-4)
    dd = np.sum((pts - tg) ** 2)
    c = PegCost()
    expected = 0.5 * 10.0 * dd + 1.0 * np.log(dd + 1e-5) + 0.5 * 1e-2 * np.sum(a * a)
    assert -rew == pytest.approx(expected, rel=1e-12) == info["cost"]
    assert c.floor == pytest.approx(np.log(1e-5))
    # per-axis weights (the GPS code's wp) weight each point's x, y, z offsets in |d|^2
    w = PegCost(axis_weights=(2.0, 2.0, 1.0))
    dw = np.sum((pts - tg) ** 2 * np.array([2.0, 2.0, 1.0]))
    assert w((pts - tg).reshape(6), a) == pytest.approx(
        0.5 * 10.0 * dw + np.log(dw + 1e-5) + 0.5 * 1e-2 * np.sum(a * a), rel=1e-12)
    assert not term and not trunc and "success" not in info
    assert info["tip_distance"] == pytest.approx(np.linalg.norm(pts[0] - tg[0]))
    # a final weight multiplies the distance terms of the episode's last reward only
    f = PegCost(final_weight=10.0)
    assert f((pts - tg).reshape(6), a) == pytest.approx(expected, rel=1e-12)
    assert f((pts - tg).reshape(6), a, final=True) == pytest.approx(
        10.0 * (expected - 0.5 * 1e-2 * np.sum(a * a)) + 0.5 * 1e-2 * np.sum(a * a), rel=1e-12)
    short = PegInsertionEnv("train", cost=f, horizon=2)
    short.reset(seed=0, options={"condition": 2})
    steps = [short.step(a) for _ in range(2)]
    rewards = [r for _, r, *_ in steps]
    assert -rewards[0] == pytest.approx(expected, rel=1e-12)  # the same first step as above
    last = short.task.offsets(steps[1][0])
    assert -rewards[1] == pytest.approx(float(f(last, a, final=True)), rel=1e-12)
    assert -rewards[1] != pytest.approx(float(f(last, a)), rel=1e-3)


# -- plans made without contacts -----------------------------------------------------------------
def _law(task: PegTask, path: np.ndarray):
    """The path's linearised computed-torque law as an actor in normalised actions."""
    off, Jq, Jv = tracking_law(task, path)
    tau_max = task.robot.spec.tau_max

    def act(q: np.ndarray, v: np.ndarray, t: int) -> np.ndarray:
        return np.clip((off[t] + Jq[t] @ q + Jv[t] @ v) / tau_max, -1.0, 1.0)

    return act


def test_the_tracking_law_is_computed_torque_linearised_at_the_path(rng) -> None:
    """At the reference the linear law is the computed torque rnea(q, v, a_ref) + D v, and its
    Jacobians are those of tau(q, v) = rnea(q, v, a_ref + kp (q_ref - q) + kd (v_ref - v)) + D v
    by central differences."""
    task = PegTask.load()
    s, pm = task.robot.spec, task.robot.pin_model
    pd = pm.createData()
    path = approach_path(task, task.hole_positions("train")[1])
    off, Jq, Jv = tracking_law(task, path, kp=100.0, kd=20.0)
    v_ref = np.gradient(path, s.dt, axis=0)
    a_ref = np.gradient(v_ref, s.dt, axis=0)
    for t in (0, 17, 40):
        k = t + 1

        def tau(q: np.ndarray, v: np.ndarray, k: int = k) -> np.ndarray:
            acc = a_ref[k] + 100.0 * (path[k] - q) + 20.0 * (v_ref[k] - v)
            return pin.rnea(pm, pd, q, v, acc) + s.damping * v

        np.testing.assert_allclose(off[t] + Jq[t] @ path[k] + Jv[t] @ v_ref[k], tau(path[k], v_ref[k]), atol=1e-9)
        h = 1e-6
        for j in range(s.nq):
            e = np.zeros(s.nq)
            e[j] = h
            np.testing.assert_allclose(Jq[t][:, j], (tau(path[k] + e, v_ref[k]) - tau(path[k] - e, v_ref[k])) / (2 * h),
                                       atol=1e-4)
            np.testing.assert_allclose(Jv[t][:, j], (tau(path[k], v_ref[k] + e) - tau(path[k], v_ref[k] - e)) / (2 * h),
                                       atol=1e-4)


def _in_mujoco(env: PegInsertionEnv, hole: np.ndarray, act) -> tuple[float, int]:
    obs, _ = env.reset(options={"hole": hole, "q": env.task.robot.spec.q_home})
    most = 0
    for t in range(env.horizon):
        obs, _, _, _, info = env.step(act(obs[:7], obs[7:14], t))
        most = max(most, info["contacts"])
    assert info["success"] == (info["tip_distance"] < 0.01)
    assert (env.task.outcome(obs) == "in") == info["success"]
    _in_mujoco.last = obs  # type: ignore[attr-defined]
    return info["tip_distance"], most


def _on_the_planning_model(task: PegTask, hole: np.ndarray, act) -> float:
    s = task.robot.spec
    sim = PinocchioRK4(task.robot)
    x = np.concatenate([s.q_home, np.zeros(s.nq)])
    for t in range(s.horizon):
        x = sim.step(x, act(x[: s.nq], x[s.nq :], t) * s.tau_max)
    return float(np.linalg.norm(task.planned_points(x[: s.nq])[0] - task.targets(hole)[0]))


@pytest.mark.parametrize("condition", range(4))
def test_a_plan_without_contacts_jams_and_one_over_the_hole_goes_in(env: PegInsertionEnv, condition: int) -> None:
    task = env.task
    hole = task.hole_positions("train")[condition]
    straight = _law(task, approach_path(task, hole, over_the_hole=False))
    assert _on_the_planning_model(task, hole, straight) < 1e-3  # the planner's world: it reaches the bottom
    dist, contacts = _in_mujoco(env, hole, straight)
    assert contacts > 0 and dist > 0.04  # MuJoCo: the peg comes down on the block's edge, 5 cm above the bottom
    assert task.outcome(_in_mujoco.last) == "edge"  # type: ignore[attr-defined]  # its tip just off the top face
    careful = _law(task, approach_path(task, hole, over_the_hole=True))
    assert _on_the_planning_model(task, hole, careful) < 1e-3
    dist, contacts = _in_mujoco(env, hole, careful)
    assert contacts > 0 and dist < 0.01  # in, touching the walls or the bottom


def test_outcomes_follow_the_block_geometry(env: PegInsertionEnv) -> None:
    """How an episode ended, from the tip's offset d to the hole's bottom centre: the block's
    half-width and funnel read from the scene, and one point on each side of each rule's edge."""
    task = env.task
    assert task.block == pytest.approx({"half_width": 0.041, "funnel": 0.015}, abs=1e-9)  # the file's 10 digits
    cases = {  # d (m) -> outcome; the hole's inner half-side 0.011, its top at d_z = 0.05
        (0.0, 0.0, 0.0099): "in", (0.0, 0.0, 0.0101): "short", (0.0119, 0.0, 0.03): "short",
        (0.0121, 0.0, 0.03): "mouth",
        (-0.004, 0.008, 0.049): "short", (0.0125, 0.0, 0.049): "mouth", (0.0, -0.026, 0.0849): "mouth",
        (0.0, -0.0261, 0.05): "top", (0.0409, 0.01, 0.0699): "top", (0.0411, 0.0, 0.05): "edge",
        (0.06, -0.03, -0.02): "edge", (0.041, 0.0, 0.0701): "air", (0.0, 0.0, 0.0851): "air",
        (0.03, 0.0, 0.08): "air",
    }
    obs = np.zeros((len(cases), task.obs_dim))
    obs[:, 14:17] = np.array(list(cases))
    obs[:, 17:20] = 0.3  # the axis point plays no part
    assert task.outcome(obs).tolist() == list(cases.values())
    assert task.outcome(obs[1]) == "short"  # one observation: a 0-d array
    x, _ = env.reset(seed=0)  # the start: the tip 15 cm above the bottom
    assert task.outcome(x) == "air"


def test_render_shows_the_scene() -> None:
    """An offscreen frame (EGL here) with the arm, the orange peg and the block lit."""
    env = PegInsertionEnv(render_mode="rgb_array", width=160, height=120)
    env.reset(seed=0, options={"condition": 0})
    img = env.render()
    env.close()
    assert img is not None and img.shape == (120, 160, 3)
    orange = (img[..., 0] > 120) & (img[..., 2] < 90) & (img[..., 0] > img[..., 1] + 30)
    assert orange.sum() > 5 and img.mean() > 10


def test_bad_input_is_refused(env: PegInsertionEnv) -> None:
    task = env.task
    with pytest.raises(ValueError, match="split must be one of"):
        PegInsertionEnv("holdout")
    with pytest.raises(ValueError, match="outside the task's region"):
        env.reset(options={"hole": [0.9, 0.0]})
    with pytest.raises(ValueError, match="finite"):
        env.reset(options={"hole": [np.nan, 0.0]})
    with pytest.raises(ValueError, match="condition must index"):
        env.reset(options={"condition": 4})
    for bad in (5, 1, 0, -4, True, 4.0):
        with pytest.raises(ValueError, match="training split is a k x k grid"):
            task.hole_positions("train", bad)
    with pytest.raises(ValueError, match="positive number"):
        task.hole_positions("test", 0)
    for inset in ((-0.01, 0.0), (0.0, 0.15), (0.1, 0.0), (np.nan, 0.0)):
        with pytest.raises(ValueError, match=r"inset \(x, y\) must lie in \[0, 0.1\) x \[0, 0.15\)"):
            task.hole_positions("train", inset=inset)
    with pytest.raises(ValueError, match="inset is a pair"):
        task.hole_positions("train", inset=(0.0,))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="alpha must be positive"):
        PegCost(alpha=0.0)
    for bad in ((1.0, 0.0, 1.0), (1.0, 1.0), (1.0, np.inf, 1.0)):
        with pytest.raises(ValueError, match="axis_weights must be three finite positive"):
            PegCost(axis_weights=bad)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="final_weight must be finite and positive"):
            PegCost(final_weight=bad)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite values"):
        env.step(np.full(7, np.nan))
    with pytest.raises(ValueError, match="did not converge"):
        task.inverse_kinematics(np.array([3.0, 0.0, 0.0]), task.robot.spec.q_home)
