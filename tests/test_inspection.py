"""The Meshcat recording renders in a real (headless) browser; the gap plot is written."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest

from roofopt import inspection
from roofopt.motion import RobotMotion
from roofopt.pipeline import roof_of, run_clip, task_spec_for
from roofopt.refinement import uniform_offset

REPO = Path(__file__).resolve().parents[1]
CLIP = REPO / "data" / "synthetic" / "nailgun_17deg.txt.gz"
ANN = REPO / "data" / "synthetic" / "nailgun_17deg.annotation.json"

ROOF_RGB = np.array([0.72, 0.52, 0.36])       # inspection.record_meshcat's roof colour
SLICE = (180, 210)                            # 30 frames; the work phase starts at frame 190


def _chromium() -> str | None:
    if os.access("/usr/bin/chromium", os.X_OK):
        return "/usr/bin/chromium"
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _load_png(path: Path) -> np.ndarray:
    """(H, W, 3) floats in [0, 1]."""
    try:
        from PIL import Image

        return np.asarray(Image.open(path).convert("RGB"), float) / 255.0
    except ImportError:
        import matplotlib.image as mpimg

        return np.asarray(mpimg.imread(path), float)[..., :3]


def _hsv(rgb: np.ndarray) -> np.ndarray:
    import matplotlib.colors as mcolors

    return mcolors.rgb_to_hsv(np.clip(rgb, 0.0, 1.0))


@pytest.fixture(scope="module")
def annotation() -> dict:
    return json.loads(ANN.read_text())


@pytest.fixture(scope="module")
def registered(tmp_path_factory) -> RobotMotion:
    outs, _ = run_clip(CLIP, tmp_path_factory.mktemp("nailgun_inspect"))
    return RobotMotion.load(outs.registered)


@pytest.fixture(scope="module")
def html_file(registered, annotation, tmp_path_factory) -> Path:
    """A 30-frame recording (raw opaque, a vertically offset copy translucent, phase markers)."""
    a, b = SLICE
    m = registered.replace(root_pos=registered.root_pos[a:b], root_quat=registered.root_quat[a:b],
                           joint_pos=registered.joint_pos[a:b])
    roof = roof_of(m)
    ann = dict(annotation, work_phases_s=[[10 / 30, 29 / 30]])
    ann.pop("safety_interval_s")
    spec = task_spec_for(m, roof, ann)
    assert spec.work_mask.any()
    shifted = uniform_offset(m, roof, spec)
    mc = inspection.record_meshcat(m, roof, raw=shifted, spec=spec)
    out_dir = tmp_path_factory.mktemp("html")
    path = inspection.save_html(mc, out_dir / "view" / "nailgun.inspect.html")
    return path


def test_save_html_writes_one_self_contained_page(html_file):
    assert html_file.is_file()
    assert [p.name for p in html_file.parent.iterdir()] == [html_file.name], "no temporary file is left"
    html = html_file.read_text()
    assert html.lstrip().lower().startswith("<!doctype html")
    assert len(html) > 100_000, "the recording and the viewer are embedded"
    # nothing is fetched: no external scripts, stylesheets or images
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, re.I)
    assert not re.search(r"<link[^>]*\bhref\s*=\s*[\"']?https?:", html, re.I)
    assert not re.search(r"<img[^>]*\bsrc\s*=\s*[\"']?https?:", html, re.I)


@pytest.fixture(scope="module")
def screenshot(html_file, tmp_path_factory) -> Path:
    chromium = _chromium()
    if chromium is None:
        pytest.skip("chromium is not installed (looked for /usr/bin/chromium, chromium, chromium-browser): "
                    "cannot render the Meshcat HTML headless")
    work = tmp_path_factory.mktemp("chromium")
    # Without --virtual-time-budget: with it (8000 or 2000 ms), Chromium 156 headless on this
    # machine hung past 40-90 s in about half of the runs (Meshcat's render loop never lets
    # virtual time run out), while without it the page renders completely in 3-5 s every time.
    logs = []
    for attempt in range(2):
        png = work / f"shot{attempt}.png"
        cmd = [chromium, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
               "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
               "--disable-background-networking", "--disable-component-update", "--disable-sync",
               f"--user-data-dir={work / f'profile{attempt}'}", "--window-size=800,600",
               f"--screenshot={png}", f"file://{html_file}"]
        log_path = work / f"chromium{attempt}.log"
        with open(log_path, "wb") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                pass
            finally:
                try:                                  # the browser's own process group only
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait()
        logs.append(log_path.read_text(errors="replace")[-1500:])
        if png.is_file() and png.stat().st_size > 0:
            break
    else:
        pytest.fail("headless chromium wrote no screenshot in 2 tries:\n" + "\n---\n".join(logs))
    return png


def test_html_renders_the_scene_in_headless_chromium(screenshot):
    img = _load_png(screenshot)
    assert img.shape[:2] == (600, 800)
    assert img.std() > 0.05, "the screenshot is blank"
    hsv = _hsv(img)
    roof_h, roof_s, _ = _hsv(ROOF_RGB)
    hue_diff = np.abs(hsv[..., 0] - roof_h)
    hue_diff = np.minimum(hue_diff, 1.0 - hue_diff)
    roofish = (hue_diff < 0.05) & (hsv[..., 1] > 0.5 * roof_s) & (hsv[..., 2] > 0.15)
    assert roofish.mean() > 0.005, f"no roof-coloured pixels ({roofish.mean():.4%} of the image)"
    # and not everything is roof: the robot, floor grid and background are drawn as well
    assert roofish.mean() < 0.8
    assert ((hsv[..., 1] < 0.1)).mean() > 0.1, "the grey background/floor is missing"


def test_plot_gaps_writes_a_png(registered, annotation, tmp_path):
    roof = roof_of(registered)
    spec = task_spec_for(registered, roof, annotation)
    refs = {"A": registered, "M": uniform_offset(registered, roof, spec)}
    path = inspection.plot_gaps(refs, roof, spec, tmp_path / "plots" / "gaps.png", title="test")
    assert path == tmp_path / "plots" / "gaps.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = _load_png(path)
    assert img.shape[:2] == (800, 900)          # figsize (9, 8) at 100 dpi
    assert img.std() > 0.05


# ----------------------------------------------------------------------------- inferred phases

def _meshcat_tracks(html: str) -> dict[str, dict[str, list]]:
    """path -> track name -> keys of the animation a Meshcat page embeds (base64 msgpack
    commands passed to the viewer)."""
    import base64

    import msgpack

    tracks = {}
    for b64 in re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]*)"\)', html):
        cmd = msgpack.unpackb(base64.b64decode(b64), raw=False, strict_map_key=False)
        if isinstance(cmd, dict) and cmd.get("type") == "set_animation":
            for a in cmd["animations"]:
                tracks[a["path"]] = {t["name"]: t["keys"] for t in a["clip"]["tracks"]}
    return tracks


@pytest.fixture(scope="module")
def blind_spec(registered):
    """The nailgun take as a recording nobody annotated: its phases inferred from the motion."""
    spec = task_spec_for(registered, roof_of(registered), {})
    assert spec.work_source == "inferred" and spec.work_mask.any()
    return spec


def test_the_meshcat_view_shows_the_inferred_work_phase_frame_by_frame(registered, blind_spec, tmp_path):
    mc = inspection.record_meshcat(registered, roof_of(registered), spec=blind_spec)
    html = inspection.save_html(mc, tmp_path / "blind.html").read_text()
    tracks = _meshcat_tracks(html)
    assert "/drake/phases/work_annotation" not in tracks
    keys = tracks["/drake/phases/work_inferred"][".visible"]
    # keys at frame times (the clip's fps); a value holds until the next key
    visible = np.zeros(blind_spec.num_frames, bool)
    for k in sorted(keys, key=lambda k: k["time"]):
        visible[int(round(k["time"])):] = bool(k["value"])
    np.testing.assert_array_equal(visible, blind_spec.work_mask)


def test_the_gap_plot_shades_and_records_the_inferred_phases(registered, blind_spec, tmp_path):
    from dataclasses import replace

    from PIL import Image

    from roofopt.semantics import mask_to_intervals

    roof = roof_of(registered)
    path = inspection.plot_gaps({"A": registered}, roof, blind_spec, tmp_path / "blind.png")
    phases = json.loads(Image.open(path).text["roofopt:phases"])
    assert phases["work_source"] == "inferred"
    fps = blind_spec.fps
    assert phases["work"] == [[a / fps, b / fps] for a, b in mask_to_intervals(blind_spec.work_mask)]
    assert phases["support_left"] == [[a / fps, b / fps] for a, b in mask_to_intervals(blind_spec.support_mask("left"))]
    # drawn: the same plot without the work phase has no red-tinted columns in the hand axis
    bare = inspection.plot_gaps({"A": registered}, roof, replace(blind_spec, work_mask=np.zeros_like(blind_spec.work_mask)),
                                tmp_path / "bare.png")

    def red_columns(p):
        img = _load_png(p)[150:250]                     # rows inside the top (hand) axis
        tint = (img[..., 0] > 0.97) & (img[..., 1] < 0.95) & (img[..., 1] > 0.85) & (np.abs(img[..., 1] - img[..., 2]) < 0.02)
        return tint.mean(axis=0) > 0.5

    shaded, plain = red_columns(path), red_columns(bare)
    assert not plain.any()
    work_s = blind_spec.work_mask.sum() / fps
    # the shaded share of the plot's width is the work phase's share of the clip (x margins 5 %)
    assert shaded.mean() == pytest.approx(work_s / (1.1 * blind_spec.num_frames / fps) * (_plot_width_share(bare)),
                                          rel=0.15)


def _plot_width_share(png) -> float:
    """Fraction of the image width inside the axes (between the top axis's frame lines)."""
    img = _load_png(png)[150:250]
    dark = (img.max(axis=-1) < 0.3).mean(axis=0) > 0.9          # vertical frame lines
    cols = np.flatnonzero(dark)
    return (cols[-1] - cols[0]) / img.shape[1]


def test_a_saved_task_spec_keeps_where_its_phases_come_from(blind_spec, tmp_path):
    from roofopt.semantics import TaskSpec

    loaded = TaskSpec.load(blind_spec.save(tmp_path / "blind.taskspec.npz"))
    assert loaded.work_source == "inferred"
    np.testing.assert_array_equal(loaded.work_mask, blind_spec.work_mask)
