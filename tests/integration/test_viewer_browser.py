"""The viewer in headless Chromium (Debian's package, driven by playwright): a finished job, played.

A real gateway (uvicorn on a free loopback port, real Redis) serves a job whose motion is the
example can motion; the page loads ``/viewer?job={id}``.  Checked: no console errors, a canvas that
is not blank, two screenshots at different times of the playing animation that differ, and at
the grasp event the right hand's screen position on the object's projection — and the page's
hand where the body model puts it (projected with the page's own camera).
"""

from __future__ import annotations

import io
import shutil
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import torch
import uvicorn
from PIL import Image

from favor.body import SMPLX_JOINT_NAMES, BodyParams
from favor.export.rig import Z_UP_TO_Y_UP, motion_body
from gateway.app import create_app
from gateway.exports import STATIC
from gateway.settings import GatewaySettings
from tests.integration.export_jobs import REDIS_URL, ExportWorker, drop_queue, new_queue, request_body, run_stages
from tests.integration.stack import free_port, wait_for
from tests.unit.export_case import can_motion

pytestmark = [pytest.mark.integration, pytest.mark.slow]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
# software WebGL (no GPU on the test machines) and software compositing, as Chromium runs on a
# desktop without a GPU: compositing the page with SwiftShader too keeps the GPU process busy while
# the page makes its WebGL context (2.9 s instead of 4.6 s to the first frame at a load of ~15)
CHROMIUM_ARGS = [
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-gpu-compositing",
    "--no-sandbox",
    "--mute-audio",
]
VIEWPORT: Any = {"width": 1400, "height": 800}


@pytest.fixture(scope="module")
def gateway() -> Iterator[tuple[str, str]]:
    """(base URL, job id) of a running gateway with one finished job (and the export worker)."""
    cfg = new_queue()
    app = create_app(GatewaySettings(redis_url=REDIS_URL, rate_limit_per_minute=0), cfg)
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    exporter = ExportWorker(cfg).__enter__()
    try:
        wait_for(lambda: server.started, 20, "the gateway to start")
        import httpx

        job = httpx.post(f"{base}/rearrange", json=request_body(), timeout=10).json()
        run_stages(cfg)
        assert httpx.get(f"{base}/jobs/{job['job_id']}", timeout=10).json()["status"] == "succeeded"
        yield base, job["job_id"]
    finally:
        server.should_exit = True
        thread.join(10)
        exporter.__exit__(None, None, None)
        drop_queue(cfg)


def _image(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def _project(view_projection: list[float], size: tuple[float, float], point: np.ndarray) -> np.ndarray:
    """CSS pixel position of a y-up world point under the page's column-major view-projection."""
    m = np.asarray(view_projection, dtype=np.float64).reshape(4, 4).T
    clip = m @ np.append(point, 1.0)
    ndc = clip[:3] / clip[3]
    return np.array([(ndc[0] + 1) / 2 * size[0], (1 - ndc[1]) / 2 * size[1]])


def test_viewer_plays_the_job_in_chromium(gateway: tuple[str, str]) -> None:
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (scripts/setup_system.sh installs Debian's chromium)")
    bundle, source = STATIC / "vendor" / "viewer.bundle.js", STATIC / "viewer.js"
    assert bundle.exists() and bundle.stat().st_mtime >= source.stat().st_mtime, (
        "the viewer bundle is missing or older than viewer.js: run make setup-web (scripts/setup_web.sh)"
    )
    from playwright.sync_api import sync_playwright

    base, job_id = gateway
    _, motion = can_motion()
    grasp = next(e for e in motion.events if e.type == "grasp")
    problems: list[str] = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page(viewport=VIEWPORT)
            page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: problems.append(str(e)))
            page.goto(f"{base}/viewer?job={job_id}")
            page.wait_for_function("window.favorViewer && window.favorViewer.firstFrameMs !== null", timeout=60_000)
            info: dict[str, Any] = page.evaluate(
                "({duration: favorViewer.duration, markers: favorViewer.markers, first: favorViewer.firstFrameMs,"
                " playing: favorViewer.playing(), timings: favorViewer.timings})"
            )
            assert info["duration"] == pytest.approx(motion.num_frames / motion.fps, abs=1e-3)
            assert [m["type"] for m in info["markers"]] == [e.type for e in motion.events]
            assert info["playing"]
            assert page.locator("#instruction").inner_text() == request_body()["instruction"]
            assert page.locator("#markers .marker").count() == len(motion.events)

            canvas = page.locator("#view")
            page.evaluate("favorViewer.seek(0)")
            first = _image(canvas.screenshot())
            assert first.std() > 8, "the canvas is blank"
            # played (not seeked) from the start to past the grasp: the body has moved
            grasp_s = grasp.frame / motion.fps
            page.evaluate("favorViewer.play()")
            page.wait_for_function(f"favorViewer.time() > {grasp_s}", timeout=30_000)
            page.evaluate("favorViewer.pause()")
            later = _image(canvas.screenshot())
            assert np.abs(first - later).mean() > 0.3, "two moments of the playing animation look the same"

            page.evaluate(f"favorViewer.seek({grasp_s})")
            state = page.evaluate(
                "({hand: favorViewer.project('right_middle1'), wrist: favorViewer.project('right_wrist'),"
                " can: favorViewer.projectCenter('can'), vp: favorViewer.viewProjection(),"
                " w: document.getElementById('view').clientWidth, h: document.getElementById('view').clientHeight})"
            )
            size = (float(state["w"]), float(state["h"]))
            hand = np.array([state["hand"]["x"], state["hand"]["y"]])
            can = np.array([state["can"]["x"], state["can"]["y"]])
            assert np.linalg.norm(hand - can) < 0.04 * np.hypot(*size), (hand, can)
            # the page's hand is the body model's: its joint, projected with the page's camera
            params = BodyParams.from_frames(motion.frames, motion.body.betas, dtype=torch.float64).index(grasp.frame)
            with torch.no_grad():
                joints = motion_body(motion)(params).joints[0].double().numpy() @ Z_UP_TO_Y_UP.T
            wrist = np.array([state["wrist"]["x"], state["wrist"]["y"]])
            for name, shown in (("right_middle1", hand), ("right_wrist", wrist)):
                expected = _project(state["vp"], size, joints[SMPLX_JOINT_NAMES.index(name)])
                assert np.linalg.norm(shown - expected) < 1.5, (name, shown, expected)
        finally:
            browser.close()
    assert problems == [], problems
    t = info["timings"]
    print(
        f"viewer: first frame {info['first']:.0f} ms after navigation start (viewer.js ran at {t['module']:.0f}, "
        f"WebGL renderer at {t['renderer']:.0f}, GLB in at {t['received']:.0f}, parsed at {t['parsed']:.0f})"
    )
