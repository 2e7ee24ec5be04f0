"""V2X-Seq-TFD (DAIR-V2X-Seq trajectory forecasting, cooperative part) -> a scenario.

One scene of the dataset becomes a scenario that ``vrc sim`` and ``vrc launch`` run
like any other (docs/real-data.md):

* the infrastructure view -> one roadside unit (``rsu-1``) that replays its recorded
  detections as ObjectList at their own frames (no sensor model);
* the vehicle view -> the ICV's onboard sensor, replayed the same way (its own ``AV``
  rows left out);
* the referee's truth -> the cooperative view's fused tracks plus every other object
  either view saw, associated across views. This "truth" is perception, not ground
  truth;
* the ego (tag ``AV``) -> ICV ``icv-1``, starting at the recorded start, with the
  recorded path as its route and its highest recorded speed as its cruise speed;
  ``loop="open"`` keeps it on the recorded trajectory, ``loop="closed"`` lets it drive
  on the cloud's paths;
* the site -> an observed site: the drivable area is the union of the footprints of
  every vehicle seen in every scene of the same intersection under the dataset folder
  (at most ``max_site_scenes``), dilated and with its holes closed; anchors on it at
  the site's resolution and the ego's route lattice along its recorded path. No lane
  markings, curbs or crosswalks (the data has none);
* the traffic lights -> their states per frame, kept in the data file (``signals/*``);
  with an HD map, a light whose lane's stop line the map has becomes a signal
  (``[[signals]]``: that stop line and the recorded states) that the roadside unit sends
  and the cloud makes a roadblock while it is red.

Positions: the dataset's x, y are UTM metres (zone 50N for Beijing; ``utm_zone``),
converted with pyproj to WGS84 and the site's local frame (origin at the traffic
lights' centre, or at the centre of the observed vehicles without lights).

Python API (stable)::

    import_scene(root, scene_id, out_toml, *, loop="open", utm_zone="50N",
                 max_site_scenes=50, site_radius_m=80.0, hdmap=None, place=None) -> ImportReport
    read_scene(root, scene_id) -> SceneFiles          # the parsed files (I/O)
    parse_table(text, name, kind) -> Table            # one CSV, no I/O
    parse_hdmap(text, name) -> HdMap                  # an HD map JSON, no I/O
    build_scene(files, site_files, ...) -> Imported   # everything but writing, no I/O
    to_toml(imported) -> str                          # the scenario's text

The scenario it writes: roadside unit ``rsu-1``, ICV ``icv-1`` (route
``<approach>-<maneuver>``), actors named after their tags (``target-agent``,
``agent-2``, ...) or their first view's id (``veh-<id>``, ``inf-<id>``), site id from
the intersection id; scenario time 0 is the scene's first frame, frame k at k / 10 s.

A bad or partial file raises :class:`common.errors.ConfigError` with one line naming
the file and line (``vrc import`` prints it as ``Error: ...`` and exits 2); what the
data is known to have patchy (duplicate rows, an unknown sub-type, a missing frame)
is counted in the report and skipped or mapped.
"""

from __future__ import annotations

import io
import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from common.errors import ConfigError

PART = "cooperative-vehicle-infrastructure"
VIEW_DIRS = {"cooperative": "cooperative-trajectories", "infrastructure": "infrastructure-trajectories",
             "vehicle": "vehicle-trajectories"}
LIGHT_DIR = "traffic-light"
RATE_HZ = 10.0  # V2X-Seq frames
TRACK_COLUMNS = ("city", "timestamp", "id", "type", "sub_type", "tag", "x", "y", "z", "length", "width", "height",
                 "theta", "v_x", "v_y", "intersect_id")
COOP_COLUMNS = TRACK_COLUMNS + ("vic_tag", "from_side", "car_side_id", "road_side_id")
LIGHT_COLUMNS = ("city", "timestamp", "x", "y", "direction", "lane_id", "color_1", "remain_1", "color_2", "remain_2",
                 "color_3", "remain_3", "intersect_id")
TYPES = ("VEHICLE", "BICYCLE", "PEDESTRIAN")
SUB_CLASSES = {"CAR": "car", "VAN": "car", "TRUCK": "truck", "BUS": "bus", "PEDESTRIAN": "pedestrian",
               "CYCLIST": "cyclist", "TRICYCLIST": "cyclist", "MOTORCYCLIST": "cyclist"}
TYPE_CLASSES = {"VEHICLE": "car", "BICYCLE": "cyclist", "PEDESTRIAN": "pedestrian"}
COLORS = ("RED", "YELLOW", "GREEN")
EGO_SIZE_M = (4.5, 1.8)  # the AV rows carry no box size: the testbed's ICV size
ASSOC_GATE_M = 2.5  # two views' tracks are one object when their median distance is below this
SITE_CELL_M = 0.5  # raster of the observed drivable area
DILATE_M = 1.0
CLOSE_M = 3.0
LATTICE_COLS = 9  # route columns: every half lane (1.75 m) from -7 m to +7 m of the recorded path
HALF_LANE_M = 1.75
ROUTE_EXTEND_M = 20.0  # the route runs on at least this far past the recorded path's end
ROUTE_GAP_M = 5.0  # and further while the drivable area goes on, across gaps up to this long
ROUTE_BEHIND_ROWS = 2
MAX_SCENE_S = 600.0  # a scene's views span at most this long
MAX_RANGE_M = 2000.0  # rows further than this from the intersection are broken


@dataclass
class Table:
    """One parsed CSV: ``cols`` name -> array (floats for numbers, str otherwise),
    ``lines`` (M,) the file line of every row, ``skipped`` counted patchy rows."""

    name: str
    kind: str
    cols: dict[str, np.ndarray]
    lines: np.ndarray
    skipped: Counter = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.lines)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.cols[key]

    def subset(self, mask: np.ndarray) -> Table:
        return Table(self.name, self.kind, {k: v[mask] for k, v in self.cols.items()}, self.lines[mask], self.skipped)


@dataclass
class SceneFiles:
    scene_id: str
    split: str
    cooperative: Table
    infrastructure: Table
    vehicle: Table
    lights: Table | None


@dataclass
class ImportReport:
    """What ``import_scene`` wrote and counted."""

    scenario: Path
    data: Path
    scene_id: str
    intersection: str
    frames: int
    rsu_frames: int
    missing_rsu_frames: list[int]
    actors: int
    anchors: int
    site_scenes: list[str]
    drivable_area_m2: float
    ego_path_on_site: float
    skipped: dict[str, int]
    loop: str
    hdmap: str = ""
    static: dict[str, int] = field(default_factory=dict)
    origin: tuple[float, float] = (math.nan, math.nan)  # the site's origin (lat, lon) [deg]
    signals: int = 0  # [[signals]] written (lights whose stop line the HD map has)
    placed: bool = False  # moved there by place=

    def lines(self) -> list[str]:
        sk = ", ".join(f"{k} {v}" for k, v in sorted(self.skipped.items())) or "none"
        return [f"scene {self.scene_id} at {self.intersection}: {self.frames} frames, roadside frames {self.rsu_frames}"
                f" (missing: {self.missing_rsu_frames or 'none'}), truth actors {self.actors}, loop {self.loop}",
                f"site: {self.anchors} anchors on {self.drivable_area_m2:.0f} m2 observed in scenes "
                f"{', '.join(self.site_scenes)}; ego path on it {100 * self.ego_path_on_site:.0f} %; "
                + (f"HD map {Path(self.hdmap).name}: static factors {self.static or 'none'}, "
                   f"signals {self.signals}" if self.hdmap
                   else "no HD map: no lane markings, curbs or stop lines"),
                f"origin {self.origin[0]:.5f}, {self.origin[1]:.5f} (lat, lon) "
                + ("where --place put it" if self.placed else "on the recorded grid, which the dataset offsets "
                   "(not the real place; --place LAT,LON moves it)"),
                f"skipped or mapped: {sk}",
                f"wrote {self.scenario} and {self.data.name}"]


# --------------------------------------------------------------------------- parsing (no I/O)
_NUMERIC = {"timestamp", "x", "y", "length", "width", "theta", "v_x", "v_y", "id", "car_side_id", "road_side_id",
            "remain_1"}  # the numbers the importer uses (the other fields are kept as text)
# fields that may be empty (the importer does not need them, or maps them): in every row, and in the ego's
# rows, which carry no box; the others are required
_MAY_BE_EMPTY = {"city", "z", "height", "sub_type", "vic_tag", "from_side", "car_side_id", "road_side_id",
                 "remain_1", "color_2", "remain_2", "color_3", "remain_3"}
_AV_MAY_LACK = _MAY_BE_EMPTY | {"length", "width"}


def _bad(name: str, line: int | None, what: str) -> ConfigError:
    return ConfigError(f"{name}{f', line {line}' if line else ''}: {what}", field=name, reason="bad_data")


def parse_table(text: str, name: str, kind: str) -> Table:
    """Parse one file's text. ``kind``: cooperative, infrastructure, vehicle or light;
    ``name`` names the file in errors. Raises ConfigError (file and line) on a missing
    column, a row of the wrong width, an empty or non-numeric required field, an
    unknown type or colour, or timestamps out of order (within a track for the
    trajectory files, over the file for the lights). Duplicate rows (same track and
    timestamp) are counted and skipped."""
    columns = COOP_COLUMNS if kind == "cooperative" else LIGHT_COLUMNS if kind == "light" else TRACK_COLUMNS
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise _bad(name, None, "empty file (no header)")
    header = [h.strip().lstrip("\ufeff") for h in lines[0].split(",")]
    missing = [c for c in columns if c not in header]
    if missing:
        raise _bad(name, 1, f"missing column(s) {', '.join(missing)}")
    idx = [header.index(c) for c in columns]
    raw: dict[str, list] = {c: [] for c in columns}
    line_no: list[int] = []
    skipped: Counter = Counter()
    seen: set = set()
    last_t: dict = {}
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(header):
            raise _bad(name, n, f"expected {len(header)} fields, got {len(cells)}")
        row = {c: cells[i].strip() for c, i in zip(columns, idx)}
        may_be_empty = _AV_MAY_LACK if row.get("tag") == "AV" else _MAY_BE_EMPTY
        for c in columns:
            v = row[c]
            if v == "":
                if c not in may_be_empty:
                    raise _bad(name, n, f"empty field {c!r}")
                row[c] = math.nan if c in _NUMERIC else ""
            elif c in _NUMERIC:
                try:
                    row[c] = float(v)
                except ValueError:
                    raise _bad(name, n, f"field {c!r} is not a number: {v!r}") from None
                if not math.isfinite(row[c]):
                    raise _bad(name, n, f"field {c!r} is not finite: {v!r}")
        if kind != "light":
            if row["type"] not in TYPES:
                raise _bad(name, n, f"unknown type {row['type']!r} (expected {', '.join(TYPES)})")
            key = (row["id"], row["timestamp"])
            if key in seen:
                skipped["duplicate_rows"] += 1
                continue
            seen.add(key)
            prev = last_t.get(row["id"])
            if prev is not None and row["timestamp"] < prev:
                raise _bad(name, n, f"timestamp {row['timestamp']} out of order for track {int(row['id'])} "
                                    f"(after {prev})")
            last_t[row["id"]] = row["timestamp"]
        else:
            for c in ("color_1", "color_2", "color_3"):
                if row[c] not in COLORS and row[c] != "":
                    raise _bad(name, n, f"unknown colour {row[c]!r} in {c} (expected {', '.join(COLORS)})")
            prev = last_t.get("file")
            if prev is not None and row["timestamp"] < prev:
                raise _bad(name, n, f"timestamp {row['timestamp']} out of order (after {prev})")
            last_t["file"] = row["timestamp"]
        for c in columns:
            raw[c].append(row[c])
        line_no.append(n)
    if not line_no:
        raise _bad(name, None, "no data rows")
    cols = {c: np.array(v, dtype=np.float64 if c in _NUMERIC else str) for c, v in raw.items()}
    return Table(name, kind, cols, np.array(line_no), skipped)


def classify(table: Table, skipped: Counter) -> np.ndarray:
    """The testbed class of every row: from the sub-type where it is known, else from
    the type (an unknown or empty sub-type is counted)."""
    out = []
    for t, st in zip(table["type"], table["sub_type"]):
        c = SUB_CLASSES.get(st)
        if c is None or (t == "VEHICLE" and c in ("pedestrian", "cyclist")):
            if st not in ("", "UNKNOWN"):
                skipped["unknown_sub_type"] += 1
            c = TYPE_CLASSES[t]
        out.append(c)
    return np.array(out, dtype=str)


@dataclass
class HdMap:
    """What the importer uses of a dataset HD map: lane centrelines (id -> (K, 2) UTM),
    stop lines ((K, 2) each) and crosswalk polygons ((K, 2) each)."""

    lanes: dict[str, np.ndarray]
    stoplines: list[np.ndarray]
    crosswalks: list[np.ndarray]


def _points(v, name: str, where: str) -> np.ndarray:
    """A point list: [[x, y(, z)], ...] numbers, or strings "(x, y(, z))"."""
    out = []
    if not isinstance(v, list):
        raise _bad(name, None, f"{where}: expected a list of points, got {type(v).__name__}")
    for p in v:
        if isinstance(p, str):
            p = [c for c in re.split(r"[\s,()\[\]]+", p) if c]
        try:
            xy = [float(p[0]), float(p[1])]
        except (TypeError, ValueError, IndexError, KeyError):
            raise _bad(name, None, f"{where}: a point is not [x, y] numbers: {str(p)[:40]!r}") from None
        if not all(math.isfinite(c) for c in xy):
            raise _bad(name, None, f"{where}: a point is not finite: {xy}")
        out.append(xy)
    if len(out) < 2:
        raise _bad(name, None, f"{where}: expected at least 2 points, got {len(out)}")
    return np.array(out)


def parse_hdmap(text: str, name: str) -> HdMap:
    """Parse an HD map JSON in the dataset's format: ``LANE`` (id -> {centerline, ...}),
    ``STOPLINE`` (id -> {centerline}), ``CROSSWALK`` (id -> {polygon}); a section may be
    absent. Raises ConfigError naming the file and the element on anything else."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise _bad(name, exc.lineno, f"invalid JSON: {exc.msg}") from None
    if not isinstance(data, dict):
        raise _bad(name, None, "expected a JSON object with LANE, STOPLINE, CROSSWALK")
    out = HdMap({}, [], [])
    for section, key in (("LANE", "centerline"), ("STOPLINE", "centerline"), ("CROSSWALK", "polygon")):
        items = data.get(section, {})
        if not isinstance(items, dict):
            raise _bad(name, None, f"{section}: expected an object of id -> element")
        for eid, el in items.items():
            where = f"{section} {eid!r}"
            if not isinstance(el, dict) or key not in el:
                raise _bad(name, None, f"{where}: no {key!r}")
            pts = _points(el[key], name, f"{where}.{key}")
            if section == "LANE":
                out.lanes[str(eid)] = pts
            else:
                (out.stoplines if section == "STOPLINE" else out.crosswalks).append(pts)
    return out


# --------------------------------------------------------------------------- geodesy
class Geo:
    """UTM (the dataset's x, y) -> WGS84 -> the site's local frame; :meth:`place_at`
    moves the grid first (the dataset's grid is offset: see docs/real-data.md)."""

    def __init__(self, utm_zone: str):
        from pyproj import CRS, Transformer

        m = re.fullmatch(r"(\d{1,2})([NS])", utm_zone.strip().upper())
        if not m or not 1 <= int(m.group(1)) <= 60:
            raise ConfigError(f"--utm-zone: expected a UTM zone like 50N, got {utm_zone!r}", field="utm_zone")
        epsg = (32600 if m.group(2) == "N" else 32700) + int(m.group(1))
        self.utm_zone = utm_zone.upper()
        self.to_wgs = Transformer.from_crs(CRS.from_epsg(epsg), CRS.from_epsg(4326), always_xy=True)
        self.to_utm = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_epsg(epsg), always_xy=True)
        self.frame = None
        self.shift = (0.0, 0.0)  # added to the dataset's x, y before the projection

    def place_at(self, x: float, y: float, lat: float, lon: float) -> None:
        """Move the grid so that the dataset's (x, y) lands on (lat, lon): a translation
        on the zone's grid, which keeps distances and headings (to the grid's scale)."""
        e, n = self.to_utm.transform(lon, lat)
        if not (np.isfinite(e) and np.isfinite(n)):
            raise ConfigError(f"--place: {lat}, {lon} is not a point on UTM zone {self.utm_zone}", field="place")
        self.shift = (float(e) - x, float(n) - y)

    def wgs84(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        lon, lat = self.to_wgs.transform(np.asarray(x, dtype=np.float64) + self.shift[0],
                                         np.asarray(y, dtype=np.float64) + self.shift[1])
        return np.asarray(lat), np.asarray(lon)

    def set_origin(self, lat0: float, lon0: float) -> None:
        from common.geo import LocalFrame

        self.frame = LocalFrame(lat0, lon0)

    def local(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        lat, lon = self.wgs84(x, y)
        lx, ly = self.frame.to_local(lat, lon)
        return np.asarray(lx, dtype=np.float64), np.asarray(ly, dtype=np.float64)

    def local_yaw(self, x, y, theta) -> np.ndarray:
        """A UTM-grid yaw as a local-frame yaw (the grid is turned by its convergence)."""
        x, y, theta = (np.asarray(a, dtype=np.float64) for a in (x, y, theta))
        ax, ay = self.local(x, y)
        bx, by = self.local(x + np.cos(theta), y + np.sin(theta))
        return np.arctan2(by - ay, bx - ax)


# --------------------------------------------------------------------------- building (no I/O)
@dataclass
class Imported:
    """Everything ``import_scene`` writes: the scenario's TOML tables (``toml``) and
    the data file's arrays (``arrays``), with the report's figures."""

    toml: dict
    arrays: dict[str, np.ndarray]
    info: dict


def _frames(ts: np.ndarray, t0: float) -> np.ndarray:
    return np.rint((ts - t0) * RATE_HZ).astype(np.int64)


def _sizes(table: Table, ids: np.ndarray) -> dict[int, tuple[float, float]]:
    """Each track's box size: the median over its rows with a plausible box (box
    switches give sizes such as 0.57 m x 0.01 m for a car)."""
    out = {}
    for i in np.unique(ids):
        m = ids == i
        ln, w = table["length"][m], table["width"][m]
        ok = np.isfinite(ln) & np.isfinite(w) & (ln > 0.3) & (w > 0.2)
        out[int(i)] = (float(np.median(ln[ok])), float(np.median(w[ok]))) if ok.any() else (math.nan, math.nan)
    return out


def _rowset(table: Table, geo: Geo, t0: float, skipped: Counter) -> dict[str, np.ndarray]:
    x, y = geo.local(table["x"], table["y"])
    return {"frame": _frames(table["timestamp"], t0), "obj": table["id"].astype(np.int64),
            "cls": classify(table, skipped),
            "x": x, "y": y, "yaw": geo.local_yaw(table["x"], table["y"], table["theta"]),
            "speed": np.hypot(table["v_x"], table["v_y"]), "length": table["length"].copy(),
            "width": table["width"].copy(), "tag": table["tag"]}


def _detections(rows: dict[str, np.ndarray], keep: np.ndarray, prefix: str, sizes: dict) -> dict[str, np.ndarray]:
    order = np.lexsort((rows["obj"][keep], rows["frame"][keep]))
    out = {k: rows[k][keep][order] for k in ("frame", "obj", "cls", "x", "y", "yaw", "speed", "length", "width")}
    for k, dflt in (("length", EGO_SIZE_M[0]), ("width", EGO_SIZE_M[1])):
        bad = ~np.isfinite(out[k]) | (out[k] <= 0.0)
        if bad.any():
            j = 0 if k == "length" else 1
            out[k][bad] = [sizes.get(int(o), EGO_SIZE_M)[j] if np.isfinite(sizes.get(int(o), EGO_SIZE_M)[j])
                           else dflt for o in out["obj"][bad]]
    arrays = {f"{prefix}{k}": v for k, v in out.items()}
    arrays[f"{prefix}rate_hz"] = np.array(RATE_HZ)
    return arrays


def _track_arrays(prefix: str, frame, x, y, yaw, speed) -> dict[str, np.ndarray]:
    order = np.argsort(frame, kind="stable")
    return {f"{prefix}t": frame[order] / RATE_HZ, f"{prefix}x": x[order], f"{prefix}y": y[order],
            f"{prefix}yaw": yaw[order], f"{prefix}speed": speed[order]}


def associate(coop: dict, infra: dict, veh: dict, coop_table: Table) -> list[dict]:
    """The referee's objects: one per cooperative track (owning its vehicle-side id and
    the infrastructure ids it was matched to), then one per remaining vehicle-side
    track, then the remaining infrastructure tracks, each joined to an object whose
    positions over their common frames lie within ``ASSOC_GATE_M`` (median) of its own
    or else an object of its own. Each object: ``key``, ``tag``, ``sources`` (view ->
    set of ids). The ego (tag AV) is one of them."""
    objs: list[dict] = []
    owned_veh, owned_inf = set(), set()
    for cid in np.unique(coop["obj"]):
        m = coop["obj"] == cid
        tag = str(coop["tag"][m][0])
        vids = {int(v) for v in coop_table["car_side_id"][m] if np.isfinite(v) and v >= 0}
        rids = {int(v) for v in coop_table["road_side_id"][m] if np.isfinite(v) and v >= 0}
        owned_veh |= vids
        owned_inf |= rids
        objs.append({"key": f"coop-{int(cid)}", "tag": tag, "sources": {"cooperative": {int(cid)}, "vehicle": vids,
                                                                        "infrastructure": rids}})
    for vid in np.unique(veh["obj"]):
        if int(vid) in owned_veh:
            continue
        m = veh["obj"] == vid
        objs.append({"key": f"veh-{int(vid)}", "tag": str(veh["tag"][m][0]),
                     "sources": {"cooperative": set(), "vehicle": {int(vid)}, "infrastructure": set()}})
    views = {"cooperative": coop, "vehicle": veh, "infrastructure": infra}

    def positions(obj) -> dict[int, tuple[float, float]]:
        out: dict[int, tuple[float, float]] = {}
        for view in ("infrastructure", "vehicle", "cooperative"):  # later views win
            rows = views[view]
            for i in obj["sources"][view]:
                m = rows["obj"] == i
                out.update(zip(rows["frame"][m].tolist(), zip(rows["x"][m].tolist(), rows["y"][m].tolist())))
        return out

    pos = [positions(o) for o in objs]
    for rid in np.unique(infra["obj"]):
        if int(rid) in owned_inf:
            continue
        m = infra["obj"] == rid
        mine = dict(zip(infra["frame"][m].tolist(), zip(infra["x"][m].tolist(), infra["y"][m].tolist())))
        best, best_d = None, ASSOC_GATE_M
        for j, p in enumerate(pos):
            if objs[j]["sources"]["infrastructure"] and not objs[j]["sources"]["vehicle"]:
                continue  # another infrastructure-only object
            common = sorted(set(mine) & set(p))
            if len(common) < 3:
                continue
            d = float(np.median([math.dist(mine[k], p[k]) for k in common]))
            if d < best_d:
                best, best_d = j, d
        if best is None:
            objs.append({"key": f"inf-{int(rid)}", "tag": str(infra["tag"][m][0]),
                         "sources": {"cooperative": set(), "vehicle": set(), "infrastructure": {int(rid)}}})
            pos.append(mine)
        else:
            objs[best]["sources"]["infrastructure"].add(int(rid))
    return objs


def _truth_track(obj: dict, views: dict, sizes: dict) -> dict | None:
    """The object's pose per frame (cooperative row, else vehicle-side, else
    infrastructure), its class (the most frequent) and size (median over its views'
    plausible boxes)."""
    per: dict[int, tuple] = {}
    classes: Counter = Counter()
    lens, wids = [], []
    for view in ("infrastructure", "vehicle", "cooperative"):  # later views win
        rows = views[view]
        for i in obj["sources"][view]:
            m = np.flatnonzero(rows["obj"] == i)
            classes.update(rows["cls"][m].tolist())
            ln, w = sizes[view].get(int(i), (math.nan, math.nan))
            if np.isfinite(ln):
                lens.append(ln)
                wids.append(w)
            for j in m:
                per[int(rows["frame"][j])] = (rows["x"][j], rows["y"][j], rows["yaw"][j], rows["speed"][j])
    if not per or not lens:
        return None
    frames = np.array(sorted(per))
    vals = np.array([per[k] for k in frames])
    return {"frames": frames, "x": vals[:, 0], "y": vals[:, 1], "yaw": vals[:, 2], "speed": vals[:, 3],
            "cls": classes.most_common(1)[0][0], "length": float(np.median(lens)), "width": float(np.median(wids))}


def _steps(start: np.ndarray, stop: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Per box, what ``np.arange(start, stop, step)`` gives: its length and its increment (numpy
    fills ``start + i * ((start + step) - start)``), so that ``start + i * inc`` are its values."""
    n = np.maximum(np.ceil((stop - start) / step), 0).astype(np.intp)
    return n, (start + step) - start


def _raster_boxes(mask: np.ndarray, boxes: np.ndarray, lo: np.ndarray, cell_m: float) -> None:
    """Set the cells of ``mask`` under every box (M, 5) x, y, yaw, length, width: each box
    sampled every half cell along its length and width (an ``np.arange`` from one edge), the
    points turned by its yaw. The boxes of one sample grid's shape go through numpy together;
    each value comes of the same operations as a box at a time would take."""
    if not len(boxes):
        return
    step = cell_m / 2
    x, y, yaw, ln, w = (boxes[:, k] for k in range(5))
    nu, du = _steps(-ln / 2, ln / 2 + 1e-9, step)
    nv, dv = _steps(-w / 2, w / 2 + 1e-9, step)
    c = np.array([math.cos(a) for a in yaw.tolist()])  # math's, as the box at a time took
    s = np.array([math.sin(a) for a in yaw.tolist()])
    shapes = nu * (int(nv.max()) + 1) + nv
    for key in np.unique(shapes):
        g = np.flatnonzero(shapes == key)
        n_u, n_v = int(nu[g[0]]), int(nv[g[0]])
        if n_u == 0 or n_v == 0:
            continue
        u = (-ln[g] / 2)[:, None] + np.arange(n_u) * du[g][:, None]  # (G, n_u)
        v = (-w[g] / 2)[:, None] + np.arange(n_v) * dv[g][:, None]  # (G, n_v)
        uu, vv = u[:, None, :], v[:, :, None]  # meshgrid(u, v) of each box: (G, n_v, n_u)
        cg, sg = c[g][:, None, None], s[g][:, None, None]
        px = x[g][:, None, None] + uu * cg - vv * sg
        py = y[g][:, None, None] + uu * sg + vv * cg
        mask[((py - lo[1]) / cell_m).astype(int).ravel(), ((px - lo[0]) / cell_m).astype(int).ravel()] = True


def drivable_mask(boxes: np.ndarray, cell_m: float = SITE_CELL_M, dilate_m: float = DILATE_M,
                  close_m: float = CLOSE_M) -> tuple[np.ndarray, np.ndarray]:
    """The observed drivable area: every box (M, 5) x, y, yaw, length, width rasterised
    on a grid of ``cell_m``, dilated by ``dilate_m``, closed over ``close_m`` and with
    its holes filled. Returns (mask (H, W) bool, lower-left corner (2,))."""
    from scipy import ndimage

    lo = boxes[:, :2].min(axis=0) - (dilate_m + close_m + 5.0)
    hi = boxes[:, :2].max(axis=0) + (dilate_m + close_m + 5.0)
    shape = tuple(np.ceil((hi - lo) / cell_m).astype(int)[::-1])  # rows y, cols x
    mask = np.zeros(shape, dtype=bool)
    _raster_boxes(mask, boxes, lo, cell_m)

    def disk(r_m):
        r = max(1, int(round(r_m / cell_m)))
        g = np.arange(-r, r + 1)
        return (g[:, None] ** 2 + g[None, :] ** 2) <= r * r

    mask = ndimage.binary_dilation(mask, structure=disk(dilate_m))
    pad = int(round(close_m / cell_m)) + 1
    mask = np.pad(mask, pad)
    mask = ndimage.binary_closing(mask, structure=disk(close_m))[pad:-pad, pad:-pad]
    mask = ndimage.binary_fill_holes(mask)
    return mask, lo


def on_mask(mask: np.ndarray, lo: np.ndarray, pts: np.ndarray, cell_m: float = SITE_CELL_M) -> np.ndarray:
    ix = np.floor((pts[:, 0] - lo[0]) / cell_m).astype(int)
    iy = np.floor((pts[:, 1] - lo[1]) / cell_m).astype(int)
    ok = (ix >= 0) & (iy >= 0) & (ix < mask.shape[1]) & (iy < mask.shape[0])
    out = np.zeros(len(pts), dtype=bool)
    out[ok] = mask[iy[ok], ix[ok]]
    return out


def _compass(v: np.ndarray) -> str:
    from common.sitemap import ARM_DIRS

    return max(ARM_DIRS, key=lambda a: float(np.dot(ARM_DIRS[a], v)))


def ego_route(track: dict, res: float, mask: np.ndarray | None = None, lo: np.ndarray | None = None,
              max_extend_m: float = 200.0) -> tuple[np.ndarray, str, str]:
    """The reference line of the ego's route (K, 2): its recorded path without the
    standstill jitter, ``ROUTE_BEHIND_ROWS`` rows behind its start and on past its end
    along its last heading as far as the drivable area ``mask`` goes on (gaps of up to
    ``ROUTE_GAP_M`` bridged; at least ``ROUTE_EXTEND_M``, at most ``max_extend_m``),
    every ``res`` metres; with the approach (the arm it comes from) and the maneuver
    (left, straight, right by its heading change)."""
    xy = np.stack([track["x"], track["y"]], axis=1)
    kept = [xy[0]]
    for p in xy[1:]:
        if np.linalg.norm(p - kept[-1]) >= 0.5:
            kept.append(p)
    kept = np.array(kept)
    yaw0, yaw1 = float(track["yaw"][0]), float(track["yaw"][-1])
    d_start = np.array([math.cos(yaw0), math.sin(yaw0)])
    if len(kept) >= 2:
        seg = kept[1] - kept[0]
        d_start = seg / np.linalg.norm(seg)
        seg = kept[-1] - kept[-2]
        d_end = seg / np.linalg.norm(seg)
    else:
        d_end = np.array([math.cos(yaw1), math.sin(yaw1)])
    extend = ROUTE_EXTEND_M
    if mask is not None:
        steps = np.arange(1.0, max_extend_m + 1e-9, 1.0)
        on = on_mask(mask, lo, kept[-1] + steps[:, None] * d_end)
        last, gap = 0.0, 0.0
        for d, ok in zip(steps, on):
            gap = 0.0 if ok else gap + 1.0
            if ok:
                last = d
            elif gap > ROUTE_GAP_M:
                break
        extend = max(extend, last)
    line = np.concatenate([[kept[0] - d_start * res * ROUTE_BEHIND_ROWS], kept, [kept[-1] + d_end * extend]])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
    s_new = np.arange(0.0, s[-1] + 1e-9, res)
    ref = np.stack([np.interp(s_new, s, line[:, 0]), np.interp(s_new, s, line[:, 1])], axis=1)
    turn = math.degrees(math.atan2(d_start[0] * d_end[1] - d_start[1] * d_end[0], float(np.dot(d_start, d_end))))
    maneuver = "left" if turn > 45 else "right" if turn < -45 else "straight"
    return ref, _compass(-d_start), maneuver


def route_lattice(ref: np.ndarray, mask: np.ndarray, lo: np.ndarray) -> dict[str, np.ndarray]:
    """The ego's route lattice on ``ref``: ``LATTICE_COLS`` columns every half lane
    across it (q > 0 to the right), a column open (preset) where it lies on the observed
    drivable area (the recorded path's own column always)."""
    tang = np.gradient(ref, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    right = np.stack([tang[:, 1], -tang[:, 0]], axis=1)
    half = LATTICE_COLS // 2
    q = (np.arange(LATTICE_COLS) - half) * HALF_LANE_M
    xy = ref[:, None, :] + q[None, :, None] * right[:, None, :]
    preset = on_mask(mask, lo, xy.reshape(-1, 2)).reshape(xy.shape[:2])
    preset[:, half] = True
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    col_lane = np.array([c // 2 if c % 2 == 0 else -1 for c in range(LATTICE_COLS)])
    return {"xy": xy, "preset": preset, "q": q, "s": s, "zone": np.zeros(len(ref), dtype=np.int64),
            "col_lane": col_lane, "legal_lanes": np.array([half // 2])}


def site_anchors(lattice_xy: np.ndarray, mask: np.ndarray, lo: np.ndarray, res: float, radius_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Anchors: the route's lattice points (one within half ``res`` of an earlier one
    shares its anchor), then a grid at ``res`` over the drivable area within
    ``radius_m`` of the origin where no lattice anchor is within 0.75 ``res``. Returns
    (anchors (N, 2), the lattice's node ids (R, C))."""
    from scipy.spatial import cKDTree

    pts = lattice_xy.reshape(-1, 2)
    anchors: list[np.ndarray] = []
    nodes = np.empty(len(pts), dtype=np.int64)
    for i, p in enumerate(pts):
        if anchors:
            d = np.linalg.norm(np.asarray(anchors) - p, axis=1)
            j = int(np.argmin(d))
            if d[j] < res / 2:
                nodes[i] = j
                continue
        anchors.append(p)
        nodes[i] = len(anchors) - 1
    g = np.arange(-math.floor(radius_m / res), math.floor(radius_m / res) + 1) * res
    gx, gy = np.meshgrid(g, g)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    grid = grid[(np.hypot(grid[:, 0], grid[:, 1]) <= radius_m) & on_mask(mask, lo, grid)]
    lat = np.asarray(anchors)
    far = cKDTree(lat).query(grid)[0] >= 0.75 * res if len(grid) else np.zeros(0, dtype=bool)
    return np.concatenate([lat, grid[far]]), nodes.reshape(lattice_xy.shape[:2])


def site_id_of(intersection: str) -> str:
    sid = re.sub(r"[^a-z0-9]+", "-", intersection.lower()).strip("-")
    return (sid or "v2x-seq")[:64]


def build_scene(files: SceneFiles, site_files: list[SceneFiles], *, loop: str = "open", utm_zone: str = "50N",
                resolution_m: float = 1.9, site_radius_m: float = 80.0, data_name: str = "scene.npz",
                hdmap: HdMap | None = None, place: tuple[float, float] | None = None) -> Imported:
    """Everything of one imported scene but the writing (pure but for pyproj). With an
    ``hdmap`` its lanes (3.5 m wide along their centrelines) join the drivable area, its
    stop lines become signals (``[[signals]]`` with the recorded states of the light of
    the lane it ends, sent by the roadside unit) or, without a light, static factors
    (``solid_line``), and its crosswalks the site's."""
    if loop not in ("open", "closed"):
        raise ConfigError(f"loop: expected open or closed, got {loop!r}", field="loop")
    skipped: Counter = Counter()
    for t in (files.cooperative, files.infrastructure, files.vehicle, files.lights):
        if t is not None:
            skipped.update(t.skipped)
    coop_t, inf_t, veh_t = files.cooperative, files.infrastructure, files.vehicle
    av = coop_t["tag"] == "AV"
    av_table = coop_t if av.any() else veh_t
    av = av_table["tag"] == "AV"
    if not av.any():
        raise _bad(coop_t.name, None, "no ego rows (tag AV) in the cooperative or the vehicle view")
    intersection = str(coop_t["intersect_id"][0])
    t0 = float(min(t["timestamp"].min() for t in (coop_t, inf_t, veh_t)))
    for t in (inf_t, veh_t):  # one scene: every view within the same few minutes
        lo_t, hi_t = float(t["timestamp"].min()), float(t["timestamp"].max())
        if lo_t > coop_t["timestamp"].max() + 1.0 or hi_t < coop_t["timestamp"].min() - 1.0 or hi_t - t0 > MAX_SCENE_S:
            raise _bad(t.name, None, f"its times ({lo_t:.1f}-{hi_t:.1f} s) are not those of {coop_t.name} "
                                     f"({coop_t['timestamp'].min():.1f}-{coop_t['timestamp'].max():.1f} s)")
    geo = Geo(utm_zone)
    if files.lights is not None and len(files.lights):
        cx, cy = float(np.median(files.lights["x"])), float(np.median(files.lights["y"]))
    else:
        cx = float(np.median(np.concatenate([inf_t["x"], veh_t["x"]])))
        cy = float(np.median(np.concatenate([inf_t["y"], veh_t["y"]])))
    if place is not None:  # (lat, lon) of the intersection's centre
        geo.place_at(cx, cy, *place)
    lat0, lon0 = (round(float(v), 7) for v in geo.wgs84(cx, cy))
    geo.set_origin(lat0, lon0)

    def near(t: Table) -> Table:  # a row kilometres off the intersection is a broken row: counted, left out
        ok = np.hypot(t["x"] - cx, t["y"] - cy) <= MAX_RANGE_M
        skipped["rows_far_off"] += int((~ok).sum())
        if ok.all():
            return t
        if not ok.any():
            raise _bad(t.name, None, f"no row within {MAX_RANGE_M:g} m of the intersection")
        return t.subset(ok)

    coop_t, inf_t, veh_t = near(coop_t), near(inf_t), near(veh_t)
    if not (coop_t["tag"] == "AV").any() and not (veh_t["tag"] == "AV").any():
        raise _bad(coop_t.name, None, "no ego rows (tag AV) near the intersection")
    av_table = coop_t if (coop_t["tag"] == "AV").any() else veh_t

    coop = _rowset(coop_t, geo, t0, Counter())
    inf = _rowset(inf_t, geo, t0, skipped)
    veh = _rowset(veh_t, geo, t0, Counter())  # the vehicle view's classes are counted once, as the onboard sensor
    classify(veh_t, skipped)
    sizes = {"cooperative": _sizes(coop_t, coop["obj"]), "infrastructure": _sizes(inf_t, inf["obj"]),
             "vehicle": _sizes(veh_t, veh["obj"])}
    frames = int(max(coop["frame"].max(), inf["frame"].max(), veh["frame"].max())) + 1

    # the ego
    ego_rows = coop if av_table is coop_t else veh
    em = ego_rows["tag"] == "AV"
    ego = {k: ego_rows[k][em] for k in ("frame", "x", "y", "yaw", "speed")}
    order = np.argsort(ego["frame"])
    ego = {k: v[order] for k, v in ego.items()}
    arrays: dict[str, np.ndarray] = {"format": np.array(1)}
    arrays.update(_track_arrays("track/icv-1/", ego["frame"], ego["x"], ego["y"], ego["yaw"], ego["speed"]))

    objects = associate(coop, inf, veh, coop_t)
    # the replayed sensors. In closed loop the ego is not where it was recorded: the roadside
    # unit's detections of the recorded ego would be a phantom car on its route, left out
    ego_inf = set().union(*(o["sources"]["infrastructure"] for o in objects if o["tag"] == "AV"))
    keep = ~np.isin(inf["obj"], list(ego_inf)) if loop == "closed" else np.ones(len(inf["obj"]), dtype=bool)
    skipped["rsu_rows_of_the_recorded_ego"] += int((~keep).sum())
    arrays.update(_detections(inf, keep, "objects/rsu-1/", sizes["infrastructure"]))
    arrays.update(_detections(veh, veh["tag"] != "AV", "objects/icv-1/", sizes["vehicle"]))
    rsu_frames = np.unique(inf["frame"])
    missing = sorted(set(range(int(rsu_frames.min()), int(rsu_frames.max()) + 1)) - set(rsu_frames.tolist()))
    skipped["missing_rsu_frames"] += len(missing)

    # the referee's truth
    views = {"cooperative": coop, "infrastructure": inf, "vehicle": veh}
    actors = []
    for obj in objects:
        if obj["tag"] == "AV":
            continue
        tr = _truth_track(obj, views, sizes)
        if tr is None:
            skipped["objects_without_size"] += 1
            continue
        aid = obj["tag"].lower().replace("_", "-") if obj["tag"] not in ("OTHERS", "") else obj["key"]
        arrays.update(_track_arrays(f"track/{aid}/", tr["frames"], tr["x"], tr["y"], tr["yaw"], tr["speed"]))
        for view, unit in (("infrastructure", "rsu-1"), ("vehicle", "icv-1")):  # its ids in the replayed views
            if obj["sources"][view]:
                arrays[f"track/{aid}/seen_by/{unit}"] = np.array(sorted(obj["sources"][view]), dtype=np.int64)
        actors.append({"id": aid, "class": tr["cls"], "length_m": round(tr["length"], 3),
                       "width_m": round(tr["width"], 3), "track": data_name,
                       "_views": "+".join(v for v in ("cooperative", "vehicle", "infrastructure")
                                          if obj["sources"][v])})

    # the site: the observed drivable area of every scene of this intersection
    boxes, used = [], []
    for sf in site_files:
        if str(sf.cooperative["intersect_id"][0]) != intersection:
            continue
        used.append(sf.scene_id)
        for t in (sf.infrastructure, sf.vehicle, sf.cooperative):
            m = (t["type"] == "VEHICLE") & (t["tag"] != "AV")
            if not m.any():
                continue
            sub = t.subset(m)
            x, y = geo.local(sub["x"], sub["y"])
            yaw = geo.local_yaw(sub["x"], sub["y"], sub["theta"])
            sz = _sizes(sub, sub["id"])
            ln = np.array([sz[int(i)][0] for i in sub["id"]])
            w = np.array([sz[int(i)][1] for i in sub["id"]])
            ok = np.isfinite(ln) & np.isfinite(w)
            boxes.append(np.stack([x, y, yaw, ln, w], axis=1)[ok])
        if sf.scene_id == files.scene_id:  # the ego's own footprint is road too
            boxes.append(np.stack([ego["x"], ego["y"], ego["yaw"], np.full(len(ego["x"]), EGO_SIZE_M[0]),
                                   np.full(len(ego["x"]), EGO_SIZE_M[1])], axis=1))
    static: list[tuple[str, np.ndarray]] = []
    crosswalks: list[np.ndarray] = []
    signals: list[dict] = []  # [[signals]]: a recorded light whose lane's stop line the HD map has
    if hdmap is not None:
        for pts in hdmap.lanes.values():  # a lane's corridor as boxes along its centreline
            lx, ly = geo.local(pts[:, 0], pts[:, 1])
            a, b = np.stack([lx, ly], axis=1)[:-1], np.stack([lx, ly], axis=1)[1:]
            seg = np.linalg.norm(b - a, axis=1)
            ok = seg > 1e-6
            mid, d = (a + b)[ok] / 2, (b - a)[ok]
            boxes.append(np.stack([mid[:, 0], mid[:, 1], np.arctan2(d[:, 1], d[:, 0]), seg[ok] + 0.5,
                                   np.full(ok.sum(), 2 * HALF_LANE_M)], axis=1))
        lit = sorted(set(files.lights["lane_id"].tolist()) & set(hdmap.lanes)) if files.lights is not None else []
        for pts in hdmap.stoplines:  # a lane's stop line: the one its centreline ends at
            lx, ly = geo.local(pts[:, 0], pts[:, 1])
            line = np.stack([lx, ly], axis=1)
            lanes = [ln for ln in lit if np.min(np.linalg.norm(pts - hdmap.lanes[ln][-1], axis=1)) < 2 * HALF_LANE_M]
            if not lanes:
                static.append(("solid_line", line))
            for ln in lanes:  # its signal: the recorded states, each from the frame it first shows on
                m = files.lights["lane_id"] == ln
                fr = _frames(files.lights["timestamp"][m], t0)
                col = files.lights["color_1"][m]
                steps = [[round(max(0.0, float(f) / RATE_HZ), 3), str(c).lower()]
                         for j, (f, c) in enumerate(zip(fr, col)) if j == 0 or col[j - 1] != c]
                signals.append({"id": site_id_of(f"lane-{ln}"), "rsu": "rsu-1",
                                "stop_line": [[round(float(x), 3), round(float(y), 3)] for x, y in line],
                                "states": steps})
        for pts in hdmap.crosswalks:
            lx, ly = geo.local(pts[:, 0], pts[:, 1])
            crosswalks.append(np.stack([lx, ly], axis=1))
    all_boxes = np.concatenate(boxes)
    reach = max(site_radius_m, float(np.hypot(ego["x"], ego["y"]).max()) + ROUTE_EXTEND_M) + 20.0
    all_boxes = all_boxes[np.isfinite(all_boxes).all(axis=1) & (np.hypot(all_boxes[:, 0], all_boxes[:, 1]) <= reach)]
    mask, lo = drivable_mask(all_boxes)
    ref, approach, maneuver = ego_route(ego, resolution_m, mask, lo, max_extend_m=2 * site_radius_m)
    lat = route_lattice(ref, mask, lo)
    anchors, nodes = site_anchors(lat["xy"], mask, lo, resolution_m, site_radius_m)
    rid = f"{approach}-{maneuver}"
    from common.sitemap import exit_arm

    arrays["site/anchors"] = anchors
    arrays["site/route_ids"] = np.array([rid])
    for k in ("xy", "preset", "q", "s", "zone", "col_lane", "legal_lanes"):
        arrays[f"site/route/{rid}/{k}"] = lat[k]
    arrays[f"site/route/{rid}/nodes"] = nodes
    arrays[f"site/route/{rid}/exit_arm"] = np.array(exit_arm(approach, maneuver))
    arrays["site/static_types"] = np.array([k for k, _ in static], dtype="<U16")
    for i, (_, pts) in enumerate(static):
        arrays[f"site/static/{i}"] = pts
    for i, pts in enumerate(crosswalks):
        arrays[f"site/crosswalk/{i}"] = pts
    ego_on = float(on_mask(mask, lo, np.stack([ego["x"], ego["y"]], axis=1)).mean())

    # the traffic lights
    lights = []
    if files.lights is not None:
        lt = files.lights
        heads = sorted({(float(x), float(y), str(d), str(ln)) for x, y, d, ln in
                        zip(lt["x"], lt["y"], lt["direction"], lt["lane_id"])})
        hx, hy = geo.local(np.array([h[0] for h in heads]), np.array([h[1] for h in heads]))
        head_of = {h: i for i, h in enumerate(heads)}
        arrays["signals/frame"] = _frames(lt["timestamp"], t0)
        arrays["signals/head"] = np.array([head_of[(float(x), float(y), str(d), str(ln))] for x, y, d, ln in
                                           zip(lt["x"], lt["y"], lt["direction"], lt["lane_id"])])
        arrays["signals/color"] = lt["color_1"].astype("<U8")
        arrays["signals/remain_s"] = lt["remain_1"]
        arrays["signals/head_xy"] = np.stack([hx, hy], axis=1)
        arrays["signals/head_direction"] = np.array([h[2] for h in heads])
        arrays["signals/head_lane"] = np.array([h[3] for h in heads])
        for i, h in enumerate(heads):
            cols = lt["color_1"][arrays["signals/head"] == i]
            lights.append(f"{h[2]} head at [{hx[i]:.1f}, {hy[i]:.1f}] for lane {h[3]}: "
                          + " -> ".join(c for j, c in enumerate(cols) if j == 0 or cols[j - 1] != c))

    # the RSU stands at the origin (the data does not give its pose); its range covers what it reported
    rng = float(np.hypot(inf["x"], inf["y"]).max()) + 5.0
    cruise = float(np.max(ego["speed"]))
    toml = {
        "name": f"v2x-seq-tfd-{files.scene_id}",
        "duration_s": frames / RATE_HZ,
        "seed": 7,
        "site": {"id": site_id_of(intersection), "kind": "observed", "data": data_name,
                 "anchor_resolution_m": resolution_m, "origin": {"lat_deg": lat0, "lon_deg": lon0}},
        "rsus": [{"id": "rsu-1", "x_m": 0.0, "y_m": 0.0, "heading_deg": 0.0, "fov_deg": 360.0,
                  "range_m": round(min(rng, 1000.0), 1), "rate_hz": RATE_HZ, "replay": data_name}],
        "actors": actors,
        "icvs": [{"id": "icv-1", "approach": approach, "maneuver": maneuver,
                  "speed_mps": round(float(ego["speed"][0]), 3),
                  "cruise_speed_mps": round(min(cruise, 40.0), 3), "length_m": EGO_SIZE_M[0], "width_m": EGO_SIZE_M[1],
                  "track": data_name, "loop": loop, "onboard": data_name}],
        "signals": signals,
    }
    info = {"scene": files.scene_id, "split": files.split, "intersection": intersection, "t0_unix_s": t0,
            "frames": frames, "rsu_frames": len(rsu_frames), "missing_rsu_frames": missing, "anchors": len(anchors),
            "site_scenes": used, "drivable_area_m2": float(mask.sum() * SITE_CELL_M ** 2), "ego_path_on_site": ego_on,
            "skipped": dict(skipped), "lights": lights, "utm_zone": geo.utm_zone, "route": rid,
            "origin": (lat0, lon0), "placed": place is not None,
            "hdmap": hdmap is not None, "static": Counter(k for k, _ in static), "signals": len(signals)}
    return Imported(toml=toml, arrays=arrays, info=info)


# --------------------------------------------------------------------------- TOML out
def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, list):  # an array of numbers, strings and arrays of them
        return "[" + ", ".join(_value(x) for x in v) + "]"
    return json.dumps(str(v))


def to_toml(imp: Imported) -> str:
    d, info = imp.toml, imp.info
    out = io.StringIO()
    w = out.write
    w(f"# V2X-Seq-TFD scene {info['scene']} ({info['split']}), intersection {info['intersection']}, imported by "
      "`vrc import v2x-seq-tfd`.\n")
    w(f"# Scenario time 0 = Unix {info['t0_unix_s']:.1f} s; positions from UTM {info['utm_zone']} through WGS84"
      + (" (the grid moved by --place).\n" if info["placed"] else
         " as recorded: the dataset's grid is offset, the place on the globe is not the real one.\n"))
    w("# The referee's truth is the recorded perception (cooperative fused tracks and every other object\n"
      "# either view saw), not ground truth.\n"
      "# Data: DAIR-V2X-Seq (AIR, Tsinghua University), under the dataset's terms (research use).\n")
    for light in info["lights"]:
        w(f"# signal: {light}\n")
    for k in ("name", "duration_s", "seed"):
        w(f"{k} = {_value(d[k])}\n")
    w("\n[site]\n")
    for k, v in d["site"].items():
        if k != "origin":
            w(f"{k} = {_value(v)}\n")
    w("\n[site.origin]\n")
    for k, v in d["site"]["origin"].items():
        w(f"{k} = {_value(v)}\n")
    for table in ("rsus", "actors", "icvs", "signals"):
        for item in d[table]:
            w(f"\n[[{table}]]\n")
            for k, v in item.items():
                if k.startswith("_"):
                    continue
                w(f"{k} = {_value(v)}" + (f"  # seen by: {item['_views']}\n" if k == "id" and "_views" in item
                                          else "\n"))
    return out.getvalue()


# --------------------------------------------------------------------------- files (I/O)
def _part_root(root: Path) -> Path:
    if (root / PART).is_dir():
        return root / PART
    if root.name == PART or (root / VIEW_DIRS["cooperative"]).is_dir():
        return root
    raise ConfigError(f"{root}: not a V2X-Seq-TFD folder (no {PART}/ or {VIEW_DIRS['cooperative']}/ in it)",
                      field="DIR")


def _read_text(path: Path, name: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{name}: missing (the scene has no such view)", field=name, reason="missing_field") from None
    except UnicodeDecodeError as exc:
        raise _bad(name, None, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{name}: cannot read: {exc.strerror}", field=name) from exc


def scene_split(part: Path, scene_id: str) -> str:
    coop = part / VIEW_DIRS["cooperative"]
    splits = sorted(p.name for p in coop.iterdir() if (p / "data" / f"{scene_id}.csv").is_file()) \
        if coop.is_dir() else []
    if not splits:
        raise ConfigError(f"scene {scene_id!r}: no {VIEW_DIRS['cooperative']}/<split>/data/{scene_id}.csv",
                          field="--scene")
    return splits[0]


def read_scene(root: Path, scene_id: str) -> SceneFiles:
    """Read and parse the four files of one scene (the traffic lights may be absent)."""
    if not re.fullmatch(r"[A-Za-z0-9_.-]{1,64}", scene_id):
        raise ConfigError(f"--scene: {scene_id!r} is not a scene id", field="--scene")
    part = _part_root(Path(root))
    split = scene_split(part, scene_id)
    tables = {}
    for view, d in VIEW_DIRS.items():
        name = f"{d}/{split}/data/{scene_id}.csv"
        tables[view] = parse_table(_read_text(part / name, name), name, view)
    lname = f"{LIGHT_DIR}/{split}/{scene_id}.csv"
    lights = parse_table(_read_text(part / lname, lname), lname, "light") if (part / lname).is_file() else None
    return SceneFiles(scene_id, split, tables["cooperative"], tables["infrastructure"], tables["vehicle"], lights)


def _first_intersection(path: Path) -> str | None:
    try:
        with open(path, encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
            row = fh.readline().strip().split(",")
        return row[header.index("intersect_id")] if len(row) == len(header) else None
    except (OSError, ValueError, UnicodeDecodeError):
        return None


def site_scene_ids(root: Path, scene_id: str, intersection: str, limit: int) -> list[str]:
    """The scenes under ``root`` recorded at the same intersection (the scene itself
    first, then the others in id order, at most ``limit``)."""
    part = _part_root(Path(root))
    out = [scene_id]
    for p in sorted((part / VIEW_DIRS["cooperative"]).glob("*/data/*.csv")):
        if len(out) >= limit:
            break
        if p.stem not in out and _first_intersection(p) == intersection:
            out.append(p.stem)
    return out


def read_hdmap(path: Path, name: str) -> HdMap:
    return parse_hdmap(_read_text(path, name), name)


def import_scene(root, scene_id: str, out_toml, *, loop: str = "open", utm_zone: str = "50N",
                 max_site_scenes: int = 50, site_radius_m: float = 80.0, hdmap=None,
                 place: tuple[float, float] | None = None) -> ImportReport:
    """Import scene ``scene_id`` of the V2X-Seq-TFD folder ``root``: writes the
    scenario ``out_toml`` and its data file (same name, ``.npz``) beside it. ``hdmap``:
    an HD map JSON to read; None reads ``maps/hdmap<intersection>.json`` of the dataset
    when it is there (and works without one when it is not). ``place``: (lat, lon) to put
    the intersection's centre at (the grid moved there); None keeps the recorded grid."""
    out_toml = Path(out_toml)
    if out_toml.suffix != ".toml":
        raise ConfigError(f"-o: expected a .toml file name, got {str(out_toml)!r}", field="-o")
    # a map named on the command line is read first: a bad one is its error before the CSV files are read
    hd = read_hdmap(Path(hdmap), Path(hdmap).name) if hdmap is not None else None
    files = read_scene(Path(root), scene_id)
    inter = str(files.cooperative["intersect_id"][0])
    site_files = [files]
    for sid in site_scene_ids(Path(root), scene_id, inter, max_site_scenes)[1:]:
        try:
            site_files.append(read_scene(Path(root), sid))
        except ConfigError:
            files.cooperative.skipped["unreadable_site_scenes"] += 1  # another scene: its footprints are left out
    if hdmap is None:
        for base in (Path(root), _part_root(Path(root)).parent):
            cand = base / "maps" / f"hdmap{inter}.json"
            if cand.is_file():
                hdmap = cand
                hd = read_hdmap(cand, cand.name)
                break
    data_path = out_toml.with_suffix(".npz")
    imp = build_scene(files, site_files, loop=loop, utm_zone=utm_zone, site_radius_m=site_radius_m,
                      data_name=data_path.name, hdmap=hd, place=place)
    try:
        out_toml.parent.mkdir(parents=True, exist_ok=True)
        with open(data_path, "wb") as fh:
            np.savez_compressed(fh, **imp.arrays)
        out_toml.write_text(to_toml(imp), encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"-o {out_toml}: cannot write: {exc.strerror}", field="-o") from exc
    i = imp.info
    return ImportReport(scenario=out_toml, data=data_path, scene_id=scene_id, intersection=i["intersection"],
                        frames=i["frames"], rsu_frames=i["rsu_frames"], missing_rsu_frames=i["missing_rsu_frames"],
                        actors=len(imp.toml["actors"]), anchors=i["anchors"], site_scenes=i["site_scenes"],
                        drivable_area_m2=i["drivable_area_m2"], ego_path_on_site=i["ego_path_on_site"],
                        skipped=i["skipped"], loop=loop, hdmap=str(hdmap) if hdmap is not None else "",
                        static=dict(i["static"]), origin=i["origin"], placed=i["placed"], signals=i["signals"])
