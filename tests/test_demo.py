"""`demo`: a freshly simulated scene (or a capture) predicted with the shipped models into
one self-contained report.html, opened in a headless browser where Debian's chromium is
installed."""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from clutter_shape.cli.main import main

IMAGE = re.compile(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"')


def images_of(page: str) -> list[Image.Image]:
    return [Image.open(io.BytesIO(base64.b64decode(data))) for data in IMAGE.findall(page)]


@pytest.fixture(scope="module")
def simulated_report(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "demo"
    assert main(["demo", "--out", str(out), "--objects", "6", "--seed", "3", "--quiet"]) == 0
    return out


def test_demo_simulates_predicts_and_writes_one_self_contained_page(simulated_report: Path):
    page = (simulated_report / "report.html").read_text()
    objects = json.loads((simulated_report / "pred" / "objects.json").read_text())["objects"]
    assert (simulated_report / "scene" / "test" / "000000" / "scene_objects.json").is_file()
    images = images_of(page)
    assert len(images) == 4  # views and masks, then the shapes from three viewpoints
    for image in images:
        pixels = np.asarray(image.convert("RGB"))
        assert image.width >= 1000 and pixels.std() > 10  # a picture, not a blank
    assert "Table III on this scene" in page and "rotation error (deg)" in page
    assert page.count("<tr>") >= len(objects) + 3  # summary, objects and Table III rows
    assert "http://" not in page and "https://" not in page and "<script" not in page  # nothing outside the file


def test_demo_of_a_capture_has_no_truth_to_show(ten_object_scene: Path, tmp_path):
    capture = tmp_path / "cap"
    (capture / "rgb").mkdir(parents=True)
    (capture / "depth").mkdir()
    shutil.copy(ten_object_scene / "rgb" / "000000.png", capture / "rgb" / "0.png")
    shutil.copy(ten_object_scene / "depth" / "000000.png", capture / "depth" / "0.png")
    camera = json.loads((ten_object_scene / "scene_camera.json").read_text())["0"]
    views = [{"rgb": "rgb/0.png", "depth": "depth/0.png", "cam_K": camera["cam_K"]}]
    description = {"format": "clutter-shape-capture/1", "depth_scale": camera["depth_scale"], "views": views}
    (capture / "capture.json").write_text(json.dumps(description))
    assert main(["demo", str(capture), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    page = (tmp_path / "out" / "report.html").read_text()
    assert len(images_of(page)) == 4 and "Table III on this scene" not in page and "<th>true object</th>" not in page
    assert main(["demo", str(capture), "--out", str(tmp_path / "known"), "--pose", "known", "--quiet"]) == 2


BROWSER_REQUIRED = os.environ.get("CLUTTER_SHAPE_REQUIRE_BROWSER") == "1"
"""CI installs chromium and sets this, so a missing browser fails there instead of skipping."""


def headless_chromium(profile: Path) -> list[str]:
    """Debian's chromium, headless, with a fresh profile and none of its background
    connections (a closed network refuses them, many at a time, and slows every start)."""
    if shutil.which("chromium") is None:
        if BROWSER_REQUIRED:
            pytest.fail("CLUTTER_SHAPE_REQUIRE_BROWSER=1 but Debian's chromium is not installed")
        pytest.skip("Debian's chromium is not installed (apt-get install chromium)")
    flags = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"]
    flags += ["--disable-sync", "--no-first-run", "--disable-quic", f"--user-data-dir={profile}"]
    return ["chromium", "--headless", *flags]


def test_the_report_renders_in_a_headless_browser(simulated_report: Path, tmp_path):
    chromium = headless_chromium(tmp_path / "profile")
    shot = tmp_path / "shot.png"
    page = (simulated_report / "report.html").resolve().as_uri()
    command = [*chromium, f"--screenshot={shot}", "--window-size=1280,2400", page]
    subprocess.run(command, check=True, timeout=120, capture_output=True)
    pixels = np.asarray(Image.open(shot).convert("RGB"))
    assert pixels.std() > 10  # the images drew, not a white page
    dom = subprocess.run(
        [*chromium, "--dump-dom", page], check=True, timeout=120, capture_output=True, text=True
    ).stdout
    assert dom.count("<img") == 4 and "Table III on this scene" in dom
