"""Propagation speed on an SO-101-shaped recording (issue 15's target: >= 60 frames/s per camera,
end to end, decoding included, default backends).

    nice -n 15 .venv/bin/python benchmarks/so101_speed.py [--episodes=20 --length=300 --out=benchmarks/out/so101]

Builds (once) the synthetic two-camera recording of lerobot_p3po/dataset/synthetic.py with
LeRobot's writer (480x640, 30 fps, LeRobot's default AV1 codec), annotates three points per camera
on episode 0, frame 0, then runs `lerobot-p3po propagate --depth=none` on each camera and prints
frames/s for the whole command and the time spent decoding, in the pipeline (correspondence +
tracking) and assembling the output dataset, with the machine's load average.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--length", type=int, default=300)
    p.add_argument("--out", default="benchmarks/out/so101")
    a = p.parse_args()
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_p3po.annotation import Annotation
    from lerobot_p3po.dataset.synthetic import CAMERAS, make_so101_dataset, marks
    from lerobot_p3po.processors import propagate as prop

    out = Path(a.out)
    src = out / "src"
    if not (src / "meta" / "info.json").is_file():
        shutil.rmtree(src, ignore_errors=True)
        t = time.perf_counter()
        make_so101_dataset(src, episodes=a.episodes, length=a.length, repo_id="local/so101_bench")
        print(f"built {a.episodes} x {a.length} frames x {len(CAMERAS)} cameras in {time.perf_counter() - t:.0f} s")
    ds = LeRobotDataset("local/so101_bench", root=src)
    frames = ds.meta.total_frames

    # Wrap the two stages that scale with frames, to say where the time goes (the command is unchanged).
    # Decoding runs in its own thread, overlapped with the pipeline: their wall times overlap, so
    # each stage's CPU time (thread_time: the calling thread's) is kept too. On a shared machine the
    # CPU times say what the work costs; frames / process CPU time approximates an idle core's rate.
    spent = {}

    def timed(name, fn):
        def run(*args, **kw):
            t, c = time.perf_counter(), time.thread_time()
            try:
                return fn(*args, **kw)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
                spent[name + "_cpu"] = spent.get(name + "_cpu", 0.0) + time.thread_time() - c
        return run

    prop.episode_frames = timed("decode", prop.episode_frames)
    prop.propagate_episode = timed("pipeline", prop.propagate_episode)
    results = {}
    for c, camera in enumerate(CAMERAS):
        img = (ds[0][camera].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        ann = Annotation(points=marks(0, 0, c).tolist(), labels=["disc", "square", "triangle"], image_size=[480, 640],
                         camera=camera, object_ids=[0, 1, 2], image=img).save(out / f"annotation_{c}.json")
        dst = out / f"kp_{camera.rsplit('.', 1)[-1]}"
        for d in (dst, dst.with_name(dst.name + ".partial")):
            shutil.rmtree(d, ignore_errors=True)
        spent.clear()
        load = os.getloadavg()[0]
        t, cpu = time.perf_counter(), time.process_time()
        prop.main(["--dataset.repo_id=local/so101_bench", f"--dataset.root={src}", f"--annotation={ann}",
                   "--output.repo_id=local/so101_bench_kp", f"--output.root={dst}", "--depth=none"])
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
        results[camera] = {"frames": frames, "wall_s": round(wall, 2), "fps": round(frames / wall, 1),
                           "process_cpu_s": round(cpu, 2), "frames_per_cpu_s": round(frames / cpu, 1),
                           **{k: round(v, 2) for k, v in sorted(spent.items())},
                           "load_before": round(load, 2), "load_after": round(os.getloadavg()[0], 2)}
        print(camera, json.dumps(results[camera]), flush=True)
    (out / "so101_speed.json").write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
