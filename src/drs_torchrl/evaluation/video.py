"""Episode videos: one top-down frame per decision step of an evaluation episode, GIFs and side-by-side comparisons.

:func:`episode_frames` plays one episode exactly like :func:`~drs_torchrl.evaluation.play_episode`
(``env.reset(seed=seed)``, then policy and ``env.step`` until every AV is done, deterministic actions by default) and
draws the scene with the top-down renderer (:class:`~drs_torchrl.envs.render.TopDownRenderer` fed with
``sim.participants()``) at the reset and after every env step. With ``decision_interval=5`` (the recipes' default)
an env step is one 0.5 s decision, so a frame per decision is a frame per 0.5 s of simulated time: a GIF at
``fps=4`` plays at twice real time (:func:`save_gif`). :func:`side_by_side` stacks two episodes (e.g. two policies
on the same seed) vertically, frame by frame. GIFs are written with Pillow (a matplotlib dependency); no video codec
is needed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from drs_torchrl.contract import Keys
from drs_torchrl.evaluation.runner import env_step_length

__all__ = ["episode_frames", "save_gif", "side_by_side"]

_SEPARATOR = 4  # px of dark rule between stacked panels
_LABEL_HEIGHT = 26  # px of the label strip above a panel


def _base_env(env: EnvBase) -> Any:
    """The MASCS env under the transforms (it owns ``sim`` and ``agents``)."""
    base = getattr(env, "base_env", env)
    if getattr(base, "sim", None) is None:
        raise TypeError(f"episode_frames needs a MASCS env (with .sim); got {type(base).__name__}.")
    return base


def _per_av(td: Any, key: tuple, n: int) -> np.ndarray | None:
    value = td.get(key, None)
    if value is None:
        return None
    return value.detach().float().reshape(-1)[:n].cpu().numpy()


def _caption(title: str | None, t: float, names: Sequence[str], td: Any, crashed: np.ndarray,
             arrived: np.ndarray) -> str:
    """``title  t = 3.5 s`` and one status per AV: crashed / arrived, else its risk (and alpha when present)."""
    n = len(names)
    risk, alpha = _per_av(td, Keys.risk, n), _per_av(td, Keys.alpha, n)
    parts = []
    for i, name in enumerate(names):
        if crashed[i]:
            parts.append(f"{name}: CRASH")
        elif arrived[i]:
            parts.append(f"{name}: arrived")
        else:
            s = f"{name}: risk {risk[i]:.2f}" if risk is not None else name
            if alpha is not None:
                s += f" alpha {alpha[i]:.2f}"
            parts.append(s)
    head = f"{title}   t = {t:4.1f} s" if title else f"t = {t:4.1f} s"
    return head + "\n" + "   ".join(parts)


def _follow_view(scene: Any, width: float, last: list[np.ndarray]) -> tuple[float, float, float, float] | None:
    """A ``width`` m wide view centred on the AVs of ``scene`` (wide enough for all of them, 15 m margin)."""
    from drs_torchrl.contract import NodeKind
    from drs_torchrl.envs.render import _kind_code, _unwrap

    recs = _unwrap(scene)
    pts = np.array([(float(r["x"]), float(r["y"])) for r in recs.values() if _kind_code(r["kind"]) == int(NodeKind.AV)])
    if len(pts):
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        last[:] = [0.5 * (lo + hi), hi - lo]
    if not last:
        return None  # no AV yet: fit the participants
    (cx, cy), (sx, sy) = last
    w, h = max(width, sx + 30.0), max(width / 3.0, sy + 30.0)
    return (cx - 0.5 * w, cy - 0.5 * h, cx + 0.5 * w, cy + 0.5 * h)


@torch.no_grad()
def episode_frames(
    env: EnvBase,
    policy: Callable,
    seed: int,
    *,
    deterministic: bool = True,
    size: tuple[int, int] = (900, 300),
    title: str | None = None,
    trajectories: bool = True,
    follow: float | None = 90.0,
    bounds: tuple[float, float, float, float] | None = None,
    max_steps: int = 100_000,
) -> list[np.ndarray]:
    """Plays one episode like :func:`~drs_torchrl.evaluation.play_episode` and renders a frame per env step.

    The first frame is the scene after ``env.reset(seed=seed)``, then one frame after every env step (one decision:
    ``decision_interval`` simulation steps of 0.1 s), so an episode of ``T`` steps gives ``T + 1`` frames. Each
    frame carries a caption: ``title``, the simulated time and, per AV, its risk (and alpha for DRS-PPO envs) or
    whether it crashed / arrived.

    Args:
        env: a MASCS env, possibly transformed (as in training, so the policy sees its inputs).
        policy: the actor (``TensorDictModule``) or any callable ``td -> td`` that writes the action.
        seed: the episode seed (e.g. one of :func:`~drs_torchrl.evaluation.evaluation_seeds`).
        deterministic: act under ``ExplorationType.DETERMINISTIC`` (else ``RANDOM``), like the evaluation.
        size: frame size ``(width, height)`` in pixels.
        title: caption prefix of every frame (e.g. the algorithm's name).
        trajectories: draw every participant's path so far.
        follow: a camera that follows the AVs: a view ``follow`` metres wide centred on the AVs still driving
            (wider when they are further apart; it stays where the last AV left). None: fit every participant
            (and path) in every frame, which on a long road shrinks the vehicles to a few pixels.
        bounds: a fixed view ``(xmin, ymin, xmax, ymax)`` in metres instead of ``follow``.
        max_steps: safety cap on the episode length.

    Returns:
        ``T + 1`` RGB frames ``[size[1], size[0], 3]`` uint8.

    Raises:
        RuntimeError: the episode did not end within ``max_steps``.

    Examples:
        >>> from drs_torchrl.envs import MaskedRandomPolicy, make_env
        >>> from drs_torchrl.evaluation.video import episode_frames
        >>> env = make_env("lveb", n_av=2, horizon=20)
        >>> frames = episode_frames(env, MaskedRandomPolicy(seed=0), seed=1, size=(300, 100), title="random")
        >>> frames[0].shape, frames[0].dtype
        ((100, 300, 3), dtype('uint8'))
        >>> env.close()
    """
    from drs_torchrl.envs.render import TopDownRenderer

    base = _base_env(env)
    names = [str(a) for a in getattr(base, "agents", ())] or [f"av_{i}" for i in range(int(base.n_av))]
    dt = env_step_length(env)
    renderer = TopDownRenderer(base.sim.net_file, size=tuple(size), bounds=bounds)
    crashed = np.zeros(len(names), dtype=bool)
    arrived = np.zeros(len(names), dtype=bool)

    centre: list[np.ndarray] = []

    def frame(td: Any, step: int) -> np.ndarray:
        scene = base.sim.participants()
        renderer.record(scene)
        if bounds is None and follow is not None:
            renderer.bounds = _follow_view(scene, float(follow), centre)
        return renderer.draw(scene, trajectories=trajectories, title=_caption(title, step * dt, names, td, crashed, arrived))

    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    try:
        with set_exploration_type(mode):
            td = env.reset(seed=int(seed))
            renderer.reset()
            frames = [frame(td, 0)]
            for k in range(max_steps):
                td = policy(td)
                td = env.step(td)
                nxt = td.get("next")
                for name, flags in (("collided", crashed), ("arrived", arrived)):
                    hit = nxt.get((*Keys.info, name), None)
                    if hit is not None:
                        flags |= hit.detach().bool().reshape(-1)[: len(names)].cpu().numpy()
                frames.append(frame(nxt, k + 1))
                if bool(td.get(("next", "done")).all()):
                    break
                td = step_mdp(td, reward_keys=env.reward_keys, done_keys=env.done_keys, action_keys=env.action_keys)
            else:
                raise RuntimeError(f"episode_frames: the episode of seed {seed} did not end within max_steps={max_steps}.")
    finally:
        renderer.close()
    return frames


def save_gif(frames: Sequence[np.ndarray], path: str | Path, fps: float = 4.0, *, loop: int = 0,
             hold_last: float = 1.5) -> Path:
    """Writes RGB frames ``[H, W, 3]`` uint8 as an animated GIF (Pillow); parent folders are created.

    Args:
        frames: the frames, all of one size.
        path: the ``.gif`` to write.
        fps: frames per second (at one frame per 0.5 s decision, 2 = real time, 4 = twice real time).
        loop: GIF loop count (0 = forever).
        hold_last: seconds the last frame stays on screen before the GIF loops (its duration only; the frame
            count is ``len(frames)``).

    Returns:
        The path written.

    Raises:
        ValueError: no frames, frames of different sizes, or ``fps <= 0``.

    Examples:
        >>> import numpy as np, tempfile, pathlib
        >>> from PIL import Image
        >>> from drs_torchrl.evaluation.video import save_gif
        >>> frames = [np.full((20, 30, 3), 40 * i, dtype=np.uint8) for i in range(3)]
        >>> path = save_gif(frames, pathlib.Path(tempfile.mkdtemp()) / "x.gif", fps=2)
        >>> Image.open(path).n_frames
        3
    """
    from PIL import Image

    if not len(frames):
        raise ValueError("save_gif: no frames.")
    if fps <= 0:
        raise ValueError(f"save_gif: fps must be > 0, got {fps!r}.")
    shapes = {np.asarray(f).shape for f in frames}
    if len(shapes) != 1:
        raise ValueError(f"save_gif: all frames must have one shape, got {sorted(shapes)}.")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)[..., :3]) for f in frames]
    # one palette for the whole GIF (from up to 8 frames spread over the episode): no colour flicker between frames
    sample = np.concatenate([np.asarray(images[i]) for i in np.linspace(0, len(images) - 1, min(8, len(images))).astype(int)])
    palette = Image.fromarray(sample).quantize(colors=255, method=Image.Quantize.MEDIANCUT)
    images = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    step_ms = max(int(round(1000.0 / fps)), 20)
    durations = [step_ms] * len(images)
    durations[-1] = max(step_ms, int(round(1000.0 * hold_last)))
    # disposal=1: each frame is drawn over the previous one, so Pillow may store only the changed rectangle
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=loop,
                   optimize=False, disposal=1)
    return path


def _label_strip(text: str, width: int) -> np.ndarray:
    from PIL import Image, ImageDraw, ImageFont

    strip = Image.new("RGB", (width, _LABEL_HEIGHT), (255, 255, 255))
    try:
        font = ImageFont.load_default(size=16)
    except TypeError:  # Pillow < 10.1: the fixed-size bitmap font
        font = ImageFont.load_default()
    ImageDraw.Draw(strip).text((8, 4), str(text), fill=(17, 17, 17), font=font)
    return np.asarray(strip)


def _pad_width(frame: np.ndarray, width: int) -> np.ndarray:
    if frame.shape[1] == width:
        return frame
    pad = np.full((frame.shape[0], width - frame.shape[1], 3), 255, dtype=np.uint8)
    return np.concatenate([frame, pad], axis=1)


def side_by_side(frames_a: Sequence[np.ndarray], frames_b: Sequence[np.ndarray],
                 labels: Sequence[str] | None = None) -> list[np.ndarray]:
    """Stacks two episodes vertically, frame by frame (``a`` on top); the shorter one holds its last frame.

    Args:
        frames_a: RGB frames ``[H_a, W_a, 3]`` uint8 of the first episode.
        frames_b: RGB frames ``[H_b, W_b, 3]`` uint8 of the second episode.
        labels: two names drawn in a strip above each panel (e.g. ``["DRS-PPO", "CPPO"]``); None: no strips.

    Returns:
        ``max(len(frames_a), len(frames_b))`` frames of height ``H_a + H_b + 4`` (``+ 2 * 26`` with labels) and
        width ``max(W_a, W_b)`` (a narrower panel is padded with white on the right).

    Raises:
        ValueError: an empty episode, or ``labels`` that are not two names.

    Examples:
        >>> import numpy as np
        >>> from drs_torchrl.evaluation.video import side_by_side
        >>> a = [np.zeros((10, 40, 3), np.uint8)] * 3
        >>> b = [np.full((10, 40, 3), 255, np.uint8)] * 5
        >>> out = side_by_side(a, b)
        >>> len(out), out[0].shape
        (5, (24, 40, 3))
        >>> side_by_side(a, b, labels=["A", "B"])[0].shape
        (76, 40, 3)
    """
    if not len(frames_a) or not len(frames_b):
        raise ValueError(f"side_by_side: both episodes need frames (got {len(frames_a)} and {len(frames_b)}).")
    if labels is not None and len(labels) != 2:
        raise ValueError(f"side_by_side: labels must be two names, got {list(labels)!r}.")
    width = max(np.asarray(frames_a[0]).shape[1], np.asarray(frames_b[0]).shape[1])
    strips = [_label_strip(lab, width) for lab in labels] if labels is not None else None
    rule = np.full((_SEPARATOR, width, 3), 40, dtype=np.uint8)
    n = max(len(frames_a), len(frames_b))
    out = []
    for k in range(n):
        fa = _pad_width(np.asarray(frames_a[min(k, len(frames_a) - 1)], dtype=np.uint8)[..., :3], width)
        fb = _pad_width(np.asarray(frames_b[min(k, len(frames_b) - 1)], dtype=np.uint8)[..., :3], width)
        rows = [strips[0], fa, rule, strips[1], fb] if strips is not None else [fa, rule, fb]
        out.append(np.concatenate(rows, axis=0))
    return out
