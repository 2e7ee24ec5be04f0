"""``vrc render FILE --at T -o frame.png`` / ``--video out.gif|out.mp4``: a bird's-eye view of a recording.

What is drawn at time T (the newest message of each kind logged at or before T):
the carriageway and its lane markings (from the recorded SiteMap: solid and dashed
lines white, curbs dark grey), the RiskMap, one square per anchor coloured from
dark blue (risk 0) to dark red (risk 1) as in the RiskOcc paper (the ``jet``
colour map), every roadside detection as an oriented box in its class's colour with its
class and id beside it, the ICVs in white with their planned path in yellow and their id,
mode and speed beside them. Every frame carries a colour bar for the risk, a scale bar,
a legend of what is drawn and the time.

A video is an animated GIF (Pillow) or an H.264 MP4, written by the ffmpeg binary that the
``imageio-ffmpeg`` wheel ships (nothing installed on the system); ``--video`` may be given
once per file. Its frames are not drawn whole: what is the same in every frame is rasterised
once, and a frame draws only what moves between those layers (:meth:`Renderer.frame_rgba`).

T is an offset from the file's first message (``4.5``, ``4.5s``, ``800ms``) or a UTC ns
time. :func:`critical_moment` finds the RiskMap frame with the highest risk
around any ICV (used by ``vrc launch`` for ``critical.png`` in every run folder).
"""

from __future__ import annotations

import argparse
import bisect
import math
import os
import sys
from dataclasses import dataclass, field

import numpy as np

from common.errors import ConfigError, VrcError
from common.geo import LocalFrame, heading_to_yaw
from common.geometry import box_corners
from common.keys import id_from_key
from common.messages import Message, ObjectList, PlannedPath, RiskMap, SiteMap, VehicleState
from runtime.agentmain import ArgParser, guard
from runtime.recording import read_decoded

COLORMAP = "jet"  # dark blue (0) .. dark red (1)
CLASS_COLORS = {"pedestrian": "#ff66cc", "cyclist": "#ff9900", "car": "#33ccff", "truck": "#99ff66",
                "bus": "#99ff66", "unknown": "#cccccc"}
ROAD_COLOR, BACKGROUND = "#3a3a3a", "#1e2a1e"
CRITICAL_RADIUS_M = 6.0
DEFAULT_EXTENT_M = 45.0  # half the view [m]: the box and the first 25-30 m of every arm
SCALE_STEPS_M = (1, 2, 5, 10, 20, 50, 100, 200, 500, 1000)
OBJECT_LABEL_AFTER_S = 2.0  # a roadside list older than this is not drawn


def scale_length_m(extent_m: float) -> float:
    """The scale bar's length: the largest round step within a fifth of the view's width."""
    fits = [s for s in SCALE_STEPS_M if s <= 0.4 * extent_m]
    return float(fits[-1] if fits else SCALE_STEPS_M[0])


@dataclass
class Timeline:
    """Decoded messages of a recording by kind, each list sorted by log time [UTC ns]."""

    site_map: SiteMap | None = None
    risk: list[tuple[int, RiskMap]] = field(default_factory=list)
    objects: dict[str, list[tuple[int, ObjectList]]] = field(default_factory=dict)  # per roadside unit
    states: dict[str, list[tuple[int, VehicleState]]] = field(default_factory=dict)  # per vehicle
    paths: dict[str, list[tuple[int, PlannedPath]]] = field(default_factory=dict)
    first_ns: int = 0
    last_ns: int = 0

    @staticmethod
    def latest(items: list[tuple[int, Message]], t_ns: int) -> Message | None:
        i = bisect.bisect_right([t for t, _ in items], t_ns)
        return items[i - 1][1] if i else None


def load(path: str) -> Timeline:
    tl = Timeline()
    n = 0
    for m in read_decoded(path):
        msg = m.message  # None where an agent would have rejected the payload: not drawn
        cls = type(msg)
        if cls not in (SiteMap, RiskMap, ObjectList, VehicleState, PlannedPath):
            continue
        if n == 0:
            tl.first_ns = m.log_time_ns
        n += 1
        tl.last_ns = m.log_time_ns
        ident = id_from_key(m.topic)
        if cls is SiteMap:
            tl.site_map = tl.site_map or msg
        elif cls is RiskMap:
            tl.risk.append((m.log_time_ns, msg))
        elif cls is ObjectList:
            tl.objects.setdefault(ident, []).append((m.log_time_ns, msg))
        elif cls is VehicleState:
            tl.states.setdefault(ident, []).append((m.log_time_ns, msg))
        else:
            tl.paths.setdefault(ident, []).append((m.log_time_ns, msg))
    if tl.site_map is None:
        raise ConfigError(f"{path} holds no SiteMap (record with --query-map SITE): nothing to draw on")
    return tl


def _box(x: float, y: float, heading_deg: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners of an oriented box [m], site frame, at least 0.3 m a side so it shows."""
    return box_corners(x, y, heading_to_yaw(heading_deg), max(length, 0.3), max(width, 0.3))


# layers of a frame, bottom to top (matplotlib zorder)
Z_ROAD, Z_RISK, Z_LANES, Z_BOXES, Z_PATHS, Z_ICVS, Z_SCALE, Z_LEGEND = 0, 2, 3, 4, 5, 6, 8, 9
Z_LABELS, Z_ICV_LABELS, Z_TIME = 7.0, 7.1, 7.2  # the detections' labels under the ICVs', the time over both


class _Layer:
    """A still RGBA layer (straight alpha, as the Agg canvas holds it), kept as the pixels it covers only."""

    def __init__(self, rgba: np.ndarray):
        flat = rgba.reshape(-1, 4)
        self.where = np.flatnonzero(flat[:, 3])
        px = flat[self.where].astype(np.int32)
        alpha = px[:, 3:]
        # Agg's blend of a colour c with alpha a onto an opaque pixel d, in its integer arithmetic:
        # (256 c a - 255 d a + 65280 d) // (65280 + a), and c itself where a is 255; here the parts without d
        opaque = alpha == 255
        self.num = np.where(opaque, 65280 * px[:, :3], 256 * px[:, :3] * alpha)
        self.k = np.where(opaque, 0, 65280 - 255 * alpha)
        self.den = np.where(opaque, 65280, 65280 + alpha)

    def lay_over(self, img: np.ndarray) -> None:
        """Composite onto an opaque (h, w, 4) frame in place."""
        flat = img.reshape(-1, 4)
        under = flat[self.where, :3].astype(np.int32)
        flat[self.where, :3] = (self.num + self.k * under) // self.den


class _Pool:
    """Artists of one kind kept from frame to frame (moving one costs far less than making one); a frame
    takes them in order, and those it did not need come off the axes until a frame needs them again."""

    def __init__(self, ax, make):
        self.ax, self.make, self.items, self.used = ax, make, [], 0

    def take(self):
        if self.used == len(self.items):
            self.items.append(self.make())
        a = self.items[self.used]
        if a.axes is None:
            self.ax.add_artist(a)  # back at the end of the axes' list, after those of lower index: same order
        self.used += 1
        return a

    def finish(self) -> list:
        """The artists this frame took; the rest come off the axes; the next frame starts from the first."""
        for a in self.items[self.used:]:
            if a.axes is not None:
                a.remove()
        taken, self.used = self.items[:self.used], 0
        return taken


class Renderer:
    """Draws frames of one Timeline onto a matplotlib figure (Agg, no display).

    What every frame shows alike (the road, the lane lines, the scale bar, the legend, the colour bar)
    is put on the figure once; :meth:`draw` replaces only what moves. :meth:`save` writes the whole
    figure; :meth:`frame_rgba` gives the same picture for a video at a fraction of the cost."""

    def __init__(self, tl: Timeline, size_px: int = 900, extent_m: float | None = None):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.plt = plt
        self.tl = tl
        sm = tl.site_map
        self.frame = LocalFrame(sm.origin_lat_deg, sm.origin_lon_deg)
        self.anchors = sm.anchors_array()
        p = sm.params
        self.parametric = "lanes_per_approach" in p
        self.half_road = p.get("lanes_per_approach", 2.0) * p.get("lane_width_m", 3.5)
        self.box = self.half_road + p.get("setback_m", 6.0)
        self.reach = self.box + p.get("arm_length_m", 60.0)
        self.extent = extent_m or min(self.reach, DEFAULT_EXTENT_M)
        self.cmap = matplotlib.colormaps[COLORMAP]
        dpi = 100
        self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi, facecolor=BACKGROUND)
        self.ax = ax = self.fig.add_axes([0, 0, 1, 1])
        self.res = sm.resolution_m
        self.classes = sorted({o.cls for items in tl.objects.values() for _, ol in items for o in ol.objects})
        ax.set_facecolor(BACKGROUND)
        ax.set_xlim(-self.extent, self.extent)
        ax.set_ylim(-self.extent, self.extent)
        ax.set_aspect("equal")
        ax.axis("off")
        self.road = self._road()
        self.risk = self._risk_squares()  # its colours change per frame, the squares stay
        self.lanes = self._lane_lines()
        self.overlay = self._scale_bar() + [self._legend()]  # over everything in the view
        self.cbar = self._colour_bar()
        self.time = ax.text(-self.extent + 2, self.extent - 4, "", color="white", fontsize=11, zorder=Z_TIME)
        self.pools = self._pools()
        self.moving: list = [self.time]  # the detections, paths, ICVs and their labels of the frame drawn last
        self._layers: tuple[np.ndarray, _Layer, _Layer] | None = None  # for frame_rgba, made on its first call

    def _colour_bar(self):
        """The risk's colour bar, bottom right (drawn once: it is the same in every frame)."""
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import Normalize

        cax = self.fig.add_axes([0.66, 0.05, 0.3, 0.022])
        bar = self.fig.colorbar(ScalarMappable(norm=Normalize(0.0, 1.0), cmap=self.cmap), cax=cax,
                                orientation="horizontal", ticks=[0.0, 0.25, 0.5, 0.75, 1.0])
        bar.set_label("risk", color="white", fontsize=9, labelpad=1)
        cax.tick_params(colors="white", labelsize=8, length=2)
        bar.outline.set_edgecolor("white")
        return bar

    def _road(self) -> list:
        """The parametric junction's carriageway; a site from data (no builder parameters) shows its anchors only."""
        from matplotlib.patches import Rectangle

        hw, r, b = self.half_road, self.reach, self.box
        rects = ((-hw, -r, 2 * hw, 2 * r), (-r, -hw, 2 * r, 2 * hw), (-b, -b, 2 * b, 2 * b)) if self.parametric else ()
        return [self.ax.add_patch(Rectangle(rc[:2], rc[2], rc[3], color=ROAD_COLOR, zorder=Z_ROAD)) for rc in rects]

    def _risk_squares(self):
        """One square per anchor, a little smaller than the grid's pitch, coloured by draw()."""
        pts_per_m = self.fig.get_size_inches()[0] * self.fig.dpi / (2 * self.extent)
        side_pt = self.res * pts_per_m * 72 / self.fig.dpi * 0.9
        sc = self.ax.scatter(self.anchors[:, 0], self.anchors[:, 1], c=np.zeros(len(self.anchors)), cmap=self.cmap,
                             vmin=0.0, vmax=1.0, marker="s", s=side_pt ** 2, linewidths=0, zorder=Z_RISK)
        sc.set_visible(False)
        return sc

    def _lane_lines(self) -> list:
        out = []
        for st in self.tl.site_map.static:
            pts = np.frombuffer(st.points, dtype="<f4").reshape(-1, 2)
            if len(pts) < 2:
                continue
            style = {"solid_line": ("white", "-", 1.2), "dashed_line": ("white", (0, (4, 4)), 1.0),
                     "curb": ("#777777", "-", 1.5)}.get(st.type, ("#aaaaaa", "-", 1.0))
            out += self.ax.plot(pts[:, 0], pts[:, 1], color=style[0], linestyle=style[1], linewidth=style[2],
                                zorder=Z_LANES, alpha=0.8)
        return out

    def _scale_bar(self) -> list:
        ax, e = self.ax, self.extent
        length = scale_length_m(e)
        x0, y0 = -e + 0.05 * e, -e + 0.06 * e
        out = ax.plot([x0, x0 + length], [y0, y0], color="white", linewidth=3, solid_capstyle="butt", zorder=Z_SCALE)
        for x in (x0, x0 + length):
            out += ax.plot([x, x], [y0 - 0.01 * e, y0 + 0.01 * e], color="white", linewidth=1.5, zorder=Z_SCALE)
        out.append(ax.text(x0 + length / 2, y0 + 0.025 * e, f"{length:g} m", color="white", fontsize=9,
                           ha="center", va="bottom", zorder=Z_SCALE))
        return out

    def _legend(self):
        from matplotlib.lines import Line2D
        from matplotlib.patches import Patch

        handles = [Patch(facecolor="white", edgecolor="black", label="ICV (id, mode, speed)"),
                   Line2D([], [], color="yellow", linewidth=2, label="planned path")]
        handles += [Patch(facecolor="none", edgecolor=CLASS_COLORS.get(c, "#cccccc"), linewidth=1.5,
                          label=f"{c} seen by a roadside unit (class id)") for c in self.classes]
        handles += [Line2D([], [], color="white", linewidth=1.2, label="lane line"),
                    Line2D([], [], color="#777777", linewidth=1.5, label="curb"),
                    Patch(facecolor=self.cmap(0.85), edgecolor="none", label="risk of an anchor (colour bar)")]
        leg = self.ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.6, facecolor="black",
                             edgecolor="#777777", labelcolor="white")
        leg.set_zorder(Z_LEGEND)
        return leg

    def _pools(self) -> dict[str, _Pool]:
        from matplotlib.patches import Polygon

        ax, nowhere = self.ax, np.zeros((4, 2))
        return {
            "boxes": _Pool(ax, lambda: ax.add_artist(Polygon(nowhere, closed=True, fill=False, linewidth=1.5,
                                                             zorder=Z_BOXES))),
            "labels": _Pool(ax, lambda: ax.text(0, 0, "", fontsize=7, zorder=Z_LABELS, gid="label",
                                                bbox={"facecolor": "black", "alpha": 0.45, "pad": 1,
                                                      "linewidth": 0})),
            "paths": _Pool(ax, lambda: ax.plot([], [], color="yellow", linewidth=2.0, zorder=Z_PATHS)[0]),
            "icvs": _Pool(ax, lambda: ax.add_artist(Polygon(nowhere, closed=True, facecolor="white",
                                                            edgecolor="black", linewidth=1.0, zorder=Z_ICVS))),
            "icv_labels": _Pool(ax, lambda: ax.text(0, 0, "", color="white", fontsize=9, zorder=Z_ICV_LABELS,
                                                    gid="label", bbox={"facecolor": "black", "alpha": 0.5, "pad": 2,
                                                                       "linewidth": 0})),
        }

    def draw(self, t_ns: int, t0_ns: int | None = None) -> None:
        """Put the frame at ``t_ns`` on the figure: the risk's colours, and what moves in place of the last frame's."""
        tl, pools = self.tl, self.pools
        risk_msg = Timeline.latest(tl.risk, t_ns)
        risk = risk_msg.risk_array() if risk_msg is not None else None
        shown = risk is not None and len(risk) == len(self.anchors)
        if shown:
            self.risk.set_array(risk)
        self.risk.set_visible(shown)
        labelled: dict[str, list[tuple[float, float]]] = {}  # one label for an object two roadside units see
        for items in tl.objects.values():
            ol = Timeline.latest(items, t_ns)
            if ol is None or (t_ns - ol.stamp_ns) > OBJECT_LABEL_AFTER_S * 1e9:
                continue
            for o in ol.objects:
                x, y = self.frame.to_local(o.lat_deg, o.lon_deg)
                colour = CLASS_COLORS.get(o.cls, "#cccccc")
                box = pools["boxes"].take()
                box.set_xy(_box(float(x), float(y), o.heading_deg, o.length_m, o.width_m))
                box.set_edgecolor(colour)
                words = f"{o.cls} {o.obj_id}"
                if any(math.hypot(x - px, y - py) < 3.0 for px, py in labelled.get(words, [])):
                    continue
                labelled.setdefault(words, []).append((float(x), float(y)))
                label = pools["labels"].take()
                label.set_position((float(x) + 1.2, float(y) + 1.2))
                label.set_text(words)
                label.set_color(colour)
        for items in tl.paths.values():
            pp = Timeline.latest(items, t_ns)
            if pp is not None and len(pp.points):
                pts = pp.points_array()
                pools["paths"].take().set_data(pts[:, 0], pts[:, 1])
        for vid, items in tl.states.items():
            st = Timeline.latest(items, t_ns)
            if st is None:
                continue
            x, y = self.frame.to_local(st.lat_deg, st.lon_deg)
            pools["icvs"].take().set_xy(_box(float(x), float(y), st.heading_deg, st.length_m, st.width_m))
            label = pools["icv_labels"].take()
            label.set_position((float(x) + 3.0, float(y) + 2.0))
            label.set_text(f"ICV {vid}\n{st.mode}\n{st.speed_mps:.1f} m/s")
        origin = tl.first_ns if t0_ns is None else t0_ns
        self.time.set_text(f"t = {(t_ns - origin) / 1e9:.2f} s")
        self.moving = [a for pool in pools.values() for a in pool.finish()] + [self.time]

    def save(self, path: str) -> None:
        self.fig.savefig(path, dpi=self.fig.dpi, facecolor=BACKGROUND)

    def frame_rgba(self, t_ns: int, t0_ns: int | None = None) -> np.ndarray:
        """The frame at ``t_ns`` as (height, width, 4) bytes, opaque: the picture :meth:`save` writes after
        :meth:`draw`. The still parts are rasterised once: the background with the road, the lane lines, and
        the scale bar, legend and colour bar (whose text is most of a whole frame's cost); a frame draws
        only the risk and what moves and lays the still layers in between, blending as Agg does. So a pixel
        is the same but where a layer holds two things drawn one over the other (the legend's text on its
        translucent box, crossing lines), there it is within 2 of 255 a channel (rounded once, not twice)."""
        self.draw(t_ns, t0_ns)
        if self._layers is None:
            self._layers = self._still_layers()
        under, lanes, over = self._layers
        canvas = self.fig.canvas
        buf = np.asarray(canvas.buffer_rgba())  # the canvas's own pixels, drawn on in place
        buf[...] = under
        self.ax.draw_artist(self.risk)
        lanes.lay_over(buf)
        for a in sorted(self.moving, key=lambda a: a.get_zorder()):  # as a whole draw: by zorder, then as added
            self.ax.draw_artist(a)
        img = buf.copy()
        over.lay_over(img)
        return img

    def _still_layers(self) -> tuple[np.ndarray, _Layer, _Layer]:
        """The background with the road (opaque); the lane lines, and the scale bar, legend and colour bar
        (each on a transparent background)."""
        fig, canvas = self.fig, self.fig.canvas
        above = self.overlay + [self.cbar.ax]
        everything = [fig.patch, self.ax.patch, *self.road, self.risk, *self.lanes, *above, *self.moving]
        was = [a.get_visible() for a in everything]

        def only(*shown) -> np.ndarray:
            for a in everything:
                a.set_visible(any(a is b for b in shown))
            canvas.draw()
            return np.asarray(canvas.buffer_rgba()).copy()

        try:
            return (only(fig.patch, self.ax.patch, *self.road), _Layer(only(*self.lanes)), _Layer(only(*above)))
        finally:
            for a, v in zip(everything, was, strict=True):
                a.set_visible(v)

    def close(self) -> None:
        self.plt.close(self.fig)


def critical_moment(tl: Timeline, radius_m: float = CRITICAL_RADIUS_M) -> tuple[int, float]:
    """(log time [UTC ns], risk) of the RiskMap frame with the highest risk within
    ``radius_m`` of any ICV (the ICV's own position at that time)."""
    frame = LocalFrame(tl.site_map.origin_lat_deg, tl.site_map.origin_lon_deg)
    anchors = tl.site_map.anchors_array()
    best = (tl.first_ns, -1.0)
    for t, rm in tl.risk:
        risk = rm.risk_array()
        if len(risk) != len(anchors):
            continue
        for items in tl.states.values():
            st = Timeline.latest(items, t)
            if st is None:
                continue
            x, y = frame.to_local(st.lat_deg, st.lon_deg)
            near = np.hypot(anchors[:, 0] - float(x), anchors[:, 1] - float(y)) <= radius_m
            v = float(risk[near].max()) if near.any() else 0.0
            if v > best[1]:
                best = (t, v)
    return best


def render_critical(path: str, out_png: str) -> dict:
    """Render the most critical moment of a recording to ``out_png``; returns what was drawn."""
    tl = load(path)
    t, v = critical_moment(tl)
    r = Renderer(tl)
    try:
        r.draw(t)
        r.save(out_png)
    finally:
        r.close()
    return {"png": out_png, "t_s": round((t - tl.first_ns) / 1e9, 3), "risk_near_icv": round(max(v, 0.0), 3)}


VIDEO_KINDS = (".gif", ".mp4")


class _VideoFile:
    """Opaque (height, width, 4) RGBA frames, one at a time, to an animated GIF (Pillow) or an H.264 MP4
    (piped to the ffmpeg binary that the imageio-ffmpeg wheel ships)."""

    def __init__(self, path: str, fps: float, size: tuple[int, int]):
        self.path, self.fps = path, fps
        self.gif: list | None = None
        self.ffmpeg = None
        if path.lower().endswith(".gif"):
            self.gif = []
            return
        try:
            import imageio_ffmpeg
        except ImportError:
            raise ConfigError(f"--video {path}: an MP4 needs imageio-ffmpeg (pip install 'riskocc-vrc[interop]')") \
                from None
        import subprocess
        import tempfile

        # yuv420p: what every player decodes; its sides must be even, so a frame is padded by a pixel if need be
        cmd = [imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgba",
               "-s", f"{size[0]}x{size[1]}", "-framerate", f"{fps:g}", "-i", "pipe:", "-vcodec", "libx264",
               "-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", "-y", path]
        self.stderr = tempfile.TemporaryFile()  # a file, not a pipe: ffmpeg never waits on us to read it
        self.ffmpeg = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=self.stderr)

    def add(self, img: np.ndarray) -> None:
        if self.gif is not None:
            from PIL import Image

            self.gif.append(Image.fromarray(img, "RGBA").convert("RGB"))
            return
        try:
            self.ffmpeg.stdin.write(img.data)
        except BrokenPipeError:
            self._failed()

    def close(self) -> None:
        if self.gif:
            self.gif[0].save(self.path, save_all=True, append_images=self.gif[1:], duration=int(1000 / self.fps),
                             loop=0)
        elif self.ffmpeg is not None:
            try:
                self.ffmpeg.stdin.close()
            except BrokenPipeError:
                pass
            if self.ffmpeg.wait() != 0:
                self._failed()
            self.stderr.close()

    def _failed(self):
        self.ffmpeg.kill()
        self.ffmpeg.wait()
        self.stderr.seek(0)
        said = [ln.strip() for ln in self.stderr.read().decode(errors="replace").splitlines() if ln.strip()]
        self.stderr.close()
        raise VrcError(f"--video {self.path}: ffmpeg failed ({said[-1] if said else f'exit {self.ffmpeg.returncode}'})")


def write_video(r: Renderer, path: str, fps: float) -> int:
    """A frame every 1/fps s of recording, from its first message to its last, to ``path``
    (.gif or .mp4); returns how many frames."""
    tl = r.tl
    times = list(range(tl.first_ns, tl.last_ns + 1, int(1e9 / fps)))
    video = _VideoFile(path, fps, r.fig.canvas.get_width_height())
    try:
        for t in times:
            video.add(r.frame_rgba(t))
    finally:
        video.close()
    return len(times)


def render_video(path: str, out: str, fps: float = 5.0, size_px: int = 600) -> dict:
    """A video of a whole recording to ``out`` (.gif or .mp4); returns what was written."""
    tl = load(path)
    r = Renderer(tl, size_px)
    try:
        n = write_video(r, out, fps)
    finally:
        r.close()
    return {"path": out, "frames": n, "fps": fps}


def _time(tl: Timeline, text: str) -> int:
    from vrc.tools.replay import parse_when

    kind, ns = parse_when(text, "--at")
    return ns if kind == "abs" else tl.first_ns + ns


def main(argv: list[str] | None = None) -> int:
    p = ArgParser(prog="vrc render", description="Bird's-eye view of a recording: roads and lane markings, the "
                  "risk map (dark blue 0 .. dark red 1), detections as oriented boxes with their class and id, ICVs "
                  "in white with their planned path in yellow, id, mode and speed; a colour bar, a scale bar and a "
                  "legend.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("file", help="the MCAP recording (with the SiteMap)")
    p.add_argument("--at", default=None, metavar="T",
                   help="time: offset from the first message (4.5s, 800ms) or UTC ns (default: the critical moment)")
    p.add_argument("-o", "--out", default=None, metavar="PNG", help="write one frame here")
    p.add_argument("--video", action="append", default=[], metavar="GIF|MP4",
                   help="write a video of the whole file here: .gif (animated GIF) or .mp4 (H.264); repeatable")
    p.add_argument("--fps", type=float, default=5.0, help="video frames per second of recording")
    p.add_argument("--size", type=int, default=900, metavar="PX", help="image width and height")
    p.add_argument("--extent", type=float, default=None, metavar="M",
                   help=f"half the width of the view [m] around the centre (default: {DEFAULT_EXTENT_M:g}, at most "
                        "the whole site)")
    args = p.parse_args(argv)

    def body() -> int:
        if not args.out and not args.video:
            raise ConfigError("give -o FRAME.png and/or --video OUT.gif|OUT.mp4")
        for v in args.video:
            if not v.lower().endswith(VIDEO_KINDS):
                raise ConfigError(f"--video {v!r}: a .gif or an .mp4 file")
        for flag, out in [("-o", args.out)] * bool(args.out) + [("--video", v) for v in args.video]:
            if not os.path.isdir(os.path.dirname(out) or "."):
                raise ConfigError(f"{flag} {out}: no such directory {os.path.dirname(out)!r}")
        if args.fps <= 0 or args.size < 100:
            raise ConfigError("--fps must be > 0 and --size at least 100")
        tl = load(args.file)
        r = Renderer(tl, args.size, args.extent)
        try:
            if args.out:
                t = _time(tl, args.at) if args.at else critical_moment(tl)[0]
                r.draw(t)
                r.save(args.out)
                print(f"wrote {args.out} (t = {(t - tl.first_ns) / 1e9:.2f} s)")
            for v in args.video:
                n = write_video(r, v, args.fps)
                print(f"wrote {v} ({n} frames)")
        finally:
            r.close()
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
