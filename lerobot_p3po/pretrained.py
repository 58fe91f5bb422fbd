"""Loading the deep backends (DIFT, DINOv2, Depth Anything, CoTracker): their packages, their weights
and their input images, each failing with a one-line P3POError that says how to get what is missing."""

from __future__ import annotations

import importlib
import os
import warnings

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


MESSAGE_LIMIT = 200  # characters of the printed `error: ...` line (a terminal's width, twice)


def _one_line(e: BaseException, limit: int = 200) -> str:
    s = " ".join(str(e).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


def from_pretrained(load, model_id: str, *, backend: str, flag: str, **kwargs):
    """`load(model_id, **kwargs)` (a from_pretrained) from a local directory or the Hugging Face cache
    first, then from the Hub; a one-line P3POError that says how to get the weights when neither has them.

    `flag` is the command-line option that takes a local copy, e.g. "--dift.model_id".
    """
    local = os.path.isdir(model_id)
    with warnings.catch_warnings():
        # diffusers passes huggingface_hub an argument it deprecated: noise above our one-line error.
        warnings.filterwarnings("ignore", message=".*local_dir_use_symlinks.*")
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
        raise P3POError(_with_cause(
            f"could not load the {backend} model{part} from the local directory {model_id}: pass a complete copy "
            f"with {flag}=/path", err
        )) from None
    raise P3POError(_with_cause(
        f"the {backend} weights '{model_id}'{part} are not reachable (offline, not cached): run once with "
        f"network to download them, or pass a local copy with {flag}=/path", err
    )) from None


def _with_cause(message: str, err: BaseException, limit: int = MESSAGE_LIMIT) -> str:
    """The message, and as much of the underlying error as fits in one printed line of `limit`."""
    room = limit - len("error: ") - len(message) - len(" []")
    return message if room < 20 else f"{message} [{_one_line(err, room)}]"
