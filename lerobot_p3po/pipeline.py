"""The online keypoint pipeline (paper §IV-A), shared by the dataset processor and the policy.

Per episode: the first frame goes through semantic correspondence (annotation -> this scene),
every later frame through the point tracker, one frame per step, as at deployment; an object the
tracker has lost is looked for again by the correspondence (re-detection). Each frame's 2D points
are lifted to 3D with depth and the camera intrinsics; points on a box's or cube's top face are put
on the face measured from the depth, where it is seen whole, and mapped onto another flat top (a
cylinder's, a prism's) radially about its centre (top_face.py).

Several cameras (MultiCameraPipeline): one KeypointPipeline per camera of the annotation, each on its
own stream (its frames, depth, intrinsics), and their points put back in annotation order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lerobot_p3po import geometry
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.correspondence import BACKENDS as CORRESPONDENCE
from lerobot_p3po.correspondence import make_correspondence
from lerobot_p3po.depth import SOURCES as DEPTH_SOURCES
from lerobot_p3po.depth import make_depth
from lerobot_p3po.errors import P3POError
from lerobot_p3po.lifting import PointLifter
from lerobot_p3po.tracking import BACKENDS as TRACKERS
from lerobot_p3po.tracking import make_tracker


@dataclass
class KeypointFrame:
    points_2d: np.ndarray  # (K, 2) float32 pixels (u, v)
    points_3d: np.ndarray  # (K, 3) float32 metres, camera frame (or world frame, see `frame`)
    visible: np.ndarray  # (K,) bool


TOP_FACE_SHIFT = 0.03  # of the image diagonal: ~10 px at 224 px, a third of a 7 cm cube's side
REDETECT_NEAR = 0.05  # of the image diagonal: 16 px at 224 px
SETTLE_JUMP = 0.02  # 14 px at 480 px: MetaWorld's stale bodies jump 40-100 px; tracking noise is 1-3 px


@dataclass
class PipelineSettings:
    """Backend choices; saved in datasets' meta and in policy checkpoints."""

    correspondence: str = "classical"  # classical | dift | dinov2
    tracker: str = "classical"  # classical | cotracker
    depth: str = "dataset"  # dataset (camera depth) | depth_anything | none (2D only: z = 0)
    frame: str = "camera"  # camera | world (needs extrinsics)
    depth_window: int = 2  # lifting reads the median depth of the point's surface in a (2w+1)^2 window
    # With depth, a point is occluded when its 3x3 window is (to its 75th percentile) this much
    # nearer than the depth predicted for it (each point's depth is carried from frame to frame).
    occlusion_depth_m: float = 0.01
    # Re-detection: an object whose points have all been flagged not visible is looked for again by
    # the correspondence every `redetect_every` frames (0: never) and restarted where it is found,
    # if it matches at least `redetect_score` of its first-frame score (backends that report scores
    # and can restart an object: the classical ones). It recovers objects that jumped (MetaWorld's
    # reset frame shows some where the previous episode had them), left the view, or were lost. The
    # first look is at once for an object the tracker lost, after `redetect_every` frames otherwise.
    redetect_every: int = 5
    redetect_score: float = 0.8
    # ... plus up to `redetect_far` of it for a match far from where the object was held (a Gaussian
    # in the distance, REDETECT_NEAR of the image diagonal): while the object is still covered, the
    # best match in the image is something else (MetaWorld assembly's red peg behind the red arm: the
    # arm's wrist, 43 px away, at 0.86-0.90 of the peg's first score), and once uncovered it is found
    # where it was held. Not in an episode's first settle_frames + redetect_every frames, where
    # MetaWorld's stale reset bodies jump far (pick-place's goal sphere). The distance counts beyond
    # the object's reach: its speed when last seen times the frames since, so a thing lost while it
    # moved is taken where it went (MetaWorld door-open's finger pads, lost as the hand swings the
    # door at 7-14 px a frame, found again 40-190 px on at 0.8-0.9), a still one where it was. 0: any place alike.
    redetect_far: float = 0.15
    # ... and none far for an object the tracker still holds at >= `redetect_held` of its first match
    # (its points covered, the object mostly seen: covered, not lost): it is restarted only within
    # REDETECT_NEAR of where it is held. MetaWorld plate-slide's black puck, its centre under the
    # cyan finger, held at 0.58-0.70: the gripper's black wrist band matched at 0.93-0.97 of the puck's
    # first score, 55 px away, above redetect_far's bar (RESULTS, 30th session). 0: off.
    redetect_held: float = 0.5
    # Settling: on the `settle_frames` frames after an episode's first the correspondence looks
    # again, and an object whose centre it finds farther than SETTLE_JUMP of the image diagonal both
    # from where it found it on the first frame and from where the tracker put it is restarted there
    # (same backends as re-detection). LeRobot's MetaWorld renders the reset frame before MetaWorld
    # has moved the bodies it places through the model (pegs, goal markers): they are drawn where the
    # previous episode had them and jump on the next frame, often not far enough for the tracker to
    # lose them. An object the correspondence sees where it saw it is not restarted: the tracker then
    # holds what the first frame's top face placed, which can lie far from the correspondence's guess
    # (a lying capsule under a box's template: 6-9 px at 224 px). One more correspondence an episode.
    settle_frames: int = 1
    # Top faces: with depth, the points the annotation has on an object's top face (measured from the
    # annotated frame's depth, top_face.py) are put at the same places on the top face each episode's
    # first frame shows, turned as the correspondence found the object (within TOP_FACE_SHIFT of its
    # guess; on a flat top that is no rectangle, mapped onto it radially), and on every later frame
    # where that face is measured again with the same sides (not covered) near the tracker's points,
    # or seen whole where the first frame saw it partly covered (it then becomes the episode's face);
    # such points take their 3D place on the face, not a depth reading at their pixel. Elsewhere the
    # correspondence's and the tracker's points stand.
    top_faces: bool = True
    # Options of the chosen backend per stage, e.g. {"correspondence": {"t": 50}} with dift.
    options: dict = field(default_factory=dict)

    def validate(self) -> PipelineSettings:
        for what, value, known in (
            ("correspondence", self.correspondence, CORRESPONDENCE),
            ("tracker", self.tracker, TRACKERS),
            ("depth", self.depth, DEPTH_SOURCES),
        ):
            if value not in known:
                raise P3POError(f"unknown --{what}={value}: use one of {', '.join(known)}")
        if self.frame not in ("camera", "world"):
            raise P3POError(f"unknown frame '{self.frame}': use camera or world")
        if not 0.0 <= self.redetect_held <= 1.0:
            raise P3POError(f"redetect_held={self.redetect_held} must lie in [0, 1] (the share of its first match "
                            "at which a held object is covered, not lost; 0: off)")
        if self.settle_frames < 0:
            raise P3POError(f"settle_frames={self.settle_frames} must be >= 0 (0: the correspondence on the "
                            "first frame only)")
        unknown = sorted(set(self.options) - {"correspondence", "tracker", "depth"})
        if unknown:
            raise P3POError(f"unknown pipeline option stage(s) {unknown}: use correspondence, tracker or depth")
        return self


class KeypointPipeline:
    """Correspondence on an episode's first frame, tracking after it, lifting on every frame.

    Call `reset()` at every new episode, then the pipeline on each frame in order.
    """

    def __init__(self, annotation: Annotation, settings: PipelineSettings | None = None):
        self.annotation = annotation.validate()
        if annotation.image is None:
            raise P3POError("the annotation has no reference image: re-save it with `lerobot-p3po annotate`")
        s = self.settings = (settings or PipelineSettings()).validate()
        opts = s.options
        self.correspondence = make_correspondence(s.correspondence, annotation, opts.get("correspondence"))
        self.tracker = make_tracker(s.tracker, annotation, opts.get("tracker"))
        estimated = s.depth not in ("dataset", "none")
        self.depth_model = make_depth(s.depth, annotation, opts.get("depth")) if estimated else None
        self.lifter = PointLifter(self.tracker.groups, s.depth_window, s.occlusion_depth_m)
        self._redetect = (s.redetect_every > 0 and hasattr(self.tracker, "relocate")
                          and hasattr(self.correspondence, "last_scores"))
        self._frame = 0  # frames since reset()
        from lerobot_p3po.top_face import face_groups

        faces = annotation.top_face if s.top_faces and s.depth != "none" else None
        # (tracker group, its point indices, their places on the face) of every group lying on one top face
        self._faces = [(g, idx, np.asarray([faces[i] for i in idx], np.float64))
                       for g, idx in face_groups(self.tracker.groups, faces)]
        if hasattr(self.tracker, "placed"):  # the tracker does not turn what the faces place (classical.py)
            self.tracker.placed = {g for g, _, _ in self._faces}
        # each face group's face this episode: its first frame's, or a later one that uncovered it
        self._episode_face: list = [None] * len(self._faces)

    @property
    def num_points(self) -> int:
        return self.annotation.num_points

    def reset(self) -> None:
        self._frame = 0
        self.lifter.reset()
        self._episode_face = [None] * len(self._faces)

    def _restart(self, rgb: np.ndarray, g: int, found: np.ndarray, scores: list, pts, vis, far: bool = False) -> None:
        """Restarts object `g` where the correspondence found it, if it matches at least
        redetect_score of its first-frame score there (`far`: plus redetect_far by the distance from
        its held placement, see PipelineSettings)."""
        s, idx = self.settings, self.tracker.groups[g]
        need = s.redetect_score
        if far and self._frame > s.settle_frames + s.redetect_every:
            d = float(np.linalg.norm(found[idx] - pts[idx], axis=1).mean())
            sigma = REDETECT_NEAR * float(np.hypot(*rgb.shape[:2]))
            hold = getattr(self.tracker, "hold", None)
            if s.redetect_held > 0 and hold is not None and hold[g] >= s.redetect_held and d > sigma:
                return
            if s.redetect_far > 0:
                beyond = max(0.0, d - self._speed[g] * self._lost[g])  # past where its last speed could take it
                need += s.redetect_far * (1.0 - np.exp(-0.5 * (beyond / sigma) ** 2))
        first, now = self._first_scores[g], scores[g]
        if not (np.isfinite(first) and np.isfinite(now) and now >= need * first):
            return
        self.tracker.relocate(rgb, found[idx], g)
        self.lifter.forget(idx)
        pts[idx], vis[idx] = found[idx], True
        self._lost[g] = 0

    def _settle(self, rgb: np.ndarray, pts: np.ndarray, vis: np.ndarray) -> None:
        """Restarts the objects that jumped since the first frame (see PipelineSettings)."""
        found = np.asarray(self.correspondence(rgb), np.float32).reshape(-1, 2)
        scores = list(self.correspondence.last_scores)
        jump = SETTLE_JUMP * float(np.hypot(*rgb.shape[:2]))
        for g, idx in enumerate(self.tracker.groups):
            # The object's centre, not its points: a face's corners named after the world's axes may lie
            # a half turn from where the correspondence names them on an object that has not moved.
            centre = found[idx].mean(0)
            moved = np.linalg.norm(centre - self._first_found[idx].mean(0)) > jump
            if moved and np.linalg.norm(centre - pts[idx].mean(0)) > jump:
                self._restart(rgb, g, found, scores, pts, vis)

    def _redetect_lost(self, rgb: np.ndarray, pts: np.ndarray, vis: np.ndarray) -> None:
        """Looks again for the objects lost for `redetect_every` frames (see PipelineSettings)."""
        groups = self.tracker.groups
        for g, idx in enumerate(groups):
            self._lost[g] = self._lost[g] + 1 if not vis[idx].any() else 0
            if not self._lost[g]:  # seen: its speed (px a frame, smoothed over ~2 frames), kept while unseen
                centre = pts[idx].mean(axis=0)
                self._speed[g] = 0.5 * self._speed[g] + 0.5 * float(np.linalg.norm(centre - self._centre[g]))
                self._centre[g] = centre
        # Due: an object the tracker says it lost (could not place) at once, then every `every` frames;
        # one it still places with all its points hidden only after `every` such frames: an occlusion,
        # or a part whose look changes (a finger swinging out from behind the palm), usually passes,
        # and a match elsewhere in the image is then more often another object than this one.
        # Never a flat group (nothing to match).
        every = self.settings.redetect_every
        held = getattr(self.tracker, "lost", None)
        due = []
        for g, n in enumerate(self._lost):
            start = 1 if held is None or held[g] else every
            if n >= start and (n - start) % every == 0 and np.isfinite(self._first_scores[g]):
                due.append(g)
        if not due:
            return
        # Not an episode's start: no prior of where things start (backends with scores: the classical one).
        found = np.asarray(self.correspondence(rgb, at_start=False), np.float32).reshape(-1, 2)
        scores = list(self.correspondence.last_scores)
        for g in due:
            self._restart(rgb, g, found, scores, pts, vis, far=True)

    def _place_on_faces(self, rgb: np.ndarray, pts: np.ndarray, depth: np.ndarray | None, intrinsics,
                        world_from_camera=None) -> dict:
        """Moves each top-face group's points onto its top face where it is measured (see
        PipelineSettings); returns {point index: its 3D place (camera frame)}. The camera's extrinsics
        name a face's corners after the world's axes on the first frame, where the annotation's places
        are read that way (Annotation.top_face_world); without them the correspondence's guess does."""
        from lerobot_p3po.top_face import place_group

        if not self._faces or depth is None or intrinsics is None:
            return {}
        k = np.asarray(intrinsics, np.float64).reshape(3, 3)
        shift = TOP_FACE_SHIFT * float(np.hypot(*depth.shape[:2]))
        on_face = {}
        for j, (g, idx, coords) in enumerate(self._faces):
            first = self._episode_face[j]
            if self._frame > 0 and first is None:  # not found on the first frame: the object's own points
                continue
            world = world_from_camera if self.annotation.top_face_world else None
            found = place_group(depth, k, coords, pts[idx], shift, like=first, world_from_camera=world)
            if found is None:
                continue
            face, cam = found
            uncovered = first is not None and face.uncovers(first)
            if first is None or uncovered:  # the face this episode's later frames must match
                self._episode_face[j] = face
            pts[idx] = geometry.project(cam, k)
            if uncovered and hasattr(self.tracker, "relocate"):  # it tracked the covered view's guess: restart
                self.tracker.relocate(rgb, pts[idx], g)  # it on the whole face, as the first frame starts it
            on_face |= dict(zip(idx.tolist(), cam, strict=True))
        return on_face

    def __call__(
        self,
        rgb: np.ndarray,
        depth: np.ndarray | None,
        intrinsics: np.ndarray | None,
        world_from_camera: np.ndarray | None = None,
    ) -> KeypointFrame:
        """One frame: correspondence (the episode's first) or tracking, then lifting with `depth`
        (z-depth in metres; the camera's, for --depth=dataset) unless --depth=none (z = 0)."""
        s = self.settings
        if self.depth_model is not None:
            depth = self.depth_model(rgb)
        if hasattr(self.tracker, "geometry"):  # the world's vertical in this camera's frame: its turns' axis
            up = None if world_from_camera is None else np.asarray(world_from_camera, np.float64).reshape(4, 4)[2, :3]
            self.tracker.geometry(None if s.depth == "none" else depth, intrinsics, up)
        if self._frame == 0:
            self.annotation.check_image_size(*rgb.shape[:2], what="this camera's image")
            pts = np.asarray(self.correspondence(rgb), dtype=np.float32).reshape(-1, 2)
            self._first_found = pts.copy()  # the settling look's reference (before top faces move them)
            on_face = self._place_on_faces(rgb, pts, depth, intrinsics, world_from_camera)
            vis = np.asarray(self.tracker.init(rgb, pts), dtype=bool).reshape(-1)
            if self._redetect:
                self._first_scores = list(self.correspondence.last_scores)
                self._lost = [0] * len(self.tracker.groups)
                self._speed = [0.0] * len(self.tracker.groups)  # each object's speed when last seen
                self._centre = [pts[idx].mean(axis=0) for idx in self.tracker.groups]  # ... and its place then
        else:
            pts, vis = self.tracker.track(rgb)
            pts = np.asarray(pts, dtype=np.float32).reshape(-1, 2).copy()
            vis = np.asarray(vis, dtype=bool).reshape(-1).copy()
            if self._redetect:
                if self._frame <= self.settings.settle_frames:
                    self._settle(rgb, pts, vis)
                self._redetect_lost(rgb, pts, vis)
            on_face = self._place_on_faces(rgb, pts, depth, intrinsics)
        self._frame += 1
        if s.depth == "none":  # 2D keypoints: (u, v, 0)
            return KeypointFrame(pts, np.concatenate([pts, np.zeros((len(pts), 1), np.float32)], axis=1), vis)
        if s.depth == "dataset" and depth is None:
            raise P3POError("--depth=dataset but there is no depth image: use --depth=depth_anything or none")
        if s.frame == "world" and world_from_camera is None:
            raise P3POError("frame=world needs camera extrinsics: record them or use frame=camera")
        world = world_from_camera if s.frame == "world" else None
        p3, vis = self.lifter(rgb, pts, vis, depth, intrinsics, world)
        if on_face:  # seen on its measured top face: there, and visible
            idx = np.fromiter(on_face, int)
            cam = np.stack(list(on_face.values()))
            self.lifter.hold(idx, cam[:, 2])
            p3[idx] = cam if world is None else geometry.camera_to_world(cam, np.asarray(world).reshape(4, 4))
            vis[idx] = True
        return KeypointFrame(pts, p3, vis)


class MultiCameraPipeline:
    """One KeypointPipeline per camera of the annotation; frames go in as dicts keyed by camera key.

        pipe = MultiCameraPipeline(annotation, settings)
        pipe.reset()                                  # a new episode
        frame = pipe(rgb_by_camera, depth_by_camera, intrinsics_by_camera, extrinsics_by_camera)

    `frame` holds every point in annotation order (a one-camera annotation gives exactly what its
    KeypointPipeline gives). With frame=camera each camera's 3D points are in its own camera frame;
    with frame=world all are in the world frame (each camera needs its extrinsics).
    """

    def __init__(self, annotation: Annotation, settings: PipelineSettings | None = None):
        self.annotation = annotation.validate()
        self.cameras = annotation.camera_names
        self.index = {c: annotation.indices_of(c) for c in self.cameras}
        self.pipelines = {c: KeypointPipeline(annotation.for_camera(c), settings) for c in self.cameras}
        self.settings = next(iter(self.pipelines.values())).settings

    @property
    def num_points(self) -> int:
        return self.annotation.num_points

    def reset(self) -> None:
        for p in self.pipelines.values():
            p.reset()

    def __call__(self, rgb: dict, depth: dict | None = None, intrinsics: dict | None = None,
                 world_from_camera: dict | None = None) -> KeypointFrame:
        missing = [c for c in self.cameras if c not in rgb]
        if missing:
            raise P3POError(f"no image from camera(s) {missing}, on which the annotation has points "
                            f"(cameras given: {sorted(rgb)}): give every annotated camera")
        k = self.num_points
        out = KeypointFrame(np.zeros((k, 2), np.float32), np.zeros((k, 3), np.float32), np.zeros(k, bool))
        for c, pipe in self.pipelines.items():
            fr = pipe(rgb[c], (depth or {}).get(c), (intrinsics or {}).get(c), (world_from_camera or {}).get(c))
            idx = self.index[c]
            out.points_2d[idx], out.points_3d[idx], out.visible[idx] = fr.points_2d, fr.points_3d, fr.visible
        return out
