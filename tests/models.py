"""Small hand-built models (ModelSpec) for physics tests, and a control step by either fast path."""
import numpy as np

from taichi_swim.model.spec import GEOM_BOX, REVOLUTE, ROOT_FIXED, ROOT_FREE, ModelSpec


def box_inertia(mass, size):
    x, y, z = size
    return mass / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])


def chain_spec(links, floating=False, axis=(0, 1, 0), root_pos=(0, 0, 0), root_box=None, damping=0.0):
    """A chain of revolute links hanging along -z from the root.

    links: list of (mass, length, box_width) for each moving link; joint i sits at the end of link i-1.
    Each link's COM is at -length/2 along z of its frame... except point masses (width 0) at -length.
    """
    nb = len(links) + 1
    parent = np.arange(-1, nb - 1)
    jtype = np.array([ROOT_FREE if floating else ROOT_FIXED] + [REVOLUTE] * len(links))
    jpos = np.zeros((nb, 3))
    mass, com, inertia = np.zeros(nb), np.zeros((nb, 3)), np.zeros((nb, 3, 3))
    geom_body, geom_pos, geom_half, geom_vol = [], [], [], []
    if root_box is not None:
        rm, rs = root_box
        mass[0], inertia[0] = rm, box_inertia(rm, rs)
        geom_body.append(0); geom_pos.append(np.zeros(3)); geom_half.append(np.array(rs) / 2); geom_vol.append(np.prod(rs))
    prev_len = 0.0
    for i, (m, length, width) in enumerate(links, start=1):
        jpos[i] = (0, 0, -prev_len)
        mass[i] = m
        if width == 0:
            com[i] = (0, 0, -length)
        else:
            com[i] = (0, 0, -length / 2)
            size = (width, width, length)
            inertia[i] = box_inertia(m, size)
            geom_body.append(i); geom_pos.append(com[i].copy()); geom_half.append(np.array(size) / 2); geom_vol.append(np.prod(size))
        prev_len = length
    ng = len(geom_body)
    ax = np.tile(np.asarray(axis, float) / np.linalg.norm(axis), (nb, 1))
    return ModelSpec(
        name="chain", body_names=[f"b{i}" for i in range(nb)], joint_names=[""] + [f"j{i}" for i in range(1, nb)],
        parent=parent, joint_type=jtype, joint_pos=jpos, joint_rot=np.tile(np.eye(3), (nb, 1, 1)), joint_axis=ax,
        joint_lower=np.full(nb, -np.inf), joint_upper=np.full(nb, np.inf), joint_damping=np.full(nb, damping),
        joint_friction=np.zeros(nb), joint_max_torque=np.full(nb, 1e3), body_mass=mass, body_com=com,
        body_inertia=inertia, geom_body=np.array(geom_body, dtype=int), geom_type=np.full(ng, GEOM_BOX),
        geom_pos=np.array(geom_pos).reshape(-1, 3), geom_rot=np.tile(np.eye(3), (ng, 1, 1)),
        geom_half=np.array(geom_half).reshape(-1, 3), geom_volume=np.array(geom_vol),
        root_pos=np.asarray(root_pos, float), root_rot=np.eye(3))


def control_step(sim, fused: bool, steps: int = 10) -> None:
    """``steps`` simulation steps from slot 0: by ``sim.steps`` (one launch, each env's steps in one thread) or by
    the three stage kernels launched step by step."""
    if fused:
        sim.steps(0, steps)
        return
    for t in range(steps):
        sim._fast_kinematics_forces(t)
        sim._fast_articulated_inertia(t)
        sim._fast_accelerations_integrate(t)
