"""`make demo`: P3-PO end to end on the xArm sim, offline, on the CPU, through the real commands.

    record (scripted expert) -> annotate (one frame) -> propagate (correspondence + tracking +
    lifting) -> score the keypoints against the sim's ground truth -> lerobot-train p3po ->
    lerobot-eval with online keypoints -> success rate

Every stage writes under --output_dir and is skipped when its result already exists, so an
interrupted demo resumes where it stopped. Flags: --output_dir, --num_episodes, --steps,
--eval_episodes, --points (landmark names used as the "click").
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
# The demo's click: two cube corners and the centre of its top face, and a point on each finger
# (the policy then sees where the gripper is, and how open, without proprioception, as in the paper).
# Points on surfaces only: a free-space point (gripper_center) has nothing to track or lift.
DEFAULT_POINTS = "object_top_center,object_top_corner_pp,object_top_corner_mm,left_fingertip,right_fingertip"


def stage(name: str, done: Path, cmd: list[str]) -> None:
    if done.exists():
        print(f"[demo] {name}: already done ({done})")
        return
    print(f"[demo] {name}: {' '.join(cmd)}", flush=True)
    t = time.time()
    r = subprocess.run(cmd, env={**os.environ, "HF_HUB_OFFLINE": "1"})
    if r.returncode != 0:
        sys.exit(f"[demo] {name} failed (exit {r.returncode}); fix the error above and re-run `make demo`")
    print(f"[demo] {name}: {time.time() - t:.0f} s", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output_dir", default="outputs/demo")
    p.add_argument("--num_episodes", type=int, default=10)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--eval_episodes", type=int, default=10)
    p.add_argument("--points", default=DEFAULT_POINTS)
    a = p.parse_args()
    out = Path(a.output_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    src, kp, ann = out / "xarm_lift", out / "xarm_lift_kp", out / "annotation.json"
    train, ev = out / "train", out / "eval"
    cli = str(BIN / "lerobot-p3po")

    stage("record demonstrations", src, [
        cli, "record", "--env.type=xarm", "--dataset.repo_id=local/xarm_lift", f"--dataset.root={src}",
        f"--num_episodes={a.num_episodes}", "--seed=0"])
    stage("annotate one frame", ann, [
        cli, "annotate", "--dataset.repo_id=local/xarm_lift", f"--dataset.root={src}", "--episode=0",
        "--frame=0", f"--from_landmarks={a.points}", f"--output={ann}"])
    stage("propagate keypoints", kp, [
        cli, "propagate", "--dataset.repo_id=local/xarm_lift", f"--dataset.root={src}", f"--annotation={ann}",
        "--output.repo_id=local/xarm_lift_kp", f"--output.root={kp}", "--output.points_only=true",
        "--correspondence=classical", "--tracker=classical", "--depth=dataset"])
    score = out / "keypoint_scores.txt"
    if not score.exists():
        r = subprocess.run([cli, "score-keypoints", f"--dataset.root={kp}"], capture_output=True, text=True)
        if r.returncode != 0:
            sys.exit(f"[demo] score-keypoints failed:\n{r.stderr}")
        score.write_text(r.stdout)
    print("[demo] keypoints vs ground truth:", score.read_text().strip().splitlines()[-1])
    shown = min(1, a.num_episodes - 1)  # episode 0 holds the annotated frame: show another one
    overlay = out / f"tracked_points_episode{shown}.mp4"
    stage(f"draw the tracked points of episode {shown}", overlay, [
        cli, "visualize", f"--dataset.root={kp}", f"--source_root={src}", f"--episode={shown}",
        f"--output={overlay}"])
    if (train / "checkpoints" / "last").exists() is False and train.exists():
        shutil.rmtree(train)  # lerobot-train refuses an existing output_dir without a finished run
    stage("train p3po", train / "checkpoints" / "last", [
        str(BIN / "lerobot-train"), "--policy.type=p3po",
        "--dataset.repo_id=local/xarm_lift_kp",
        f"--dataset.root={kp}", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
        f"--steps={a.steps}", "--batch_size=64", "--num_workers=0", f"--save_freq={a.steps}",
        "--log_freq=200", f"--output_dir={train}"])
    stage("evaluate online (lerobot-eval)", ev / "eval_info.json", [
        str(BIN / "lerobot-eval"), f"--policy.path={train}/checkpoints/last/pretrained_model",
        "--env.type=xarm", f"--eval.n_episodes={a.eval_episodes}", "--eval.batch_size=1",
        "--policy.device=cpu", "--seed=1000", f"--output_dir={ev}"])
    info = json.loads((ev / "eval_info.json").read_text())["overall"]
    n = int(info["n_episodes"])
    k = round(info["pc_success"] * n / 100)
    print(f"\n[demo] results in {out}")
    print(f"[demo]   dataset:     {src}\n[demo]   keypoints:   {kp}\n[demo]   tracked:     {overlay}\n"
          f"[demo]   checkpoint:  {train}/checkpoints/last/pretrained_model\n[demo]   eval videos: {ev}/videos")
    print(f"[demo] P3-PO success on {n} new in-domain episodes: {k}/{n} ({info['pc_success']:.0f}%)")


if __name__ == "__main__":
    main()
