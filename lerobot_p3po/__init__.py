"""lerobot-p3po: P3-PO (Prescriptive Point Priors for Policies) for LeRobot.

One module or package per stage of the paper's pipeline (§IV):

  annotation/      the one-frame annotation: its saved format and the click page (`annotate`)
  correspondence/  annotated points -> an episode's first frame (classical, dift, dinov2)
  tracking/        the points through an episode, online (classical, cotracker)
  depth/           monocular depth for cameras without it (depth_anything)
  lifting          2D points + depth + intrinsics -> 3D, with per-point depth and occlusion
  pipeline         correspondence -> tracking -> lifting, per frame (propagate and deployment)
  keypoint_source  the camera-to-keypoints step of a deployed policy
  dataset/         keypoint columns, frame decoding, the in-memory training view
  sims/            simulations (xarm, LeRobot's MetaWorld): env configs, experts, ground-truth oracle
  scoring          keypoints against a sim's ground truth (`score-keypoints`)
  visualize        an episode with its tracked points (`visualize`)
  imaging, geometry, pretrained, registry, errors, cli: shared helpers

The LeRobot policy lives in lerobot_p3po.policies.p3po (policies/ in the repo), the dataset
processor in lerobot_p3po.processors.propagate (processors/).
"""

__version__ = "0.1.0"
