"""Speed figures, each a ratio measured in the same run on the same machine.

    .venv/bin/python benchmarks/speed.py [--p3po CKPT] [--batch 64] [--steps 30]

1. training steps/s of P3-PO (official size) vs a small ACT (dim 64, 1+1 layers, ResNet-18 from
   scratch, 224 px) at the same batch size, model + optimiser only (data loading excluded: see
   the lerobot-train logs for the whole loop);
2. `select_action` latency of P3-PO (keypoints given) vs ACT (an image), a model call each;
3. with --p3po CKPT (a trained checkpoint carrying its annotation): the whole online step of P3-PO
   (correspondence on the first frame, then tracking + lifting + policy) on real sim frames, and the
   keypoint pipeline's frames/s (what `propagate` runs per frame, video decoding excluded).
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # this script renders the sim: headless GL, before MuJoCo loads

import argparse
import statistics
import time

import numpy as np
import torch
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.policies.act.configuration_act import ACTConfig
from lerobot.policies.act.modeling_act import ACTPolicy

import lerobot_policy_p3po  # noqa: F401  (registers p3po and xarm)
from lerobot_p3po.policies.p3po.configuration_p3po import P3POConfig
from lerobot_p3po.policies.p3po.modeling_p3po import P3POPolicy

K, A, H = 5, 4, 224  # the benchmark point set (run_all.sh POINTS)


def p3po_policy() -> P3POPolicy:
    cfg = P3POConfig(
        input_features={"observation.keypoints": PolicyFeature(type=FeatureType.STATE, shape=(3 * K,))},
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(A,))},
        device="cpu",
    )
    cfg.resolve_history(fps=15)  # the sim's fps: what lerobot-train derives from the dataset
    return P3POPolicy(cfg)


def act_policy() -> ACTPolicy:
    cfg = ACTConfig(
        input_features={
            "observation.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, H, H)),
            "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(4,)),
        },
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(A,))},
        dim_model=64, dim_feedforward=256, n_encoder_layers=1, n_decoder_layers=1, use_vae=False,
        chunk_size=10, n_action_steps=10, pretrained_backbone_weights=None, device="cpu",
    )
    return ACTPolicy(cfg)


def train_rate(policy, batch: dict, steps: int, amp: bool = False) -> float:
    """Updates per second; amp: inside plain torch.autocast(bf16). LeRobot's own --policy.use_amp=true
    route (accelerate's mixed precision) measured far slower in lerobot-train: see RESULTS.md."""
    policy.train()
    opt = torch.optim.AdamW(policy.parameters(), lr=1e-4, weight_decay=1e-4)
    for i in range(steps + 2):  # two warm-up steps
        if i == 2:
            t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            loss, _ = policy.forward(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return steps / (time.perf_counter() - t)


def latency_ms(fn, n: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - t))
    return statistics.median(times)


def online(ckpt: str, episodes: int = 2) -> None:
    from lerobot.envs.utils import preprocess_observation

    from lerobot_p3po.sims.xarm import XarmLiftEnv
    from lerobot_p3po.sims.xarm.expert import ScriptedExpert
    from lerobot_p3po.pipeline import KeypointPipeline

    policy = P3POPolicy.from_pretrained(ckpt)
    policy.eval()
    env = XarmLiftEnv()
    step_ms, frames = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=5000 + ep)
        expert = ScriptedExpert(env)
        policy.reset()
        for _ in range(160):
            batch = preprocess_observation({k: v[None] for k, v in obs.items()})
            t = time.perf_counter()
            policy.select_action(batch)
            step_ms.append(1e3 * (time.perf_counter() - t))
            frames.append((obs["pixels"], obs["depth"], obs["camera_intrinsics"].reshape(3, 3)))
            obs, *_ = env.step(expert())
    env.close()
    print(f"online step (correspondence on frame 0, then tracking + lifting + policy), 224 px: "
          f"median {statistics.median(step_ms):.1f} ms, first frame {step_ms[0]:.0f} ms, "
          f"p90 {np.percentile(step_ms, 90):.1f} ms over {len(step_ms)} steps")
    source = policy.keypoint_source()
    pipe = KeypointPipeline(source.annotation, source.settings)
    t = time.perf_counter()
    pipe.reset()
    pipe(*frames[0])
    t_corr = time.perf_counter() - t
    t = time.perf_counter()
    for f in frames[1:160]:
        pipe(*f)
    fps = 159 / (time.perf_counter() - t)
    print(f"keypoint pipeline (propagation per frame, decoding excluded): correspondence {t_corr:.2f} s "
          f"per episode, tracking + lifting {fps:.0f} frames/s")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--p3po", default=None, help="trained P3-PO checkpoint for the online figures")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--steps", type=int, default=30)
    a = p.parse_args()
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    b, t_obs, c = a.batch, 10, 10
    pol = p3po_policy()
    n_act = len(pol.config.action_offsets)  # the history's span plus a chunk
    p_batch = {
        "observation.keypoints": torch.randn(b, t_obs, 3 * K),
        "action": torch.randn(b, n_act, A),
        "action_is_pad": torch.zeros(b, n_act, dtype=torch.bool),
    }
    p_rate = train_rate(pol, p_batch, a.steps * 10)
    p_rate_amp = train_rate(p3po_policy(), p_batch, a.steps * 10, amp=True)
    act = act_policy()
    torch.set_num_threads(2)  # ACT is conv-heavy: give it both cores
    a_batch = {
        "observation.image": torch.rand(b, 3, H, H),
        "observation.state": torch.randn(b, 4),
        "action": torch.randn(b, c, A),
        "action_is_pad": torch.zeros(b, c, dtype=torch.bool),
    }
    a_rate = train_rate(act, a_batch, max(a.steps // 10, 2))
    print(f"training at batch {b}: p3po {p_rate:.1f} steps/s, act {a_rate:.3f} steps/s -> {p_rate / a_rate:.0f}x")
    a_rate_amp = train_rate(act, a_batch, max(a.steps // 10, 2), amp=True)
    print(f"training at batch {b}, torch.autocast bf16: p3po {p_rate_amp:.1f} steps/s, "
          f"act {a_rate_amp:.3f} steps/s -> {p_rate_amp / a_rate_amp:.0f}x")

    pol.eval()
    pol.reset()
    kp = {"observation.keypoints": torch.randn(1, 3 * K)}
    threads = torch.get_num_threads()  # torch's default: one per core (or OMP_NUM_THREADS)
    p_ms = latency_ms(lambda: pol.select_action(kp), 300)
    torch.set_num_threads(1)
    p_ms_1 = latency_ms(lambda: pol.select_action(kp), 300)
    torch.set_num_threads(threads)  # ACT with as many threads as P3-PO's default
    act.eval()
    img = {"observation.image": torch.rand(1, 3, H, H), "observation.state": torch.randn(1, 4)}

    def act_call():
        act.reset()  # a model call every time (ACT otherwise pops 9 of 10 actions from its queue)
        act.select_action(img)

    a_ms = latency_ms(act_call, 50)
    print(f"select_action (one model call, CPU, {threads} threads): p3po {p_ms:.2f} ms median "
          f"(1 thread: {p_ms_1:.2f} ms), act {a_ms:.1f} ms -> {a_ms / p_ms:.0f}x")
    if a.p3po:
        torch.set_num_threads(1)
        online(a.p3po)


if __name__ == "__main__":
    main()
