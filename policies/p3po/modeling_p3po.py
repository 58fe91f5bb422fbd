"""P3-PO's point policy (paper §IV-B): points -> MLP encoder -> causal GPT -> action chunks.

Token layout: one token per history step, the encoded points of that step plus a learned action
token and the step's position; step t attends to steps <= t only. The MLP head reads every
position and predicts `chunk_size` actions from it; the loss is MSE over every position and chunk
slot not padded. At deployment the last position's chunk is executed, with temporal ensembling
over the chunks of previous steps.

Everything the model reads and writes is normalised inside it (MEAN_STD, buffers saved with the
weights): keypoints from the dataset, keypoints computed online from the camera (after LeRobot's
preprocessor) and the history read from memory in training take one path. In training the policy
reads each sample's history and action chunk from memory (lerobot_p3po.dataset.training), as
LeRobot hands it the current row only; at deployment a keypoint source (lerobot_p3po.keypoint_source)
turns each camera frame into points.
"""

from __future__ import annotations

import itertools
import logging
from collections import deque

import numpy as np
import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_STATE
from lerobot_p3po.policies.p3po.configuration_p3po import DEFAULT_SCENE_SHIFT_M, OBS_KEYPOINTS, P3POConfig
from torch import Tensor, nn

from lerobot_p3po.errors import P3POError

logger = logging.getLogger(__name__)
EPS = 1e-8  # as LeRobot's MEAN_STD normaliser: (x - mean) / (std + EPS)
MIN_KEYPOINT_STD = 1e-3  # a keypoint coordinate that barely moves in the data is not blown up by online noise


# ---- the network (nanoGPT-style) ---------------------------------------------------------------
class Linear(nn.Linear):
    """nn.Linear whose inference (autograd off) multiplies by a cached row-major copy of W^T.

    A deployment call feeds 1-10 rows; for so few rows the CPU GEMM on nn.Linear's transposed view
    of W costs 20-80% more than on a contiguous (in, out) matrix (benchmarks/RESULTS.md, Speed).
    The copy is rebuilt whenever the weight changes (an optimiser step, a load, a device move); the
    state dict is nn.Linear's.
    """

    def forward(self, x: Tensor) -> Tensor:
        if torch.is_grad_enabled():
            return super().forward(x)
        w = self.weight
        key = (w.data_ptr(), w._version, w.device, w.dtype)
        if getattr(self, "_wt_key", None) != key:
            self._wt, self._wt_key = w.detach().t().contiguous(), key
        x2 = x.reshape(-1, x.shape[-1])
        y = x2 @ self._wt if self.bias is None else torch.addmm(self.bias, x2, self._wt)
        return y.view(*x.shape[:-1], y.shape[-1])


def mlp(dims: list[int]) -> nn.Sequential:
    layers = []
    for i, (a, b) in enumerate(itertools.pairwise(dims)):
        layers.append(Linear(a, b))
        if i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class CausalSelfAttention(nn.Module):
    def __init__(self, width: int, n_heads: int, dropout: float):
        super().__init__()
        self.qkv, self.proj = Linear(width, 3 * width), Linear(width, width)
        self.n_heads, self.dropout = n_heads, dropout
        self.resid_drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, last_only: bool = False) -> Tensor:
        b, t, c = x.shape
        q, k, v = self.qkv(x).view(b, t, 3, self.n_heads, c // self.n_heads).permute(2, 0, 3, 1, 4)
        if last_only:  # deployment: only the newest step's output is read (it sees every step)
            q = q[:, :, -1:]
        y = F.scaled_dot_product_attention(
            q, k, v, dropout_p=self.dropout if self.training else 0.0, is_causal=not last_only
        )
        return self.resid_drop(self.proj(y.transpose(1, 2).reshape(b, q.shape[2], c)))


class Block(nn.Module):
    def __init__(self, width: int, n_heads: int, dropout: float, mlp_ratio: int = 4):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.attn = CausalSelfAttention(width, n_heads, dropout)
        self.mlp = nn.Sequential(
            Linear(width, mlp_ratio * width),
            nn.GELU(),
            Linear(mlp_ratio * width, width),
            nn.Dropout(dropout),
        )

    def forward(self, x: Tensor, last_only: bool = False) -> Tensor:
        x = (x[:, -1:] if last_only else x) + self.attn(self.ln1(x), last_only)
        return x + self.mlp(self.ln2(x))


class PointPolicyNet(nn.Module):
    """(B, T, D) per-step features -> (B, T, chunk, A) actions; position t sees steps <= t."""

    def __init__(self, cfg: P3POConfig, in_dim: int, action_dim: int):
        super().__init__()
        w, self.chunk, self.action_dim = cfg.dim_model, cfg.chunk_size, action_dim
        self.encoder = mlp([in_dim, cfg.encoder_hidden_dim, cfg.encoder_hidden_dim, w])
        self.action_token = nn.Parameter(torch.zeros(w))
        self.pos_emb = nn.Parameter(torch.zeros(cfg.n_obs_steps, w))
        self.drop = nn.Dropout(cfg.dropout)
        self.blocks = nn.ModuleList(
            [Block(w, cfg.n_heads, cfg.dropout, cfg.mlp_ratio) for _ in range(cfg.n_layers)]
        )
        self.ln_f = nn.LayerNorm(w)
        self.head = mlp([w, cfg.head_hidden_dim, cfg.head_hidden_dim, action_dim * cfg.chunk_size])
        nn.init.normal_(self.action_token, std=0.02)
        nn.init.normal_(self.pos_emb, std=0.02)

    def forward(self, x: Tensor) -> Tensor:
        return self.act(self.attend(self.encoder(x)))

    def attend(self, e: Tensor, last_only: bool = False) -> Tensor:
        """(B, T, w) encoded steps -> (B, T, w) (or (B, 1, w), the newest step): each step with its
        action token, seeing steps <= t."""
        h = self.drop(e + self.action_token + self.pos_emb[-e.shape[1] :])
        for i, block in enumerate(self.blocks):
            h = block(h, last_only and i == len(self.blocks) - 1)
        return self.ln_f(h)

    def act(self, h: Tensor) -> Tensor:
        """(..., w) -> (..., chunk, A)."""
        return self.head(h).unflatten(-1, (self.chunk, self.action_dim))

    def newest_chunk(self, e: Tensor) -> Tensor:
        """(B, T, w) encoded history, the newest last -> (B, chunk, A) the newest position's chunk."""
        return self.act(self.attend(e, last_only=True)[:, -1])


# ---- training augmentation ------------------------------------------------------------------
def annotated_cameras(config: P3POConfig, frames: bool = False) -> dict[str, list[np.ndarray]]:
    """Each camera's annotated objects: the point indices of each, grouped as that camera's tracker groups
    them (one pipeline a camera: Annotation.for_camera); one group of every point where the dataset carried
    no annotation. `frames`: by the frame the points lie in instead: every camera's in one where the
    pipeline wrote them in the world frame."""
    from lerobot_p3po.annotation import Annotation
    from lerobot_p3po.imaging import group_points

    if not (config.annotation or {}).get("points"):
        return {"": [np.arange(config.num_points)]}
    ann = Annotation.from_dict(config.annotation)
    out = {}
    for camera in ann.camera_names:
        one, on = ann.for_camera(camera), np.asarray(ann.indices_of(camera))
        out[camera] = [on[g] for g in group_points(one.points_array, tuple(one.image_size), one.object_ids)]
    if frames and (config.pipeline or {}).get("frame") == "world":
        return {"": [idx for groups in out.values() for idx in groups]}
    return out


def annotated_objects(config: P3POConfig) -> list[np.ndarray]:
    """The point indices of each annotated object, every camera's (annotated_cameras)."""
    return [idx for groups in annotated_cameras(config).values() for idx in groups]


def object_groups(config: P3POConfig) -> list[list[int]]:
    """The point indices of each annotated object the pipeline places on a measured top face (the things
    the hand handles; the hand's own points have no top face), grouped as the tracker groups them."""
    from lerobot_p3po.top_face import face_groups

    ann = config.annotation or {}
    out = []
    if ann.get("top_face"):
        out = [idx.tolist() for _, idx in face_groups(annotated_objects(config), ann["top_face"])]
    if not out:
        raise P3POError("--policy.object_scale_jitter needs the dataset's annotation with object ids and top "
                        "faces (an object of 2+ points on a measured top): annotate with depth, or leave it 0")
    return out


def scale_objects(kp: Tensor, groups: list[list[int]], jitter: float) -> Tensor:
    """(B, T, K*3) keypoints with each group's points spread about their mean by a factor in
    [1 - jitter, 1 + jitter], one per sample and group, the same over the history."""
    pts = kp.unflatten(-1, (-1, 3)).clone()  # (B, T, K, 3)
    for idx in groups:
        g = pts[:, :, idx]
        mean = g.mean(2, keepdim=True)
        f = 1 + jitter * (2 * torch.rand(len(kp), 1, 1, 1, device=kp.device, dtype=kp.dtype) - 1)
        pts[:, :, idx] = mean + f * (g - mean)
    return pts.flatten(-2)


def position_index(config: P3POConfig, axes: str = "xy") -> list[int]:
    """Where the hand's x and y (state entries named `*.x`, `*.y`, e.g. eef.x; `axes="xyz"`: and its z where
    named) sit in observation.state."""
    names = config.state_names or []
    found = {axis: [config.state_index[i] for i, n in enumerate(names) if n.lower().endswith("." + axis)]
             for axis in axes}
    idx = [i for axis in axes for i in found[axis][:1]]
    if not config.use_state or config.coords != 3 or not (found["x"] and found["y"]):
        raise P3POError("--policy.scene_shift_m moves the hand's x and y in the state with the 3D points: it needs "
                        "3D keypoints and state entries named <name>.x and <name>.y among --policy.state_names")
    return idx


def fit_state_view(keypoints: np.ndarray, position: np.ndarray, cameras: dict[str, list[np.ndarray]]) -> np.ndarray:
    """How each camera sees a move of the state's (x, y): (K, 2, 3), each point its camera's view, fitted
    from that camera's annotated object (`cameras`: camera -> its objects' point indices) that follows
    the state best (least squares of its points' mean on the state's position; the hand's points, whose
    midpoint moves with the hand whatever the fingers do). keypoints (N, K*3), each camera's points in
    its own frame; position (N, 2 or 3): x, y (and z, fitted too so that a height that goes with x or y
    does not leak into them)."""
    pts = keypoints.reshape(len(keypoints), -1, 3)
    design = np.concatenate([position, np.ones((len(position), 1))], axis=1)
    views = np.zeros((pts.shape[1], 2, 3))
    for camera, groups in cameras.items():
        best, view = -np.inf, None
        for idx in groups:
            mean = pts[:, idx].mean(1)
            coef, *_ = np.linalg.lstsq(design, mean, rcond=None)
            spread = ((mean - mean.mean(0)) ** 2).sum()
            r2 = 1 - ((design @ coef - mean) ** 2).sum() / max(spread, 1e-12)
            if r2 > best:
                best, view = r2, coef[:2]
        if best < 0.9:
            on = f" on {camera}" if len(cameras) > 1 else ""
            raise P3POError(f"no annotated object{on} follows the state's x and y (best R^2 {best:.2f}): "
                            "--policy.scene_shift_m needs the hand annotated (e.g. its fingertips) on each camera, "
                            "or leave it 0")
        for idx in groups:
            views[idx] = view
    return views


def shift_scene(kp: Tensor, state: Tensor, view: Tensor, index: list[int], shift_m: float) -> tuple[Tensor, Tensor]:
    """(B, T, K*3) keypoints and (B, T, S) state with the whole scene moved by one horizontal offset per
    sample, uniform in [-shift_m, shift_m] on the state's x and y, the same over the history: every point
    by the offset as its camera sees it (`view` (K, 2, 3), fit_state_view), the hand's x and y by the offset."""
    d = shift_m * (2 * torch.rand(len(kp), 1, 2, device=kp.device, dtype=kp.dtype) - 1)  # (B, 1, 2)
    kp = (kp.unflatten(-1, (-1, 3)) + torch.einsum("bti,kij->btkj", d, view.to(kp))).flatten(-2)
    state = state.clone()
    state[..., index] += d
    return kp, state


# ---- deployment -------------------------------------------------------------------------------
class TemporalEnsembler:
    """Averages, for each executed step, every chunk that predicted it: the i-th oldest gets weight
    exp(-coeff * i) (the oldest weighs most, as in the official code)."""

    def __init__(self, coeff: float, chunk_size: int):
        self.coeff, self.chunk = coeff, chunk_size
        self.reset()

    def reset(self) -> None:
        self.sum: Tensor | None = None  # (B, chunk, A) weighted sums for steps t .. t+chunk-1
        self.weight = torch.zeros(self.chunk)  # weight sum of each of those steps
        self.count = torch.zeros(self.chunk)  # chunks received for each of those steps

    def update(self, chunk: Tensor) -> Tensor:
        """chunk (B, chunk, A) predicted at this step -> (B, A) the action to execute now."""
        if self.sum is None:
            self.sum = torch.zeros_like(chunk)
        w = torch.exp(-self.coeff * self.count).to(chunk)
        self.sum += w[None, :, None] * chunk
        self.weight += w.cpu()
        self.count += 1
        action = self.sum[:, 0] / self.weight[0].to(chunk)
        self.sum = torch.cat([self.sum[:, 1:], torch.zeros_like(self.sum[:, :1])], dim=1)
        self.weight = torch.cat([self.weight[1:], torch.zeros(1)])
        self.count = torch.cat([self.count[1:], torch.zeros(1)])
        return action


# ---- the LeRobot policy -----------------------------------------------------------------------
class P3POPolicy(PreTrainedPolicy):
    config_class = P3POConfig
    name = "p3po"

    def __init__(self, config: P3POConfig, dataset_stats: dict | None = None, dataset_meta=None, **kwargs):
        super().__init__(config)
        if dataset_meta is not None:  # training: the history span in frames follows the dataset's fps
            config.resolve_history(dataset_meta.fps)
        config.validate_features()
        config.check_noise()
        self.config = config
        k3 = config.input_features[OBS_KEYPOINTS].shape[0]
        self.state_dim = config.state_dim
        # The state entries read (config.state_names); all of them where none were named.
        state_idx = None if config.state_index is None else torch.tensor(config.state_index)
        self.register_buffer("_state_idx", state_idx, persistent=False)  # moves with the model, not saved
        k = k3 // 3
        # The values of each point the model reads: all 3, or (u, v) of 2D points (their z is always 0).
        coord_idx = torch.tensor([3 * i + c for i in range(k) for c in range(config.coords)])
        self.register_buffer("_coord_idx", coord_idx, persistent=False)  # moves with the model, not saved
        self._objects = object_groups(config) if config.object_scale_jitter > 0 else []
        point_dim = k * config.coords if config.representation == "points" else k * (k - 1) // 2
        action_dim = config.output_features[ACTION].shape[0]
        self.model = PointPolicyNet(config, point_dim + self.state_dim, action_dim)
        # Normalisation (the dataset's mean/std), saved with the weights; `graph` divides distances by
        # the mean coordinate std (an isotropic scale).
        for key, name, dim in ((OBS_KEYPOINTS, "kp", k3), (OBS_STATE, "state", self.state_dim),
                               (ACTION, "action", action_dim)):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
            stats = (dataset_stats or {}).get(key)
            if stats is not None and dim:
                for stat in ("mean", "std"):
                    value = torch.as_tensor(np.asarray(stats[stat]), dtype=torch.float32).reshape(-1)
                    if key == OBS_STATE and self._state_idx is not None:
                        value = value[self._state_idx]
                    value = value.reshape(dim)
                    getattr(self, f"{name}_{stat}").copy_(value)
        self._pair_i, self._pair_j = torch.triu_indices(k, k, offset=1)
        self.frames = None  # training: every frame's keypoints/actions in memory
        if dataset_meta is not None:
            from lerobot_p3po.dataset.training import TrainingFrames, read_only

            keys = [OBS_KEYPOINTS, ACTION, *([OBS_STATE] if config.use_state else [])]
            self.frames = TrainingFrames.from_meta(dataset_meta, keys)
            read_only(dataset_meta, set(keys))
        self._scene_view = None  # training with scene_shift_m: how the camera sees a move of the state
        if self.frames is not None and config.scene_shift_m != 0:
            self._scene_view = self.scene_view(required=config.scene_shift_m is not None)
            if self._scene_view is not None:
                self._shift_index = position_index(config)  # the state's x and y, moved by the shift
            if config.scene_shift_m is None:  # the default: on where it applies, saved in the checkpoint
                config.scene_shift_m = DEFAULT_SCENE_SHIFT_M if self._scene_view is not None else 0.0
                logger.info(f"p3po shifts the scene in training by +-{config.scene_shift_m} m "
                            "(--policy.scene_shift_m= to choose)")
        self._source = None  # deployment: the keypoint source, made on first use
        self.reset()

    def scene_view(self, required: bool = True) -> Tensor | None:
        """fit_state_view on every training frame (logged: what the shift moves the points by); None where
        it does not apply and was not asked for (`required`: the user's --policy.scene_shift_m)."""
        kp = self.frames.columns[OBS_KEYPOINTS].numpy().astype(np.float64)
        try:
            index = position_index(self.config, "xyz")  # first: without the state there is no column
            position = self.frames.columns[OBS_STATE].numpy()[:, index]
            cameras = annotated_cameras(self.config, frames=True)
            view = fit_state_view(kp, position.astype(np.float64), cameras)
        except P3POError as e:
            if required:
                raise
            logger.info(f"p3po does not shift the scene in training: {e}")
            return None
        for camera, groups in cameras.items():
            logger.info(f"scene shift{f' ({camera})' * bool(camera)}: the state's x and y move the points by "
                        f"{np.round(view[groups[0][0]], 3).tolist()} (in the points' frame)")
        return torch.as_tensor(view, dtype=torch.float32)

    def get_optim_params(self) -> dict:
        return self.parameters()

    # ---- features: raw keypoints (+ state) -> per-step model inputs ----------------------------
    def point_features(self, keypoints: Tensor, state: Tensor | None = None) -> Tensor:
        """(..., K*3) raw keypoints (metres, or pixels with z = 0) and raw state -> (..., D) normalised
        model input."""
        k3 = self.kp_mean.shape[0]
        if keypoints.shape[-1] != k3:
            raise P3POError(
                f"the policy was trained on {k3 // 3} keypoints but got {keypoints.shape[-1] / 3:g}: "
                "use data propagated from the policy's annotation"
            )
        idx = self._coord_idx
        if self.config.representation == "points":
            x = ((keypoints - self.kp_mean) / self.kp_std.clamp(min=MIN_KEYPOINT_STD))[..., idx]
        else:
            p = keypoints.unflatten(-1, (-1, 3))[..., : self.config.coords]
            d = (p[..., self._pair_i, :] - p[..., self._pair_j, :]).norm(dim=-1)
            x = d / self.kp_std[idx].mean().clamp(min=MIN_KEYPOINT_STD)
        if self.config.use_state:
            full = self.config.input_features[OBS_STATE].shape[0]
            if state is None or state.shape[-1] != full:
                got = "none" if state is None else f"a {state.shape[-1]}-D one"
                raise P3POError(
                    f"the policy reads a {full}-D {OBS_STATE} (trained with it) but got {got}: use an env "
                    "or data with the training data's state, or train with --policy.use_state=false"
                )
            if self._state_idx is not None:
                state = state[..., self._state_idx]
            x = torch.cat([x, (state - self.state_mean) / (self.state_std + EPS)], dim=-1)
        return x

    # ---- training ---------------------------------------------------------------------------
    def _with_history(self, batch: dict[str, Tensor]) -> dict[str, Tensor]:
        """LeRobot hands one row per sample: add its history and action chunk from memory."""
        if batch[OBS_KEYPOINTS].ndim == 3 or self.frames is None:
            return batch  # the batch holds histories already (B, T, K*3)
        c, idx = self.config, batch["index"]
        out = dict(batch)
        for key in (OBS_KEYPOINTS, *([OBS_STATE] if c.use_state else [])):
            out[key], out[f"{key}_is_pad"] = self.frames.gather(key, idx, c.observation_offsets)
        out[ACTION], out["action_is_pad"] = self.frames.gather(ACTION, idx, c.action_offsets)
        device = batch[OBS_KEYPOINTS].device
        return {k: v.to(device) if isinstance(v, Tensor) else v for k, v in out.items()}

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        if OBS_KEYPOINTS not in batch:
            raise P3POError(f"the batch has no {OBS_KEYPOINTS}: run `lerobot-p3po propagate` on the dataset")
        batch = self._with_history(batch)
        kp = batch[OBS_KEYPOINTS]
        noise = self.config.keypoint_noise_m if self.config.coords == 3 else self.config.keypoint_noise_px
        if self.training and noise > 0:
            # One offset per sample and coordinate, the same over its history: the propagation's
            # errors persist over frames (biases of a few mm), they are not frame-to-frame jitter.
            offset = noise * torch.randn_like(kp[:, :1])
            if self.config.coords == 2:
                offset[..., 2::3] = 0.0  # a 2D point's z stays 0
            kp = kp + offset
        if self.training and self._objects:
            kp = scale_objects(kp, self._objects, self.config.object_scale_jitter)
        state = batch.get(OBS_STATE)
        if self.training and self._scene_view is not None:
            kp, state = shift_scene(kp, state, self._scene_view, self._shift_index, self.config.scene_shift_m)
        x = self.point_features(kp, state)  # (B, T, D)
        pred = self.model(x)  # (B, T, C, A)
        c, s = self.config.chunk_size, self.config.stride
        actions = (batch[ACTION] - self.action_mean) / (self.action_std + EPS)
        # (B, T, C, A): position i, slot j -> action i * stride + j
        target = actions.unfold(1, c, 1)[:, ::s].transpose(-1, -2)
        valid = ~batch["action_is_pad"].unfold(1, c, 1)[:, ::s]  # (B, T, C)
        obs_pad = batch.get(f"{OBS_KEYPOINTS}_is_pad")
        if obs_pad is not None:  # a history position before the episode's start is a copy: no target
            valid = valid & ~obs_pad[..., None]
        err = F.mse_loss(pred, target, reduction="none").mean(-1)
        loss = (err * valid).sum() / valid.sum().clamp(min=1)
        return loss, {"l2": loss.item()}

    # ---- deployment -------------------------------------------------------------------------
    def reset(self) -> None:
        """New episode: empty history, queue and ensembler; correspondence runs again on the next frame."""
        self._frames: Tensor | None = None  # (B, span, w) encoded frames (the encoder is per step)
        self._queue: deque = deque(maxlen=self.config.n_action_steps)
        self._ensembler = (
            TemporalEnsembler(self.config.temporal_ensemble_coeff, self.config.chunk_size)
            if self.config.temporal_ensemble_coeff is not None
            else None
        )
        if self._source is not None:
            self._source.reset()

    def keypoint_source(self):
        """The camera-to-keypoints step of this checkpoint (its annotation and pipeline settings)."""
        if self._source is None:
            from lerobot_p3po.annotation import Annotation
            from lerobot_p3po.keypoint_source import make_keypoint_source
            from lerobot_p3po.pipeline import PipelineSettings

            if self.config.annotation is None:
                raise P3POError(
                    "this checkpoint carries no annotation (its dataset's meta had none): train on a dataset "
                    "written by `lerobot-p3po propagate`"
                )
            settings = PipelineSettings(**(self.config.pipeline or {})).validate()
            self._source = make_keypoint_source(
                self.config.keypoints_source, Annotation.from_dict(self.config.annotation), settings
            )
        return self._source

    def _observe(self, batch: dict[str, Tensor]) -> None:
        """Adds this step to the history. `observation.keypoints` (B, K*3) raw, when present, is used as
        is; otherwise the keypoint source computes it from the camera (or the sim's landmarks)."""
        if OBS_KEYPOINTS in batch:
            kp = batch[OBS_KEYPOINTS]
        else:
            kp = self.keypoint_source()(batch).to(self.kp_mean.device)
        x = self.model.encoder(self.point_features(kp, batch.get(OBS_STATE)))  # (B, w)
        span = (self.config.n_obs_steps - 1) * self.config.stride + 1
        if self._frames is None or self._frames.shape[0] != x.shape[0]:
            # The first step is repeated back in time, as the dataset pads histories at an episode start.
            self._frames = x[:, None].repeat(1, span, 1)  # (B, span, w): every frame the history spans
        else:
            self._frames = torch.cat([self._frames[:, 1:], x[:, None]], dim=1)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Observes this step; returns the chunk (B, chunk, A) of raw actions predicted at the newest
        history position."""
        if self.training:  # eval() walks every module: ~0.15 ms, as much as a tenth of the call
            self.eval()
        # Full precision even under lerobot-eval's autocast (--policy.use_amp, which speeds up training):
        # a call feeds 1-10 rows, too few for bf16 to pay for its casts (9 ms a call instead of 5 here).
        with torch.autocast(self.kp_mean.device.type, enabled=False):
            self._observe(batch)
            history = self._frames[:, :: self.config.stride]  # (B, T, w), the newest last
            return self.model.newest_chunk(history) * (self.action_std + EPS) + self.action_mean

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        if self._ensembler is not None:
            return self._ensembler.update(self.predict_action_chunk(batch))
        if self._queue:
            self._observe(batch)  # the history advances on every step, also between model calls
        else:
            self._queue.extend(
                self.predict_action_chunk(batch)[:, : self.config.n_action_steps].transpose(0, 1)
            )
        return self._queue.popleft()
