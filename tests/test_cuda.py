"""The simulator on CUDA (``taichi_swim.init(arch="cuda")``, ``train --arch cuda``): the fast and differentiable
steps agree there and the simulator's tensors are on the GPU. Skipped, with the reason, where Taichi finds no CUDA
GPU; what runs everywhere is that asking for CUDA there is refused by name instead of silently running on the CPU.
"""
import dataclasses
import subprocess
import sys

import numpy as np
import pytest
import torch

from taichi_swim import runtime


def _taichi_cuda_probe() -> str:
    """The backend Taichi starts on when asked for CUDA, in a separate process (this one keeps its set-up)."""
    code = "import taichi as ti; ti.init(arch=ti.cuda, log_level='error'); print(ti.lang.impl.current_cfg().arch.name)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    lines = done.stdout.strip().splitlines()
    return lines[-1] if done.returncode == 0 and lines else f"none (the probe exited with {done.returncode})"


CUDA_BACKEND = _taichi_cuda_probe()
NO_GPU = f"no CUDA GPU: Taichi finds none on this machine (asked for cuda, it starts on {CUDA_BACKEND})"


@pytest.fixture(scope="module")
def on_cuda():
    """Taichi on CUDA in the test session's precision for this module; the session's set-up again afterwards."""
    if CUDA_BACKEND != "cuda":
        pytest.skip(NO_GPU + "; the CUDA path is untested here")
    if not torch.cuda.is_available():
        pytest.skip(f"Taichi finds a CUDA GPU but torch {torch.__version__} has no CUDA: install a CUDA build of torch")
    before = runtime.current()
    runtime.init(**dataclasses.asdict(dataclasses.replace(before or runtime.RuntimeConfig(), arch="cuda")))
    yield
    if before is not None:
        runtime.init(**dataclasses.asdict(before))


def test_the_simulators_tensors_are_on_the_gpu(on_cuda):
    from taichi_swim.envs import SwimVectorEnv

    assert runtime.backend() == "cuda" and runtime.torch_device() == "cuda"
    env = SwimVectorEnv(2, water="flat", episode_length=4)
    env.reset(seed=0)
    assert env.state.q.device.type == "cuda" and env.state.body_pos.device.type == "cuda"
    env.close()


@pytest.mark.parametrize("control_mode", ["position", "torque"])
def test_step_and_diff_step_agree_on_cuda(on_cuda, control_mode):
    """As tests/test_envs.py::test_step_and_diff_step_share_one_step_core on the CPU: the fast ``step`` and the
    differentiable ``diff_step`` from one seed on the same actions give the same observations, rewards,
    terminations and truncations, through a time-out (episodes of 4 steps)."""
    from taichi_swim.envs import SwimVectorEnv

    fast, diff = (SwimVectorEnv(2, control_mode=control_mode, episode_length=4) for _ in range(2))
    obs, _ = fast.reset(seed=11)
    np.testing.assert_array_equal(obs, diff.diff_reset(seed=11).detach().cpu().numpy())
    rng = np.random.default_rng(0)
    for t in range(6):
        actions = rng.uniform(-1.2, 1.2, (2, fast.single_action_space.shape[0]))
        got = fast.step(actions)
        want = diff.diff_step(torch.tensor(actions, dtype=torch.float32, device=runtime.torch_device()))
        for name, a, b in zip(("obs", "reward", "terminated", "truncated"), got[:4], want[:4]):
            np.testing.assert_allclose(a, b.detach().cpu().numpy(), rtol=1e-5, atol=1e-6, err_msg=f"{name}, step {t}")
        assert bool(got[3][0]) == (t == 3)
    fast.close()
    diff.close()


@pytest.mark.skipif(CUDA_BACKEND == "cuda", reason="this machine has a CUDA GPU: the refusal is for machines without")
def test_asking_for_cuda_without_a_gpu_is_refused_by_name(tmp_path):
    code = ("import taichi_swim\nfrom taichi_swim import runtime\ntry:\n    taichi_swim.init(arch='cuda')\n"
            "except runtime.ArchUnavailable as exc:\n    print(exc)\nprint(runtime.current())\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout.strip().splitlines()[-2:] == [
        "arch 'cuda': Taichi finds no usable cuda device on this machine (it fell back to the CPU); use arch 'cpu'",
        "None"]
    done = subprocess.run([sys.executable, "-m", "taichi_swim.train", "--arch", "cuda", "--algo", "ppo",
                           "--save-dir", str(tmp_path / "run")], capture_output=True, text=True, timeout=120,
                          check=False)
    assert done.returncode == 2 and "error: arch 'cuda': Taichi finds no usable cuda device" in done.stderr
    assert not (tmp_path / "run").exists()
