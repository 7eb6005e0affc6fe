"""The high bar (taichi_swim/HumanoidBar-v0): the MJCF loader against MuJoCo, the grips (loop closures) against
analytic physics and MuJoCo's connect equalities, the env's contract, and gradients through the constraint."""
import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from gradcheck import check_directional
from models import control_step
from taichi_swim.envs.bar import BAR_HEIGHT, MODEL_FILE, BarConfig, bar_model, forward, load_poses
from taichi_swim.model.mjcf import MjcfError, _quat_mat, load_mjcf

mujoco = pytest.importorskip("mujoco")


def mujoco_qpos(m, spec, q):
    """MuJoCo qpos of our coordinates q (root 7, then joints matched by name)."""
    qpos = np.zeros(m.nq)
    qpos[:7] = q[:7]
    for k, name in enumerate(spec.dof_names):
        qpos[m.jnt_qposadr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)]] = q[7 + k]
    return qpos


# ---------------------------------------------------------------------------------------------- the loader
def test_loader_kinematics_and_inertia_match_mujoco():
    """Body origins and orientations of random poses, and the total mass and COM, equal MuJoCo's."""
    mj = load_mjcf(MODEL_FILE)
    spec = mj.spec
    m = mujoco.MjModel.from_xml_path(str(MODEL_FILE))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(0)
    for _ in range(5):
        quat = rng.normal(size=4)
        q = np.concatenate([rng.normal(size=3), quat / np.linalg.norm(quat), rng.uniform(-0.6, 0.6, spec.num_dofs)])
        d.qpos[:] = mujoco_qpos(m, spec, q)
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        P, R = forward(spec, q)
        for i, name in enumerate(mj.body_names):
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
            sb, off = int(mj.body_origin[i, 0]), mj.body_origin[i, 1:]
            np.testing.assert_allclose(P[sb] + R[sb] @ off, d.xpos[b], atol=1e-12, err_msg=name)
            np.testing.assert_allclose(R[sb], d.xmat[b].reshape(3, 3), atol=1e-12, err_msg=name)
        com = sum(spec.body_mass[b] * (P[b] + R[b] @ spec.body_com[b]) for b in range(spec.num_bodies))
        root = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
        np.testing.assert_allclose(com / spec.total_mass(), d.subtree_com[root], atol=1e-12)
    assert spec.total_mass() == pytest.approx(m.body_subtreemass[root], rel=1e-12)
    # joints: ranges, damping, armature, stiffness; motors: gear x control range
    for k, name in enumerate(spec.dof_names):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert (spec.joint_lower[k + 1], spec.joint_upper[k + 1]) == tuple(m.jnt_range[j])
        assert spec.joint_damping[k + 1] == m.dof_damping[m.jnt_dofadr[j]]
        assert spec.joint_armature[k + 1] == m.dof_armature[m.jnt_dofadr[j]]
        assert spec.joint_stiffness[k + 1] == m.jnt_stiffness[j]
        a = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
        assert spec.joint_max_torque[k + 1] == pytest.approx(m.actuator_gear[a, 0] * m.actuator_ctrlrange[a, 1])
    assert mj.grip_names == ["right_grip", "left_grip"]
    np.testing.assert_allclose(mj.grip_anchor, [[0, -0.17, BAR_HEIGHT], [0, 0.17, BAR_HEIGHT]], atol=1e-12)


@pytest.mark.parametrize("change, message", [
    (lambda s: s.replace('<joint armature="0.0028" axis="0 -1 1" name="right_elbow" pos="0 0 0" range="-90 50" '
                         'stiffness="0" type="hinge"/>', '<joint name="right_elbow" type="ball" limited="false"/>')
     .replace('<motor gear="100" joint="right_elbow" name="right_elbow"/>', ''),
     "joint 'right_elbow': ball joints are not supported"),
    (lambda s: s.replace('<body name="lwaist"', '<bdy name="lwaist"', 1), "(?s)XML parse error.*Line number=52"),
    (lambda s: s.replace('<connect name="right_grip" site1="right_grip" site2="bar_right_grip"/>',
                         '<weld name="w" body1="right_hand" body2="bar"/>'), "equality 'w'"),
])
def test_loader_errors_name_the_element(change, message):
    text = change(MODEL_FILE.read_text())
    with pytest.raises(MjcfError, match=message):
        load_mjcf(text)


def test_loader_missing_file(tmp_path):
    with pytest.raises(MjcfError, match="does not exist"):
        load_mjcf(tmp_path / "nothing.xml")


# ---------------------------------------------------------------------------------------------- the engine
NUM_ENVS = 8      # every simulator-level test shares one compiled simulator of 8 envs (the pool's)


def build_sim(spec_change=None):
    """(the loaded model, its grips, a pooled simulator of NUM_ENVS envs with the bar env's settings): the model's
    spec, or ``spec_change(spec)`` (same tree, other masses or joint parameters: the pool reloads them)."""
    from taichi_swim.kernels import pool
    from taichi_swim.kernels.articulation import SimParams
    mj, grips = bar_model()
    spec = mj.spec if spec_change is None else spec_change(mj.spec)
    sim = pool.acquire(spec, SimParams(dt=BarConfig().dt, position_control=False, floor=False), NUM_ENVS, 11,
                       grips=grips)
    return dataclasses.replace(mj, spec=spec), grips, sim


@pytest.fixture
def release():
    """Return the simulators a test acquired to the pool."""
    from taichi_swim.kernels import pool
    sims = []
    yield sims.append
    for sim in sims:
        pool.release(sim)


def grip_errors(mj, sim):
    pw, Rw = sim.body_poses()
    return np.stack([np.linalg.norm(pw[:, b] + np.einsum("nij,j->ni", Rw[:, b], c) - a, axis=1)
                     for b, c, a in zip(mj.grip_body, mj.grip_point, mj.grip_anchor)], axis=1)


def test_grips_hold_through_60_s_of_random_maximum_torques(release):
    """8 envs from the 8 start poses, random +-maximum torque on every motor, switched every control step, for
    60 s: the hands stay within 2 mm of their grip points and nothing is non-finite (64 envs:
    benchmarks/bench_bar.py)."""
    mj, _, sim = build_sim()
    release(sim)
    sim.set_state(0, load_poses()["q"], np.zeros((NUM_ENVS, sim.model.nv)))
    rng = np.random.default_rng(1)
    worst = 0.0
    for _ in range(int(60.0 / (10 * BarConfig().dt))):
        sim.set_control(tau=rng.choice([-1.0, 1.0], (NUM_ENVS, sim.model.nj)) * mj.spec.joint_max_torque[1:])
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
        sim.kinematics(0)
        worst = max(worst, grip_errors(mj, sim).max())
    assert np.isfinite(sim.get_q(0)).all() and np.isfinite(sim.get_qd(0)).all()
    assert worst < 2e-3, f"a hand left its grip by {worst * 1000:.2f} mm"


def fused_and_staged(mj, sim, control_steps: int) -> list[np.ndarray]:
    """Joint positions after ``control_steps`` of random maximum torques from the 8 start poses, stepped by
    ``steps`` (one launch, each env's steps in one thread) and by the three stage kernels launched step by step."""
    rng = np.random.default_rng(2)
    taus = rng.choice([-1.0, 1.0], (control_steps, NUM_ENVS, sim.model.nj)) * mj.spec.joint_max_torque[1:]
    q = []
    for fused in (True, False):
        sim.set_state(0, load_poses()["q"], np.zeros((NUM_ENVS, sim.model.nv)))
        for tau in taus:
            sim.set_control(tau=tau)
            control_step(sim, fused)
            sim.copy_slot(10, 0)
        q.append(sim.get_q(0))
    return q


def test_steps_in_one_launch_match_the_stage_kernels(release):
    """The fused fast path and the stage kernels agree: 20 control steps in float64 here, and 4 in float32 with one
    Taichi thread (serial env loops, as in the env workers) in a process of its own, where Taichi's caching of
    loop-invariant loads miscompiled the fused kernel's grips into NaN. Later the float32 runs part by rounding
    amplified at contact and limit switches."""
    mj, _, sim = build_sim()
    release(sim)
    fused, staged = fused_and_staged(mj, sim, 20)
    assert np.isfinite(fused).all() and np.isfinite(staged).all()
    np.testing.assert_allclose(fused, staged, atol=1e-6)
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import numpy as np, taichi_swim; "
            "taichi_swim.init(precision='float32', num_threads=1); import test_bar; mj, _, sim = test_bar.build_sim(); "
            "a, b = test_bar.fused_and_staged(mj, sim, 4); print('DIFF', float(np.abs(a - b).max()))")
    out = subprocess.run([sys.executable, "-c", code, os.path.dirname(__file__)], capture_output=True, text=True,
                         timeout=600)
    line = [x for x in out.stdout.splitlines() if x.startswith("DIFF")]
    assert out.returncode == 0 and line, out.stderr[-2000:]
    diff = float(line[0].split()[1])
    assert diff < 1e-4, f"float32: the fused steps differ from the stage kernels by {diff} rad"


def passive_energy(sim, spec):
    """Kinetic + gravitational + joint-spring energy [J] of slot 0 (N,)."""
    d = sim.diagnostics(0)
    q = sim.get_q(0)[:, 7:]
    return d["energy"] + 0.5 * (spec.joint_stiffness[1:] * q ** 2).sum(axis=1)


def swing_energies(mj, sim, seconds):
    energies = []
    for _ in range(int(seconds / (10 * BarConfig().dt))):
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
        energies.append(passive_energy(sim, mj.spec))
    return np.array(energies)


def undamped(spec):
    """The model without joint damping."""
    return dataclasses.replace(spec, joint_damping=np.zeros(spec.num_bodies))


def rigid(spec):
    """The model without joint damping and with stiff joints, no joint ranges: a rigid body in the zero pose (the
    knees' range excludes 0, and a range's limit spring is not in ``passive_energy``)."""
    nb = spec.num_bodies
    return dataclasses.replace(spec, joint_damping=np.zeros(nb), joint_stiffness=np.full(nb, 2e5),
                               joint_lower=np.full(nb, -np.inf), joint_upper=np.full(nb, np.inf))


def test_passive_swing_does_not_gain_energy():
    """Released at 45 degrees without joint damping, the body swings for 30 s: (1) the model's own body (joints
    flopping onto their ranges' ends, whose limit dampers take energy) never gains energy; (2) the body made
    rigid (stiff joints, no ranges: the grips are the only place energy could go) stays within 0.5 % of the
    swing's energy (measured: +0.2 % after 30 s, within 0.3 % throughout)."""
    from taichi_swim.kernels import pool
    for change, bound in ((undamped, None), (rigid, 0.005)):
        mj, grips, sim = build_sim(change)
        if bound is None:
            bottom, start = load_poses()["q"][0], load_poses()["q"][1]
        else:
            from taichi_swim.envs.bar import hanging_start
            bottom = hanging_start(mj, (grips.bar_from + grips.bar_to) / 2)
            start = turned(bottom, grips, np.pi / 4)
        sim.set_state(0, np.tile(bottom, (NUM_ENVS, 1)), np.zeros((NUM_ENVS, sim.model.nv)))
        swing = -passive_energy(sim, mj.spec)[0]
        sim.set_state(0, np.tile(start, (NUM_ENVS, 1)), np.zeros((NUM_ENVS, sim.model.nv)))
        e0 = passive_energy(sim, mj.spec)[0]
        swing += e0                      # the swing's energy: the start's above the hanging pose's
        assert swing > 20, swing
        energies = swing_energies(mj, sim, 30.0)[:, 0]
        pool.release(sim)
        print(f"{'rigid' if bound else 'model'} body: energy {e0:.2f} J, largest gain {energies.max() - e0:+.4f} J, "
              f"after 30 s {energies[-1] - e0:+.3f} J")
        if bound is None:
            assert energies.max() <= e0 + 1e-3 * swing
        else:
            assert np.abs(energies - e0).max() < bound * swing, np.abs(energies - e0).max() / swing


def turned(q, grips, angle):
    """q with the whole body turned by ``angle`` about the bar."""
    from taichi_swim.model.spec import mat_to_quat
    centre = (grips.bar_from + grips.bar_to) / 2
    Ry = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    out = q.copy()
    out[:3] = centre + Ry @ (q[:3] - centre)
    out[3:7] = mat_to_quat(Ry @ _quat_mat(q[3:7]))
    return out


def test_small_swings_have_the_compound_pendulum_period(release):
    """Joints made stiff (a rigid body), hanging from both grips, released 0.05 rad off: the swing's period equals
    2 pi sqrt(I / (m g d)) about the bar (I, d from the model's masses and inertias) within 1 %."""
    mj, grips, sim = build_sim(rigid)
    release(sim)
    spec = mj.spec
    from taichi_swim.envs.bar import hanging_start
    centre = (grips.bar_from + grips.bar_to) / 2
    q = hanging_start(mj, centre)
    P, R = forward(spec, q)
    mass = spec.total_mass()
    com = sum(spec.body_mass[b] * (P[b] + R[b] @ spec.body_com[b]) for b in range(spec.num_bodies)) / mass
    inertia_y = 0.0
    for b in range(spec.num_bodies):
        c = P[b] + R[b] @ spec.body_com[b] - centre
        inertia_y += (R[b] @ spec.body_inertia[b] @ R[b].T)[1, 1] + spec.body_mass[b] * (c[0] ** 2 + c[2] ** 2)
    d = np.hypot(*(com - centre)[[0, 2]])
    period = 2 * np.pi * np.sqrt(inertia_y / (mass * 9.81 * d))
    sim.set_state(0, np.tile(turned(q, grips, 0.05), (NUM_ENVS, 1)), np.zeros((NUM_ENVS, sim.model.nv)))
    xs, dt = [], sim.model.params.dt
    for _ in range(int(3.2 * period / (10 * dt))):
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
        xs.append(sim.diagnostics(0)["com"][0, 0] - centre[0])
    xs = np.array(xs)
    crossings = [i + xs[i] / (xs[i] - xs[i + 1]) for i in range(len(xs) - 1) if xs[i] > 0 >= xs[i + 1]]
    assert len(crossings) >= 3
    measured = np.mean(np.diff(crossings)) * 10 * dt
    assert measured == pytest.approx(period, rel=0.01), (measured, period)


def test_zero_torque_trajectories_match_mujoco(release):
    """From each of the 8 start poses with zero torque, the COM height over the first 2 s agrees with MuJoCo's
    (the same file: its connect equalities, joint limits and contacts, RK4 at 3 ms). MuJoCo's constraints are
    soft; their time constants are set to 2 steps (6 ms, the stiffest its refsafe allows): at the file's default
    20 ms the hands sag and the curves part by up to 5 cm where the body hangs from them, 13 cm where it lands on
    the bar. Tolerance 2 cm; 5 cm for poses 4 and 5, where the body comes down against the bar within the first
    second and our penalty contact (1e5 N/m) meets MuJoCo's soft contact (without the bar's contact in both,
    every pose agrees within 2 cm). A wrong inertia, joint axis or grip parts them by decimetres."""
    mj, _, sim = build_sim()
    release(sim)
    poses = load_poses()["q"]
    sim.set_state(0, poses, np.zeros((NUM_ENVS, sim.model.nv)))
    m = mujoco.MjModel.from_xml_path(str(MODEL_FILE))
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    m.geom_contype[floor] = m.geom_conaffinity[floor] = 0          # the feet never reach it; ours has none
    m.eq_solref[:, 0] = m.jnt_solref[:, 0] = m.geom_solref[:, 0] = 0.006
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    datas = [mujoco.MjData(m) for _ in range(8)]
    for d, q in zip(datas, poses):
        d.qpos[:] = mujoco_qpos(m, mj.spec, q)
    gap = np.zeros(8)
    for _ in range(int(2.0 / 0.015)):
        sim.steps(0, 10)
        sim.copy_slot(10, 0)
        ours = sim.diagnostics(0)["com"][:, 2]
        for k, d in enumerate(datas):
            for _ in range(5):
                mujoco.mj_step(m, d)
            gap[k] = max(gap[k], abs(ours[k] - d.subtree_com[torso][2]))
    print("largest COM height gap per pose [cm]:", np.round(100 * gap, 2))
    tolerance = np.array([0.02, 0.02, 0.02, 0.02, 0.05, 0.05, 0.02, 0.02])
    assert (gap < tolerance).all(), np.round(100 * gap, 2)


# ---------------------------------------------------------------------------------------------- the env
def test_check_env_and_hanging_start():
    """gymnasium's checker on the single env (first: it returns its simulator to the pool for the tests after)."""
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import taichi_swim.envs  # noqa: F401
    env = gym.make("taichi_swim/HumanoidBar-v0", random_start=False)
    check_env(env.unwrapped, skip_render_check=True)
    env.reset(seed=3)
    np.testing.assert_allclose(env.unwrapped.vec.state.q.numpy()[0], load_poses()["q"][0], atol=1e-6)
    env.close()


@pytest.fixture(scope="module")
def bar_env():
    from taichi_swim.envs.bar import BarVectorEnv
    env = BarVectorEnv(1)      # one env: the same compiled simulator as gymnasium.make's (the pool reuses it)
    yield env
    env.close()


def test_env_contract(bar_env):
    """Spaces, the reward as the sum of its per-body terms, the start poses, time-outs and the pose option."""
    env = bar_env
    obs, _ = env.reset(seed=0, options={"pose": 4})
    assert obs.shape == (1, env.obs_dim) == (1, 67) and obs.dtype == np.float32
    assert env.max_step_reward == pytest.approx(13.37, abs=0.01)       # the thesis: "near 13.4"
    np.testing.assert_allclose(env.state.q.numpy(), env.start_poses[4:5], atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(env.config.episode_length):
        obs, reward, terminated, truncated, info = env.step(rng.uniform(-1, 1, (1, env.nj)))
        terms = sum(info[f"reward_{name}"] for name in env.body_names)
        np.testing.assert_allclose(reward, terms, rtol=1e-6, atol=1e-9)
        assert not terminated.any()
        assert info["grip_error"].max() < 2e-3
        assert (reward <= env.max_step_reward + 1e-6).all()
    assert truncated.all() and "final_obs" in info
    with pytest.raises(ValueError, match="pose"):
        env.reset(options={"pose": 9})


def test_handstand_starts(bar_env):
    """``top_start_fraction``: that share of the random starts is the handstand (pose 8) at rest, the reward's
    maximum; the pose option overrides it (and can ask for pose 8), evaluation leaves it out."""
    from taichi_swim.train.evaluation import evaluation_env_kwargs
    env, config = bar_env, bar_env.config
    try:
        env.config = dataclasses.replace(config, top_start_fraction=1.0)
        env.reset(seed=2)
        assert env.episode_pose.tolist() == [8]
        np.testing.assert_allclose(env.state.q.numpy()[0], load_poses()["handstand_q"], atol=1e-6)
        _, reward, _, _, _ = env.step(np.zeros((1, env.nj)))
        assert reward[0] == pytest.approx(env.max_step_reward, rel=2e-3)
        env.reset(seed=2, options={"pose": 3})
        assert env.episode_pose.tolist() == [3]
        env.config = config
        env.reset(seed=2, options={"pose": 8})
        np.testing.assert_allclose(env.state.q.numpy()[0], load_poses()["handstand_q"], atol=1e-6)
        env.config = dataclasses.replace(config, top_start_fraction=0.5)
        poses = []
        for seed in range(40):
            env.reset(seed=seed)
            poses += env.episode_pose.tolist()
        assert 10 <= poses.count(8) <= 30 and len(set(poses) - {8}) >= 5
    finally:
        env.config = config
    with pytest.raises(ValueError, match="top_start_fraction"):
        BarConfig(top_start_fraction=1.5).validate()
    assert evaluation_env_kwargs({"top_start_fraction": 0.3, "arm_gear": 75.0}) == {"arm_gear": 75.0}


def test_bar_options_and_resume_through_the_cli(bar_env, tmp_path):
    """The CLI checks the bar's env options against the bar's config (the pool's are refused, and the reverse),
    knows its sizes without building it, and resumes a bar run."""
    import csv
    import json

    from taichi_swim.envs.make import check_env_kwargs, space_sizes
    from taichi_swim.train.run import main
    bar = "taichi_swim/HumanoidBar-v0"
    assert space_sizes(bar, {"random_start": False, "top_start_fraction": 0.5}) == (bar_env.obs_dim, bar_env.nj)
    with pytest.raises(ValueError, match="unknown option 'water'"):
        check_env_kwargs(bar, {"water": "grid"})
    with pytest.raises(ValueError, match="unknown option 'top_start_fraction'"):
        check_env_kwargs("taichi_swim/HumanoidFloat-v0", {"top_start_fraction": 0.5})
    out = tmp_path / "run"
    argv = ["--env-name", bar, "--algo", "ddpg", "--num-envs", "1", "--env-workers", "1", "--env-options",
            json.dumps({"episode_length": 40, "top_start_fraction": 0.5}), "--ddpg.learning-starts", "40",
            "--ddpg.batch-size", "16", "--ddpg.iteration-steps", "40", "--hidden-sizes", "16", "--eval-episodes", "0",
            "--save-dir", str(out), "--no-progress", "--no-tensorboard"]
    assert main(argv + ["--num-env-steps", "80"]) == 0
    assert main(["--resume", "--save-dir", str(out), "--num-env-steps", "160", "--no-progress"]) == 0
    with open(out / "progress.csv", newline="") as f:
        assert int(list(csv.DictReader(f))[-1]["env_steps"]) >= 160


def test_nan_action_and_blow_up_reset(bar_env):
    env = bar_env
    env.reset(seed=1)
    bad = np.zeros((1, env.nj))
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        env.step(bad)
    env.state.qd[0, 8] = 1e6                       # blow the env up
    obs, reward, terminated, _, info = env.step(np.zeros((1, env.nj)))
    assert terminated.tolist() == [True] and info["blown_up"][0]
    assert np.isfinite(obs).all() and reward[0] == 0
    np.testing.assert_allclose(env.state.qd.numpy()[0, :6], 0.0)      # reset to a start pose at rest


def test_reward_gradient_through_the_grips_matches_finite_differences(bar_env):
    """The reward summed over 16 control steps (float64), through diff_step and the grips' loop closure: its
    gradient w.r.t. the action sequence matches central finite differences along random directions."""
    env = bar_env
    rng = np.random.default_rng(5)
    actions = torch.tensor(rng.uniform(-0.5, 0.5, (16, 1, env.nj)))

    def loss(actions):
        env.diff_reset(seed=2, options={"pose": 2})
        total = 0.0
        for a in actions:
            _, reward, _, _, _ = env.diff_step(a, dtype=torch.float64)
            total = total + reward.sum()
        return total
    check_directional(loss, [actions], ["total_reward"], rng)


def test_diff_state_restarts_a_rollout(bar_env):
    """Assigning a saved ``diff_state`` goes on from it: the same actions give the same rewards again (what
    ``bench_bar_mpc.py`` plans with); a state of another shape is refused by name."""
    env = bar_env
    rng = np.random.default_rng(7)
    actions = torch.tensor(rng.uniform(-1, 1, (6, 1, env.nj)), dtype=torch.float32)
    env.diff_reset(seed=4, options={"pose": 5})
    saved = env.diff_state.detach()
    first = [env.diff_step(a)[1] for a in actions]
    env.diff_state = saved.clone()
    again = [env.diff_step(a)[1] for a in actions]
    np.testing.assert_array_equal(torch.stack(first).detach().numpy(), torch.stack(again).detach().numpy())
    assert float(torch.stack(first).std()) > 0.01                  # the steps moved the body
    wrong = dataclasses.replace(saved, q=torch.cat([saved.q, saved.q]))
    with pytest.raises(ValueError, match="State.q has shape"):
        env.diff_state = wrong


def test_render_frame_shows_body_and_bar(bar_env):
    """The offscreen frame (side-on to the bar) changes when the bar or the body is left out of the scene."""
    import dataclasses as dc

    from taichi_swim.render.renderer import Renderer
    env = bar_env
    env.reset(seed=0, options={"pose": 2})
    frame = env.render_frame(0, 160, 120)
    assert frame.shape == (120, 160, 3) and frame.dtype == np.uint8
    scene = env.scene(0)
    camera = env.camera()
    renderer = Renderer(160, 120)
    no_bar = renderer.render(dc.replace(scene, bar_height=None), camera)
    no_body = renderer.render(dc.replace(scene, centers=scene.centers + np.array([0.0, 0.0, 50.0])), camera)
    assert (np.abs(frame.astype(int) - no_bar).sum(axis=2) > 30).sum() >= 4       # the bar's pixels
    assert (np.abs(frame.astype(int) - no_body).sum(axis=2) > 30).sum() >= 200    # the body's pixels


@pytest.mark.parametrize("algo", ["ddpg", "a2c"])
def test_the_thesis_trainers_run_on_the_bar(algo):
    """DDPG and A2C (Stable-Baselines3 through the VecEnv adapter) train on the bar env: 300 env steps of 50-step
    episodes, finished episodes with finite returns no better than the maximum per-step reward allows, finite
    weights."""
    from taichi_swim.envs.make import make_env
    from taichi_swim.train.a2c import A2C, A2CConfig
    from taichi_swim.train.ddpg import DDPG, DDPGConfig
    env = make_env("taichi_swim/HumanoidBar-v0", 2, {"episode_length": 50})
    try:
        if algo == "ddpg":
            trainer = DDPG(env, DDPGConfig(num_envs=2, num_env_steps=300, learning_starts=100, batch_size=16,
                                           iteration_steps=100, hidden_sizes=(16,), activation="relu"))
        else:
            trainer = A2C(env, A2CConfig(num_envs=2, num_env_steps=300, iteration_steps=100, hidden_sizes=(16, 16)))
        returns = []
        trainer.learn(lambda _trainer, metrics: returns.extend(metrics["episode_returns"]))
        assert trainer.global_step >= 300 and len(returns) >= 4
        assert np.isfinite(returns).all() and max(returns) <= 50 * env.unwrapped.max_step_reward
        assert all(bool(torch.isfinite(p).all()) for p in trainer.actor.parameters())
    finally:
        env.close()


def test_balance_controller_holds_the_handstand_that_falls_without_it():
    """The LQR of ``envs.bar_balance``: its handstand is an equilibrium (COM above the bar, hands at the grips, the
    holding torques within the motors' range), its linear model predicts a nonlinear control step from a small
    offset on the grips' manifold, and its feedback holds a slowly turning handstand for 3 s where the holding
    torques alone let it fall."""
    from taichi_swim.envs.bar import BarVectorEnv, com_angle
    from taichi_swim.envs.bar_balance import BalanceController, _grip_points, _Stepper, from_tangent
    from taichi_swim.kernels.state import place

    c = BalanceController()
    env = BarVectorEnv(2, random_start=False)
    try:
        angle, _ = com_angle(env.model_spec, c.q0, env.bar_centre.numpy())
        assert abs(abs(angle) - np.pi) < 1e-9
        assert np.abs(_grip_points(env, c.q0) - env.grip_anchor.numpy().ravel()).max() < 1e-6
        assert c.residual < 1e-6 and np.abs(c.a0).max() < 1 and c.equilibrium_reward > 0.99 * env.max_step_reward

        rng = np.random.default_rng(0)
        k = c.basis.shape[1]
        z, da = 1e-4 * rng.standard_normal(2 * k), 1e-3 * rng.standard_normal(env.nj)
        x = np.concatenate([c.basis @ z[:k], c.basis @ z[k:]])[None]
        stepper = _Stepper(BarConfig(), 1)
        try:
            nxt = c.reduced(*stepper(*from_tangent(x, c.q0), (c.a0 + da)[None]))[0]
        finally:
            stepper.close()
        predicted = c.A @ z + c.B @ da
        assert np.linalg.norm(nxt - predicted) < 1e-2 * np.linalg.norm(predicted)

        # both envs turning about the bar at 0.01 rad/s: env 0 under the feedback, env 1 under the holding torques
        env.reset(seed=0, options={"pose": 8})
        q, qd = c.turning([0.01, 0.01])
        env.state.q[:] = torch.as_tensor(q)
        env.state.qd[:] = torch.as_tensor(qd)
        place(env.sim, env.state)
        # the turn is rigid: every body point moves as omega x (point - bar centre)
        omega = np.array([0.0, 0.01, 0.0])
        assert np.allclose(qd[0, :3], np.cross(omega, c.q0[:3] - env.bar_centre.numpy()), atol=1e-15)
        assert np.allclose(_quat_mat(c.q0[3:7]) @ qd[0, 3:6], omega, atol=1e-15)
        start_value = c.value(env.state.q.numpy()[:1], env.state.qd.numpy()[:1])[0]
        lowest = np.full(2, np.inf)
        for _ in range(200):
            actions = np.stack([c(env.state.q.numpy()[:1], env.state.qd.numpy()[:1])[0], c.a0])
            _, reward, terminated, _, info = env.step(actions)
            assert not terminated.any()
            lowest = np.minimum(lowest, reward / env.max_step_reward)
        assert lowest[0] > 0.97 and lowest[1] < 0.5
        assert c.value(env.state.q.numpy()[:1], env.state.qd.numpy()[:1])[0] < 0.1 * start_value
    finally:
        env.close()
