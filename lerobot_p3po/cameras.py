"""LeRobot's camera keys, and the keys of what goes with each camera (depth, calibration, landmarks).

LeRobot names one camera `observation.image` and several `observation.images.<name>` (its envs'
`pixels` dict becomes the latter, lerobot/envs/utils.py preprocess_observation). What belongs to
a camera follows its key:

  camera key                  observation.image              observation.images.<name>
  depth (z, metres online)    observation.depth              observation.images.<name>_depth
  intrinsics (9,)             observation.camera_intrinsics  observation.camera_intrinsics.<name>
  extrinsics (16,)            observation.camera_extrinsics  observation.camera_extrinsics.<name>
  sim landmarks               observation.landmarks_px ...   observation.landmarks_px.<name> ...

`<name>_depth` is what LeRobot's robots write for a depth camera (so_follower, koch_follower...). An
env gives these without the `observation.` prefix (its depth under `images.<name>_depth`: LeRobot's
`pixels` dict accepts only uint8 colour images).
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot_p3po.errors import P3POError

OBS = "observation."
OBS_IMAGE = "observation.image"
OBS_IMAGES = "observation.images."


def camera_name(key: str) -> str:
    """`observation.images.front` -> `front`; `observation.image` -> `image`."""
    if key.startswith(OBS_IMAGES):
        return key[len(OBS_IMAGES):]
    return key.rsplit(".", 1)[-1]


def camera_key(name: str, several: bool) -> str:
    """The LeRobot key of camera `name`: `observation.image` when it is the only one."""
    return OBS_IMAGES + name if several else OBS_IMAGE


@dataclass(frozen=True)
class CameraKeys:
    image: str
    depth: str
    intrinsics: str
    extrinsics: str
    landmarks_px: str
    landmarks_visible: str
    landmarks_3d: str

    def env(self, key: str) -> str:
        """The env's own observation key of `key` (LeRobot adds `observation.`)."""
        return key[len(OBS):]


def keys_of(image_key: str) -> CameraKeys:
    if image_key == OBS_IMAGE:
        return CameraKeys(OBS_IMAGE, OBS + "depth", OBS + "camera_intrinsics", OBS + "camera_extrinsics",
                          OBS + "landmarks_px", OBS + "landmarks_visible", OBS + "landmarks_3d")
    if not image_key.startswith(OBS_IMAGES) or not camera_name(image_key):
        raise P3POError(f"'{image_key}' is not a LeRobot camera key: use {OBS_IMAGE} or {OBS_IMAGES}<name>")
    n = camera_name(image_key)
    return CameraKeys(image_key, f"{image_key}_depth", f"{OBS}camera_intrinsics.{n}", f"{OBS}camera_extrinsics.{n}",
                      f"{OBS}landmarks_px.{n}", f"{OBS}landmarks_visible.{n}", f"{OBS}landmarks_3d.{n}")
