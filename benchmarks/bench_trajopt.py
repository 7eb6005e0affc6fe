"""Open-loop trajectory optimisation on HumanoidFloat by the simulator's gradient: how far does the analytic
gradient of the return lift the head within H control steps?

No policy and no critic: the torque sequence itself, ``actions = tanh(theta)`` with theta (H, N, 23), starts at 0
(no torque) and takes Adam steps on ``-sum of rewards / N`` through ``env.diff_step`` (torque control, the task's
reward, every env from the same seeded start, the head 0.5 m under water), the gradient clipped to norm 10. Per
iteration it prints the mean return, the highest and the final head height above the surface [m], the fraction
of steps with the head out and the gradient norm before clipping. This separates the gradient's quality from
SHAC's policy and critic learning.

    python benchmarks/bench_trajopt.py [--horizon 48] [--iterations 80] [--lr 0.02] [--water flat] [--envs 4]
"""
import argparse
import time

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--horizon", type=int, default=48, help="control steps optimised (48 = 1 s)")
    ap.add_argument("--iterations", type=int, default=80, help="Adam steps")
    ap.add_argument("--lr", type=float, default=0.02, help="Adam learning rate on theta")
    ap.add_argument("--water", choices=("flat", "grid"), default="flat", help="water model")
    ap.add_argument("--envs", type=int, default=4, help="envs (the same start, a batch for the mean)")
    ap.add_argument("--seed", type=int, default=3, help="seed of the start state's noise")
    args = ap.parse_args()

    torch.set_num_threads(1)
    import taichi_swim
    taichi_swim.init(num_threads=1)
    from taichi_swim.envs.swim import SwimVectorEnv

    env = SwimVectorEnv(args.envs, control_mode="torque", water=args.water)
    theta = torch.zeros(args.horizon, args.envs, env.nj, requires_grad=True)
    optimizer = torch.optim.Adam([theta], lr=args.lr)
    print(f"HumanoidFloat, {args.water} water, torque control, H = {args.horizon}, {args.envs} envs, "
          f"Adam lr {args.lr}")
    best = -float("inf")
    for it in range(args.iterations):
        start = time.perf_counter()
        env.diff_reset(seed=args.seed)
        total, heads = 0.0, []
        for t in range(args.horizon):
            _, reward, _, _, info = env.diff_step(torch.tanh(theta[t]))
            total = total + reward.sum()
            heads.append(info["head_height"])
        loss = -total / args.envs
        optimizer.zero_grad()
        loss.backward()
        grad_norm = float(torch.nn.utils.clip_grad_norm_([theta], 10.0))
        optimizer.step()
        head = torch.stack(heads)
        best = max(best, -loss.item())
        print(f"it {it:3d} | return {-loss.item():7.2f} | head max {head.max().item():+.3f} m, final "
              f"{head[-1].mean().item():+.3f} m | head up {(head > 0).float().mean().item():5.1%} | grad norm "
              f"{grad_norm:.2e} | {time.perf_counter() - start:5.1f} s", flush=True)
    print(f"best return {best:.2f} (no torque: the first iteration's)")
    env.close()


if __name__ == "__main__":
    main()
