"""End to end: `lerobot-p3po annotate` serves its page and a real headless Chromium clicks on it.

Needs Debian's chromium at /usr/bin/chromium (CI installs it) and the `playwright` package; the
browser is never downloaded. Screenshots land in the test's tmp folder (path printed).
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
BIN = Path(sys.executable).parent
REPO, W, H = "local/annotate_browser", 224, 224

pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(), reason=f"{CHROMIUM} is absent: apt-get install chromium")


def picture() -> np.ndarray:
    img = np.full((H, W, 3), 40, np.uint8)
    img[..., 1] = np.arange(W, dtype=np.uint8)[None, :] // 2
    cv2.rectangle(img, (90, 50), (130, 90), (230, 60, 60), -1)  # a "cube"
    cv2.circle(img, (180, 190), 14, (60, 200, 230), -1)
    return img


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("browser") / "ds"
    feats = {"observation.image": {"dtype": "image", "shape": (H, W, 3), "names": ["height", "width", "channels"]}}
    ds = LeRobotDataset.create(REPO, fps=10, features=feats, root=root, use_videos=False)
    for f in range(2):
        ds.add_frame({"observation.image": picture() if f == 1 else np.zeros((H, W, 3), np.uint8), "task": "t"})
    ds.save_episode()
    ds.finalize()
    return root


class Command:
    """The real command in a subprocess; its stdout lines arrive on a queue."""

    def __init__(self, args: list[str]):
        env = {**os.environ, "HF_HUB_OFFLINE": "1"}
        self.proc = subprocess.Popen([str(BIN / "lerobot-p3po"), "annotate", *args], env=env, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.lines: queue.Queue[str] = queue.Queue()
        self.out: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self):
        for line in self.proc.stdout:
            self.lines.put(line)

    def wait_for(self, pattern: str, timeout: float = 120) -> re.Match:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            self.out.append(line)
            if m := re.search(pattern, line):
                return m
        raise AssertionError(f"no {pattern!r} in output {self.out}; stderr: {self.stderr()[-2000:]}")

    def stderr(self) -> str:
        if self.proc.poll() is None:
            return ""
        return self.proc.stderr.read()

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)


@contextlib.contextmanager
def annotate_page(dataset: Path, out: Path, repo: str = REPO):
    """The command annotating frame 1 into `out`, and a headless Chromium on its page, laid out;
    yields (command, page, the page's JavaScript errors)."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="pip install playwright (no browser download needed)")
    cmd = Command([f"--dataset.repo_id={repo}", f"--dataset.root={dataset}", "--frame=1", f"--output={out}",
                   "--open_browser=false", "--timeout_s=300"])
    try:
        url = cmd.wait_for(r"open (http://127\.0\.0\.1:\d+/)").group(1)
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("document.getElementById('frame').naturalWidth > 0 && "
                                   "document.getElementById('overlay').getAttribute('viewBox')")
            page.wait_for_function("document.getElementById('frame').getBoundingClientRect().width > 224")
            yield cmd, page, errors
            browser.close()
    finally:
        cmd.kill()


def save_and_exit(page, cmd, wrote: str) -> None:
    """Clicks Save, waits for the page's OK, the command's `wrote ...` line and its exit 0."""
    page.click("#save")
    page.wait_for_function("document.getElementById('status').classList.contains('ok')")
    cmd.wait_for(wrote, timeout=30)
    assert cmd.proc.wait(timeout=30) == 0


def test_click_drag_delete_label_undo_save(dataset, tmp_path):
    out = tmp_path / "ann.json"
    with annotate_page(dataset, out) as (cmd, page, errors):
        box = page.locator("#frame").bounding_box()
        scale = box["width"] / W
        assert scale >= 2 and scale == int(scale), scale  # scaled up by a whole factor: crisp pixels

        def at(x: float, y: float) -> tuple[float, float]:  # screen position of image pixel (x, y)
            return box["x"] + (x + 0.5) * scale, box["y"] + (y + 0.5) * scale

        def count() -> int:
            return int(page.locator("#count").inner_text())

        def rows() -> list[tuple[str, list[float]]]:
            result = []
            for row in page.locator("#points li").all():
                xy = [float(v) for v in row.locator(".xy").inner_text().split(",")]
                result.append((row.locator("input").input_value(), xy))
            return result

        a, b, c, d, e = (40, 30), (100.25, 60.75), (180, 190), (20, 200), (200, 20)
        b2, f = (120.5, 95.5), (60, 150)
        # five clicks, each waited until its point is listed
        t0 = time.perf_counter()
        for i, p in enumerate((a, b, c, d, e)):
            page.mouse.click(*at(*p))
            page.wait_for_function(f"document.getElementById('count').textContent === '{i + 1}'")
        five_clicks_s = time.perf_counter() - t0
        assert five_clicks_s < 5.0
        assert [lab for lab, _ in rows()] == ["p0", "p1", "p2", "p3", "p4"]

        page.mouse.move(*at(*b))  # drag b to b2
        page.mouse.down()
        page.mouse.move(*at(*b2), steps=8)
        page.mouse.up()
        page.mouse.click(*at(*d))  # select d, Delete key removes it
        page.keyboard.press("Delete")
        assert count() == 4
        page.mouse.click(*at(*e))  # select e, the button removes it
        page.click("#delete")
        assert count() == 3
        page.click("#undo")  # e comes back
        assert count() == 4
        page.locator("#points li").nth(0).locator("input").fill("handle")
        page.locator("#points li").nth(3).locator("input").fill("p1")  # a duplicate: Save refuses
        page.click("#save")
        page.wait_for_function("document.getElementById('status').classList.contains('error')")
        assert "labels must be unique" in page.locator("#status").inner_text()
        assert not out.exists() and cmd.proc.poll() is None
        page.locator("#points li").nth(3).locator("input").fill("tip")
        page.mouse.click(*at(*f))  # a mistaken click; Ctrl+Z takes it back
        assert count() == 5
        page.keyboard.press("Control+z")
        assert count() == 4
        # the wheel zooms about the pointer; clicks still land on the right pixel; 0 fits again
        page.mouse.move(*at(*c))
        page.mouse.wheel(0, -120)
        page.wait_for_function(f"document.getElementById('frame').getBoundingClientRect().width > {box['width']}")
        zbox = page.locator("#frame").bounding_box()
        zs = zbox["width"] / W
        assert zs == scale + 1
        cx, cy = zbox["x"] + (c[0] + 0.5) * zs, zbox["y"] + (c[1] + 0.5) * zs
        assert 0 < cx < 1280 - 380 and 40 < cy < 800  # scrolled to keep c in view (edges clamp)
        g = (170.25, 185.75)
        page.mouse.click(zbox["x"] + (g[0] + 0.5) * zs, zbox["y"] + (g[1] + 0.5) * zs)
        assert count() == 5 and np.allclose(rows()[4][1], g, atol=0.01)
        page.click("#undo")
        page.keyboard.press("0")
        page.wait_for_function(f"document.getElementById('frame').getBoundingClientRect().width === {box['width']}")
        box = page.locator("#frame").bounding_box()
        assert count() == 4

        expected = [("handle", a), ("p1", b2), ("p2", c), ("tip", e)]
        for (lab, xy), (want_lab, want_xy) in zip(rows(), expected, strict=True):
            assert lab == want_lab and np.allclose(xy, want_xy, atol=0.01), (lab, xy)
        page.mouse.move(*at(150, 120))
        page.screenshot(path=str(tmp_path / "annotate_before_save.png"))
        page.click("#save")
        page.wait_for_function("document.getElementById('status').classList.contains('ok')")
        assert "saved 4 points" in page.locator("#status").inner_text()
        assert page.locator("#objects").inner_text() == "one object: grouped by proximity"
        page.screenshot(path=str(tmp_path / "annotate_saved.png"))
        cmd.wait_for(r"wrote .*ann\.json", timeout=30)
        assert cmd.proc.wait(timeout=30) == 0  # saving ends the command
    assert not errors, errors

    saved = json.loads(out.read_text())
    assert saved["labels"] == [lab for lab, _ in expected]
    np.testing.assert_allclose(saved["points"], [p for _, p in expected], atol=0.5)
    assert (saved["source_repo_id"], saved["episode"], saved["frame"]) == (REPO, 0, 1)
    assert saved["image_size"] == [H, W]
    assert saved["object_ids"] is None  # one object on the page: the pipeline groups by proximity
    png = cv2.cvtColor(cv2.imread(str(out.with_suffix(".png"))), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(png, picture())
    print(f"five clicks listed in {five_clicks_s:.2f} s; screenshots in {tmp_path}")


def test_object_groups(dataset, tmp_path):
    """Points join the previous point's object; New object (button or N) starts one; a row's menu
    moves a point; one colour per object; the saved object_ids are renumbered by first appearance."""
    out = tmp_path / "groups.json"
    with annotate_page(dataset, out) as (cmd, page, errors):
        box = page.locator("#frame").bounding_box()
        scale = box["width"] / W
        rows = page.locator("#points li")

        def click(x: float, y: float) -> None:
            n = rows.count()
            page.mouse.click(box["x"] + (x + 0.5) * scale, box["y"] + (y + 0.5) * scale)
            page.wait_for_function(f"document.getElementById('count').textContent === '{n + 1}'")

        def objects() -> list[int]:  # what each row's object menu shows
            return [int(r.locator("select").input_value()) for r in rows.all()]

        def colours(selector: str, prop: str) -> list[str]:
            return page.eval_on_selector_all(selector, f"els => els.map((e) => getComputedStyle(e).{prop})")

        click(95, 55)  # two points on the cube: one object
        click(125, 85)
        assert objects() == [0, 0]
        assert page.locator("#objects").inner_text() == "one object: grouped by proximity"
        page.click("#new-object")
        assert page.locator("#objects").inner_text() == "the next click starts obj 1"
        click(175, 185)  # the disc: a new object, and the point after it joins it
        click(185, 195)
        page.keyboard.press("n")
        click(20, 200)
        assert objects() == [0, 0, 1, 1, 2]
        assert page.locator("#objects").inner_text() == "3 objects, tracked apart"

        rows.nth(4).locator("select").select_option("0")  # the last point onto the cube after all
        assert objects() == [0, 0, 1, 1, 0]
        page.keyboard.press("Control+z")
        assert objects() == [0, 0, 1, 1, 2]
        page.keyboard.press("Control+z")
        assert rows.count() == 4  # the click itself
        click(20, 200)
        assert objects() == [0, 0, 1, 1, 1]  # not armed any more: joins the previous point's object
        rows.nth(4).locator("select").select_option("0")
        rows.nth(0).locator("select").select_option(label="new")
        assert objects() == [2, 0, 1, 1, 0]

        swatch = colours("#points .swatch", "backgroundColor")
        overlay = colours("#overlay g.mark text", "fill")
        for shown in (swatch, overlay):  # one colour per object, different objects apart
            assert len(set(shown)) == 3 and shown[1] == shown[4] and shown[2] == shown[3], shown
        assert swatch == overlay
        page.screenshot(path=str(tmp_path / "annotate_groups.png"))
        save_and_exit(page, cmd, r"wrote .*groups\.json .*on 3 objects \[0, 1, 2, 2, 1\]")
    assert not errors, errors
    saved = json.loads(out.read_text())
    assert saved["object_ids"] == [0, 1, 2, 2, 1]  # renumbered 0..G-1 in order of first appearance
    assert saved["labels"] == ["p0", "p1", "p2", "p3", "p4"]
    print(f"screenshot in {tmp_path}")


SIDE_H, SIDE_W = 120, 160  # the second camera has its own size


def side_picture() -> np.ndarray:
    img = np.full((SIDE_H, SIDE_W, 3), 90, np.uint8)
    cv2.rectangle(img, (30, 40), (70, 80), (60, 60, 230), -1)
    return img


@pytest.fixture(scope="module")
def two_camera_dataset(tmp_path_factory) -> Path:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("browser2") / "ds"
    names = ["height", "width", "channels"]
    feats = {"observation.images.front": {"dtype": "image", "shape": (H, W, 3), "names": names},
             "observation.images.side": {"dtype": "image", "shape": (SIDE_H, SIDE_W, 3), "names": names}}
    ds = LeRobotDataset.create(REPO + "2", fps=10, features=feats, root=root, use_videos=False)
    for f in range(2):
        blank = f == 0
        ds.add_frame({"observation.images.front": np.zeros((H, W, 3), np.uint8) if blank else picture(),
                      "observation.images.side": np.zeros((SIDE_H, SIDE_W, 3), np.uint8) if blank else side_picture(),
                      "task": "t"})
    ds.save_episode()
    ds.finalize()
    return root


def test_switching_camera(two_camera_dataset, tmp_path):
    """Two cameras: the menu (and C) switches the image; each camera's points are drawn and hit on its
    own image only; a row of the other camera shows its camera; Save writes both cameras' points."""
    from lerobot_p3po.annotation import Annotation

    out = tmp_path / "two.json"
    with annotate_page(two_camera_dataset, out, REPO + "2") as (cmd, page, errors):
        assert page.locator("#camera-pick").is_visible()
        assert page.locator("#camera option").all_inner_texts() == ["observation.images.front",
                                                                     "observation.images.side"]

        def click(x: float, y: float) -> None:
            box, n = page.locator("#frame").bounding_box(), page.locator("#points li").count()
            s = box["width"] / page.evaluate("document.getElementById('frame').naturalWidth")
            page.mouse.click(box["x"] + (x + 0.5) * s, box["y"] + (y + 0.5) * s)
            page.wait_for_function(f"document.getElementById('count').textContent === '{n + 1}'")

        def shown(width: int) -> None:  # wait until that camera's frame is loaded and laid out
            page.wait_for_function(f"document.getElementById('frame').naturalWidth === {width} && "
                                   f"document.getElementById('overlay').getAttribute('viewBox').endsWith('{width} "
                                   f"{H if width == W else SIDE_H}')")

        marks = page.locator("#overlay g.mark")
        click(95, 55)
        click(125, 85)
        assert marks.count() == 2
        page.select_option("#camera", "1")  # the side camera
        shown(SIDE_W)
        assert marks.count() == 0  # the front camera's points are not drawn on the side image
        click(35, 45)
        assert marks.count() == 1
        assert page.locator("#points li .cam").all_inner_texts() == ["front", "front", "side"]
        page.keyboard.press("c")  # back to the front camera
        shown(W)
        assert marks.count() == 2
        page.locator("#points li").nth(2).dispatch_event("pointerdown")  # a side row: its image comes up
        shown(SIDE_W)
        assert page.locator("#camera").input_value() == "1"
        page.locator("#points li").nth(2).locator("input").fill("p0")  # p0 again, but on another camera: fine
        page.screenshot(path=str(tmp_path / "annotate_two_cameras.png"))
        save_and_exit(page, cmd, r"wrote .*two\.json .*front/p0.*side/p0")
    assert not errors, errors

    saved = json.loads(out.read_text())
    assert saved["version"] == 2 and saved["camera"] == "observation.images.front"
    assert saved["cameras"] == ["observation.images.front"] * 2 + ["observation.images.side"]
    assert saved["image_sizes"] == {"observation.images.side": [SIDE_H, SIDE_W]}
    assert saved["labels"] == ["p0", "p1", "p0"] and saved["object_ids"] is None
    np.testing.assert_allclose(saved["points"], [[95, 55], [125, 85], [35, 45]], atol=0.5)
    ann = Annotation.load(out)
    np.testing.assert_array_equal(ann.image, picture())
    np.testing.assert_array_equal(ann.images["observation.images.side"], side_picture())
    side = ann.for_camera("observation.images.side")
    assert side.labels == ["p0"] and side.image_size == [SIDE_H, SIDE_W] and side.image.shape == (SIDE_H, SIDE_W, 3)
