"""``vrc render`` draws the risk map in the paper's colours where the anchors are, with a colour
bar, a scale bar, a legend and a label per road user; ``vrc export --foxglove`` refuses a recording
without a site map and colours risk as the paper does (what it writes: tests/test_interop_export.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.geo import LocalFrame
from common.messages import ObjectList, VehicleState
from vrc.tools import export as export_mod
from vrc.tools import render as render_mod

TRAFFIC = Path(__file__).parent / "data" / "golden-traffic.mcap"


def _segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def test_render_colours_anchors_by_their_risk(tmp_path):
    import matplotlib.image as mpimg

    tl = render_mod.load(str(TRAFFIC))
    t_ns = tl.risk[len(tl.risk) // 2][0]
    r = render_mod.Renderer(tl, size_px=800, extent_m=40.0)
    r.draw(t_ns)
    png = tmp_path / "frame.png"
    r.save(str(png))
    to_px = r.ax.transData.transform
    r.close()
    img = mpimg.imread(str(png))[:, :, :3]
    h = img.shape[0]
    risk = render_mod.Timeline.latest(tl.risk, t_ns).risk_array()
    anchors = tl.site_map.anchors_array()
    # anchors clear of everything drawn over the map: lane lines, boxes, the path, labels
    clear = np.all(np.abs(anchors) < 36.0, axis=1)
    for st in tl.site_map.static:
        pts = np.frombuffer(st.points, dtype="<f4").reshape(-1, 2).astype(float)
        for a, b in zip(pts, pts[1:], strict=False):
            clear &= _segment_distance(anchors, a, b) > 0.6
    frame = LocalFrame(tl.site_map.origin_lat_deg, tl.site_map.origin_lon_deg)
    drawn = []
    for items in tl.objects.values():
        ol: ObjectList = render_mod.Timeline.latest(items, t_ns)
        drawn += [frame.to_local(o.lat_deg, o.lon_deg) for o in ol.objects] if ol else []
    for items in tl.states.values():
        st: VehicleState = render_mod.Timeline.latest(items, t_ns)
        x, y = frame.to_local(st.lat_deg, st.lon_deg)
        clear &= np.hypot(anchors[:, 0] - x, anchors[:, 1] - y) > 14.0  # the ICV, its label
    for x, y in drawn:
        clear &= np.hypot(anchors[:, 0] - x, anchors[:, 1] - y) > 4.0
    for items in tl.paths.values():
        pts = render_mod.Timeline.latest(items, t_ns).points_array()
        for a, b in zip(pts, pts[1:], strict=False):
            clear &= _segment_distance(anchors, a, b) > 1.2
    idx = np.nonzero(clear)[0]
    levels = np.unique(np.round(risk[idx], 2))
    assert len(idx) > 100 and len(levels) >= 2, "the frame should show anchors at several risk levels"
    expected = export_mod.risk_colors(risk[idx])[:, :3]
    px = to_px(anchors[idx])
    got = np.array([img[int(round(h - y)), int(round(x))] for x, y in px])
    err = np.abs(got - expected).max(axis=1)
    assert np.mean(err < 0.05) > 0.97, f"{np.sum(err >= 0.05)} of {len(idx)} anchors are not their risk's colour"
    hot = idx[risk[idx] > 0.5]
    cold = idx[risk[idx] == 0.0]
    assert len(cold) > 0
    dark_blue = export_mod.risk_colors(np.array([0.0]))[0, :3]
    assert np.allclose(got[np.isin(idx, cold)][:5], dark_blue, atol=0.05)
    if len(hot):
        assert (got[np.isin(idx, hot)][:, 0] > 0.5).all()  # red end of the map


def test_render_cli_frame_and_gif(tmp_path, capsys):
    assert render_mod.main([str(TRAFFIC), "--at", "4s", "-o", str(tmp_path / "f.png"), "--size", "300"]) == 0
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert render_mod.main([str(TRAFFIC), "--video", str(tmp_path / "v.gif"), "--fps", "1", "--size", "200"]) == 0
    from PIL import Image

    tl = render_mod.load(str(TRAFFIC))
    with Image.open(tmp_path / "v.gif") as im:
        assert im.n_frames == (tl.last_ns - tl.first_ns) // 10**9 + 1 >= 5  # one a second of recording
        im.seek(4)
        frame = np.asarray(im.convert("RGB")).astype(int)
    alone = render_mod.Renderer(tl, size_px=200)
    alone.draw(tl.first_ns + 4 * 10**9)
    want = _png_rgb(alone)
    alone.close()
    assert np.abs(frame - want).mean() < 2.0  # the frame at 4 s, to within the GIF's palette of 256 colours
    assert render_mod.main([str(TRAFFIC), "--video", str(tmp_path / "v.avi")]) == 2
    assert render_mod.main([str(TRAFFIC)]) == 2
    assert render_mod.main([str(TRAFFIC), "--video", str(tmp_path / "no" / "v.gif")]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3 and all(e.startswith("Error: ") for e in err)
    assert "no such directory" in err[2]


def test_critical_moment_is_the_riskiest_frame_near_the_icv():
    tl = render_mod.load(str(TRAFFIC))
    t, v = render_mod.critical_moment(tl)
    assert any(t == ts for ts, _ in tl.risk) and 0.0 <= v <= 1.0
    for ts, _ in tl.risk[::7]:
        sub = render_mod.Timeline(site_map=tl.site_map, risk=[(ts, render_mod.Timeline.latest(tl.risk, ts))],
                                  states=tl.states)
        assert render_mod.critical_moment(sub)[1] <= v


# --------------------------------------------------------------------------- Foxglove export
# what the export writes, and every message against Foxglove's official schemas: tests/test_interop_export.py
# (one export of the golden recording for all of them)
def test_export_rejects_a_file_without_a_site_map(tmp_path, capsys):
    from runtime.recording import McapLog

    p = tmp_path / "nomap.mcap"
    with McapLog(p) as log:
        log.write("vrc/x1/veh/icv-1/state", b"\x80", log_time_ns=1)
    assert export_mod.main(["--foxglove", str(p), str(tmp_path / "o.mcap")]) == 2
    assert "no SiteMap" in capsys.readouterr().err


@pytest.mark.parametrize("risk,rgb", [(0.0, (0.0, 0.0, 0.5)), (1.0, (0.5, 0.0, 0.0))])
def test_risk_colour_map_ends(risk, rgb):
    assert np.allclose(export_mod.risk_colors(np.array([risk]))[0, :3], rgb, atol=0.01)


def test_render_frame_carries_a_colour_bar_scale_bar_legend_and_a_label_per_road_user(tmp_path):
    import matplotlib.image as mpimg

    tl = render_mod.load(str(TRAFFIC))
    t_ns = tl.first_ns + 4 * 10**9
    r = render_mod.Renderer(tl, size_px=800, extent_m=40.0)
    r.draw(t_ns)
    png = tmp_path / "frame.png"
    r.save(str(png))
    texts = [t.get_text() for t in r.ax.texts]
    legend = [t.get_text() for t in r.ax.get_legend().get_texts()]
    bars = [ln for ln in r.ax.lines if ln.get_linewidth() == 3]
    cax = r.cbar.ax.get_position()
    r.close()
    # the labels: every detection of the roadside lists drawn at t (class and id, once per object) and the ICV
    want = set()
    for items in tl.objects.values():
        ol = render_mod.Timeline.latest(items, t_ns)
        if ol is not None and t_ns - ol.stamp_ns <= render_mod.OBJECT_LABEL_AFTER_S * 1e9:
            want |= {f"{o.cls} {o.obj_id}" for o in ol.objects}
    assert want and want <= set(texts), want - set(texts)
    assert any(t.startswith("ICV icv-1\n") for t in texts)
    assert len([t for t in texts if t in want]) == len(want)  # an object two roadside units see: one label
    # the legend names what is drawn: the ICV, its path, each class seen, the markings and the risk
    assert legend[:2] == ["ICV (id, mode, speed)", "planned path"]
    classes = {o.cls for items in tl.objects.values() for _, ol in items for o in ol.objects}
    assert {lb.split()[0] for lb in legend[2:2 + len(classes)]} == classes
    assert "risk of an anchor (colour bar)" in legend
    # the scale bar: a round length in metres, drawn that long
    assert "10 m" in texts and len(bars) == 1 and abs(np.ptp(bars[0].get_xdata()) - 10.0) < 1e-9
    assert render_mod.scale_length_m(40.0) == 10 and render_mod.scale_length_m(300.0) == 100
    # the colour bar: the risk map's colours, dark blue at 0 and dark red at 1
    img = mpimg.imread(str(png))[:, :, :3]
    h, w = img.shape[:2]
    y = int(round(h * (1 - (cax.y0 + cax.height / 2))))
    left, right = img[y, int(w * cax.x0) + 3], img[y, int(w * cax.x1) - 3]
    assert np.allclose(left, export_mod.risk_colors(np.array([0.0]))[0, :3], atol=0.06)
    assert np.allclose(right, export_mod.risk_colors(np.array([1.0]))[0, :3], atol=0.06)


def test_render_mp4_decodes_with_the_frames_it_says(tmp_path):
    """An H.264 MP4 from the ffmpeg the imageio-ffmpeg wheel ships, read back by that ffmpeg."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    out = tmp_path / "v.mp4"
    assert render_mod.main([str(TRAFFIC), "--video", str(out), "--fps", "2", "--size", "201"]) == 0
    tl = render_mod.load(str(TRAFFIC))
    frames, _secs = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert frames == (tl.last_ns - tl.first_ns) // (10**9 // 2) + 1
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert meta["codec"] == "h264" and tuple(meta["size"]) == (202, 202)  # padded to even sides
    first = np.frombuffer(next(reader), dtype=np.uint8)
    assert first.size == 202 * 202 * 3 and first.std() > 10  # a picture, not a blank frame
    frames = [first] + [np.frombuffer(f, dtype=np.uint8) for f in reader]
    reader.close()
    k = len(frames) // 2
    got = frames[k].reshape(202, 202, 3)[:201, :201].astype(int)
    alone = render_mod.Renderer(tl, size_px=201)
    alone.draw(tl.first_ns + k * 10**9 // 2)
    want = _png_rgb(alone)
    alone.close()
    assert np.abs(got - want).mean() < 6.0  # the frame of that time, as far as H.264 in yuv420p keeps it


def test_render_mp4_says_in_a_line_why_ffmpeg_failed(tmp_path, capsys):
    pytest.importorskip("imageio_ffmpeg")
    (tmp_path / "d.mp4").mkdir()  # ffmpeg cannot open a directory to write
    assert render_mod.main([str(TRAFFIC), "--video", str(tmp_path / "d.mp4"), "--fps", "1", "--size", "100"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("Error: --video ") and "ffmpeg failed" in err[0]


def _png_rgb(r: render_mod.Renderer) -> np.ndarray:
    import io

    from PIL import Image

    buf = io.BytesIO()
    r.save(buf)
    buf.seek(0)
    return np.asarray(Image.open(buf).convert("RGB")).astype(int)


def test_a_video_frame_is_the_frame_drawn_on_its_own():
    """A video's frames are composed from still layers rasterised once and what moves drawn anew; each must be
    the picture a fresh renderer saves for that time, whatever the frames before it showed (to within the
    rounding of two things in one layer laid over at once rather than drawn one by one: 2 of 255 a channel)."""
    tl = render_mod.load(str(TRAFFIC))
    times = list(range(tl.first_ns, tl.last_ns + 1, 10**9 // 2))
    video = render_mod.Renderer(tl, size_px=300)
    frames = {t: video.frame_rgba(t) for t in times}
    video.close()
    alone = render_mod.Renderer(tl, size_px=300)
    try:
        for t in (times[1], times[len(times) // 2], times[-1]):
            alone.draw(t)
            want = _png_rgb(alone)
            got = frames[t]
            assert got.shape == (300, 300, 4) and (got[:, :, 3] == 255).all()
            diff = np.abs(got[:, :, :3].astype(int) - want)
            assert diff.max() <= 2, f"t = {(t - tl.first_ns) / 1e9} s: {np.sum(diff.max(axis=2) > 2)} pixels differ"
            assert np.mean(diff.max(axis=2) == 0) > 0.9  # blended as Agg blends: most pixels are the very same
    finally:
        alone.close()
