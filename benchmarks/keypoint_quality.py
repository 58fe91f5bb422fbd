"""Keypoint quality of the propagation backends on the xArm sim, scored against projected landmarks.

    MUJOCO_GL=egl python benchmarks/keypoint_quality.py [--episodes 30 --variant_episodes 10] \
        [--correspondence classical --tracker classical] [--cache outputs/bench/keypoint_rollouts] \
        [--json outputs/bench/keypoint_quality.json]

One annotation, from the ground truth of frame 0 of the seed-0 in-domain episode (the benchmark's 5
points, NAMES), is propagated by the KeypointPipeline (correspondence on frame 0, online tracking
after, depth from the sim for lifting and occlusion) onto expert episodes of every condition of the
success table (VARIANTS): in-domain (other seeds), spawn range x2, an orange and a purple cube (the
annotation saw a teal one), a 5 cm cube (half size 2.5 cm; annotated: 7 cm), 2 and 4 distractor cubes.
Metrics are score-keypoints' own (lerobot_p3po.scoring.metrics): on frames where the landmark is
visible, median / p90 px and the shares within 3 and 5 px; TAP-Vid delta_avg, occlusion accuracy
and average Jaccard; the first frame (correspondence only) apart. Speeds: correspondence seconds
per episode, tracker frames per second (tracker calls only; no rendering or decoding), pipeline
frames per second (tracking + lifting + occlusion). The 3D keypoints are also compared with the
sim's exact 3D landmarks (median cm, every frame): the error the oracle of the success table does not have.

Rollouts are rendered once into --cache (the same frames the recorder writes, before video
compression) and reused by later runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.sims.xarm.expert import episode_phases, run_expert_episode
from lerobot_p3po.sims.xarm.env import LANDMARK_NAMES, XarmLiftEnv
from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings
from lerobot_p3po.scoring import metrics

# The benchmark's point set (benchmarks/run_all.sh, the policy's input).
NAMES = ["object_top_center", "object_top_corner_pp", "object_top_corner_mm", "left_fingertip", "right_fingertip"]
SEL = [LANDMARK_NAMES.index(n) for n in NAMES]
# The success table's evaluation conditions (benchmarks/success_table.py), as env arguments.
VARIANTS = {
    "in_domain": {},
    "spatial_x2": {"cube_xy_range": 0.10},
    "new_colour_orange": {"cube_rgba": [0.9, 0.5, 0.1, 1.0]},
    "new_colour_purple": {"cube_rgba": [0.55, 0.25, 0.8, 1.0]},
    "new_size_small": {"cube_half_size": 0.025},
    "distractors_2": {"num_distractors": 2},
    "distractors_4": {"num_distractors": 4},
}
SEED0 = {v: 1000 * (i + 1) for i, v in enumerate(VARIANTS)}


def rollout(variant: str, seed: int, cache: Path, max_steps: int = 300, env_kwargs: dict | None = None
            ) -> dict[str, np.ndarray]:
    """One expert episode of `variant` (env arguments `env_kwargs`, default VARIANTS[variant]),
    rendered once into `cache`."""
    path = cache / f"{variant}_{seed}.npz"
    if path.is_file():
        ep = dict(np.load(path))
        if "lm3d" in ep:  # rollouts cached before the 3D ground truth was kept are rendered again
            return ep
    env = XarmLiftEnv(**(VARIANTS[variant] if env_kwargs is None else env_kwargs))
    fr: dict[str, list] = {"rgb": [], "depth": [], "lm": [], "lm3d": [], "vis": [], "act": []}

    def keep(obs, act):
        fr["rgb"].append(obs["pixels"])
        fr["depth"].append(obs["depth"][..., 0].astype(np.float16))
        fr["lm"].append(obs["landmarks_px"].reshape(-1, 2))
        fr["lm3d"].append(obs["landmarks_3d"].reshape(-1, 3))
        fr["vis"].append(obs["landmarks_visible"] > 0.5)
        fr["act"].append(act)

    try:
        ok, _ = run_expert_episode(env, seed, max_steps, keep)
        k, t = env.intrinsics, env.world_from_camera
    finally:
        env.close()
    out = {key: np.stack(v) for key, v in fr.items()} | {"K": k, "T": t, "success": np.array(ok)}
    cache.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **out)
    return out


def run_episode(pipe: KeypointPipeline, ep: dict) -> dict:
    pipe.reset()
    n = len(ep["rgb"])
    pts, vis = np.zeros((n, len(NAMES), 2)), np.zeros((n, len(NAMES)), bool)
    p3d = np.zeros((n, len(NAMES), 3))
    t_corr = t_track = t_pipe = 0.0
    tracker_call = pipe.tracker.track
    correspondence_call = pipe.correspondence
    timing = {"track": 0.0, "corr": 0.0}

    class Timed:  # the call timed; every other attribute (the correspondence's scores) the backend's
        def __init__(self, call, key):
            self.call, self.key = call, key

        def __call__(self, img, **kwargs):  # kwargs: the correspondence's at_start (re-detection)
            t0 = time.perf_counter()
            r = self.call(img, **kwargs)
            timing[self.key] += time.perf_counter() - t0
            return r

        def __getattr__(self, name):
            return getattr(self.call, name)

    pipe.tracker.track, pipe.correspondence = Timed(tracker_call, "track"), Timed(correspondence_call, "corr")
    try:
        for t in range(n):
            t0 = time.perf_counter()
            f = pipe(ep["rgb"][t], ep["depth"][t].astype(np.float32), ep["K"], ep["T"])  # T: world-named faces
            if t > 0:
                t_pipe += time.perf_counter() - t0
            pts[t], vis[t], p3d[t] = f.points_2d, f.visible, f.points_3d
    finally:
        pipe.tracker.track, pipe.correspondence = tracker_call, correspondence_call
    t_corr, t_track = timing["corr"], timing["track"]
    gt, gt_vis = ep["lm"][:, SEL], ep["vis"][:, SEL]
    return {"err": np.linalg.norm(pts - gt, axis=-1), "err3d": np.linalg.norm(p3d - ep["lm3d"][:, SEL], axis=-1),
            "gt_vis": gt_vis, "vis": vis, "phase": episode_phases(ep["act"]),
            "t_corr": t_corr, "t_track": t_track, "t_pipe": t_pipe, "frames": n}


def summarise(results: list[dict]) -> dict:
    err = np.concatenate([r["err"] for r in results])
    gv = np.concatenate([r["gt_vis"] for r in results])
    pv = np.concatenate([r["vis"] for r in results])
    ph = np.concatenate([r["phase"] for r in results])
    out = {"overall": metrics(err, gv, pv),
           "first_frame": metrics(np.stack([r["err"][0] for r in results]), np.stack([r["gt_vis"][0] for r in results]),
                                  np.stack([r["vis"][0] for r in results])),
           "points": {n: metrics(err[:, i], gv[:, i], pv[:, i]) for i, n in enumerate(NAMES)},
           "phases": {p: metrics(err[ph == p], gv[ph == p], pv[ph == p]) for p in ("approach", "grasp", "lift")
                      if (ph == p).any()}}
    frames = sum(r["frames"] - 1 for r in results)
    out["speed"] = {
        "correspondence_s_per_episode": float(np.mean([r["t_corr"] for r in results])),
        "tracker_fps": frames / max(sum(r["t_track"] for r in results), 1e-9),
        "pipeline_fps": frames / max(sum(r["t_pipe"] for r in results), 1e-9),
    }
    # The 3D keypoint (what the policy sees) against the exact landmark, every frame, hidden or not.
    err3d = np.concatenate([r["err3d"] for r in results])
    out["error_3d_cm"] = {"median": float(100 * np.median(err3d)), "p90": float(100 * np.percentile(err3d, 90)),
                          "points": {n: float(100 * np.median(err3d[:, i])) for i, n in enumerate(NAMES)}}
    out["episodes"] = len(results)
    return out


def fmt(m: dict) -> str:
    return (f"median_px={m['median_px']:.2f} p90_px={m['p90_px']:.2f} within3={m['within3']:.3f} "
            f"within5={m['within5']:.3f} delta_avg={m['delta_avg']:.3f} oa={m['oa']:.3f} aj={m['aj']:.3f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=30, help="in-domain episodes")
    ap.add_argument("--variant_episodes", type=int, default=10, help="episodes per out-of-domain variant")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--correspondence", default="classical")
    ap.add_argument("--tracker", default="classical")
    ap.add_argument("--tracker_options", default="{}", help="tracker options, JSON (default: the tracker's)")
    ap.add_argument("--settle_frames", type=int, default=None, help="pipeline setting (default: the pipeline's)")
    ap.add_argument("--pipeline", default="{}", help='more pipeline settings, JSON (e.g. {"redetect_held": 0})')
    ap.add_argument("--cache", default="outputs/bench/keypoint_rollouts")
    ap.add_argument("--json", default="outputs/bench/keypoint_quality.json")
    ap.add_argument("--render_only", action="store_true", help="only fill the rollout cache")
    a = ap.parse_args(argv)
    cache = Path(a.cache)
    if a.render_only:
        rollout("in_domain", 0, cache)
        for variant in a.variants.split(","):
            for i in range(a.episodes if variant == "in_domain" else a.variant_episodes):
                rollout(variant, SEED0[variant] + i, cache)
                print(f"rendered {variant} {i + 1}", flush=True)
        return 0
    ref = rollout("in_domain", 0, cache)
    ann = Annotation(points=ref["lm"][0][SEL].tolist(), labels=list(NAMES), image_size=list(ref["rgb"].shape[1:3]),
                     landmarks=list(NAMES), image=ref["rgb"][0])
    pipe = KeypointPipeline(ann, PipelineSettings(
        correspondence=a.correspondence, tracker=a.tracker, options={"tracker": json.loads(a.tracker_options)},
        **json.loads(a.pipeline) | ({} if a.settle_frames is None else {"settle_frames": a.settle_frames})))
    report = {"command": " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])]), "machine": platform.processor()
              or platform.machine(), "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
              "sets": {}}
    t_start = time.time()
    for variant in a.variants.split(","):
        n = a.episodes if variant == "in_domain" else a.variant_episodes
        results = []
        for i in range(n):
            ep = rollout(variant, SEED0[variant] + i, cache)
            results.append(run_episode(pipe, ep))
            print(f"  {variant} {i + 1}/{n}: median {np.median(results[-1]['err'][results[-1]['gt_vis']]):.2f} px",
                  flush=True)
        s = summarise(results)
        report["sets"][variant] = s
        sp = s["speed"]
        print(f"{variant} ({n} episodes): {fmt(s['overall'])}")
        e3 = s["error_3d_cm"]
        print(f"  3D error: median {e3['median']:.2f} cm, p90 {e3['p90']:.2f} cm; per point (median cm) "
              + ", ".join(f"{p} {v:.2f}" for p, v in e3["points"].items()))
        print(f"  first frame: {fmt(s['first_frame'])}")
        for p, m in s["phases"].items():
            print(f"  phase {p}: {fmt(m)}")
        for p, m in s["points"].items():
            print(f"  point {p}: {fmt(m)}")
        print(f"  speed: correspondence {sp['correspondence_s_per_episode']:.2f} s/episode, tracker "
              f"{sp['tracker_fps']:.0f} frames/s, pipeline {sp['pipeline_fps']:.0f} frames/s", flush=True)
    report["wall_s"] = time.time() - t_start
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {a.json} ({report['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
