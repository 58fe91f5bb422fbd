"""CoTracker3 online point tracking (Karaev et al.), the tracker of P3-PO (paper §III-B).

CoTracker's code and weights are CC-BY-NC and not on PyPI: they are never vendored here. The model
is what a user loads with `torch.hub.load("facebookresearch/co-tracker", "cotracker3_online")`
(`repo` may be a local clone, loaded with source="local"). Its online protocol:
  - frames are float 0-255, (B, T, 3, H, W);
  - the first call, `is_first_step=True` with `queries` (B, N, 3: t, x, y), only starts the video;
  - then the model is called on windows of 2*step frames every step frames (step = window_len/2 = 8),
    the window starting at the model's own online index; it returns tracks (B, T', N, 2) and
    visibility (B, T', N) for every frame so far, the last being the window's last frame.
As the official code, a 6x6 support grid of points is tracked along with the queries (it gives the
model context) and dropped from the output; a point is visible when the model's visibility
(times confidence) exceeds 0.6 (the hub predictor applies that threshold itself).

The tracker is online, one frame per call. CoTracker only advances its state by whole steps, so
between two steps each frame is answered by a *speculative* call: the window so far (between step+1
and 2*step frames, which the model pads to full length itself) is run, its last frame read, and the
model's online state (its `online_*` attributes) restored, so the committed windows are exactly
the ones the demo protocol sends. The official code instead patched CoTracker to move one frame
at a time; this needs no patch, at one model call per frame.
"""

from __future__ import annotations

import copy
import os
from collections import deque
from dataclasses import dataclass
from urllib.error import URLError

import numpy as np
import torch

from lerobot_p3po.errors import P3POError
from lerobot_p3po.pretrained import check_image


def support_grid(size: int, height: int, width: int) -> np.ndarray:
    """(size*size, 2) [x, y] points on a regular grid with a small margin, as CoTracker's get_points_on_a_grid."""
    if size <= 0:
        return np.zeros((0, 2), np.float32)
    margin = width / 64
    xs = np.linspace(margin, width - 1 - margin, size)
    ys = np.linspace(margin, height - 1 - margin, size)
    gx, gy = np.meshgrid(xs, ys)
    return np.stack([gx.ravel(), gy.ravel()], axis=1).astype(np.float32)


def load_hub_model(repo: str, model: str):
    """torch.hub.load(repo, model): a local directory with source="local", else GitHub (cached by torch.hub)."""
    local = os.path.isdir(repo)
    try:
        if local:
            return torch.hub.load(repo, model, source="local", trust_repo=True)
        return torch.hub.load(repo, model, source="github", trust_repo=True)
    except (OSError, URLError, RuntimeError, ImportError, AttributeError) as e:
        cause = " ".join(f"{e.__class__.__name__}: {e}".split())[:200]
        raise P3POError(
            f"could not load CoTracker with torch.hub.load('{repo}', '{model}') ({cause}): run once with "
            "network (torch.hub caches the code and the checkpoint under ~/.cache/torch/hub), or pass a local "
            "clone of github.com/facebookresearch/co-tracker with --cotracker.repo=/path/to/co-tracker "
            "(its checkpoint must be in torch.hub's cache)"
        ) from None


@dataclass
class CoTrackerOptions:
    """`--cotracker.*`: the official P3-PO code's settings (window 16, 6x6 support grid, visibility 0.6)."""

    repo: str = "facebookresearch/co-tracker"
    """torch.hub repo, or a local clone of it (loaded with source=local)."""
    model: str = "cotracker3_online"
    """The hub entry point."""
    grid_size: int = 6
    """Support grid (grid_size x grid_size) tracked around the points (official: 6x6)."""
    visibility_threshold: float = 0.6
    """A point is visible where the model's visibility exceeds this."""
    device: str = "cpu"
    """torch device of the model."""


class CoTrackerOnline:
    """Tracker(annotation, CoTrackerOptions): .init(image, points) -> visible, .track(image) -> (points, visible)."""

    Options = CoTrackerOptions

    def __init__(self, annotation=None, options: CoTrackerOptions | None = None):
        o = options or CoTrackerOptions()
        repo, model, grid_size, visibility_threshold, device = (
            o.repo, o.model, o.grid_size, o.visibility_threshold, o.device)
        self.device = torch.device(device)
        self.model = load_hub_model(repo, model).to(self.device).eval()
        self.step = int(getattr(self.model, "step", 8))
        self.grid_size = int(grid_size)
        self.visibility_threshold = float(visibility_threshold)
        self._frames: deque = deque(maxlen=2 * self.step)
        self._num_points = 0
        # Points are tracked one by one; for lifting they move as one group.
        self.groups = [np.arange(annotation.num_points)] if annotation is not None else []
        self._num_frames = 0  # frames seen since init, the init frame included
        self._window_start = 0  # the model's online index: first frame of its current window

    def _state_modules(self):
        return [m for m in self.model.modules() if any(k.startswith("online_") for k in vars(m))]

    def _snapshot(self):
        return [
            (m, copy.deepcopy({k: v for k, v in vars(m).items() if k.startswith("online_")}))
            for m in self._state_modules()
        ]

    @staticmethod
    def _restore(snapshot) -> None:
        for m, state in snapshot:
            for k, v in state.items():
                setattr(m, k, v)

    def _chunk(self, frames) -> torch.Tensor:
        video = torch.from_numpy(np.stack(list(frames))).to(self.device)  # (T, H, W, 3) uint8
        return video.permute(0, 3, 1, 2)[None].float()  # (1, T, 3, H, W) float 0-255

    @torch.no_grad()
    def init(self, image: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Start a new video at `image` with the points (K, 2) to track; all of them are visible."""
        image = check_image(image)
        h, w = image.shape[:2]
        pts = np.asarray(points, np.float32).reshape(-1, 2)
        self._num_points = len(pts)
        self.groups = [np.arange(len(pts))]
        queries = np.concatenate([pts, support_grid(self.grid_size, h, w)])
        queries = torch.from_numpy(np.concatenate([np.zeros((len(queries), 1), np.float32), queries], 1))
        self._frames.clear()
        self._frames.append(image)
        self.model(self._chunk(self._frames), is_first_step=True, queries=queries[None].to(self.device))
        self._num_frames, self._window_start = 1, 0
        return np.ones(len(pts), bool)

    @torch.no_grad()
    def track(self, image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Points (K, 2) and visibility (K,) in `image`, the next frame of the video."""
        if self._num_frames == 0:
            raise P3POError("CoTrackerOnline.track called before init: call init(first_frame, points) first")
        image = check_image(image)
        self._frames.append(image)
        self._num_frames += 1
        window = self._num_frames - self._window_start  # frames of the model's current window so far
        commit = window == 2 * self.step
        snapshot = None if commit else self._snapshot()
        try:
            tracks, vis = self.model(self._chunk(list(self._frames)[-window:]))
        finally:
            if snapshot is not None:
                self._restore(snapshot)
        if commit:
            self._window_start += self.step
        points = tracks[0, -1, : self._num_points].float().cpu().numpy()
        vis = vis[0, -1, : self._num_points]
        visible = (
            vis.cpu().numpy().astype(bool)
            if vis.dtype == torch.bool
            else (vis.float().cpu().numpy() > self.visibility_threshold)
        )
        return points.astype(np.float32), visible
