"""URDF loader and MJCF export: the humanoid's reference figures, mass properties, folding, errors, MuJoCo."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from taichi_swim.model.spec import (GEOM_BOX, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_MESH, GEOM_SPHERE, PRISMATIC,
                                    REVOLUTE, ROOT_FIXED, ROOT_FREE)
from taichi_swim.model.urdf import URDFError, box_inertia, humanoid_spec, load_urdf

TABLE_DOFS = ["abdomen_z", "abdomen_y", "abdomen_x", "right_hip_x", "right_hip_z", "right_hip_y", "right_knee",
              "right_ankle_y", "right_ankle_x", "left_hip_x", "left_hip_z", "left_hip_y", "left_knee",
              "left_ankle_y", "left_ankle_x", "right_shoulder1", "right_shoulder2", "right_elbow", "right_wrist",
              "left_shoulder1", "left_shoulder2", "left_elbow", "left_wrist"]
TABLE_MASS = {"lwaist": 2.592, "pelvis": 6.048, "right_thigh": 4.896, "left_thigh": 4.896, "right_shin": 2.5,
              "left_shin": 2.5, "right_foot": 1.75, "left_foot": 1.75, "right_upper_arm": 1.92,
              "left_upper_arm": 1.92, "right_lower_arm": 0.864, "left_lower_arm": 0.864, "right_hand": 1.44,
              "left_hand": 1.44, "torso": 7.68 + 2.352}


def _robot(body: str, name: str = "t") -> str:
    return f'<?xml version="1.0"?>\n<robot name="{name}">\n{body}\n</robot>'


def _link(name: str, *geoms: str) -> str:
    cols = "".join(f"<collision>{g}</collision>" for g in geoms)
    return f'<link name="{name}">{cols}</link>'


def _box(size, xyz=(0, 0, 0), rpy=(0, 0, 0)) -> str:
    f = lambda v: " ".join(map(str, v))
    return f'<origin xyz="{f(xyz)}" rpy="{f(rpy)}"/><geometry><box size="{f(size)}"/></geometry>'


def _joint(name, parent, child, jtype="revolute", xyz=(0, 0, 0), rpy=(0, 0, 0), axis=(0, 0, 1), limit=True):
    f = lambda v: " ".join(map(str, v))
    lim = '<limit lower="-1" upper="1" effort="10" velocity="5"/>' if limit else ""
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{f(xyz)}" rpy="{f(rpy)}"/><axis xyz="{f(axis)}"/>{lim}</joint>')


def _rot(axis, angle) -> np.ndarray:
    return trimesh.transformations.rotation_matrix(angle, axis)[:3, :3]


def _world_poses(spec, q) -> list[np.ndarray]:
    """(nb) 4x4 world poses of the spec's body frames for joint coordinates q (revolute only, root at rest)."""
    poses = [np.eye(4)]
    poses[0][:3, :3], poses[0][:3, 3] = spec.root_rot, spec.root_pos
    for i in range(1, spec.num_bodies):
        T = np.eye(4)
        T[:3, :3] = spec.joint_rot[i] @ _rot(spec.joint_axis[i], q[i - 1])
        T[:3, 3] = spec.joint_pos[i]
        poses.append(poses[spec.parent[i]] @ T)
    return poses


# ------------------------------------------------------------------------------------------------ humanoid


@pytest.fixture(scope="module")
def humanoid():
    return humanoid_spec()


def test_humanoid_structure(humanoid):
    s = humanoid
    s.validate()
    assert s.num_bodies == 24 and s.num_dofs == 23 and s.floating
    assert s.dof_names == TABLE_DOFS
    assert s.body_names[0] == "torso" and s.joint_names[0] == ""
    assert np.all(s.joint_type[1:] == REVOLUTE) and s.joint_type[0] == ROOT_FREE
    depth = dict(zip(s.body_names, s.depth()))
    assert depth["right_foot"] == depth["left_foot"] == 9 == s.depth().max()
    assert depth["right_hand"] == depth["left_hand"] == 4
    assert s.body_names[s.dof_names.index("right_ankle_x") + 1] == "right_foot"


def test_humanoid_masses(humanoid):
    s = humanoid
    assert s.total_mass() == pytest.approx(45.41, abs=0.01)
    masses = dict(zip(s.body_names, s.body_mass))
    for name, mass in TABLE_MASS.items():
        assert masses[name] == pytest.approx(mass, rel=1e-9), name
    massless = [n for n in s.body_names if n not in TABLE_MASS]
    assert len(massless) == 9 and all(n.endswith("_link") and masses[n] == 0 for n in massless)
    head = s.geom_names.index("head")
    assert s.geom_body[head] == 0 and np.allclose(s.geom_pos[head], [0, 0, 0.19])
    assert np.allclose(s.geom_half[head], [0.06, 0.07, 0.07]) and s.geom_type[head] == GEOM_BOX
    # torso + head: com on z between the two box centres, weighted by mass
    assert s.body_com[0] == pytest.approx([0, 0, 0.19 * 2.352 / 10.032])
    foot = s.geom_names.index("left_foot")
    assert np.allclose(s.geom_pos[foot], [0.035, -0.01, 0])
    lwaist = s.body_names.index("lwaist")
    assert np.allclose(s.body_inertia[lwaist], box_inertia(2.592, (0.12, 0.18, 0.12)))
    assert humanoid_spec(mass_scale=1.05).total_mass() == pytest.approx(1.05 * s.total_mass())
    assert humanoid_spec(density=500.0).total_mass() == pytest.approx(0.5 * s.total_mass())


def test_humanoid_joints(humanoid):
    s = humanoid
    j = {n: i + 1 for i, n in enumerate(s.dof_names)}
    assert np.allclose(np.linalg.norm(s.joint_axis[1:], axis=1), 1)
    assert np.allclose(s.joint_axis[j["right_ankle_x"]], np.array([1, 0, 0.5]) / np.sqrt(1.25))
    assert np.allclose(s.joint_axis[j["left_ankle_x"]], -np.array([1, 0, 0.5]) / np.sqrt(1.25))
    assert np.allclose(s.joint_axis[j["left_hip_z"]], [0, 0, -1])
    i = j["abdomen_z"]
    assert np.allclose(s.joint_pos[i], [-0.01026, 0, -0.125]) and np.allclose(s.joint_rot[i], _rot([0, 1, 0], -0.004))
    assert np.allclose(s.joint_pos[j["right_knee"]], [0, 0.01, -0.383])
    for name, lo, hi, tau in [("right_knee", 0, 2.8, 250), ("right_ankle_y", -1.0472, 1.5772, 250),
                              ("left_shoulder1", -2.57, 3.14, 150), ("left_shoulder2", -3.14, 2.57, 150),
                              ("right_wrist", -1.0472, 1.0472, 80), ("abdomen_y", -1.0472, 1.0472, 200)]:
        k = j[name]
        assert (s.joint_lower[k], s.joint_upper[k], s.joint_max_torque[k]) == pytest.approx((lo, hi, tau)), name
    assert np.allclose(s.joint_damping[1:], 1.0) and np.allclose(s.joint_friction[1:], 0.001)


# ------------------------------------------------------------------------------------------------ mass properties


def test_box_inertia_matches_formula():
    a, b, c = 0.3, 0.2, 0.1
    s = load_urdf(_robot(_link("b", _box((a, b, c), rpy=(0, 0, np.pi / 2)))), density=800.0)
    m = 800.0 * a * b * c
    assert s.body_mass[0] == pytest.approx(m)
    # the box is turned 90 deg about z: its x extent lies along the link's y
    assert np.allclose(s.body_inertia[0], np.diag([m * (a * a + c * c), m * (b * b + c * c), m * (a * a + b * b)]) / 12)
    assert s.geom_volume[0] == pytest.approx(a * b * c)


def test_two_box_link_parallel_axis():
    s = load_urdf(_robot(_link("b", _box((0.1, 0.1, 0.1), xyz=(0, 0, 0.5)), _box((0.2, 0.1, 0.1), xyz=(0, 0, -0.5)))))
    m1, m2 = 1.0, 2.0
    com_z = (0.5 * m1 - 0.5 * m2) / 3
    assert s.body_mass[0] == pytest.approx(3.0) and np.allclose(s.body_com[0], [0, 0, com_z])
    d1, d2 = 0.5 - com_z, -0.5 - com_z
    shift = np.diag([1.0, 1.0, 0.0])  # offsets along z add m d^2 to Ixx and Iyy
    expected = (box_inertia(m1, (0.1, 0.1, 0.1)) + box_inertia(m2, (0.2, 0.1, 0.1))
                + (m1 * d1 ** 2 + m2 * d2 ** 2) * shift)
    assert np.allclose(s.body_inertia[0], expected)


def test_primitive_volumes_and_inertias():
    r, h = 0.1, 0.3
    geoms = [f'<geometry><sphere radius="{r}"/></geometry>',
             f'<origin xyz="1 0 0"/><geometry><cylinder radius="{r}" length="{h}"/></geometry>',
             f'<origin xyz="2 0 0"/><geometry><capsule radius="{r}" length="{h}"/></geometry>']
    s = load_urdf(_robot(_link("p", *geoms)), density=1.0)
    assert list(s.geom_type) == [GEOM_SPHERE, GEOM_CYLINDER, GEOM_CAPSULE]
    assert s.geom_volume == pytest.approx([4 / 3 * np.pi * r ** 3, np.pi * r * r * h,
                                           np.pi * r * r * h + 4 / 3 * np.pi * r ** 3])
    assert np.allclose(s.geom_half, [[r, r, r], [r, r, h / 2], [r, r, h / 2 + r]])
    # capsule inertia against a finely tessellated trimesh capsule (height = cylindrical part)
    cap = load_urdf(_robot(_link("c", geoms[2].replace('xyz="2 0 0"', 'xyz="0 0 0"'))), density=1.0)
    mesh = trimesh.creation.capsule(height=h, radius=r, count=[128, 128])
    assert np.allclose(cap.body_inertia[0], mesh.moment_inertia, rtol=5e-3)
    cyl = load_urdf(_robot(_link("c", geoms[1])), density=1.0)
    m = np.pi * r * r * h
    assert np.allclose(np.diag(cyl.body_inertia[0]), [m * (3 * r * r + h * h) / 12] * 2 + [m * r * r / 2])


def test_mesh_geom(tmp_path):
    size = np.array([0.2, 0.4, 0.1])
    box = trimesh.creation.box(extents=size)
    (tmp_path / "meshes").mkdir()
    box.export(tmp_path / "meshes" / "box.obj")
    urdf = _robot(_link("m", '<origin xyz="0 0 1"/><geometry><mesh filename="meshes/box.obj" scale="2 1 1"/>'
                              '</geometry>'))
    path = tmp_path / "m.urdf"
    path.write_text(urdf)
    s = load_urdf(path, density=1000.0)
    scaled = size * [2, 1, 1]
    assert s.geom_type[0] == GEOM_MESH and s.geom_volume[0] == pytest.approx(np.prod(scaled))
    assert s.body_mass[0] == pytest.approx(1000 * np.prod(scaled))
    assert np.allclose(s.body_com[0], [0, 0, 1]) and np.allclose(s.geom_pos[0], [0, 0, 1])
    assert np.allclose(s.body_inertia[0], box_inertia(s.body_mass[0], scaled))
    half_world = np.abs(s.geom_rot[0]) @ s.geom_half[0]  # oriented bounding box, whatever its axis order
    assert np.allclose(half_world, scaled / 2)


# ------------------------------------------------------------------------------------------------ tree building


def _folded_urdf() -> str:
    return _robot("\n".join([
        _link("base", _box((0.1, 0.1, 0.1))), _link("link1", _box((0.2, 0.2, 0.2))),
        _link("link2", _box((0.1, 0.1, 0.1), xyz=(0.2, 0, 0))), _link("link3", _box((0.1, 0.1, 0.1))),
        _joint("j1", "base", "link1", xyz=(1, 0, 0)),
        _joint("weld", "link1", "link2", jtype="fixed", xyz=(0.5, 0, 0), rpy=(0, 0, np.pi / 2)),
        _joint("j2", "link2", "link3", xyz=(0, 0.3, 0), axis=(1, 0, 0))]))


def test_fixed_joint_folding_keeps_world_positions():
    s = load_urdf(_folded_urdf())
    assert s.body_names == ["base", "link1", "link3"] and s.dof_names == ["j1", "j2"]
    assert list(s.parent) == [-1, 0, 1] and s.geom_names == ["base", "link1", "link2", "link3"]
    assert s.body_mass[1] == pytest.approx(8.0 + 1.0)
    assert np.allclose(s.geom_pos[2], [0.5, 0.2, 0]) and np.allclose(s.geom_rot[2], _rot([0, 0, 1], np.pi / 2))
    assert np.allclose(s.joint_pos[2], [0.2, 0, 0]) and np.allclose(s.joint_rot[2], _rot([0, 0, 1], np.pi / 2))
    theta = 0.7
    poses = _world_poses(s, [theta, 0.0])
    link2_geom = poses[1][:3, :3] @ s.geom_pos[2] + poses[1][:3, 3]
    assert np.allclose(link2_geom, np.array([1, 0, 0]) + _rot([0, 0, 1], theta) @ [0.5, 0.2, 0])
    # j2's axis (x of link2) is link1's y
    assert np.allclose(poses[2][:3, :3] @ s.joint_axis[2], _rot([0, 0, 1], theta) @ [0, 1, 0])


def test_origin_rpy_convention():
    urdf = _robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1)))
                  + _joint("j", "a", "b", xyz=(1, 2, 3), rpy=(0.3, 0.2, 0.1), axis=(0, 3, 4)))
    s = load_urdf(urdf)
    assert np.allclose(s.joint_rot[1], _rot([0, 0, 1], 0.1) @ _rot([0, 1, 0], 0.2) @ _rot([1, 0, 0], 0.3))
    assert np.allclose(s.joint_pos[1], [1, 2, 3]) and np.allclose(s.joint_axis[1], [0, 0.6, 0.8])


def test_fixed_base_and_world_link():
    s = load_urdf(_folded_urdf(), floating=False)
    assert s.joint_type[0] == ROOT_FIXED and not s.floating
    world = _robot("\n".join([
        '<link name="world"/>', _link("base", _box((0.1, 0.1, 0.1))), _link("arm", _box((0.1, 0.1, 0.5))),
        _joint("mount", "world", "base", jtype="fixed", xyz=(0, 0, 2)), _joint("shoulder", "base", "arm")]))
    w = load_urdf(world, floating=True)
    assert w.joint_type[0] == ROOT_FIXED and w.body_names == ["base", "arm"] and np.allclose(w.root_pos, [0, 0, 2])


def test_continuous_prismatic_and_order():
    urdf = _robot("\n".join([
        _link("a", _box((0.1, 0.1, 0.1))), _link("b", _box((0.1, 0.1, 0.1))), _link("c", _box((0.1, 0.1, 0.1))),
        _link("d", _box((0.1, 0.1, 0.1))),
        _joint("jd", "c", "d", jtype="prismatic", axis=(0, 2, 0)),  # listed before its parent's joint
        _joint("jb", "a", "b", jtype="continuous", limit=False),
        _joint("jc", "a", "c", axis=(0, 1, 0))]))
    s = load_urdf(urdf)
    assert s.dof_names == ["jb", "jc", "jd"] and list(s.parent) == [-1, 0, 0, 2]
    assert s.joint_type[3] == PRISMATIC and np.allclose(s.joint_axis[3], [0, 1, 0])
    assert s.joint_lower[1] == -np.inf and s.joint_upper[1] == np.inf and s.joint_max_torque[1] == np.inf
    assert (s.joint_lower[3], s.joint_upper[3], s.joint_max_torque[3]) == (-1, 1, 10)


# ------------------------------------------------------------------------------------------------ errors


@pytest.mark.parametrize("urdf, match", [
    ('<robot name="x"><link name="a"></robot>', "not well-formed"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + _joint("slider2d", "a", "b", "planar")),
     "slider2d.*planar"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + _joint("twist", "a", "b", "screw")),
     "twist.*unknown joint type 'screw'"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + _joint("free", "a", "b", "floating")),
     "free.*floating"),
    (_robot(_link("a", _box((1, 1, 1))) + _joint("elbow", "a", "forearm")), "elbow.*'forearm' is not defined"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + '<joint name="j" type="revolute">'
            '<parent link="a"/><child link="b"/><limit lower="0" upper="1" velocity="1"/></joint>'),
     "joint 'j'.*'effort'"),
    (_robot(_link("flat", _box((1, 0, 1)))), "flat.*box.*positive"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1)))), "multiple root links"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + _link("c", _box((1, 1, 1)))
            + _joint("j1", "a", "b") + _joint("j2", "b", "c") + _joint("j3", "c", "b")), "j3.*loop"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + _joint("bad_axis", "a", "b", axis=(0, 0, 0))),
     "bad_axis.*zero length"),
    (_robot(_link("a", _box((1, 1, 1))) + _link("ghost") + _joint("j", "a", "ghost")), "ghost.*massless"),
    (_robot(_link("a", '<geometry><mesh filename="nowhere/missing.stl"/></geometry>')), "'a'.*missing.stl"),
])
def test_errors_name_the_culprit(urdf, match):
    with pytest.raises(URDFError, match=match):
        load_urdf(urdf)


def test_massless_intermediate_with_massive_child_is_fine():
    urdf = _robot(_link("a", _box((1, 1, 1))) + '<link name="mid"/>' + _link("b", _box((1, 1, 1)))
                  + _joint("j1", "a", "mid") + _joint("j2", "mid", "b", axis=(0, 1, 0)))
    assert list(load_urdf(urdf).body_mass) == pytest.approx([1000.0, 0.0, 1000.0])


# ------------------------------------------------------------------------------------------------ MuJoCo


mujoco = pytest.importorskip("mujoco")
from taichi_swim.model.mjcf import mujoco_qpos_qvel_maps, spec_to_mujoco_model  # noqa: E402


def _random_state(model, data, rng):
    data.qpos[7:] = rng.uniform(-0.5, 0.5, model.nq - 7)
    data.qpos[3:7] = [0.9, 0.1, 0.3, 0.2] / np.linalg.norm([0.9, 0.1, 0.3, 0.2])
    data.qvel[:] = rng.normal(size=model.nv)
    data.qfrc_applied[:] = 5 * rng.normal(size=model.nv)


def test_mjcf_humanoid_loads_with_same_mass_and_sizes(humanoid):
    model = spec_to_mujoco_model(humanoid)
    assert model.nq == 7 + 23 and model.nv == 6 + 23
    assert model.body_mass.sum() == pytest.approx(humanoid.total_mass(), abs=1e-6)
    maps = mujoco_qpos_qvel_maps(humanoid)
    for i, name in enumerate(humanoid.dof_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        assert model.jnt_qposadr[jid] == maps.qpos[i] and model.jnt_dofadr[jid] == maps.qvel[i]
        assert mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, maps.body[i + 1]) == humanoid.body_names[i + 1]
    # zero-position foot location agrees with the spec's kinematics
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    foot = humanoid.body_names.index("right_foot")
    assert np.allclose(data.xpos[maps.body[foot]], _world_poses(humanoid, np.zeros(23))[foot][:3, 3])


def test_mjcf_massless_stand_in_changes_accelerations_negligibly(humanoid):
    acc = []
    for eps in (1e-9, 1e-10):  # the error is linear in the stand-in mass: the difference estimates it
        model = spec_to_mujoco_model(humanoid, massless_mass=eps)
        data = mujoco.MjData(model)
        _random_state(model, data, np.random.default_rng(1))
        mujoco.mj_forward(model, data)
        acc.append(data.qacc.copy())
    assert np.abs(acc[0] - acc[1]).max() < 1e-6 * np.abs(acc[1]).max()


def test_mjcf_maps_follow_mujoco_body_order():
    urdf = _robot("\n".join([_link(n, _box((0.1, 0.1, 0.1))) for n in "abcd"] + [
        _joint("jb", "a", "b"), _joint("jc", "a", "c"), _joint("jd", "b", "d", jtype="prismatic")]))
    spec = load_urdf(urdf, floating=False)  # spec order a b c d; MuJoCo nesting order a b d c
    model = spec_to_mujoco_model(spec, limits=True)
    maps = mujoco_qpos_qvel_maps(spec)
    assert list(maps.qpos) == [0, 2, 1]
    for i, name in enumerate(spec.dof_names):
        assert model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)] == maps.qpos[i]
    assert model.jnt_type[maps.qpos[2]] == mujoco.mjtJoint.mjJNT_SLIDE
    assert np.allclose(model.jnt_range[0], [-1, 1]) and model.jnt_limited.all()


def test_mjcf_pendulum_mass_matrix_matches_analytic():
    l1, l2, w = 0.6, 0.4, 0.05
    urdf = _robot("\n".join([
        '<link name="world"/>', _link("l1", _box((w, w, l1), xyz=(0, 0, -l1 / 2))),
        _link("l2", _box((w, w, l2), xyz=(0, 0, -l2 / 2))),
        _joint("q1", "world", "l1", axis=(0, 1, 0)), _joint("q2", "l1", "l2", xyz=(0, 0, -l1), axis=(0, 1, 0))]))
    spec = load_urdf(urdf)
    assert spec.joint_type[0] == ROOT_FIXED and spec.num_dofs == 2
    model = spec_to_mujoco_model(spec)
    assert model.nq == model.nv == 2
    data = mujoco.MjData(model)
    data.qpos[:] = [0.4, 0.9]
    mujoco.mj_forward(model, data)
    M = np.zeros((2, 2))
    if hasattr(data, "qM"):  # MuJoCo 3.x signature
        mujoco.mj_fullM(model, M, data.qM)
    else:  # MuJoCo >= 4
        mujoco.mj_fullM(model, data, M)
    m1, m2 = 1000 * w * w * l1, 1000 * w * w * l2
    I1, I2 = m1 * (w * w + l1 * l1) / 12, m2 * (w * w + l2 * l2) / 12
    c1, c2, c = l1 / 2, l2 / 2, np.cos(0.9)
    m12 = I2 + m2 * (c2 * c2 + l1 * c2 * c)
    expected = np.array([[I1 + m1 * c1 * c1 + I2 + m2 * (l1 * l1 + c2 * c2 + 2 * l1 * c2 * c), m12],
                         [m12, I2 + m2 * c2 * c2]])
    assert np.allclose(M, expected, rtol=1e-10)


# ------------------------------------------------------------------------------------------------ untrusted files


def _mesh_robot(filename: str) -> str:
    return _robot(_link("hull", f'<geometry><mesh filename="{filename}"/></geometry>'))


def test_mesh_paths_outside_the_models_directory_are_refused_unless_a_root_allows_them(tmp_path):
    model, outside = tmp_path / "model", tmp_path / "outside"
    (model / "meshes").mkdir(parents=True)
    outside.mkdir()
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(outside / "secret.obj")
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(model / "meshes" / "ok.obj")
    (model / "meshes" / "link.obj").symlink_to(outside / "secret.obj")
    for filename in ("../outside/secret.obj", str(outside / "secret.obj"), f"file://{outside / 'secret.obj'}",
                     "package://pkg/../outside/secret.obj", "meshes/../../outside/secret.obj", "meshes/link.obj"):
        path = model / "m.urdf"
        path.write_text(_mesh_robot(filename))
        with pytest.raises(URDFError, match="'hull'.*lies outside the model's directory"):
            load_urdf(path)
        assert load_urdf(path, mesh_root=tmp_path).body_mass[0] == pytest.approx(1000 * 0.1 * 0.2 * 0.3)
    path.write_text(_mesh_robot("meshes/ok.obj"))
    assert load_urdf(path).body_mass[0] == pytest.approx(6.0)


@pytest.mark.parametrize("attrs, match", [
    ('<limit lower="-1" upper="1" effort="-10" velocity="5"/>', "'j'.*effort=-10 must be >= 0"),
    ('<limit lower="-1" upper="1" effort="10" velocity="-5"/>', "'j'.*velocity=-5 must be >= 0"),
    ('<limit lower="-1" upper="1" effort="10" velocity="5"/><dynamics damping="-0.1"/>', "'j'.*damping=-0.1"),
    ('<limit lower="-1" upper="1" effort="10" velocity="5"/><dynamics friction="-2"/>', "'j'.*friction=-2"),
])
def test_negative_effort_velocity_damping_or_friction_is_refused(attrs, match):
    urdf = _robot(_link("a", _box((1, 1, 1))) + _link("b", _box((1, 1, 1))) + '<joint name="j" type="revolute">'
                  f'<parent link="a"/><child link="b"/>{attrs}</joint>')
    with pytest.raises(URDFError, match=match):
        load_urdf(urdf)


def test_degenerate_and_nan_meshes_raise_urdf_errors_naming_the_link(tmp_path):
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3\nf 2 4 3\n")
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv nan 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    for name, match in (("flat.obj", "'hull'.*flat.obj"), ("nan.obj", "'hull'.*nan.obj")):
        path = tmp_path / "m.urdf"
        path.write_text(_mesh_robot(name))
        with pytest.raises(URDFError, match=match):
            load_urdf(path)


def test_size_and_link_count_are_bounded_and_a_tiny_link_warns(tmp_path, monkeypatch):
    import taichi_swim.model.urdf as urdf_module

    chain = _robot("".join(_link(f"l{i}", _box((0.1, 0.1, 0.1))) for i in range(5))
                   + "".join(_joint(f"j{i}", f"l{i}", f"l{i + 1}") for i in range(4)))
    assert load_urdf(chain).num_dofs == 4
    monkeypatch.setattr(urdf_module, "MAX_LINKS", 4)
    with pytest.raises(URDFError, match="5 links, more than the 4 allowed"):
        load_urdf(chain)
    monkeypatch.setattr(urdf_module, "MAX_URDF_BYTES", 100)
    path = tmp_path / "big.urdf"
    path.write_text(chain)
    with pytest.raises(URDFError, match="more than the 100 allowed"):
        load_urdf(path)
    monkeypatch.undo()
    tiny = _robot(_link("a", _box((0.2, 0.2, 0.2))) + _link("speck", _box((1e-5, 1e-5, 1e-5)))
                  + _joint("j", "a", "speck"))
    with pytest.warns(UserWarning, match="'speck' weighs .* less than 1e-06 times its parent 'a'"):
        load_urdf(tiny)
