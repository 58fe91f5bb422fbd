"""`make demo`: P3-PO end to end on the xArm sim, offline, on the CPU, through the real commands.

    record (scripted expert) -> annotate (one frame) -> propagate (correspondence + tracking +
    lifting) -> score the keypoints against the sim's ground truth -> lerobot-train p3po ->
    lerobot-eval with online keypoints -> success rate -> a side-by-side video of one evaluation
    episode (the camera | the points the policy tracked online)

Every stage writes under --output_dir and is skipped when its result already exists, so an
interrupted demo resumes where it stopped. Flags: --output_dir, --num_episodes, --steps,
--eval_episodes, --points (landmark names used as the "click"). The defaults fit in 15 minutes
on a 2-core CPU after set-up (benchmarks/RESULTS.md, "make demo").
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

BIN = Path(sys.executable).parent
# The demo's click: two cube corners and the centre of its top face, and a point on each finger
# (the points show where the gripper is and how open; the policy also reads the robot state, its default).
# Points on surfaces only: a free-space point (gripper_center) has nothing to track or lift.
DEFAULT_POINTS = "object_top_center,object_top_corner_pp,object_top_corner_mm,left_fingertip,right_fingertip"


def stage(name: str, done: Path, cmd: list[str], here: bool = False) -> None:
    if done.exists():
        print(f"[demo] {name}: already done ({done})")
        return
    print(f"[demo] {name}: {' '.join(cmd)}", flush=True)
    t = time.time()
    rc = in_process(cmd) if here else subprocess.run(cmd).returncode
    if rc != 0:
        sys.exit(f"[demo] {name} failed (exit {rc}); fix the error above and re-run `make demo`")
    print(f"[demo] {name}: {time.time() - t:.0f} s", flush=True)


def in_process(cmd: list[str]) -> int:
    """`lerobot-p3po <command> ...` run in this process: the same code as the command line, without a
    new interpreter importing LeRobot again (8-10 s each on a 2-core CPU, RESULTS.md, thirty-seventh
    session). Recording (its own worker processes), lerobot-train and lerobot-eval stay subprocesses."""
    from lerobot_p3po.cli import main as p3po_cli

    return p3po_cli(cmd[1:])


def bf16_is_fast() -> bool:
    """Whether bf16 autocast speeds training up on this CPU: on one with bf16 matrix units (AMX,
    AVX512-BF16) the demo's steps are 1.6x faster; elsewhere torch emulates bf16, and a step is ~35x
    slower than in fp32 (an AVX2-only AMD EPYC, RESULTS.md, thirty-fourth session). Deployment is fp32."""
    import torch  # here, not at the top: the demo's other stages are subprocesses

    return any(getattr(torch.cpu, f, lambda: False)() for f in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output_dir", default="outputs/demo")
    p.add_argument("--num_episodes", type=int, default=20)
    # 2000 steps: 20/20 on the demo's seeds and 29/30 on held-out ones (3000-3029), as many as 3000 steps
    # gave, in two thirds of the time (RESULTS.md, thirty-seventh session).
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--eval_episodes", type=int, default=20)
    p.add_argument("--points", default=DEFAULT_POINTS)
    a = p.parse_args()
    os.environ["HF_HUB_OFFLINE"] = "1"  # for this process's stages and the subprocesses: all local
    os.environ.setdefault("MUJOCO_GL", "egl")  # the side-by-side rollout renders here (before MuJoCo's import)
    t_start = time.time()
    out = Path(a.output_dir).resolve()
    out.mkdir(parents=True, exist_ok=True)
    src, kp, ann = out / "xarm_lift", out / "xarm_lift_kp", out / "annotation.json"
    train, ev = out / "train", out / "eval"
    cli = str(BIN / "lerobot-p3po")

    stage("record demonstrations", src, [
        cli, "record", "--env.type=xarm", "--dataset.repo_id=local/xarm_lift", f"--dataset.root={src}",
        # Two processes: one keeps the other core busy encoding already, so -15%, not -50% (RESULTS.md).
        f"--num_episodes={a.num_episodes}", "--seed=0", "--num_workers=2"])
    stage("annotate one frame", ann, [
        cli, "annotate", "--dataset.repo_id=local/xarm_lift", f"--dataset.root={src}", "--episode=0",
        "--frame=0", f"--from_landmarks={a.points}", f"--output={ann}"], here=True)
    stage("propagate keypoints", kp, [
        cli, "propagate", "--dataset.repo_id=local/xarm_lift", f"--dataset.root={src}", f"--annotation={ann}",
        "--output.repo_id=local/xarm_lift_kp", f"--output.root={kp}", "--output.points_only=true",
        "--correspondence=classical", "--tracker=classical", "--depth=dataset"], here=True)
    score = out / "keypoint_scores.txt"
    if not score.exists():
        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):
            rc = in_process([cli, "score-keypoints", f"--dataset.root={kp}"])
        if rc != 0:
            sys.exit("[demo] score-keypoints failed; fix the error above and re-run `make demo`")
        score.write_text(printed.getvalue())
    print("[demo] keypoints vs ground truth:", score.read_text().strip().splitlines()[-1])
    shown = min(1, a.num_episodes - 1)  # episode 0 holds the annotated frame: show another one
    overlay = out / f"tracked_points_episode{shown}.mp4"
    stage(f"draw the tracked points of episode {shown}", overlay, [
        cli, "visualize", f"--dataset.root={kp}", f"--source_root={src}", f"--episode={shown}",
        f"--output={overlay}"], here=True)
    if (train / "checkpoints" / "last").exists() is False and train.exists():
        shutil.rmtree(train)  # lerobot-train refuses an existing output_dir without a finished run
    stage("train p3po", train / "checkpoints" / "last", [
        str(BIN / "lerobot-train"), "--policy.type=p3po",
        "--dataset.repo_id=local/xarm_lift_kp",
        f"--dataset.root={kp}", "--policy.device=cpu", "--policy.push_to_hub=false", "--wandb.enable=false",
        f"--steps={a.steps}", "--batch_size=64", "--num_workers=0", f"--save_freq={a.steps}",
        *(["--policy.use_amp=true"] if bf16_is_fast() else []), "--log_freq=200", f"--output_dir={train}"])
    stage("evaluate online (lerobot-eval)", ev / "eval_info.json", [
        str(BIN / "lerobot-eval"), f"--policy.path={train}/checkpoints/last/pretrained_model",
        # Two envs at once (LeRobot's async vector env): rendering is most of a step, and the second
        # core would idle. Not bit-identical to one at a time (float sums; RESULTS.md, session 15).
        "--env.type=xarm", f"--eval.n_episodes={a.eval_episodes}", "--eval.batch_size=2",
        "--policy.device=cpu", "--seed=1000", f"--output_dir={ev}"])
    info = json.loads((ev / "eval_info.json").read_text())["overall"]
    n = int(info["n_episodes"])
    k = round(info["pc_success"] * n / 100)
    side = out / "eval_episode0_side_by_side.mp4"
    if not side.exists():  # lerobot-eval's first episode (seed 1000) again, with the tracked points drawn
        print("[demo] side-by-side video of evaluation episode 0", flush=True)
        side_by_side_video(side, str(train / "checkpoints" / "last" / "pretrained_model"))
    score_line, pct = score.read_text().strip().splitlines()[-1], info["pc_success"]
    table = f"""
| what | result |
|---|---|
| P3-PO success on {n} new in-domain episodes (lerobot-eval, seeds 1000-{999 + n}) | **{k}/{n} ({pct:.0f}%)** |
| keypoints vs the sim's ground truth ({a.num_episodes} training episodes) | `{score_line}` |
| demonstrations / training steps | {a.num_episodes} / {a.steps} |
| side-by-side video (camera, tracked points) | {side} |
| tracked points on a training episode | {overlay} |
| lerobot-eval videos | {ev}/videos |
| checkpoint | {train}/checkpoints/last/pretrained_model |
| this run | {(time.time() - t_start) / 60:.1f} min (stages already done are skipped) |
"""
    (out / "summary.md").write_text(table)
    print(f"\n[demo] results in {out} (also in {out / 'summary.md'}):{table}")


def side_by_side_video(path: Path, checkpoint: str) -> None:
    """Plays evaluation episode 0 (seed 1000) with the checkpoint and writes camera | tracked points."""
    import lerobot_policy_p3po  # noqa: F401  (registers p3po and xarm)
    from lerobot_p3po.sims.rollout import load_policy, rollout, side_by_side
    from lerobot_p3po.sims.xarm import XarmLiftEnv
    from lerobot_p3po.visualize import write_mp4

    policy, pre, post = load_policy(checkpoint)
    env = XarmLiftEnv()
    ok, raw, drawn = rollout(policy, pre, post, env, seed=1000)
    env.close()
    write_mp4(side_by_side(raw, drawn), path, fps=15)
    print(f"[demo] wrote {path} ({len(raw)} frames, {'success' if ok else 'failure'})")

if __name__ == "__main__":
    main()
