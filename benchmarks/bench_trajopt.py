"""Open-loop trajectory optimisation on HumanoidFloat by the simulator's gradient: how far does the analytic
gradient of the return lift the head within H control steps?

No policy and no critic: the torque sequence itself, ``actions = tanh(theta)`` with theta (H, N, 23), starts at 0
(no torque) and takes Adam steps through ``env.diff_step`` (torque control, every env from the same seeded start,
the head 0.5 m under water), the gradient clipped to norm 10. The objective is ``-sum of rewards / N`` (the task's
reward; ``--objective return``) or minus the head's height above the local surface after the H-th step
(``--objective height``: how high the fastest rise gets the head in H steps). Per iteration it prints the mean
return, the highest and the final head height above the surface [m], the fraction of steps with the head out, the
first step with the head out and the gradient norm before clipping. This separates the gradient's quality from
SHAC's policy and critic learning.

    python benchmarks/bench_trajopt.py [--horizon 48] [--iterations 80] [--lr 0.02] [--water flat] [--envs 4]
                                       [--objective return|height] [--mass-scale 1.0]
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
    ap.add_argument("--objective", choices=("return", "height"), default="return",
                    help="the task's return, or the head's height after the last step")
    ap.add_argument("--mass-scale", type=float, default=1.0, help="body weight scale")
    args = ap.parse_args()

    torch.set_num_threads(1)
    import taichi_swim
    taichi_swim.init(num_threads=1)
    from taichi_swim.envs.swim import OBS_SCALES, SwimVectorEnv

    env = SwimVectorEnv(args.envs, control_mode="torque", water=args.water, mass_scale=args.mass_scale)
    theta = torch.zeros(args.horizon, args.envs, env.nj, requires_grad=True)
    optimizer = torch.optim.Adam([theta], lr=args.lr)
    print(f"HumanoidFloat, {args.water} water, torque control, weight x {args.mass_scale}, H = {args.horizon}, "
          f"{args.envs} envs, Adam lr {args.lr}, objective {args.objective}")
    best, best_height = -float("inf"), -float("inf")
    for it in range(args.iterations):
        start = time.perf_counter()
        env.diff_reset(seed=args.seed)
        total, heads = 0.0, []
        for t in range(args.horizon):
            obs, reward, _, _, info = env.diff_step(torch.tanh(theta[t]))
            total = total + reward.sum()
            heads.append(info["head_height"])
        # the observation's head height is the differentiable one (info's is detached)
        height = obs[:, env.obs_layout["head_height"]][:, 0] * OBS_SCALES["head_height"]
        loss = -total / args.envs if args.objective == "return" else -height.mean()
        optimizer.zero_grad()
        loss.backward()
        grad_norm = float(torch.nn.utils.clip_grad_norm_([theta], 10.0))
        optimizer.step()
        head = torch.stack(heads).detach()
        ret = total.item() / args.envs
        best, best_height = max(best, ret), max(best_height, head[-1].mean().item())
        out = (head > 0).any(dim=1)
        first = f"{int(out.float().argmax()) + 1:3d}" if out.any() else "  -"
        print(f"it {it:3d} | return {ret:7.2f} | head max {head.max().item():+.3f} m, final "
              f"{head[-1].mean().item():+.3f} m | head up {(head > 0).float().mean().item():5.1%}, first at step "
              f"{first} | grad norm {grad_norm:.2e} | {time.perf_counter() - start:5.1f} s", flush=True)
    print(f"best return {best:.2f} (no torque: the first iteration's); best final head height {best_height:+.3f} m")
    env.close()


if __name__ == "__main__":
    main()
