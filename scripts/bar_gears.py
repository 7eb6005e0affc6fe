"""Static joint torques of the high-bar humanoid held in the poses of the swing-up, against the motors' limits.

The thesis raised the shoulder and elbow gears from the walking humanoid's 25 because the body could not lift
itself above the bar, and found too high a gear curled it up around the bar. This script measures the first
half of that: for each pose (the 8 start poses and the handstand of ``max_step_reward``), the joint torques that
hold it at rest with both hands on the bar (gravity and the joints' springs balanced by the motors and the two
grip forces; the 6 grip-force components solve the floating base's 6 equations), as a multiple of each joint's
maximum torque (gear x 0.4) at several arm gears. A pose is holdable when every joint's ratio is at most 1.
Joints resting on an end of their range get help from the range's limit there, which this balance leaves out:
such poses are flagged.

    python scripts/bar_gears.py --gears 25 50 75 100 150
"""
from __future__ import annotations

import argparse

import numpy as np

from taichi_swim.envs.bar import bar_model, forward, load_poses
from taichi_swim.model.mjcf import _quat_mat
from taichi_swim.model.spec import mat_to_quat


def perturb(q: np.ndarray, k: int, h: float) -> np.ndarray:
    """q moved by h along velocity coordinate k (root: world translation, body-frame rotation; then joints)."""
    q = q.copy()
    if k < 3:
        q[k] += h
    elif k < 6:
        w = np.zeros(3)
        w[k - 3] = h
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        R = _quat_mat(q[3:7]) @ (np.eye(3) + K + K @ K / 2)
        u, _, vt = np.linalg.svd(R)
        q[3:7] = mat_to_quat(u @ vt)
    else:
        q[k + 1] += h
    return q


def static_torques(mj, q: np.ndarray, g: float = 9.81) -> np.ndarray:
    """(nj,) motor torques [N·m] holding pose q at rest with the grips' forces free."""
    spec = mj.spec
    nv = 6 + spec.num_dofs

    def potential(x):
        P, R = forward(spec, x)
        com_z = sum(spec.body_mass[b] * (P[b] + R[b] @ spec.body_com[b])[2] for b in range(spec.num_bodies))
        return g * com_z + 0.5 * (spec.joint_stiffness[1:] * x[7:] ** 2).sum()

    def grips(x):
        P, R = forward(spec, x)
        return np.concatenate([P[b] + R[b] @ c for b, c in zip(mj.grip_body, mj.grip_point)])

    h = 1e-6
    dV = np.array([(potential(perturb(q, k, h)) - potential(perturb(q, k, -h))) / (2 * h) for k in range(nv)])
    J = np.array([(grips(perturb(q, k, h)) - grips(perturb(q, k, -h))) / (2 * h) for k in range(nv)]).T  # (6, nv)
    # generalised forces: motors (joints only) + J^T f = dV/dq; the root's 6 rows fix the grip forces f
    # (the hands pulling apart along the bar is free: the least-norm forces, no such tension)
    f = np.linalg.lstsq(J[:, :6].T, dV[:6], rcond=1e-8)[0]
    return dV[6:] - J[:, 6:].T @ f


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--gears", type=float, nargs="+", default=[25, 50, 75, 100, 150])
    args = parser.parse_args()
    mj, _ = bar_model()
    poses = load_poses()
    names = [f"pose {k} ({np.degrees(a):.0f} deg)" for k, a in enumerate(poses["angle"])] + ["handstand"]
    qs = list(poses["q"]) + [poses["handstand_q"]]
    arm = [k for k, n in enumerate(mj.spec.dof_names) if "shoulder" in n or "elbow" in n]
    print("largest |static torque| / max torque over the shoulders and elbows (others at their asset gears)")
    print(f"{'pose':24s}" + "".join(f"  gear {g:>5.0f}" for g in args.gears) + "   worst arm joint, torque")
    lower, upper = mj.spec.joint_lower[1:], mj.spec.joint_upper[1:]
    for name, q in zip(names, qs):
        tau = static_torques(mj, q)
        k = arm[int(np.argmax(np.abs(tau[arm])))]
        ratios = [np.abs(tau[arm]).max() / (g * mj.ctrl_limit[k]) for g in args.gears]
        at_limit = [mj.spec.dof_names[j] for j in range(mj.spec.num_dofs)
                    if min(q[7 + j] - lower[j], upper[j] - q[7 + j]) < np.radians(1)]
        flag = f"   (at a range's end: {', '.join(at_limit)})" if at_limit else ""
        print(f"{name:24s}" + "".join(f"  {r:10.2f}" for r in ratios) + f"   {mj.spec.dof_names[k]}, {tau[k]:+.1f} N·m"
              + flag)
    others = [k for k in range(mj.spec.num_dofs) if k not in arm]
    worst = max(np.abs(static_torques(mj, q)[others] / mj.spec.joint_max_torque[1:][others]).max() for q in qs)
    print(f"the other joints at their asset gears: at most {worst:.2f} of their max torque")


if __name__ == "__main__":
    main()
