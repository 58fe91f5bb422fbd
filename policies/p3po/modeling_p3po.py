"""P3-PO's point policy (paper §IV-B): points -> MLP encoder -> causal GPT -> action chunks.

Token layout: one token per history step, the encoded points of that step plus a learned action
token and the step's position; step t attends to steps <= t only. The MLP head reads every
position and predicts `chunk_size` actions from it; the loss is MSE over every position and chunk
slot not padded (`action_is_pad`). At deployment the last position's chunk is executed, with
temporal ensembling over the chunks of previous steps.

Keypoints are normalised inside the model (buffers saved with the weights), so dataset keypoints
(training) and keypoints computed online from the camera (lerobot-eval) go through the same path.
"""

from __future__ import annotations

import itertools
from collections import deque

import numpy as np
import torch
import torch.nn.functional as F
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE
from lerobot_p3po.policies.p3po.configuration_p3po import OBS_KEYPOINTS, P3POConfig
from torch import Tensor, nn

from lerobot_p3po.errors import P3POError

OBS_DEPTH = "observation.depth"
OBS_INTRINSICS, OBS_EXTRINSICS = "observation.camera_intrinsics", "observation.camera_extrinsics"
OBS_LANDMARKS_PX, OBS_LANDMARKS_3D = "observation.landmarks_px", "observation.landmarks_3d"
_TORCH_DEFAULT_THREADS = torch.get_num_threads()  # one per physical core, before anyone changes it
MIN_STD = 1e-3  # a coordinate that barely moves in the data is not blown up by online noise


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


# ---- deployment helpers -----------------------------------------------------------------------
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


def _landmark_indices(annotation) -> list[int]:
    from lerobot_p3po.env import LANDMARK_NAMES

    if not annotation.landmarks:
        raise P3POError(
            "--policy.keypoints_source=landmarks needs an annotation made from the sim's landmarks "
            "(Annotation.landmarks is empty): use --policy.keypoints_source=pipeline"
        )
    unknown = [n for n in annotation.landmarks if n not in LANDMARK_NAMES]
    if unknown:
        raise P3POError(
            f"unknown landmarks {unknown} in the annotation: use names of {', '.join(LANDMARK_NAMES)}"
        )
    return [LANDMARK_NAMES.index(n) for n in annotation.landmarks]


class LandmarkOracle:
    """The sim's ground-truth landmarks in place of correspondence + tracking + lifting: their exact
    3D positions (`observation.landmarks_3d`, camera frame, hidden or not), in the pipeline's frame.
    The upper bound of the propagation, for benchmarks; train it on a dataset whose keypoints are the
    same ground truth (benchmarks/make_oracle_dataset.py)."""

    def __init__(self, annotation, settings):
        self.index, self.settings = _landmark_indices(annotation), settings

    def reset(self) -> None:
        pass

    def __call__(self, landmarks_px, landmarks_3d, world_from_camera) -> np.ndarray:
        from lerobot_p3po import geometry

        if self.settings.depth == "none":  # the pipeline's 2D-only keypoints: (u, v, 0)
            pts = np.asarray(landmarks_px, np.float32).reshape(-1, 2)[self.index]
            return np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], axis=1)
        p3 = np.asarray(landmarks_3d, np.float64).reshape(-1, 3)[self.index]
        if self.settings.frame == "world":
            p3 = geometry.camera_to_world(p3, world_from_camera)
        return p3.astype(np.float32)


# ---- the LeRobot policy -----------------------------------------------------------------------
class P3POPolicy(PreTrainedPolicy):
    config_class = P3POConfig
    name = "p3po"

    def __init__(self, config: P3POConfig, dataset_stats: dict | None = None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        k3 = config.input_features[OBS_KEYPOINTS].shape[0]
        self.state_dim = config.input_features[OBS_STATE].shape[0] if config.use_state else 0
        k = k3 // 3
        point_dim = k3 if config.representation == "points" else k * (k - 1) // 2
        action_dim = config.output_features[ACTION].shape[0]
        self.model = PointPolicyNet(config, point_dim + self.state_dim, action_dim)
        # Keypoint normalisation (mean/std of observation.keypoints over the dataset), saved with the
        # weights; `graph` divides distances by the mean coordinate std (an isotropic scale).
        self.register_buffer("kp_mean", torch.zeros(k3))
        self.register_buffer("kp_std", torch.ones(k3))
        stats = (dataset_stats or {}).get(OBS_KEYPOINTS)
        if stats is not None:
            self.kp_mean.copy_(torch.as_tensor(np.asarray(stats["mean"]), dtype=torch.float32).reshape(k3))
            self.kp_std.copy_(torch.as_tensor(np.asarray(stats["std"]), dtype=torch.float32).reshape(k3))
        self._pair_i, self._pair_j = torch.triu_indices(k, k, offset=1)
        self.reset()

    def get_optim_params(self) -> dict:
        return self.parameters()

    def _set_threads(self, n: int) -> None:
        if n > 0 and self.kp_mean.device.type == "cpu" and torch.get_num_threads() != n:
            torch.set_num_threads(n)

    # ---- features: raw keypoints (+ normalised state) -> per-step model inputs ----------------
    def point_features(self, keypoints: Tensor, state: Tensor | None = None) -> Tensor:
        """(..., K*3) raw keypoints (metres) -> (..., D) normalised model input."""
        k3 = self.kp_mean.shape[0]
        if keypoints.shape[-1] != k3:
            raise P3POError(
                f"the policy was trained on {k3 // 3} keypoints but got {keypoints.shape[-1] / 3:g}: "
                "use data propagated from the policy's annotation"
            )
        if self.config.representation == "points":
            x = (keypoints - self.kp_mean) / self.kp_std.clamp(min=MIN_STD)
        else:
            p = keypoints.unflatten(-1, (-1, 3))
            d = (p[..., self._pair_i, :] - p[..., self._pair_j, :]).norm(dim=-1)
            x = d / self.kp_std.mean().clamp(min=MIN_STD)
        if self.config.use_state:
            x = torch.cat([x, state], dim=-1)
        return x

    # ---- training ---------------------------------------------------------------------------
    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        if OBS_KEYPOINTS not in batch:
            raise P3POError(f"the batch has no {OBS_KEYPOINTS}: run `lerobot-p3po propagate` on the dataset")
        self._set_threads(self.config.train_threads or _TORCH_DEFAULT_THREADS)
        kp = batch[OBS_KEYPOINTS]
        if self.training and self.config.keypoint_noise_m > 0:
            # One offset per sample and coordinate, the same over its history: the propagation's
            # errors persist over frames (biases of a few mm), they are not frame-to-frame jitter.
            kp = kp + self.config.keypoint_noise_m * torch.randn_like(kp[:, :1])
        x = self.point_features(kp, batch.get(OBS_STATE))  # (B, T, D)
        pred = self.model(x)  # (B, T, C, A)
        c = self.config.chunk_size
        s = self.config.history_stride
        # (B, T, C, A): position i, slot j -> action i * stride + j
        target = batch[ACTION].unfold(1, c, 1)[:, ::s].transpose(-1, -2)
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
        for tracker in getattr(self, "_trackers", []):
            tracker.reset()

    def _pipeline_settings(self):
        from lerobot_p3po.keypoints import PipelineSettings

        if getattr(self, "_settings", None) is None:  # the config does not change: validate it once
            self._settings = PipelineSettings(**(self.config.pipeline or {})).validate()
        return self._settings

    def _annotation(self):
        from lerobot_p3po.annotation import Annotation

        if self.config.annotation is None:
            raise P3POError(
                "this checkpoint carries no annotation (its dataset's meta had none): train on a dataset "
                "written by `lerobot-p3po propagate`"
            )
        return Annotation.from_dict(self.config.annotation)

    def _make_trackers(self, n: int) -> list:
        ann, settings = self._annotation(), self._pipeline_settings()
        if self.config.keypoints_source == "landmarks":
            return [LandmarkOracle(ann, settings) for _ in range(n)]
        from lerobot_p3po.keypoints import KeypointPipeline

        return [KeypointPipeline(ann, settings) for _ in range(n)]

    @torch.no_grad()
    def online_keypoints(self, batch: dict[str, Tensor]) -> Tensor:
        """Correspondence (first frame) / tracking + lifting on the env's camera -> (B, K*3) raw keypoints."""
        oracle = self.config.keypoints_source == "landmarks"
        if oracle and (OBS_LANDMARKS_PX not in batch or OBS_LANDMARKS_3D not in batch):
            raise P3POError(
                "--policy.keypoints_source=landmarks needs an env with ground-truth landmarks "
                "(observation.landmarks_px and landmarks_3d): use --env.type=xarm"
            )
        settings = self._pipeline_settings()
        lifts = settings.depth != "none" and not oracle  # the oracle's points are 3D already
        if lifts and settings.depth == "dataset" and OBS_DEPTH not in batch:
            raise P3POError(
                "the policy lifts keypoints with the camera's depth but the env gives no observation.depth: "
                "use --env.render_depth=true"
            )
        if lifts and OBS_INTRINSICS not in batch:
            raise P3POError(
                "the policy lifts keypoints to 3D but the env gives no observation.camera_intrinsics"
            )
        if settings.depth != "none" and settings.frame == "world" and OBS_EXTRINSICS not in batch:
            raise P3POError(
                "the policy's keypoints are in the world frame but the env gives no camera_extrinsics"
            )

        b = batch[OBS_LANDMARKS_PX if oracle else OBS_IMAGE].shape[0]
        trackers = getattr(self, "_trackers", None)
        if trackers is None or len(trackers) != b:
            self._trackers = trackers = self._make_trackers(b)

        def arr(key, i, shape=None):
            if key not in batch:
                return None
            a = batch[key][i].detach().cpu().numpy()
            return a.reshape(shape) if shape else a

        out = []
        for i, tracker in enumerate(trackers):
            k, t, depth = arr(OBS_INTRINSICS, i, (3, 3)), arr(OBS_EXTRINSICS, i, (4, 4)), arr(OBS_DEPTH, i)
            if oracle:
                p3 = tracker(arr(OBS_LANDMARKS_PX, i), arr(OBS_LANDMARKS_3D, i), t)
            else:
                rgb = (batch[OBS_IMAGE][i].permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8)
                p3 = tracker(rgb.cpu().numpy(), depth, k, t).points_3d
            out.append(torch.from_numpy(np.asarray(p3, np.float32).reshape(-1)))
        return torch.stack(out).to(self.kp_mean.device)

    def _observe(self, batch: dict[str, Tensor]) -> None:
        """Adds this step to the history. `observation.keypoints` (B, K*3) raw, when present, is used as
        is; otherwise the keypoints are computed online from the camera (or the sim's landmarks)."""
        kp = batch[OBS_KEYPOINTS] if OBS_KEYPOINTS in batch else self.online_keypoints(batch)
        x = self.model.encoder(self.point_features(kp, batch.get(OBS_STATE)))  # (B, w)
        span = (self.config.n_obs_steps - 1) * self.config.history_stride + 1
        if self._frames is None or self._frames.shape[0] != x.shape[0]:
            # The first step is repeated back in time, as the dataset pads histories at an episode start.
            self._frames = x[:, None].repeat(1, span, 1)  # (B, span, w): every frame the history spans
        else:
            self._frames = torch.cat([self._frames[:, 1:], x[:, None]], dim=1)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        """Observes this step; returns the chunk (B, chunk, A) predicted at the newest history position."""
        if self.training:  # eval() walks every module: ~0.15 ms, as much as a tenth of the call
            self.eval()
        # The sim, the tracker and the policy run one after the other, so the policy may take every core:
        # its call is bound by streaming 16 MB of weights through the caches, and two cores do it
        # ~20% faster (benchmarks/RESULTS.md, Speed).
        self._set_threads(self.config.inference_threads or _TORCH_DEFAULT_THREADS)
        self._observe(batch)
        history = self._frames[:, :: self.config.history_stride]  # (B, T, w), the newest last
        return self.model.newest_chunk(history)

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
