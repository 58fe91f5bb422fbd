"""Keypoint quality on the paper's generalisation axes in the xArm sim (issue 13): turned objects
and new shapes, scored against the sim's landmarks, for annotations made on several episodes.

    MUJOCO_GL=egl python benchmarks/keypoint_shapes.py [--episodes 6 --annotations 5] \
        [--cache outputs/bench/shape_rollouts] [--json outputs/bench/keypoint_shapes.json] \
        [--tracker_angle_step 3 --corr_max_angle 0] [--corr_options JSON --tracker_options JSON]

The benchmark's 5 points (keypoint_quality.NAMES) are annotated from the ground truth of the first
frame of each of `--annotations` training-domain episodes (a [cube,box] drawn per episode, yaw
within +-45 degrees, seeds 94000...): every annotation is propagated by the KeypointPipeline onto
every condition's episodes, and each condition reports its WORST annotation (the issue's target
holds for an annotation made on any episode, not a chosen one) and the median over annotations.
Rollouts are rendered once into --cache and reused. Each annotation carries the `starts` that
`propagate` would write on a training set of `--starts` episodes (seeds 94100...): the median and
spread of the points the pipeline puts on their first frames (0: none, as before the
thirty-eighth session).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).parent))

from keypoint_quality import NAMES, SEL, fmt, rollout, run_episode, summarise  # noqa: E402

from lerobot_p3po.processors.propagate import starts_of  # noqa: E402
from lerobot_p3po.sims.xarm import XarmLiftEnv  # noqa: E402

from lerobot_p3po.annotation import Annotation  # noqa: E402
from lerobot_p3po.pipeline import KeypointPipeline, PipelineSettings  # noqa: E402
from lerobot_p3po.top_face import face_coords  # noqa: E402

YAW = {"control_yaw": True}
TRAINING = {"object": "[cube,box]", "object_yaw_range": 45, **YAW}
CONDITIONS = {  # name: (env kwargs, first seed)
    "rotated_90": ({"object": "[cube,box]", "object_yaw_range": 90, **YAW}, 95000),
    "cylinder": ({"object": "cylinder", "object_yaw_range": 90, **YAW}, 95100),
    "prism": ({"object": "prism", "object_yaw_range": 90, **YAW}, 95200),
    "capsule": ({"object": "capsule", "object_yaw_range": 90, **YAW}, 95300),
    "cylinder_yellow_2_distractors": ({"object": "cylinder", "object_yaw_range": 45, "num_distractors": 2,
                                       "cube_rgba": [0.9, 0.8, 0.15, 1.0], **YAW}, 95400),
}
ANNOTATION_SEED0 = 94000
STARTS_SEED0 = 94100


def measured_starts(pipe: KeypointPipeline, seeds) -> list[list[float]]:
    """Annotation.starts as `propagate` measures them: the pipeline's first-frame points on the
    training-domain episodes `seeds` (env resets only: the first frame is all it needs)."""
    env = XarmLiftEnv(**TRAINING)
    first = []
    try:
        for sd in seeds:
            obs, _ = env.reset(seed=sd)
            pipe.reset()
            first.append(pipe(obs["pixels"], obs["depth"][..., 0], env.intrinsics, env.world_from_camera).points_2d)
    finally:
        env.close()
    return starts_of(np.stack(first))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=6, help="episodes per condition")
    ap.add_argument("--annotations", type=int, default=5, help="annotations, each on another episode's first frame")
    ap.add_argument("--conditions", default=",".join(CONDITIONS))
    ap.add_argument("--tracker_angle_step", type=float, default=None, help="tracker option (default: the tracker's)")
    ap.add_argument("--corr_max_angle", type=float, default=None, help="correspondence option (default: its own)")
    ap.add_argument("--tracker_options", default="{}", help="more tracker options, JSON")
    ap.add_argument("--corr_options", default="{}", help="more correspondence options, JSON")
    ap.add_argument("--object_ids", default="0,0,0,1,1", help="the annotation's object of each point")
    ap.add_argument("--no_top_faces", action="store_true", help="annotations without their top faces")
    ap.add_argument("--no_world_names", action="store_true",
                    help="top faces named by the correspondence, not after the world's axes (before the 40th session)")
    ap.add_argument("--starts", type=int, default=30, help="training episodes the annotations' starts come from")
    ap.add_argument("--cache", default="outputs/bench/shape_rollouts")
    ap.add_argument("--json", default="outputs/bench/keypoint_shapes.json")
    a = ap.parse_args(argv)
    cache = Path(a.cache)
    options = {}
    options["tracker"] = json.loads(a.tracker_options)
    if a.tracker_angle_step is not None:
        options["tracker"]["angle_step_deg"] = a.tracker_angle_step
    options["correspondence"] = json.loads(a.corr_options)
    if a.corr_max_angle is not None:
        options["correspondence"]["max_angle_deg"] = a.corr_max_angle
    pipes = []
    for i in range(a.annotations):
        ref = rollout("training", ANNOTATION_SEED0 + i, cache, env_kwargs=TRAINING)
        ann = Annotation(points=ref["lm"][0][SEL].tolist(), labels=list(NAMES), image_size=list(ref["rgb"].shape[1:3]),
                         landmarks=list(NAMES), image=ref["rgb"][0],
                         object_ids=[int(i) for i in a.object_ids.split(",")])
        if not a.no_top_faces:  # as `annotate` does on a dataset with depth and extrinsics (lerobot_p3po/top_face.py)
            world = None if a.no_world_names else ref["T"]
            ann.top_face = face_coords(ref["depth"][0].astype(np.float32), ref["K"], ann.points_array,
                                       ann.image_size, ann.object_ids, world)
            ann.top_face_world = world is not None or None
        if a.starts:  # as `propagate` writes them on a training set of that many episodes
            ann.starts = measured_starts(KeypointPipeline(ann, PipelineSettings(options=options)),
                                         range(STARTS_SEED0, STARTS_SEED0 + a.starts))
        pipes.append(KeypointPipeline(ann, PipelineSettings(options=options)))
    report = {"command": " ".join(["keypoint_shapes.py", *(argv if argv is not None else sys.argv[1:])]),
              "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "conditions": {}}
    for name in a.conditions.split(","):
        kwargs, seed0 = CONDITIONS[name]
        eps = [rollout(name, seed0 + i, cache, env_kwargs=kwargs) for i in range(a.episodes)]
        per_ann = [summarise([run_episode(p, ep) for ep in eps]) for p in pipes]
        worst = min(range(len(per_ann)), key=lambda i: per_ann[i]["overall"]["delta_avg"])
        report["conditions"][name] = {"worst_annotation": worst, "per_annotation": per_ann}
        print(f"{name} ({a.episodes} episodes, worst of {len(pipes)} annotations: #{worst}): "
              f"{fmt(per_ann[worst]['overall'])}")
        print(f"  first frame: {fmt(per_ann[worst]['first_frame'])}")
        for p, m in per_ann[worst]["points"].items():
            print(f"  point {p}: {fmt(m)}")
        keys = ("median_px", "within5", "delta_avg", "oa")
        med = {k: float(np.median([r["overall"][k] for r in per_ann])) for k in keys}
        print("  median over annotations: " + " ".join(f"{k}={v:.3f}" for k, v in med.items()), flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(report, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
