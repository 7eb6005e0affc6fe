"""``python -m taichi_swim.video``: record episodes of a saved (or a zero/random) policy to MP4 or GIF.

    python -m taichi_swim.video --load-dir trained-models --out swim.mp4            # final.pt (else latest.pt)
    python -m taichi_swim.video --load-dir trained-models --iter 50 --non-det --out it50.gif
    python -m taichi_swim.video --policy random --water flat --steps 96 --camera orbit --out random.mp4

Frames come from ``SwimVectorEnv.render_frame`` of a one-env vector env and are streamed to a ``VideoRecorder``
(the episode is never held in memory). Every frame carries an overlay (``draw_overlay``): time (s), episode
return so far, the reward of the step that led to the frame and the head-above-water square (green: above).

Frame timing: frame k shows the state after k control steps (t = k * control dt; frame 0 is the reset state),
and the frame is rendered *before* action k is applied. An episode of ``steps`` steps therefore gives ``steps``
frames, showing t = 0 .. (steps - 1) * dt; the last step's reward is counted in the return but its resulting
state is not drawn. This is deliberate: the env autoresets inside the step that ends an episode (time-out or
blow-up), so the state after that step is already the next episode's start pose. A recording stops early when
the env ends the episode before ``steps`` (then ``frames`` < ``steps``). At the default 48 fps and the env's
1/48 s control step the video plays in real time.

``record_episode`` is the importable entry point; ``record_video(env_id, env_kwargs, policy, path)`` records one
episode at the defaults (``taichi_swim.train.logging_utils.record_video`` calls it for ``--video-every``). The env
kwargs and the Taichi set-up come from the training settings (``RunConfig.env_kwargs``, ``init_taichi``), the
policy of a checkpoint from ``taichi_swim.train.evaluation.numpy_policy``.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from taichi_swim.render.renderer import Camera, Renderer, draw_overlay
from taichi_swim.render.encoder import FORMATS, VideoRecorder

DEFAULT_ENV = "taichi_swim/HumanoidFloat-v0"
CAMERAS = ("side", "front", "orbit")
POLICIES = ("zero", "random")


class VideoError(ValueError):
    """Bad input to the video tool (load dir, checkpoint, env, output path); the message says which."""


# ----------------------------------------------------------------------------------------- env and policies
def resolve_env_id(name: str | None) -> str:
    """Gymnasium id for ``name``: None -> HumanoidFloat; a bare task name such as ``HumanoidSwimForward``
    -> ``taichi_swim/HumanoidSwimForward-v0`` when that id is registered; anything else unchanged."""
    if not name:
        return DEFAULT_ENV
    if "/" in name or ":" in name:
        return name
    import taichi_swim.envs  # noqa: F401  (registers the ids)
    from gymnasium.envs.registration import registry
    for candidate in (name, f"taichi_swim/{name}", f"taichi_swim/{name}-v0"):
        if candidate in registry:
            return candidate
    return name


def make_video_env(env_id: str, env_kwargs: dict | None = None):
    """One-env vector env of ``env_id`` (``make_vec``, native vector entry point) that can ``render_frame``.

    Raises ``VideoError`` for an unknown id, invalid env kwargs or an env without ``render_frame``.
    """
    from taichi_swim.envs.make import make_env

    try:
        env = make_env(env_id, 1, dict(env_kwargs or {}))
    except (ValueError, TypeError) as exc:
        raise VideoError(f"cannot build env {env_id!r} with {env_kwargs or {}}: {exc}") from exc
    base = getattr(env, "unwrapped", env)
    if not hasattr(base, "render_frame"):
        env.close()
        raise VideoError(f"env {env_id!r} cannot render frames (it has no render_frame)")
    return env


def _bounds(action_space) -> tuple[np.ndarray, np.ndarray]:
    """Per-action (act_dim,) low and high of a single or batched Box."""
    act_dim = action_space.shape[-1]
    return (np.asarray(action_space.low, np.float32).reshape(-1, act_dim)[0],
            np.asarray(action_space.high, np.float32).reshape(-1, act_dim)[0])


def zero_policy(action_space):
    """Policy returning zero actions (N, act_dim) for obs (N, obs_dim); ``action_space`` single or batched Box."""
    act_dim = action_space.shape[-1]

    def policy(obs):
        return np.zeros((np.asarray(obs).shape[0], act_dim), dtype=np.float32)
    return policy


def random_policy(action_space, seed: int | None = 0):
    """Policy drawing actions uniformly from the Box ``action_space`` (single or batched) with its own RNG."""
    rng = np.random.default_rng(seed)
    low, high = _bounds(action_space)

    def policy(obs):
        return rng.uniform(low, high, (np.asarray(obs).shape[0], len(low))).astype(np.float32)
    return policy


# ----------------------------------------------------------------------------------------- recording
def _head_flag(info: dict):
    """``info["head_above_water"]`` of env 0 as a bool, or None when the env does not report it."""
    if "head_above_water" not in info:
        return None
    return bool(np.asarray(info["head_above_water"]).reshape(-1)[0])


def _initial_head_flag(base, obs):
    """Head above water in the reset state, read from the observation's ``head_height`` entry of an env with an
    ``obs_layout`` (SwimVectorEnv); None for other envs."""
    layout = getattr(base, "obs_layout", None)
    if layout is None or "head_height" not in layout:
        return None
    return bool(np.asarray(obs).reshape(-1)[layout["head_height"].start] > 0)


class _FrameSource:
    """Renders env 0 of a SwimVectorEnv: ``render_frame`` for the fixed cameras; for "orbit" the same scene
    and torso-following camera with the orbit angle advancing with the simulated time (``render_frame``
    always uses t = 0)."""

    def __init__(self, base, width: int, height: int, camera: str):
        if camera not in CAMERAS:
            raise VideoError(f"camera must be one of {CAMERAS}, got {camera!r}")
        self.base, self.width, self.height, self.camera = base, int(width), int(height), camera
        self.renderer = Renderer(self.width, self.height) if camera == "orbit" else None

    def __call__(self, t: float) -> np.ndarray:
        if self.renderer is None:
            return self.base.render_frame(0, self.width, self.height, self.camera)
        torso = self.base.state.q[0, :3].numpy()
        return self.renderer.render(self.base.scene(0), Camera.follow(torso, mode="orbit", t=t))


def _control_dt(base) -> float:
    """Seconds per env step (sim dt x control_skip for SwimVectorEnv, else 1/48)."""
    try:
        return float(base.model.params.dt) * int(base.config.control_skip)
    except AttributeError:
        return 1.0 / 48.0


def _rollout(env, policy, recorder: VideoRecorder, steps: int | None, episodes: int, source: _FrameSource,
             seed: int | None, stats, want_scenes: bool):
    """Play ``episodes`` episodes, adding one overlaid frame per state to ``recorder`` and each episode to
    ``stats`` (an ``EpisodeStats`` of one env; an episode that reaches ``steps`` ends there); yields the frame's
    ``Scene`` (or None unless ``want_scenes``) after adding each frame, so a consumer can export it."""
    base = getattr(env, "unwrapped", env)
    dt = _control_dt(base)
    limit = steps if steps is not None else getattr(getattr(base, "config", None), "episode_length", None)
    if limit is None:
        raise VideoError("steps must be given for an env without config.episode_length")
    act = policy or zero_policy(env.action_space)
    for episode in range(episodes):
        obs, _ = env.reset(seed=None if seed is None else seed + episode)
        reward, head = 0.0, _initial_head_flag(base, obs)
        for k in range(limit):
            # Frame k: the state after k steps, drawn before action k (never the post-reset state).
            lines = [f"t {k * dt:6.2f} s", f"return {stats.running_return[0]:8.3f}", f"reward {reward:+.3f}"]
            recorder.add(draw_overlay(source(k * dt), lines, head))
            yield base.scene(0) if want_scenes else None
            actions = np.asarray(act(np.asarray(obs, dtype=np.float32).reshape(1, -1)))
            obs, rew, term, trunc, info = env.step(actions.reshape(1, *env.single_action_space.shape))
            reward = float(np.asarray(rew).reshape(-1)[0])
            head = _head_flag(info)
            if stats.update(rew, term, trunc, info)[0]:
                break
        else:
            stats.end_episode(0)


def _check_args(path, steps, width, height, fps, episodes) -> Path:
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise VideoError(f"unknown video extension {path.suffix!r} for {str(path)!r}; use one of {FORMATS}")
    if steps is not None and int(steps) < 1:
        raise VideoError(f"steps must be >= 1, got {steps}")
    if int(episodes) < 1:
        raise VideoError(f"episodes must be >= 1, got {episodes}")
    if int(width) < 1 or int(height) < 1:
        raise VideoError(f"width and height must be positive, got {width}x{height}")
    if not (math.isfinite(fps) and fps > 0):
        raise VideoError(f"fps must be positive, got {fps}")
    return path


def record_rollout(env, policy, path, steps=None, width=320, height=240, fps=48, camera="side", seed=0, *,
                   episodes: int = 1, export_dir=None) -> dict:
    """``record_episode`` on an existing one-env vector ``env`` (e.g. from ``make_video_env``); the env stays open."""
    path = _check_args(path, steps, width, height, fps, episodes)
    if env.num_envs != 1:
        raise VideoError(f"the video env must have num_envs=1, got {env.num_envs}")
    source = _FrameSource(getattr(env, "unwrapped", env), width, height, camera)
    from taichi_swim.train.episodes import EpisodeStats, sum_means
    stats = EpisodeStats(1, keys=("head_above_water",))
    exported = 0
    with VideoRecorder(path, fps=fps) as recorder:
        frames = _rollout(env, policy, recorder, None if steps is None else int(steps), int(episodes), source,
                          seed, stats, want_scenes=export_dir is not None)
        if export_dir is not None:
            from taichi_swim.render.export import export_rollout
            exported = len(export_rollout(frames, export_dir, fmt="glb"))
        else:
            for _ in frames:
                pass
    result = dict(path=path, frames=recorder.frames_written)
    returns, lengths, sums = stats.pop()
    result["return"] = float(np.mean(returns))
    result.update(returns=returns, lengths=lengths, head_above_water=sum_means(sums).get("head_above_water"),
                  exported=exported)
    return result


def record_episode(env_id, env_kwargs, policy, path, steps=None, width=320, height=240, fps=48, camera="side",
                   seed=0, *, episodes: int = 1, export_dir=None) -> dict:
    """Record ``episodes`` episode(s) of ``policy`` on a one-env ``env_id`` (built with ``env_kwargs``) to ``path``.

    policy: callable numpy obs (1, obs_dim) float32 -> actions (1, act_dim), or None for zero actions. steps: env
    steps per episode (None: the env's ``episode_length``); an episode also ends when the env ends it. The format
    (.mp4 or .gif) follows ``path``'s extension. ``seed`` seeds the env reset (episode e uses seed + e; None:
    unseeded). ``export_dir``: also write every frame's scene as ``frame_00000.glb``, ... (``export_rollout``).

    Returns ``path``, ``frames`` (written), ``return`` (mean episode return; the return for one episode),
    ``returns`` and ``lengths`` (per episode, in steps), ``head_above_water`` (fraction of steps with the head above
    the surface, None if the env does not report it) and ``exported`` (number of mesh files).
    Raises ``VideoError`` (a ValueError) for bad arguments; a failed recording leaves no file at ``path``.
    """
    _check_args(path, steps, width, height, fps, episodes)
    if camera not in CAMERAS:
        raise VideoError(f"camera must be one of {CAMERAS}, got {camera!r}")
    env = make_video_env(env_id, env_kwargs)
    try:
        return record_rollout(env, policy, path, steps, width, height, fps, camera, seed, episodes=episodes,
                              export_dir=export_dir)
    finally:
        env.close()


def record_video(env_id: str, env_kwargs: dict, policy, path) -> dict:
    """One episode of ``policy`` for training's ``--video-every`` (``taichi_swim.train.logging_utils.record_video``):
    (numpy obs (N, obs_dim) -> actions) at the defaults of ``record_episode`` (320x240, 48 fps, side camera,
    the env's episode length, seed 0). Returns ``record_episode``'s result; errors propagate (the caller logs them).
    """
    return record_episode(env_id, env_kwargs, policy, path)


# ----------------------------------------------------------------------------------------- live window
def display_available() -> bool:
    """Whether a window can open: on Linux and BSD a display server must be named (DISPLAY or WAYLAND_DISPLAY);
    elsewhere a desktop is assumed."""
    if sys.platform.startswith(("linux", "freebsd", "openbsd")):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


class WindowClosed(Exception):
    """The user closed the live window."""


class LiveWindow:
    """Frames shown as they come in a Taichi GUI window (it draws on the CPU), paced to ``fps``; the interface of
    ``VideoRecorder`` (``add``, ``frames_written``, context manager). ``show=False`` draws without a window."""

    def __init__(self, title: str, width: int, height: int, fps: float = 48.0, show: bool = True):
        import taichi as ti

        self.gui = ti.GUI(title, res=(int(width), int(height)), show_gui=show)
        self.period, self.frames_written, self._shown_at = 1.0 / fps, 0, None
        self.image = None

    def __enter__(self) -> "LiveWindow":
        return self

    def __exit__(self, *exc):
        self.close()

    def add(self, frame) -> None:
        if not self.gui.running:
            raise WindowClosed
        # frames are (H, W, 3) rows from the top; the GUI takes (W, H, 3) with y up
        self.image = np.ascontiguousarray(np.asarray(frame)[::-1].transpose(1, 0, 2))
        self.gui.set_image(self.image)
        if self._shown_at is not None:
            time.sleep(max(0.0, self.period - (time.perf_counter() - self._shown_at)))
        self.gui.show()
        self._shown_at = time.perf_counter()
        self.frames_written += 1

    def close(self) -> None:
        self.gui.close()


def show_episodes(env_id: str, env_kwargs: dict, policy, episodes: int, fallback, seed: int | None = 0,
                  width: int = 320, height: int = 240, fps: float = 48.0, camera: str = "side", log=print,
                  show: bool | None = None) -> dict:
    """The handout's ``--render 1``: play ``episodes`` episodes of ``policy`` in a live window; where no display
    exists (or the window cannot open) say so through ``log`` and write them to the video file ``fallback``.
    ``show``: None = open a window when ``display_available()``. Returns ``record_rollout``'s result (``path`` is
    None for the window); a window closed by the user ends the playback early."""
    from taichi_swim.train.episodes import EpisodeStats, sum_means

    reason = None
    if show is None:
        show = display_available()
        if not show:
            reason = "no display (DISPLAY and WAYLAND_DISPLAY are not set)"
    window = None
    if show:
        try:
            window = LiveWindow(f"taichi_swim: {env_id}", width, height, fps)
        except Exception as exc:  # no usable display after all
            reason = f"the window cannot open ({type(exc).__name__}: {exc})"
    if window is None:
        log(f"--render 1: {reason}; writing the episodes to {fallback} instead")
        return record_episode(env_id, env_kwargs, policy, fallback, width=width, height=height, fps=fps,
                              camera=camera, seed=seed, episodes=episodes)
    env = make_video_env(env_id, env_kwargs)
    stats = EpisodeStats(1, keys=("head_above_water",))
    try:
        with window:
            for _ in _rollout(env, policy, window, None, int(episodes), _FrameSource(env.unwrapped, width, height,
                                                                                      camera), seed, stats, False):
                pass
    except WindowClosed:
        log("window closed: playback stopped")
    finally:
        env.close()
    returns, lengths, sums = stats.pop()
    return dict(path=None, frames=window.frames_written, returns=returns, lengths=lengths,
                **{"return": float(np.mean(returns)) if returns else float("nan")},
                head_above_water=sum_means(sums).get("head_above_water"), exported=0)


# ----------------------------------------------------------------------------------------- checkpoints
def find_checkpoint(load_dir, iteration: int | None = None) -> Path:
    """``ckpt_{iteration:06d}.pt`` in ``load_dir``, or (no iteration) ``final.pt``, else ``latest.pt``.

    Raises ``VideoError`` naming the directory and what is missing.
    """
    from taichi_swim.train.checkpoint import CheckpointManager

    load_dir = Path(load_dir)
    if not load_dir.is_dir():
        raise VideoError(f"--load-dir {str(load_dir)!r}: no such directory")
    ckpts = CheckpointManager(load_dir)
    if iteration is not None:
        path = ckpts.path(iteration)
        if not path.is_file():
            have = sorted(p.name for p in load_dir.glob("ckpt_*.pt"))
            raise VideoError(f"no checkpoint {path.name} in {str(load_dir)!r} (found: {', '.join(have) or 'none'})")
        return path
    for path in (ckpts.final, ckpts.latest):
        if path.is_file():
            return path
    raise VideoError(f"no checkpoint in {str(load_dir)!r}: expected final.pt or latest.pt (or pass --iter N)")


def _check_dims(actor, env, path) -> None:
    obs_dim, act_dim = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    want = actor.init_kwargs["obs_dim"], actor.init_kwargs["act_dim"]
    if want != (obs_dim, act_dim):
        raise VideoError(f"checkpoint {path} is for obs/action dims {want}, the env has {(obs_dim, act_dim)} "
                         "(different --env-name or --using-torque-ctrl?)")


# ----------------------------------------------------------------------------------------- command line
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m taichi_swim.video", description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output file, .mp4 or .gif")
    parser.add_argument("--load-dir", default=None, help="run directory with final.pt / latest.pt / ckpt_N.pt")
    parser.add_argument("--iter", type=int, default=None, help="record ckpt_{N:06d}.pt instead of final.pt")
    parser.add_argument("--non-det", type=int, choices=(0, 1), nargs="?", const=1, default=0,
                        help="1 (or bare flag): sample actions; 0: the mean (deterministic) [default: 0]")
    parser.add_argument("--policy", choices=POLICIES, default="zero",
                        help="policy without --load-dir: zero or uniform random actions [default: zero]")
    parser.add_argument("--env-name", default=None,
                        help="gymnasium id or task name (e.g. HumanoidSwimForward) [default: the checkpoint's, "
                             f"else {DEFAULT_ENV}]")
    parser.add_argument("--water", choices=("grid", "flat", "assignment"), default=None,
                        help="water model [default: the checkpoint's, else the env's]")
    parser.add_argument("--using-torque-ctrl", type=int, choices=(0, 1), nargs="?", const=1, default=None,
                        help="1 (or bare flag): torque control, 0: position control [default: as trained]")
    parser.add_argument("--env-options", default=None,
                        help='env kwargs over the training ones, a JSON object, e.g. \'{"mass_scale": 1.05}\'')
    parser.add_argument("--mass-scale", type=float, default=None,
                        help="body weight scale (1.05: the handout's +5 %% weight) [default: as trained]")
    parser.add_argument("--episodes", type=int, default=1, help="episodes recorded one after the other")
    parser.add_argument("--steps", type=int, default=None, help="steps per episode [default: the env's length]")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=240)
    parser.add_argument("--fps", type=float, default=48.0)
    parser.add_argument("--camera", choices=CAMERAS, default="side")
    parser.add_argument("--seed", type=int, default=0, help="seed of the env resets (and sampled actions)")
    parser.add_argument("--export-dir", default=None, help="also write one GLB file per frame to this directory")
    parser.add_argument("--precision", choices=("float32", "float64"), default=None,
                        help="Taichi float precision [default: keep an existing set-up, else float32]")
    return parser


def _one_line(exc: BaseException) -> str:
    """The error's message on one line: a wrapped exception's multi-line text (torch's unpickling errors) is
    reduced to its type, anything else to its first line."""
    text = str(exc).strip()
    cause = exc.__cause__
    if cause is not None and "\n" in text:
        marker = f": {type(cause).__name__}:"
        if marker in text:
            text = text.split(marker)[0] + f" ({type(cause).__name__})"
    return text.splitlines()[0] if text else type(exc).__name__


def main(argv=None) -> int:
    """CLI entry point; returns 0, or 2 with a one-line ``error: ...`` on stderr for bad input."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse already printed usage and the error (or --help)
        return int(exc.code or 0)
    from taichi_swim.train.evaluation import evaluation_env_kwargs, load_policy, numpy_policy, resolve_load_dir
    from taichi_swim.train.checkpoint import CheckpointError
    from taichi_swim.train.config import CONTROL_MODES, ConfigError, RunConfig, TrainConfig, init_taichi

    try:
        for name in ("episodes", "width", "height"):
            if getattr(args, name) < 1:
                raise VideoError(f"--{name} must be >= 1, got {getattr(args, name)}")
        if args.steps is not None and args.steps < 1:
            raise VideoError(f"--steps must be >= 1, got {args.steps}")
        if not (math.isfinite(args.fps) and args.fps > 0):
            raise VideoError(f"--fps must be positive, got {args.fps}")
        out = Path(args.out)
        if out.suffix.lower() not in FORMATS:
            raise VideoError(f"--out {args.out!r}: unknown video extension {out.suffix!r}; use one of {FORMATS}")
        if args.load_dir is None and (args.iter is not None or args.non_det):
            raise VideoError("--iter and --non-det need --load-dir")
        config, actor, label = None, None, f"{args.policy} policy"
        if args.load_dir is not None:
            ckpt = find_checkpoint(resolve_load_dir(args.load_dir), args.iter)
            try:
                actor, normalizer, config = load_policy(ckpt)
            except CheckpointError:
                raise
            except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # a valid file whose networks do not load
                raise VideoError(f"checkpoint {ckpt}: cannot build the policy: {type(exc).__name__}: {exc}") from exc
            label = f"{ckpt} ({'stochastic' if args.non_det else 'deterministic'})"
        # the training run's env settings (control mode, water, env options, precision), else the defaults
        run = TrainConfig.from_saved(config).run if config is not None else RunConfig()
        if config is not None and not args.env_name:    # an id read from the file is data: only registered ones
            from taichi_swim.envs.make import require_registered
            try:
                require_registered(run.env_name, f"checkpoint {ckpt}")
            except ValueError as exc:
                raise VideoError(str(exc)) from None
        run = dataclasses.replace(run, env_name=resolve_env_id(args.env_name or run.env_name),
                                  control_mode=CONTROL_MODES.get(args.using_torque_ctrl, run.control_mode),
                                  water=args.water or run.water, precision=args.precision or run.precision)
        init_taichi(run.precision)
        env_id = run.env_name
        try:
            kwargs = evaluation_env_kwargs(run.env_kwargs, args.env_options, args.mass_scale)
        except ValueError as exc:
            raise VideoError(str(exc)) from None
        env = make_video_env(env_id, kwargs)
        try:
            if actor is not None:
                _check_dims(actor, env, ckpt)
                policy = numpy_policy(actor, normalizer, env.single_action_space, deterministic=not args.non_det,
                                      seed=args.seed)
            elif args.policy == "random":
                policy = random_policy(env.single_action_space, args.seed)
            else:
                policy = None
            result = record_rollout(env, policy, out, steps=args.steps, width=args.width, height=args.height,
                                    fps=args.fps, camera=args.camera, seed=args.seed, episodes=args.episodes,
                                    export_dir=args.export_dir)
        finally:
            env.close()
    except (VideoError, CheckpointError, ConfigError, OSError) as exc:  # OSError: e.g. an unwritable output directory
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    head = result["head_above_water"]
    returns = ", ".join(f"{r:.4f}" for r in result["returns"])
    lengths = result["lengths"]
    if args.steps is not None and any(n < args.steps for n in lengths):
        returns += f" (the env ended the episode after {', '.join(map(str, lengths))} steps)"
    print(f"{label} on {env_id} {kwargs}")
    print(f"wrote {result['path']}: {result['frames']} frames ({args.width}x{args.height} @ {args.fps:g} fps, "
          f"{args.camera} camera), episode return {returns}"
          + (f" (mean {result['return']:.4f})" if len(result["returns"]) > 1 else "")
          + ("" if head is None else f", head above water {100 * head:.1f}% of steps"))
    if args.export_dir is not None:
        print(f"exported {result['exported']} GLB files to {args.export_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
