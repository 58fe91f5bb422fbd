"""Loading the deep backends (DIFT, DINOv2, Depth Anything, CoTracker): their packages, their weights
and their input images, each failing with a one-line P3POError that says how to get what is missing."""

from __future__ import annotations

import importlib
import os

import numpy as np

from lerobot_p3po.errors import P3POError


def check_image(image: np.ndarray, what: str = "image") -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise P3POError(f"{what} must be an (H, W, 3) uint8 RGB array, got {image.dtype} {image.shape}")
    return image



def require(modules: tuple[str, ...], backend: str, extra: str) -> None:
    """Import the backend's python packages, or say in one line which extra installs them."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as e:
            raise P3POError(
                f"the {backend} backend needs the python package '{name}' ({e.__class__.__name__}: {e}): "
                f'pip install "lerobot_policy_p3po[{extra}]"'
            ) from None


def _offline() -> bool:
    try:
        from huggingface_hub import constants
    except ImportError:
        return False
    return bool(constants.HF_HUB_OFFLINE)


def _one_line(e: BaseException, limit: int = 200) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def from_pretrained(load, model_id: str, *, backend: str, flag: str, **kwargs):
    """`load(model_id, **kwargs)` (a from_pretrained) from a local directory or the Hugging Face cache
    first, then from the Hub; a one-line P3POError that says how to get the weights when neither has them.

    `flag` is the command-line option that takes a local copy, e.g. "--dift.model_id".
    """
    local = os.path.isdir(model_id)
    try:
        return load(model_id, local_files_only=True, **kwargs)
    except (OSError, ValueError) as e:  # not in the cache (huggingface_hub errors are OSErrors)
        err = e
    if not local and not _offline():
        try:
            return load(model_id, **kwargs)
        except (OSError, ValueError) as e:
            err = e
    part = f" ({kwargs['subfolder']})" if kwargs.get("subfolder") else ""
    if local:
        raise P3POError(
            f"could not load the {backend} model{part} from the local directory {model_id}: "
            f"{_one_line(err)}: pass a complete copy of the model with {flag}=/path"
        ) from None
    raise P3POError(
        f"the {backend} weights '{model_id}'{part} are not reachable (offline, and not in the Hugging Face "
        f"cache): run once with network to download them, or pass a local copy with {flag}=/path "
        f"[{_one_line(err, 120)}]"
    ) from None
