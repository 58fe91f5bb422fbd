"""First-frame correspondence error on a recorded sim dataset: the annotation's points placed on the
first frame of each episode by the correspondence alone, against the ground-truth landmarks. The
tracker keeps what the first frame gives it (RESULTS.md, twelfth session), so this is where turned
objects are won or lost; it runs in seconds, where a propagation + training + evaluation takes 30 min.

    python benchmarks/first_frame_probe.py benchmarks/out/axes/lift/demos \
        benchmarks/out/axes/lift/annotation.json [--options '{"max_angle_deg": 90}']

ROOT may also be `env:TASK` (XarmLift-v0, XarmPlace-v0): the first frames are the env's resets for
`--seeds A-B` with `--env_kwargs JSON` (a condition no dataset was recorded for, e.g. a new target);
with `--annotate_seed S` the annotation's landmarks are re-clicked from the ground truth of seed S's
reset frame (another resolution, another annotated episode).

Prints per point the median and p90 pixel error and the share within 5 px over the episodes (visible
landmarks only), and the worst episodes; with `--direction A,B` also the error (degrees, in the
image) of the direction from landmark B to landmark A (the two diagonal top corners: the object's
turn, which a policy reads the wrist's yaw from).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.correspondence import make_correspondence
from lerobot_p3po.dataset.columns import LANDMARKS_PX, LANDMARKS_VISIBLE, read_columns
from lerobot_p3po.dataset.frames import episode_frames


def dataset_first_frames(a, ann):
    """(episode, first frame, landmark pixels, visible) of each chosen episode of a recorded dataset."""
    ds = LeRobotDataset("local/probe", root=a.root)
    names = ds.meta.features[LANDMARKS_VISIBLE]["names"]
    cols = [names.index(n) for n in ann.landmarks]
    gt = read_columns(ds.root, [LANDMARKS_PX, LANDMARKS_VISIBLE, "episode_index", "frame_index"])
    eps = range(ds.meta.total_episodes) if a.episodes == "all" else [int(e) for e in a.episodes.split(",")]
    for ep in eps:
        row = np.flatnonzero((gt["episode_index"] == ep) & (gt["frame_index"] == 0))[0]
        rgb, _ = episode_frames(ds, ep, ann.camera, frames=[0])
        yield ep, rgb[0], gt[LANDMARKS_PX][row].reshape(-1, 2)[cols], gt[LANDMARKS_VISIBLE][row].astype(bool)[cols]


def env_first_frames(a, landmarks, first: int, last: int):
    """(seed, reset frame, landmark pixels, visible) of the env `env:TASK` for seeds first..last."""
    import gymnasium as gym

    import lerobot_p3po.sims.xarm as xarm

    env = gym.make(f"{xarm.GYM_NAMESPACE}/{a.root[4:]}", **json.loads(a.env_kwargs)).unwrapped
    cols = [list(env.landmark_names).index(n) for n in landmarks]
    try:
        for seed in range(first, last + 1):
            obs, _ = env.reset(seed=seed)
            yield seed, obs["pixels"], obs["landmarks_px"].reshape(-1, 2)[cols], obs["landmarks_visible"][cols] > 0.5
    finally:
        env.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", help="a dataset recorded by `lerobot-p3po record` (with landmark columns), or env:TASK")
    ap.add_argument("annotation")
    ap.add_argument("--episodes", default="all", help="comma-separated indices, or all")
    ap.add_argument("--backend", default="classical")
    ap.add_argument("--options", default="{}", help="correspondence options, JSON (default: the backend's)")
    ap.add_argument("--per_episode", action="store_true", help="also print every episode's errors")
    ap.add_argument("--seeds", default="2000-2009", help="env:TASK only: first-last seed")
    ap.add_argument("--env_kwargs", default="{}", help="env:TASK only: the env's keyword arguments, JSON")
    ap.add_argument("--annotate_seed", type=int, default=None,
                    help="env:TASK only: annotate the landmarks from this seed's reset frame instead")
    ap.add_argument("--direction", default=None, help="A,B: also the error of the image direction B -> A (degrees)")
    a = ap.parse_args(argv)
    ann = Annotation.load(a.annotation)
    if a.annotate_seed is not None:
        frames = env_first_frames(a, ann.landmarks, a.annotate_seed, a.annotate_seed)
        _, rgb, px, _ = next(frames)
        frames.close()  # its env
        ann = Annotation(points=px.tolist(), labels=list(ann.labels), image_size=list(rgb.shape[:2]),
                         landmarks=list(ann.landmarks), object_ids=ann.object_ids, image=rgb)
    corr = make_correspondence(a.backend, ann, json.loads(a.options))
    if a.root.startswith("env:"):
        first_frames = env_first_frames(a, ann.landmarks, *(int(v) for v in a.seeds.split("-")))
    else:
        first_frames = dataset_first_frames(a, ann)
    errs, seen, eps, turns, took = [], [], [], [], 0.0
    pair = a.direction.split(",") if a.direction else []
    if pair and (len(pair) != 2 or not set(pair) <= set(ann.landmarks)):
        raise SystemExit(f"--direction={a.direction}: give two of the annotation's landmarks, A,B "
                         f"({', '.join(ann.landmarks)})")
    ia, ib = (ann.landmarks.index(n) for n in pair) if pair else (None, None)
    for ep, rgb, px, visible in first_frames:
        t0 = time.perf_counter()
        pts = np.asarray(corr(rgb), np.float32).reshape(-1, 2)
        took += time.perf_counter() - t0
        errs.append(np.linalg.norm(pts - px, axis=-1))
        if ia is not None:
            u, v = pts[ia] - pts[ib], px[ia] - px[ib]
            turns.append(abs(np.degrees(np.arctan2(u[0] * v[1] - u[1] * v[0], u @ v))))
        seen.append(visible)
        eps.append(ep)
    err, seen = np.array(errs), np.array(seen)
    if a.per_episode:
        for ep, e, v in zip(eps, err, seen, strict=True):
            print(f"episode {ep}: " + " ".join(f"{x:.1f}" if ok else "-" for x, ok in zip(e, v, strict=True)))

    def line(name, e):
        return (f"{name:24s} median {np.median(e):5.2f} px  p90 {np.percentile(e, 90):5.2f}"
                f"  within 5 px {np.mean(e < 5):.2f}")

    for k, n in enumerate(ann.landmarks):
        print(line(n, err[seen[:, k], k]))
    print(line("all", err[seen]) + f"  ({len(err)} episodes, {1000 * took / len(err):.0f} ms a frame)")
    if turns:
        t = np.array(turns)
        print(f"direction {a.direction}: median {np.median(t):.1f} deg, p90 {np.percentile(t, 90):.1f}, "
              f"over 15 deg on {int((t > 15).sum())} of {len(t)}")
    worst_err = np.where(seen, err, 0).max(1)
    print("worst episodes: " + ", ".join(f"{eps[i]} ({worst_err[i]:.1f} px)" for i in np.argsort(-worst_err)[:5]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
