"""`--policy.type=p3po`: the point policy of P3-PO (paper §IV-B), defaults of the official code.

The policy reads the K annotated points, lifted to 3D and flattened (`observation.keypoints`, K*3
values in annotation order, over one camera or several), and the robot state where the dataset has
one, less the gripper's opening (`use_state`, `state_names`; the paper's policy reads the points only). On a
`--depth=none` dataset the points are pixels (u, v, 0): the encoder then reads the 2 values of each
point (`point_dim`), the graph holds pixel distances and the noise is in pixels. The annotation and the keypoint
pipeline's settings travel in this config (config.json of every checkpoint), so that lerobot-eval
can redo correspondence, tracking and lifting online with no other flag.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from lerobot.configs import FeatureType, NormalizationMode, PolicyFeature, PreTrainedConfig
from lerobot.optim import AdamWConfig
from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_p3po.dataset.columns import INFO_ANNOTATION, INFO_PIPELINE
from lerobot_p3po.dataset.columns import KEYPOINTS as OBS_KEYPOINTS
from lerobot_p3po.errors import P3POError
from lerobot_p3po.keypoint_source import SOURCES as KEYPOINT_SOURCES

logger = logging.getLogger(__name__)
REPRESENTATIONS = ("points", "graph")
DEFAULT_SCENE_SHIFT_M = 0.03  # scene_shift_m=None where it applies: half the xArm's spawn square


@PreTrainedConfig.register_subclass("p3po")
@dataclass
class P3POConfig(PreTrainedConfig):
    """P3-PO point policy: point MLP encoder -> causal GPT over the history -> MLP action-chunk head."""

    # Inputs / outputs
    n_obs_steps: int = 10
    """Observation history length (timesteps the transformer sees, current one included)."""
    history_s: float = 3.0
    """Seconds from the oldest history step to the newest. It should cover the task's longest still
    phase: the sim's expert closes the gripper for 40 frames (2.7 s) before lifting (README)."""
    history_stride: int | None = None
    """Frames between two history steps; None: from history_s and the dataset's fps, set when
    training starts and saved in the checkpoint (3 s at 15 fps with 10 steps: 5)."""
    chunk_size: int = 10
    """Actions predicted at every history position (the current one and chunk_size - 1 ahead)."""
    n_action_steps: int = 1
    """Actions executed per model call when temporal ensembling is off (1 <= n <= chunk_size)."""
    temporal_ensemble_coeff: float | None = 0.01
    """Weights exp(-coeff * i) over the chunks predicting a step, i = 0 the oldest; null: run chunks."""
    representation: str = "points"
    """`points` (flattened 3D points) or `graph` (pairwise 3D distances in annotation order, §V-F)."""
    use_state: bool | None = None
    """Also feed observation.state (proprioception) to the encoder; None: when the dataset has one, set
    when training starts and saved. Off in the paper; on, the xArm lift's points miss less of the hand
    (in-domain 17 -> 27/30, RESULTS.md "P3-PO with the robot state"). false: the paper's points only."""
    state_names: list[str] | None = None
    """The entries of observation.state the encoder reads, by the dataset's names (meta/info.json), e.g.
    '[eef.x,eef.y,eef.z,gripper]'; None: every entry but the gripper's (GRIPPER_WORDS in its name), all of
    them where the dataset names none. A closed gripper's opening is the held object's width, so an object of
    another width is a state the policy never saw: with it the xArm place task's new object fell from 24 to
    0 of 30 (RESULTS.md, twenty-third and twenty-fourth sessions). Set when training starts and saved."""
    state_index: list[int] | None = None
    """Where state_names sit in observation.state: set when training starts and saved (do not pass)."""
    keypoint_noise_m: float = 0.0
    """Training only: std (m) of a random offset per keypoint coordinate, shared by a sample's history; 0: off."""
    keypoint_noise_px: float = 0.0
    """The same for 2D keypoints (a --depth=none dataset), in pixels; 0: off."""
    object_scale_jitter: float = 0.0
    """Training only: each object's points (an annotation group whose points all lie on a measured top
    face, `top_face`: not the hand) spread about their mean by a factor drawn in [1 - j, 1 + j], one per
    sample and object, the same over its history; 0: off. Tried for the xArm place task's new object (the
    hand lands 2 cm off a cylinder): 0.5 gave 22/30 against 21/30 without, the aim still 2 cm off, so
    off by default (RESULTS.md, forty-sixth session). Needs the dataset's annotation with top faces."""
    scene_shift_m: float | None = None
    """Training only: the whole scene moved by one horizontal offset per sample, uniform in [-s, s] (m) on the
    state's x and y, the same over its history: every point by the offset as its camera sees it (fitted on the
    training frames, a camera at a time: the annotated object that follows the state, the hand), the hand's
    x and y in the state by the offset; the actions (displacements) stay. It asks the policy for the object's
    place relative to the hand, not where it lay in the demonstrations: the xArm place task's new object
    22 -> 26 and 22 -> 23 of 30 (2 training seeds; a modest gain; RESULTS.md, forty-eighth session).
    None: DEFAULT_SCENE_SHIFT_M where the state names the hand's x and y (`*.x`, `*.y`) and an annotated
    object follows them on every camera, else 0 (set when training starts and saved); 0: off. A value > 0
    needs 3D points and those state entries."""
    point_dim: int | None = None
    """Values per keypoint the encoder reads: 3 (x, y, z), or 2 (u, v: a --depth=none dataset, whose z is
    always 0); None: from the dataset's pipeline settings when training starts (older checkpoints: 3)."""
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {"STATE": NormalizationMode.MEAN_STD, "ACTION": NormalizationMode.MEAN_STD}
    )
    """Normalisation of keypoints, state and action: MEAN_STD, done inside the model (modeling_p3po)."""

    # Architecture
    encoder_hidden_dim: int = 512
    """Hidden width of the point MLP encoder (K*3 -> 512 -> 512 -> dim_model)."""
    dim_model: int = 256
    """Transformer width."""
    n_layers: int = 4
    """Transformer blocks."""
    n_heads: int = 4
    """Attention heads."""
    mlp_ratio: int = 4
    """Hidden width of each block's MLP, in multiples of dim_model (GPT's 4; 2 trains ~30% faster)."""
    dropout: float = 0.1
    """Dropout in the transformer (embeddings, attention, residual branches)."""
    head_hidden_dim: int = 256
    """Hidden width of the deterministic MLP action head (dim_model -> 256 -> 256 -> A*chunk)."""

    # Online keypoints (lerobot-eval)
    keypoints_source: str = "pipeline"
    """`pipeline`: correspondence + tracking + lifting on the camera; `landmarks`: the sim's ground truth."""
    annotation: dict | None = None
    """The annotation (Annotation.to_dict(with_image=True)), copied from the dataset's meta at training."""
    pipeline: dict | None = None
    """The keypoint pipeline settings (dataclasses.asdict(PipelineSettings)), copied like the annotation."""

    # Training preset
    optimizer_lr: float = 1e-4
    """AdamW learning rate."""
    optimizer_weight_decay: float = 1e-4
    """AdamW weight decay."""
    optimizer_grad_clip_norm: float = 10.0
    """Gradient clipping norm."""

    def __post_init__(self):
        super().__post_init__()
        # lerobot-eval replaces output_features with its env's: the checkpoint's, kept to compare (not saved).
        self._trained_outputs = dict(self.output_features or {})
        if self.representation not in REPRESENTATIONS:
            raise P3POError(f"unknown --policy.representation={self.representation}: use points or graph")
        if any(mode != NormalizationMode.MEAN_STD for mode in self.normalization_mapping.values()):
            raise P3POError("p3po normalises keypoints, state and action with MEAN_STD inside the model: "
                            "leave --policy.normalization_mapping at its default")
        if self.keypoint_noise_m < 0:
            raise P3POError(f"--policy.keypoint_noise_m={self.keypoint_noise_m} must be >= 0 (metres; 0: off)")
        if not 0 <= self.object_scale_jitter < 1:
            raise P3POError(f"--policy.object_scale_jitter={self.object_scale_jitter} must be in [0, 1) (0: off)")
        if self.scene_shift_m is not None and self.scene_shift_m < 0:
            raise P3POError(f"--policy.scene_shift_m={self.scene_shift_m} must be >= 0 (metres; 0: off)")
        if self.keypoint_noise_px < 0:
            raise P3POError(f"--policy.keypoint_noise_px={self.keypoint_noise_px} must be >= 0 (pixels; 0: off)")
        if self.state_names is not None and self.use_state is False:
            raise P3POError("--policy.state_names picks entries of the state, which --policy.use_state=false "
                            "turns off: drop one of the two")
        if self.point_dim not in (None, 2, 3):
            raise P3POError(f"--policy.point_dim={self.point_dim}: use 3 (3D points), 2 (pixels) or null (the data's)")
        if self.keypoints_source not in KEYPOINT_SOURCES:
            raise P3POError(
                f"unknown --policy.keypoints_source={self.keypoints_source}: use pipeline or landmarks"
            )
        if self.history_s < 0:
            raise P3POError(f"--policy.history_s={self.history_s} must be >= 0 (seconds)")
        for name in ("n_obs_steps", "chunk_size", "n_action_steps", "n_layers", "n_heads"):
            if getattr(self, name) < 1:
                raise P3POError(f"--policy.{name}={getattr(self, name)} must be at least 1")
        if self.n_action_steps > self.chunk_size:
            raise P3POError(
                f"--policy.n_action_steps={self.n_action_steps} exceeds --policy.chunk_size={self.chunk_size}: "
                "a chunk holds at most chunk_size actions"
            )
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise P3POError(
                "temporal ensembling queries the model every step: set --policy.n_action_steps=1, or "
                "--policy.temporal_ensemble_coeff=null to execute chunks"
            )
        if self.history_stride is not None and self.history_stride < 1:
            raise P3POError(f"--policy.history_stride={self.history_stride} must be at least 1 (or null)")
        if self.dim_model % self.n_heads:
            raise P3POError(
                f"--policy.dim_model={self.dim_model} must be divisible by n_heads={self.n_heads}"
            )

    # ---- features ----------------------------------------------------------------------------
    @property
    def num_points(self) -> int:
        return self.input_features[OBS_KEYPOINTS].shape[0] // 3

    @property
    def coords(self) -> int:
        """Values per keypoint the model reads (point_dim; 3 where it was never set)."""
        return self.point_dim or 3

    def check_noise(self) -> None:
        """The training noise must be in the keypoints' unit (metres in 3D, pixels in 2D)."""
        if self.coords == 2 and self.keypoint_noise_m > 0:
            raise P3POError("the keypoints are pixels (a --depth=none dataset): give the noise as "
                            "--policy.keypoint_noise_px, not keypoint_noise_m")
        if self.coords == 3 and self.keypoint_noise_px > 0:
            raise P3POError("the keypoints are 3D (metres): give the noise as --policy.keypoint_noise_m, "
                            "not keypoint_noise_px")

    def resolve_history(self, fps: float) -> None:
        """Sets history_stride from history_s and the dataset's fps, unless it was given."""
        if self.history_stride is None:
            self.history_stride = max(1, round(self.history_s * fps / max(self.n_obs_steps - 1, 1)))

    @property
    def stride(self) -> int:
        if self.history_stride is None:
            raise P3POError("the history stride is not set: train on a dataset (it is derived from its fps)")
        return self.history_stride

    @property
    def observation_offsets(self) -> list[int]:
        """Frame offsets of the history steps, the oldest first, 0 the newest."""
        return list(range((1 - self.n_obs_steps) * self.stride, 1, self.stride))

    @property
    def action_offsets(self) -> list[int]:
        """History position i (at frame offset i * stride) predicts the actions of the chunk_size
        frames from its own frame on: every frame from the oldest one's to the newest's + chunk."""
        return list(range((1 - self.n_obs_steps) * self.stride, self.chunk_size))

    def set_dataset_feature_metadata(self, features: dict[str, dict]) -> None:
        """Called by make_policy with the dataset's features: keeps only the policy's inputs and copies
        the annotation and pipeline settings of the keypoint feature into this config."""
        if OBS_KEYPOINTS not in features:
            raise P3POError(
                f"the dataset has no {OBS_KEYPOINTS} column: run `lerobot-p3po propagate` on it first"
            )
        ft = features[OBS_KEYPOINTS]
        k3 = int(ft["shape"][0])
        known = self.input_features.get(OBS_KEYPOINTS) if self.input_features else None
        if known is not None and known.shape[0] != k3:
            raise P3POError(
                f"the policy was made for {known.shape[0] // 3} keypoints but the dataset has {k3 // 3}: "
                "train from scratch on this dataset or propagate the policy's annotation"
            )
        info = ft.get("info") or {}
        self.annotation = info.get(INFO_ANNOTATION, self.annotation)
        self.pipeline = info.get(INFO_PIPELINE, self.pipeline)
        dims = 2 if (self.pipeline or {}).get("depth") == "none" else 3
        if self.point_dim is not None and self.point_dim != dims:
            raise P3POError(
                f"the policy reads {self.point_dim} values per keypoint but the dataset's keypoints have {dims} "
                "(--depth=none gives 2): train from scratch on this dataset"
            )
        self.point_dim = dims
        if self.annotation is None:
            logger.warning(
                f"the dataset's {OBS_KEYPOINTS} carries no {INFO_ANNOTATION}: the policy will train, but "
                "lerobot-eval will need an annotation to find the points (re-run `lerobot-p3po propagate`)"
            )
        inputs = {OBS_KEYPOINTS: PolicyFeature(type=FeatureType.STATE, shape=(k3,))}
        if self.use_state and OBS_STATE not in features:
            raise P3POError(f"--policy.use_state=true but the dataset has no {OBS_STATE}: turn it off")
        # A loaded checkpoint (--policy.path sets pretrained_path) with state_names null was saved before
        # they existed and trained on the whole state: fine-tuning it keeps that width, not the default.
        loaded = self.pretrained_path is not None
        if self.state_names is None and not loaded and self.use_state is not False and OBS_STATE in features:
            self.state_names = default_state_names(features[OBS_STATE])
            if self.state_names is not None:
                logger.info(f"p3po reads {OBS_STATE} entries {self.state_names}, not the gripper's "
                            "(--policy.state_names= to choose)")
        if self.state_names is not None:  # (use_state=false with names is refused)
            if OBS_STATE not in features:
                raise P3POError(f"--policy.state_names picks entries of {OBS_STATE}, which this dataset lacks: "
                                "leave state_names out")
            self.state_index = state_index_of(self.state_names, features[OBS_STATE])
        if self.use_state is not False and OBS_STATE in features:  # None: validate_features resolves it
            inputs[OBS_STATE] = PolicyFeature(
                type=FeatureType.STATE, shape=tuple(features[OBS_STATE]["shape"])
            )
        self.input_features = inputs
        self.validate_features()

    def validate_features(self) -> None:
        trained, now = self._trained_outputs.get(ACTION), (self.output_features or {}).get(ACTION)
        if trained is not None and now is not None and tuple(trained.shape) != tuple(now.shape):
            raise P3POError(
                f"the policy was trained on {trained.shape[0]}-D actions but this env or dataset has {now.shape[0]}-D "
                "ones: use the flags of its training data (the xArm's --env.control_yaw=true gives 5-D)"
            )
        if not self.input_features or OBS_KEYPOINTS not in self.input_features:
            raise P3POError(
                f"p3po needs {OBS_KEYPOINTS} among its inputs: run `lerobot-p3po propagate` first"
            )
        extra = set(self.input_features) - {OBS_KEYPOINTS, OBS_STATE}
        for key in extra:  # only the points (+ state) are inputs of this policy
            self.input_features.pop(key)
        if self.use_state is None:  # the default: the state when the inputs (the dataset's) hold one
            self.use_state = OBS_STATE in self.input_features
            logger.info(f"p3po reads {OBS_STATE}: {self.use_state} (--policy.use_state= to choose)")
        if not self.use_state:
            self.input_features.pop(OBS_STATE, None)
        elif OBS_STATE not in self.input_features:
            raise P3POError(f"--policy.use_state=true but there is no {OBS_STATE} input: turn it off")
        k3 = self.input_features[OBS_KEYPOINTS].shape[0]
        if k3 % 3:
            raise P3POError(f"{OBS_KEYPOINTS} has {k3} values, not K*3: re-run `lerobot-p3po propagate`")
        if self.annotation is not None and len(self.annotation["points"]) != k3 // 3:
            raise P3POError(
                f"the annotation has {len(self.annotation['points'])} points but {OBS_KEYPOINTS} holds "
                f"{k3 // 3}: the dataset's keypoints were not propagated from this annotation"
            )
        if self.representation == "graph" and k3 // 3 < 2:
            raise P3POError("--policy.representation=graph needs at least 2 keypoints")

    @property
    def state_dim(self) -> int:
        """State values the encoder reads (0 without the state)."""
        if not self.use_state:
            return 0
        return len(self.state_index) if self.state_index is not None else self.input_features[OBS_STATE].shape[0]

    # ---- LeRobot hooks -----------------------------------------------------------------------
    # The policy reads its history and action chunks itself from memory (lerobot_p3po.dataset.training):
    # LeRobot hands it one row per sample.
    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> None:
        return None

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> AdamWConfig:
        return AdamWConfig(
            lr=self.optimizer_lr,
            weight_decay=self.optimizer_weight_decay,
            grad_clip_norm=self.optimizer_grad_clip_norm,
        )

    def get_scheduler_preset(self) -> None:
        return None


# An observation.state entry whose name holds one of these is a gripper's opening (xArm `gripper`,
# MetaWorld `gripper_distance`, SO-101 `gripper.pos`): the default state leaves it out.
GRIPPER_WORDS = ("gripper", "finger")


def state_names_of(feature: dict) -> list[str] | None:
    """The dataset's names of its observation.state entries, or None."""
    have = feature.get("names")
    if isinstance(have, dict):  # some datasets nest them: {"motors": [...]}
        have = next(iter(have.values()), None)
    return list(have) if have else None


def default_state_names(feature: dict) -> list[str] | None:
    """The entries the default reads: all but the gripper's; None (all of them) where no entry is named a
    gripper's, or every one is."""
    have = state_names_of(feature)
    if not have:
        return None
    keep = [n for n in have if not any(w in str(n).lower() for w in GRIPPER_WORDS)]
    return keep if keep and len(keep) < len(have) else None


def state_index_of(names: list[str], feature: dict) -> list[int]:
    """--policy.state_names -> their positions in the dataset's observation.state (its `names`)."""
    have = state_names_of(feature)
    if not have:
        raise P3POError(f"--policy.state_names needs the dataset's {OBS_STATE} names, and it has none: "
                        "leave state_names out (every entry) or turn the state off")
    if not names or any(n not in have for n in names):
        raise P3POError(f"--policy.state_names={names}: the dataset's {OBS_STATE} has {have}; "
                        "name entries among them")
    return [have.index(n) for n in names]
