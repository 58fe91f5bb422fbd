"""A synthetic recording shaped like an SO-101 arm's (`lerobot-record` with two cameras), written
with LeRobot's own writer: the test and benchmark stand-in for a real-robot dataset.

  observation.images.front, observation.images.wrist   video (480, 640, 3), LeRobot's default codec
  observation.state, action                             float32 (6,) named like SO-101's joints
  30 fps; no depth, no camera_intrinsics (what a plain SO-101 recording has)

Each camera sees three coloured objects (a disc, a square and a triangle, each with a light mark)
that glide over a textured table: the points clicked on them move from frame to frame, so tracking has something to
follow. Rendering is a few cv2 calls per frame (no sim, no GPU).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

SO101_JOINTS = ["shoulder_pan.pos", "shoulder_lift.pos", "elbow_flex.pos", "wrist_flex.pos", "wrist_roll.pos",
                "gripper.pos"]
CAMERAS = ("observation.images.front", "observation.images.wrist")
HEIGHT, WIDTH, FPS = 480, 640, 30
RADIUS = 28  # objects' half size, pixels
# Object colours (RGB) and their centres at t = 0 on the front camera, in pixels (x, y).
# Their paths never cross (on either camera): occlusion is not what these data test.
OBJECTS = {"disc": ((220, 40, 40), (170, 200)), "square": ((40, 170, 60), (470, 180)),
           "triangle": ((40, 80, 220), (320, 330))}


def object_centres(episode: int, t: int, camera: int = 0) -> dict[str, tuple[float, float]]:
    """Where each object's centre is (pixels) at frame t of an episode, on camera 0 (front) or 1 (wrist).
    Episodes start the objects at different places; the wrist camera sees the scene mirrored and
    shifted (at the same size: the classical correspondence misplaced objects drawn 1.3x larger,
    see render)."""
    out = {}
    for i, (name, (_, (x0, y0))) in enumerate(OBJECTS.items()):
        phase = 0.7 * episode + 2.1 * i
        x = x0 + 15 * np.sin(phase) + 40 * np.sin(0.05 * t + phase)  # up to 2 pixels per frame at 30 fps
        y = y0 + 10 * np.cos(phase) + 20 * np.cos(0.04 * t + phase)
        if camera == 1:
            x, y = WIDTH - x + 10, y + 15
        out[name] = (float(x), float(y))
    return out


def marks(episode: int, t: int, camera: int = 0) -> np.ndarray:
    """(3, 2) pixels of the objects' marks (where a person would click): the disc's dark dot, the
    square's yellow corner (its centre), the triangle's white dot."""
    c = object_centres(episode, t, camera)
    return np.array([c["disc"], c["square"], (c["triangle"][0], c["triangle"][1] + 10)], np.float64)


def _table(camera: int) -> np.ndarray:
    """A wood-like, textured background (the same every frame: a static table)."""
    rng = np.random.default_rng(100 + camera)
    noise = rng.integers(0, 40, (HEIGHT // 8, WIDTH // 8, 1), dtype=np.uint8)
    import cv2

    noise = cv2.resize(noise, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)[..., None]
    base = np.array([150, 120, 90], np.uint8) if camera == 0 else np.array([130, 130, 140], np.uint8)
    grain = (10 * np.sin(np.arange(WIDTH) / 7.0)).astype(np.int16)[None, :, None]
    return np.clip(base.astype(np.int16) + noise.astype(np.int16) + grain, 0, 255).astype(np.uint8)


def render(episode: int, t: int, camera: int, table: np.ndarray) -> np.ndarray:
    """One RGB frame (480, 640, 3) uint8."""
    import cv2

    img = table.copy()
    r = RADIUS
    for name, (x, y) in object_centres(episode, t, camera).items():
        colour = OBJECTS[name][0]
        if name == "disc":
            cv2.circle(img, (round(x), round(y)), r, colour, -1, cv2.LINE_AA)
            # A dark mark: a light one was matched onto the square's light patch by the classical
            # correspondence (a bright blob on a darker surround, both).
            cv2.circle(img, (round(x), round(y)), r // 3, (60, 10, 20), -1, cv2.LINE_AA)
        elif name == "square":
            cv2.rectangle(img, (round(x - r), round(y - r)), (round(x + r), round(y + r)), colour, -1)
            cv2.rectangle(img, (round(x - r // 2), round(y - r // 2)), (round(x), round(y)), (240, 240, 60), -1)
        else:
            tri = np.array([[x, y - r], [x - r, y + r], [x + r, y + r]], np.int32)
            cv2.fillPoly(img, [tri], colour, cv2.LINE_AA)
            cv2.circle(img, (round(x), round(y + 10)), r // 4, (245, 245, 245), -1, cv2.LINE_AA)
    return img


def make_so101_dataset(root: Path, episodes: int = 3, length: int = 40, repo_id: str = "local/so101_synthetic",
                       depth: bool = False):
    """Writes the dataset at `root` (must not exist) with LeRobotDataset.create/add_frame/save_episode/
    finalize and LeRobot's default encoders. `depth`: also a RealSense-style native depth map
    `observation.images.front_depth` (uint16 millimetres, as LeRobot's RealSense camera gives it)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    joints = {"dtype": "float32", "shape": (6,), "names": list(SO101_JOINTS)}
    # As lerobot-record writes cameras (hw_to_dataset_features): info carries only is_depth_map.
    features = {cam: {"dtype": "video", "shape": (HEIGHT, WIDTH, 3), "names": ["height", "width", "channels"],
                      "info": {"is_depth_map": False}} for cam in CAMERAS}
    if depth:
        features["observation.images.front_depth"] = {"dtype": "video", "shape": (HEIGHT, WIDTH, 1),
                                                      "names": ["height", "width", "channels"],
                                                      "info": {"is_depth_map": True}}
    features |= {"observation.state": joints, "action": dict(joints)}
    ds = LeRobotDataset.create(repo_id, fps=FPS, features=features, root=root, robot_type="so101_follower",
                               use_videos=True)
    tables = [_table(c) for c in range(len(CAMERAS))]
    for ep in range(episodes):
        for t in range(length):
            q = np.sin(0.05 * t + np.arange(6) + ep).astype(np.float32) * 30  # degrees, smooth
            frame = {cam: render(ep, t, c, tables[c]) for c, cam in enumerate(CAMERAS)}
            if depth:
                frame["observation.images.front_depth"] = depth_mm(ep, t)
            ds.add_frame(frame | {"observation.state": q, "action": q + 1.0, "task": "Pick up the red disc."})
        ds.save_episode()
    ds.finalize()
    return ds


def depth_mm(episode: int, t: int) -> np.ndarray:
    """The front camera's depth (480, 640, 1) uint16 mm: a table plane sloping from 0.9 m to 0.7 m
    down the image, the objects 5 cm nearer (flat tops)."""
    import cv2

    rows = np.linspace(900, 700, HEIGHT, dtype=np.float32)[:, None]
    d = np.repeat(rows, WIDTH, axis=1)
    for x, y in object_centres(episode, t, 0).values():
        cv2.circle(d, (round(x), round(y)), RADIUS, float(rows[min(max(round(y), 0), HEIGHT - 1), 0] - 50), -1)
    return d.round().astype(np.uint16)[..., None]
