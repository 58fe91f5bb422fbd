"""`--push_to_hub=true`: LeRobot's own LeRobotDataset.push_to_hub, tested at the huggingface_hub
boundary (no Hub is reachable here): a recording stand-in for HfApi and for the card upload says
exactly which repo, files, card and tag would be sent. Everything else is real (the dataset on
disk, propagate, LeRobot's push code and card template)."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest
from lerobot_p3po.processors import propagate as prop

from lerobot_p3po import hub
from lerobot_p3po.annotation import Annotation
from lerobot_p3po.dataset.synthetic import CAMERAS, make_so101_dataset, marks
from lerobot_p3po.errors import P3POError

REPO = "someone/so101_kp"


def tree_hash(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


class RecordingHub:
    """Stands in for huggingface_hub.HfApi (and the card upload) and records each call."""

    def __init__(self, fail_upload: bool = False):
        self.calls: list[tuple[str, dict]] = []
        self.files: list[str] = []
        self.card = ""
        self.fail_upload = fail_upload

    def __call__(self, *args, **kwargs):  # HfApi(...) -> this recorder
        return self

    def _record(self, name, **kw):
        self.calls.append((name, kw))

    def create_repo(self, repo_id, **kw):
        self._record("create_repo", repo_id=repo_id, **kw)

    def create_branch(self, repo_id, **kw):
        self._record("create_branch", repo_id=repo_id, **kw)

    def upload_folder(self, *, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kw):
        from huggingface_hub.utils import filter_repo_objects

        self._record("upload_folder", repo_id=repo_id, folder_path=folder_path, **kw)
        if self.fail_upload:
            raise ConnectionError("Connection reset by peer")
        root = Path(folder_path)
        # What upload_folder would send: the folder's files through the same allow/ignore filter.
        paths = [p.relative_to(root).as_posix() for p in sorted(root.rglob("*")) if p.is_file()]
        # upload_folder treats a pattern ending in "/" as the folder's whole tree.
        ignore = [p + "*" if p.endswith("/") else p for p in (ignore_patterns or [])]
        self.files = list(filter_repo_objects(paths, allow_patterns=allow_patterns, ignore_patterns=ignore))

    upload_large_folder = upload_folder

    def upload_file(self, *, path_or_fileobj, path_in_repo, repo_id, **kw):
        self._record("upload_file", path_in_repo=path_in_repo, repo_id=repo_id, **kw)
        self.card = Path(path_or_fileobj).read_text()

    def delete_tag(self, repo_id, *, tag, **kw):
        self._record("delete_tag", repo_id=repo_id, tag=tag, **kw)

    def create_tag(self, repo_id, *, tag, **kw):
        self._record("create_tag", repo_id=repo_id, tag=tag, **kw)

    def names(self) -> list[str]:
        return [n for n, _ in self.calls]


@pytest.fixture
def fake_hub(monkeypatch):
    def install(**kw) -> RecordingHub:
        import huggingface_hub.repocard
        import lerobot.datasets.lerobot_dataset

        rec = RecordingHub(**kw)
        monkeypatch.setattr(lerobot.datasets.lerobot_dataset, "HfApi", rec)
        monkeypatch.setattr(huggingface_hub.repocard, "upload_file", rec.upload_file)
        # DatasetCard.push_to_hub first posts the card to the Hub's YAML validator.
        monkeypatch.setattr(huggingface_hub.repocard.RepoCard, "validate", lambda self, repo_type=None: None)
        return rec

    return install


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    base = tmp_path_factory.mktemp("hub")
    src = base / "src"
    ds = make_so101_dataset(src, episodes=2, length=20, repo_id="local/so101_hub")
    img = ds[0][CAMERAS[0]].permute(1, 2, 0).numpy()
    ann = Annotation(points=marks(0, 0, 0)[:2].tolist(), labels=["disc_mark", "square_corner"],
                     image_size=[480, 640], camera=CAMERAS[0], object_ids=[0, 1],
                     image=(img * 255).round().astype("uint8"))
    return base, src, ann.save(base / "ann" / "annotation.json")


def args(src, ann, dst, *extra):
    return ["--dataset.repo_id=local/so101_hub", f"--dataset.root={src}", f"--annotation={ann}",
            f"--output.repo_id={REPO}", f"--output.root={dst}", "--depth=none", "--push_to_hub=true", *extra]


def test_push_sends_dataset_card_and_version_tag(source, tmp_path, fake_hub):
    from lerobot.datasets.dataset_metadata import CODEBASE_VERSION

    base, src, ann = source
    before = tree_hash(src)
    rec = fake_hub()
    dst = tmp_path / "kp"
    prop.main(args(src, ann, dst))
    assert tree_hash(src) == before
    assert rec.names() == ["create_repo", "upload_folder", "upload_file", "delete_tag", "create_tag"]
    assert rec.calls[0][1] == {"repo_id": REPO, "private": False, "repo_type": "dataset", "exist_ok": True}
    assert rec.calls[1][1]["repo_id"] == REPO and Path(rec.calls[1][1]["folder_path"]) == dst
    assert {"meta/info.json", "meta/stats.json", "README.md", "p3po/annotation.json", "p3po/annotation.png",
            "data/chunk-000/file-000.parquet"} <= set(rec.files)
    assert any(f.startswith(f"videos/{CAMERAS[0]}/") for f in rec.files)
    assert not any(f.startswith("images/") or f.startswith(".") for f in rec.files)
    # The tag LeRobotDataset(repo_id) resolves when loading, on the commit just pushed (main).
    assert rec.calls[-1] == ("create_tag", {"repo_id": REPO, "tag": CODEBASE_VERSION, "revision": None,
                                            "repo_type": "dataset"})
    card = rec.card
    assert rec.calls[2][1]["path_in_repo"] == "README.md"
    for text in (prop.KEYPOINTS, prop.KEYPOINTS_2D, prop.KEYPOINTS_VISIBLE, "![annotation (annotation)]"
                 "(p3po/annotation.png)", '"correspondence": "classical"', "- p3po", "- LeRobot",
                 "https://arxiv.org/abs/2412.06784"):
        assert text in card, text
    assert "image_png_base64\": \"(see p3po/" in card and len(card) < 40_000  # no PNG blob in the card
    # The info.json on disk (what the policy reads) keeps the annotation's image.
    info = json.loads((dst / "meta" / "info.json").read_text())
    assert len(info["features"][prop.KEYPOINTS]["info"]["p3po_annotation"]["image_png_base64"]) > 1000


def test_failed_push_is_resumed_without_recomputing(source, tmp_path, fake_hub, monkeypatch):
    base, src, ann = source
    dst = tmp_path / "kp"
    fake_hub(fail_upload=True)
    with pytest.raises(P3POError, match="re-run the same command") as e:
        prop.main(args(src, ann, dst))
    assert "\n" not in str(e.value) and "Connection reset" in str(e.value)
    assert (dst / "meta" / "info.json").is_file()  # the propagated dataset is complete and kept
    calls = []
    monkeypatch.setattr(prop, "propagate_episode", lambda *a, **kw: calls.append(1))
    rec = fake_hub()
    prop.main(args(src, ann, dst))
    assert calls == [] and rec.names()[-1] == "create_tag" and "meta/info.json" in rec.files
    # Other flags on the same output: not silently pushed.
    with pytest.raises(P3POError, match="other inputs or flags"):
        prop.main(args(src, ann, dst, "--depth_window=3"))


def test_push_command_and_bad_repo_ids(source, tmp_path, fake_hub):
    base, src, ann = source
    with pytest.raises(P3POError, match="not a Hub repo id"):
        prop.main([*args(src, ann, tmp_path / "o"), "--output.repo_id=local/so101_kp"])
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()  # checked before propagating
    dst = tmp_path / "kp"
    prop.main([*args(src, ann, dst), "--push_to_hub=false"])
    rec = fake_hub()
    assert hub.main([f"--dataset.root={dst}", f"--repo_id={REPO}", "--private=true"]) == 0
    assert rec.calls[0][1]["private"] is True and rec.names()[-1] == "create_tag"
    with pytest.raises(P3POError, match="no observation.keypoints column"):
        hub.main([f"--dataset.root={src}", f"--repo_id={REPO}"])
    with pytest.raises(P3POError, match="not a Hub repo id"):
        hub.main([f"--dataset.root={dst}", "--repo_id=noslash"])
