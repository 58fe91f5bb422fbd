"""Seconds per image of the deep correspondence backends, through their real code paths.

    python benchmarks/backend_speed.py                        # tiny random DIFT model (offline)
    python benchmarks/backend_speed.py --dift /path/to/sd-2-1 # a real Stable Diffusion 2.1 copy

Without a model path a tiny random SD-layout model is built (as in tests/test_deep_backends.py):
its timings measure our plumbing (VAE encode, noising, the hooked UNet up to up_blocks[1], the
matching), not SD-2.1, measured at ~10 s per image per ensemble member on this CPU (RESULTS.md).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from lerobot_p3po.annotation import Annotation
from lerobot_p3po.backends import dift


def build_tiny_sd(root: Path) -> Path:
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    torch.manual_seed(0)
    UNet2DConditionModel(
        sample_size=8, block_out_channels=(32, 32, 32, 64), layers_per_block=1, norm_num_groups=8,
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
        cross_attention_dim=32, attention_head_dim=4,
    ).save_pretrained(root / "unet")  # fmt: skip
    AutoencoderKL(
        block_out_channels=(8, 16, 16, 16), down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4, latent_channels=4, norm_num_groups=8, layers_per_block=1,
    ).save_pretrained(root / "vae")  # fmt: skip
    DDIMScheduler(beta_schedule="scaled_linear", beta_start=0.00085, beta_end=0.012).save_pretrained(
        root / "scheduler"
    )
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1} | {c: 2 + i for i, c in enumerate("abcdefghij")}
    CLIPTokenizer(vocab=vocab, merges=[], model_max_length=16).save_pretrained(root / "tokenizer")
    CLIPTextModel(
        CLIPTextConfig(vocab_size=len(vocab), hidden_size=32, intermediate_size=64, num_hidden_layers=1,
                       num_attention_heads=2, max_position_embeddings=16, bos_token_id=0, eos_token_id=1,
                       pad_token_id=1)
    ).save_pretrained(root / "text_encoder")  # fmt: skip
    return root


def seconds_per_image(fn, image, repeats: int) -> float:
    fn(image)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(image)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--dift", default="", help="a Stable Diffusion repo (local dir or Hub id); default: tiny random"
    )
    ap.add_argument("--size", type=int, default=224, help="square test image side, px")
    ap.add_argument("--min-side", type=int, nargs="+", default=[64, 512], help="DIFT work sizes to time")
    ap.add_argument("--ensemble", type=int, nargs="+", default=[1, 8])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(max(1, torch.get_num_threads()))

    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (args.size, args.size, 3), dtype=np.uint8)
    ann = Annotation(points=[[args.size / 3, args.size / 2], [args.size / 2, args.size / 3]], labels=["a", "b"],
                     image_size=[args.size, args.size])  # fmt: skip
    ann.image = image
    with tempfile.TemporaryDirectory() as tmp:
        model_id = args.dift or str(build_tiny_sd(Path(tmp)))
        print(f"DIFT {'tiny random' if not args.dift else model_id}, {args.size}x{args.size} image, {args.device}, "
              f"{torch.get_num_threads()} threads")  # fmt: skip
        print(f"{'work size':>10} {'ensemble':>8} {'s/image':>8} {'s/member':>9}")
        for min_side in args.min_side:
            dift.MIN_SIDE = min_side
            work = dift.work_size(args.size, args.size, dift.MULTIPLE, min_side)
            for ens in args.ensemble:
                corr = dift.DIFTCorrespondence(ann, model_id=model_id, ensemble_size=ens, device=args.device)
                s = seconds_per_image(corr, image, args.repeats)
                print(f"{work[0]:>4}x{work[1]:<5} {ens:>8} {s:>8.3f} {s / ens:>9.3f}")


if __name__ == "__main__":
    main()
