"""Top-down rendering: real scenes from SUMO, pixels checked where the participants are."""

from __future__ import annotations

import matplotlib.colors as mcolors
import matplotlib.image as mpimg
import numpy as np
import pytest

from drs_torchrl.contract import NodeKind
from drs_torchrl.envs import KIND_COLOURS, MASCSParallelEnv, TopDownRenderer, box_corners, save_png
from drs_torchrl.envs.render import PARKED_COLOUR, participant_colour
from drs_torchrl.sumo_nets.build import net_path


def _rgb(colour: str) -> np.ndarray:
    return np.round(np.array(mcolors.to_rgb(colour)) * 255).astype(int)


_ALL_COLOURS = [*KIND_COLOURS.values(), PARKED_COLOUR]


def _assert_centres_coloured(img: np.ndarray, renderer: TopDownRenderer, participants: dict) -> set[str]:
    """Every participant's centre pixel has a participant colour; returns the colours found where expected."""
    found = set()
    h, w, _ = img.shape
    for pid, rec in participants.items():
        row, col = renderer.data_to_pixel(rec["x"], rec["y"])
        if not (0 <= row < h and 0 <= col < w):
            continue
        # the centre pixel or one of its 8 neighbours (small boxes blend with their outline) has the colour
        patch = img[max(row - 1, 0) : row + 2, max(col - 1, 0) : col + 2].reshape(-1, 3).astype(int)
        want = participant_colour(rec)
        if (np.abs(patch - _rgb(want)).max(-1) <= 3).any():
            found.add(want)
        else:  # overlapping boxes (a crash, a pedestrian next to a car): another participant's colour
            assert any((np.abs(patch - _rgb(c)).max(-1) <= 3).any() for c in _ALL_COLOURS), (pid, patch)
    return found


def test_box_corners_rotation():
    c = box_corners(np.array([10.0]), np.array([5.0]), np.array([np.pi / 2]), np.array([4.0]), np.array([2.0]))[0]
    # heading north: the front-left corner is at (-1 m east, +2 m north) of the centre
    np.testing.assert_allclose(c[0], [9.0, 7.0], atol=1e-12)
    np.testing.assert_allclose(c.mean(axis=0), [10.0, 5.0], atol=1e-12)


@pytest.mark.parametrize("scenario", ["lveb", "opi", "ij"])
def test_env_render_shows_participants_and_png(scenario, tmp_path):
    env = MASCSParallelEnv(scenario, n_av=2, horizon=40, render_mode="rgb_array")
    try:
        obs, _ = env.reset(seed=1)
        for _ in range(15):
            if not env.agents:
                break
            obs, *_ = env.step({a: 0 for a in env.agents})
        frame = env.render()
        participants = env.sim.participants()["participants"]
        renderer = env._renderer
        assert frame.dtype == np.uint8 and frame.shape == (renderer.size[1], renderer.size[0], 3)
        found = _assert_centres_coloured(frame, renderer, participants)
        assert KIND_COLOURS[int(NodeKind.AV)] in found
        # the frame is not blank: road, background and at least two participant colours are present
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 20
        # trajectories were recorded from reset on
        traj = renderer.trajectories
        assert all(len(traj[a]) >= 2 for a in env.possible_agents)

        path = save_png(tmp_path / "scene.png", env.sim.net_file, participants, traj,
                        kinds=renderer.trajectory_kinds, title=scenario, size=(800, 400))
        assert path.stat().st_size > 5_000
        png = (mpimg.imread(path)[..., :3] * 255).round().astype(np.uint8)
        assert png.shape == (400, 800, 3)
        # colours of the participant kinds present in the scene appear in the PNG
        for colour in {participant_colour(r) for r in participants.values()}:
            assert (np.abs(png.astype(int) - _rgb(colour)).max(axis=-1) <= 3).sum() > 10, colour
    finally:
        env.close()


def test_renderer_pixels_are_where_boxes_are_and_errors(tmp_path):
    r = TopDownRenderer(net_path("lveb"), size=(600, 200), bounds=(0.0, -15.0, 60.0, 5.0))
    scene = {
        "av_0": {"kind": NodeKind.AV, "x": 10.0, "y": -4.8, "heading": 0.0, "length": 4.5, "width": 1.8},
        "bv_0": {"kind": NodeKind.BV, "x": 30.0, "y": -8.0, "heading": 0.0, "length": 4.5, "width": 1.8},
        "ped_0": {"kind": NodeKind.PED, "x": 45.0, "y": -1.6, "heading": 1.57, "length": 0.5, "width": 0.5},
    }
    img = r.draw(scene, trajectories=False)
    assert _assert_centres_coloured(img, r, scene) == {KIND_COLOURS[int(k)] for k in NodeKind if k != NodeKind.PAD}
    # a point of empty road 10 m from any box has none of the kind colours
    row, col = r.data_to_pixel(20.0, -4.8)
    assert all(np.abs(img[row, col].astype(int) - _rgb(c)).max() > 30 for c in _ALL_COLOURS)
    # moving the AV moves its pixels
    scene["av_0"]["x"] = 20.0
    img2 = r.draw(scene, trajectories=False)
    assert np.abs(img2[row, col].astype(int) - _rgb(KIND_COLOURS[int(NodeKind.AV)])).max() <= 3
    r.close()
    with pytest.raises(FileNotFoundError, match="does not exist"):
        TopDownRenderer(tmp_path / "missing.net.xml")
    with pytest.raises(ValueError, match="kind"):
        TopDownRenderer(net_path("lveb")).draw({"x": {"kind": 9, "x": 0, "y": 0, "heading": 0, "length": 1, "width": 1}})


def test_native_env_render():
    from drs_torchrl.envs import make_env

    env = make_env("rpc", n_av=2, seed=2, horizon=20)
    try:
        env.reset()
        frame = env.render(size=(500, 200))
        assert frame.shape == (200, 500, 3) and frame.dtype == np.uint8
        found = _assert_centres_coloured(frame, env._renderer, env.sim.participants()["participants"])
        assert KIND_COLOURS[int(NodeKind.AV)] in found and PARKED_COLOUR in found
    finally:
        env.close()


# ---------------------------------------------------------------- episode videos (drs_torchrl.evaluation.video)


def test_episode_frames_gif_and_side_by_side(tmp_path):
    from PIL import Image, ImageSequence

    from drs_torchrl.envs import MaskedRandomPolicy, make_env
    from drs_torchrl.evaluation import episode_frames, play_episode, save_gif, side_by_side

    env = make_env("lveb", n_av=2, horizon=20)
    try:
        traj = play_episode(env, MaskedRandomPolicy(seed=0), seed=3)
        frames = episode_frames(env, MaskedRandomPolicy(seed=0), seed=3, size=(360, 120), title="random")
    finally:
        env.close()
    # one frame at the reset and one per env step of the same episode
    assert len(frames) == traj.shape[0] + 1
    assert all(f.shape == (120, 360, 3) and f.dtype == np.uint8 for f in frames)
    assert KIND_COLOURS[int(NodeKind.AV)] in {c for c in _ALL_COLOURS if (np.abs(frames[0].astype(int) - _rgb(c)).max(-1) <= 3).any()}
    assert not np.array_equal(frames[0], frames[-1])  # the scene moves

    path = save_gif(frames, tmp_path / "sub" / "ep.gif", fps=4)
    assert path.is_file() and path.stat().st_size > 1_000
    with Image.open(path) as gif:
        read = [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(gif)]
    assert len(read) == len(frames) and read[0].shape == frames[0].shape
    # the palette is shared and undithered: colours survive up to the quantisation of the background tones
    assert np.abs(read[-1].astype(int) - frames[-1].astype(int)).mean() < 4

    short = frames[:3]
    stacked = side_by_side(frames, short, labels=["A", "B"])
    assert len(stacked) == len(frames)
    h = stacked[0].shape[0]
    assert h == 2 * 120 + 4 + 2 * 26 and stacked[0].shape[1] == 360
    top, bottom = slice(26, 26 + 120), slice(h - 120, h)
    assert np.array_equal(stacked[-1][top], frames[-1])
    assert np.array_equal(stacked[-1][bottom], short[-1])  # the shorter episode holds its last frame
    assert np.array_equal(stacked[1][bottom], short[1])
    plain = side_by_side(short, [f[:, :200] for f in frames[:2]])  # no labels, narrower panel padded on the right
    assert len(plain) == 3 and plain[0].shape == (244, 360, 3)
    assert (plain[2][124:, 200:] == 255).all() and np.array_equal(plain[2][124:, :200], frames[1][:, :200])
    with pytest.raises(ValueError, match="two names"):
        side_by_side(short, short, labels=["only one"])
    with pytest.raises(ValueError, match="one shape"):
        save_gif([frames[0], frames[0][:, :200]], tmp_path / "bad.gif")
