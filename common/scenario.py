"""Scenario files (TOML) and their playback: the ground truth at any time t.

A scenario names the site (builder parameters and geo origin), the roadside units,
the scripted actors (class, size, where they drive and a time-based speed profile),
the ICVs (start, intention, initial speed), the duration, and optional ``[cloud]`` /
``[vehicle]`` configuration tables. ``load_scenario`` validates every field and raises
:class:`ConfigError` naming the one that is wrong. See ``common/scenarios/`` for the
built-in ones and docs/scenarios.md, "Scenario format", for every key.
"""

from __future__ import annotations

import bisect
import math
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from common.config import Spec, check, check_keys, fail, is_number, show
from common.errors import ConfigError
from common.geo import heading_to_yaw
from common.geometry import Polyline
from common.messages import APPROACHES, MANEUVERS, OBJECT_CLASSES
from common.sitecache import load_site
from common.sitemap import Site, SiteParams, arm_point

BUILTIN = ("occluded-pedestrian", "occluded-pedestrian-safe-speed", "sumo-crossing", "sumo-crossing-safe-speed",
           "sumo-arterial", "corridor")


@dataclass(frozen=True)
class RsuSpec:
    id: str
    x_m: float
    y_m: float
    heading_deg: float
    range_m: float = 60.0
    fov_deg: float = 120.0
    noise_sd_m: float = 0.10
    miss_prob: float = 0.02
    rate_hz: float = 10.0
    replay: Any = None  # common.replay.Detections: the unit sends these instead of sensing


@dataclass(frozen=True)
class ActorState:
    """Truth of one actor: position [m], yaw [rad], speed [m/s], size [m]."""

    id: str
    cls: str
    x: float
    y: float
    yaw: float
    speed: float
    length: float
    width: float


@dataclass(frozen=True)
class SpeedProfile:
    """Piecewise-linear speed over time: points (t_s, v_mps), held beyond the ends."""

    t: tuple[float, ...]
    v: tuple[float, ...]

    def speed(self, t: float) -> float:
        return float(np.interp(t, self.t, self.v))

    @cached_property
    def _table(self) -> tuple[list, list, list]:
        """The knots from 0 on, the speed at each and the distance up to each: the trapezoids
        summed one after another from 0, as ``distance`` sums them, so the same floats."""
        ts = [0.0] + [x for x in self.t if x > 0.0]
        vs = [self.speed(x) for x in ts]
        cum = [0]
        for i in range(len(ts) - 1):
            cum.append(cum[-1] + (ts[i + 1] - ts[i]) * (vs[i] + vs[i + 1]) / 2)
        return ts, vs, cum

    def distance(self, t: float) -> float:
        """Distance travelled from 0 to t [m] (exact integral of the profile)."""
        if t <= 0:
            return 0.0
        ts, vs, cum = self._table
        k = bisect.bisect_left(ts, t, 1) - 1  # the last knot before t (the times increase)
        return float(cum[k] + (t - ts[k]) * (vs[k] + self.speed(t)) / 2)


@dataclass(frozen=True)
class ActorSpec:
    id: str
    cls: str
    length_m: float
    width_m: float
    path: Polyline
    start_s_m: float
    profile: SpeedProfile
    fixed_yaw: float | None = None  # for a single-point path

    @cached_property
    def _last(self) -> dict:
        # state_at(): the last instant asked for and its state (a pure function of t; the
        # vehicle, the referee and the roadside units ask for the same instants in turn)
        return {}

    def state_at(self, t: float) -> ActorState:
        if self._last.get("t") == t:
            return self._last["state"]
        state = self._state_at(t)
        self._last.update(t=t, state=state)
        return state

    def _state_at(self, t: float) -> ActorState:
        s = self.start_s_m + self.profile.distance(t)
        p = self.path.point_at(s)
        moving = s < self.path.length - 1e-9
        yaw = self.fixed_yaw if self.fixed_yaw is not None else self.path.yaw_at(s)
        v = self.profile.speed(t) if moving and self.path.length > 0 else 0.0
        return ActorState(self.id, self.cls, float(p[0]), float(p[1]), yaw, v, self.length_m, self.width_m)


@dataclass(frozen=True)
class IcvSpec:
    id: str
    approach: str
    maneuver: str
    lane: int
    start_distance_m: float
    speed_mps: float
    cruise_speed_mps: float
    length_m: float = 4.5
    width_m: float = 1.8
    track: Any = None  # common.replay.Track: the recorded trajectory (its start is the ICV's)
    loop: str = "closed"  # "open": stays on ``track``; "closed": drives on its own and the cloud's paths
    onboard: Any = None  # common.replay.Detections: its onboard sensor reports these instead of sensing
    sites: tuple = ()  # a corridor: the ids of the sites it drives through, in order


@dataclass(frozen=True)
class SignalSpec:
    """A traffic signal: the stop line it guards (K, 2) [m], the roadside unit that sends
    its state, and its states over time: state ``states[i]`` from ``t[i]`` scenario seconds
    on (the first one before ``t[0]``)."""

    id: str
    rsu: str
    stop_line: np.ndarray
    t: tuple[float, ...]
    states: tuple[str, ...]

    def state_at(self, t: float) -> tuple[str, float]:
        """(state, seconds it lasts on; -1 when it is the last one) at scenario time ``t``."""
        i = max(0, bisect.bisect_right(self.t, t) - 1)
        return self.states[i], (self.t[i + 1] - t if i + 1 < len(self.t) else -1.0)


class TruthNotYours(RuntimeError):
    """An agent that does not own the truth read the scenario's actors."""


class HiddenActors:
    """The actors of a scenario handed to an agent that does not own the truth: any use
    (iterating, indexing, its length, its truth) raises :class:`TruthNotYours`."""

    def __init__(self, role: str):
        self.role = role

    def _refuse(self, *_args):
        raise TruthNotYours(f"the scenario's actors are the world's: a {self.role} senses the world's truth "
                            f"(vrc/<site>/world/truth) and does not read them")

    __iter__ = __len__ = __getitem__ = __bool__ = __contains__ = _refuse

    def __repr__(self) -> str:
        return f"HiddenActors({self.role!r})"


@dataclass
class Scenario:
    name: str
    duration_s: float
    seed: int
    site_params: SiteParams
    rsus: list[RsuSpec]
    actors: list[ActorSpec]
    icvs: list[IcvSpec]
    cloud: dict[str, Any] = field(default_factory=dict)
    vehicle: dict[str, Any] = field(default_factory=dict)
    links: dict[str, Any] = field(default_factory=dict)  # "snd->rcv" -> common.link.LinkSpec
    signals: list[SignalSpec] = field(default_factory=list)  # traffic signals, each sent by a roadside unit
    source: str = ""
    data_files: list[str] = field(default_factory=list)  # sidecar files it reads (relative to the TOML)
    world: Any = None  # common.world.SumoWorld for world = "sumo" (SUMO moves the actors); None: scripted
    sites: list = field(default_factory=list)  # a corridor ([[sites]]): one single-site Scenario per site
    _site: Site | None = None

    @property
    def site(self) -> Site:
        if self._site is None:
            self._site = load_site(self.site_params)
        return self._site

    @property
    def site_id(self) -> str:
        return self.site_params.site_id

    def part(self, agent_id: str) -> Scenario:
        """The single-site scenario an agent of a corridor runs on: the site of that id (its
        cloud) or the site whose roadside unit it is; the scenario itself when it has one site."""
        for s in self.sites:
            if s.site_id == agent_id or any(r.id == agent_id for r in s.rsus):
                return s
        return self

    def truth(self, t: float) -> list[ActorState]:
        """Every scripted actor's state at scenario time t [s]."""
        return [a.state_at(t) for a in self.actors]

    def without_truth(self, role: str) -> Scenario:
        """The scenario as an agent of ``role`` that does not own the truth gets it (a roadside
        unit, the cloud, a vehicle): its actors, and every site's, are not in it (reading them
        raises :class:`TruthNotYours`). The truth has one owner: the world plays it (the
        referee, which judges against it, reads it too); the others sense what the world
        publishes."""
        import dataclasses

        return dataclasses.replace(self, actors=HiddenActors(role),
                                   sites=[p.without_truth(role) for p in self.sites])

    def icv(self, icv_id: str) -> IcvSpec:
        for v in self.icvs:
            if v.id == icv_id:
                return v
        raise ConfigError(f"scenario {self.name!r} has no ICV {icv_id!r} (has: {', '.join(v.id for v in self.icvs)})")

    def rsu(self, rsu_id: str) -> RsuSpec:
        for r in self.rsus:
            if r.id == rsu_id:
                return r
        raise ConfigError(f"scenario {self.name!r} has no roadside unit {rsu_id!r} "
                          f"(has: {', '.join(r.id for r in self.rsus)})")

    def icv_start(self, icv: IcvSpec) -> tuple[float, float, float]:
        """(x, y, yaw) of an ICV's start: its lane centre, ``start_distance_m`` before the box
        (or the first pose of its recorded ``track``)."""
        if icv.track is not None:
            x, y, yaw, _ = icv.track.pose(0.0)
            return x, y, yaw
        d = self.site_params.box_half_m + icv.start_distance_m
        lat = (icv.lane + 0.5) * self.site_params.lane_width_m
        p = arm_point(icv.approach, d, lat)
        from common.sitemap import ARM_DIRS

        u = ARM_DIRS[icv.approach]
        return float(p[0]), float(p[1]), math.atan2(-u[1], -u[0])


# --------------------------------------------------------------------------- loading
def resolve(name_or_path: str) -> Path:
    """A built-in scenario name or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ConfigError(f"scenario file {name_or_path!r} does not exist")
        return p
    if name_or_path in BUILTIN:
        # the package's folder as importlib.resources would give it (its import, with tempfile's and
        # shutil's, is 10-20 ms of every agent's start)
        return Path(__file__).with_name("scenarios") / f"{name_or_path}.toml"
    raise ConfigError(f"unknown scenario {name_or_path!r}: not a file and not a built-in ({', '.join(BUILTIN)})")


def load_scenario(name_or_path: str) -> Scenario:
    path = resolve(name_or_path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"scenario {path.name}: invalid TOML: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"scenario {path}: cannot read: {exc.strerror}") from exc
    sc = parse_scenario(data, where=path.name, base=path.parent)
    sc.source = str(path)
    return sc


def data_file_refs(data: dict) -> list[tuple[dict, str]]:
    """Where a scenario table names a data file: (the table, its key) for each one given
    (``site.data``, ``site.net``, ``site.plain``, ``sumo.routes``, ``rsus[].replay``,
    ``actors[].track``, ``icvs[].track``, ``icvs[].onboard``, ``signals[].data``)."""
    out: list[tuple[dict, str]] = []
    for table, names in (("site", ("data", "net", "plain")), ("sumo", ("routes",))):
        t = data.get(table)
        if isinstance(t, dict):
            out += [(t, k) for k in names if isinstance(t.get(k), str)]
    for table, names in (("rsus", ("replay",)), ("actors", ("track",)), ("icvs", ("track", "onboard")),
                         ("signals", ("data",))):
        items = data.get(table)
        if isinstance(items, list):
            out += [(it, k) for it in items if isinstance(it, dict) for k in names if isinstance(it.get(k), str)]
    return out


def with_absolute_data_files(data: dict, base: Path) -> dict:
    """A copy of a scenario table whose data file names are absolute, resolved against
    ``base`` (the folder of its file): it then parses without one
    (``parse_scenario(table)``), as the safety experiment parses its variants."""
    import copy

    out = copy.deepcopy(data)
    for table, key in data_file_refs(out):
        if not Path(table[key]).is_absolute():
            table[key] = str((Path(base) / table[key]).resolve())
    return out


_KINDS = {str: "str", int: "int", float: "float", bool: "bool", dict: "table", list: "list"}


class _Table:
    """One TOML table whose keys are checked with :func:`common.config.check`, each named
    ``<where>.<key>`` in an error."""

    def __init__(self, data: Any, where: str):
        if not isinstance(data, dict):
            fail(where, "a table", data, reason="wrong_type")
        self.data, self.where, self.used = data, where, set()

    def get(self, key: str, spec: Spec | type, default: Any = ..., **bounds: Any) -> Any:
        """The value of ``key`` checked against ``spec`` (or a Spec of that Python type and
        ``bounds``: lo, hi, choices, unit); ``default`` when absent, else it is required."""
        self.used.add(key)
        if isinstance(spec, type):
            spec = Spec(_KINDS[spec], **bounds)
        if key not in self.data:
            if default is ...:
                fail(f"{self.where}.{key}", spec, reason="missing_field", got="nothing (missing)")
            return default
        return check(f"{self.where}.{key}", spec, self.data[key])

    def done(self, *also: str) -> None:
        """Every key was read (``also``: the optional keys it may hold besides)."""
        check_keys(self.where, self.data, self.used | set(also))


_POINTS = "a list of [x, y] pairs of finite numbers"


def _points(v: Any, where: str) -> np.ndarray:
    try:
        arr = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: expected {_POINTS}, got {show(v)}", field=where, reason="wrong_type") from exc
    if arr.ndim != 2 or arr.shape[1] != 2 or len(arr) < 1 or not np.isfinite(arr).all():
        fail(where, _POINTS, v, reason="wrong_type")
    return arr


def parse_scenario(data: dict, where: str = "scenario", base: Path | None = None) -> Scenario:
    """The scenario of a parsed TOML table; ``base`` is the folder that data files the
    scenario names (``replay``, ``track``, ``onboard``, ``site.data``) are relative to."""
    if isinstance(data, dict) and "sites" in data:
        return _parse_corridor(data, where, base)
    top = _Table(data, where)
    from common import replay
    from common.keys import check_id

    data_files: list[str] = []

    def sidecar(t: _Table, key: str) -> dict:
        name = t.get(key, str)
        if base is None and not Path(name).is_absolute():
            fail(f"{t.where}.{key}", "a scenario loaded from a file (data files are relative to it)", name)
        if name not in data_files:
            data_files.append(name)
        try:
            return replay.load_sidecar(Path(name) if base is None else base / name)
        except ConfigError as exc:
            raise ConfigError(f"{t.where}.{key}: {exc}", field=f"{t.where}.{key}", reason=exc.reason) from exc

    name = top.get("name", str)
    duration = top.get("duration_s", float, lo=0.1, hi=86400.0, unit="s")
    seed = top.get("seed", int, 0, lo=0)
    st = _Table(top.get("site", dict), f"{where}.site")
    origin = _Table(st.get("origin", dict), f"{where}.site.origin")
    site_kw = dict(
        site_id=check_id(st.get("id", str), f"{where}.site.id"),
        origin_lat_deg=origin.get("lat_deg", float, lo=-85.0, hi=85.0, unit="deg"),
        origin_lon_deg=origin.get("lon_deg", float, lo=-180.0, hi=180.0, unit="deg"),
        lanes_per_approach=st.get("lanes_per_approach", int, 2),
        lane_width_m=st.get("lane_width_m", float, 3.5),
        arm_length_m=st.get("arm_length_m", float, 60.0),
        setback_m=st.get("setback_m", float, 6.0),
        crosswalk_width_m=st.get("crosswalk_width_m", float, 4.0),
        solid_before_stop_m=st.get("solid_before_stop_m", float, 20.0),
        lane_divider=st.get("lane_divider", str, "dashed"),
        resolution_m=st.get("anchor_resolution_m", float, 1.9),
    )
    net = st.get("net", str, None)  # a SUMO road network (common.sitenet), relative to the scenario file
    plain = st.get("plain", str, None)  # or plain XML that netconvert makes one of (built into the site cache)
    if plain is not None:
        from common.sitenet import scenario_plain_net

        if net is not None:
            fail(f"{where}.site.plain", "absent when site.net is given", plain)
        net, plain_files = scenario_plain_net(plain, base, f"{where}.site.plain")
        data_files.extend(x for x in plain_files if x not in data_files)
    site_kind = st.get("kind", str, "parametric", choices=("parametric", "observed"))
    site_data = sidecar(st, "data") if site_kind == "observed" else None
    try:
        params = SiteParams(**site_kw)  # its own checks name site.<field>
    except ConfigError as exc:
        path = f"{where}.{exc.field}" if exc.field else where
        raise ConfigError(f"{where}.{exc}" if exc.field else f"{where}: {exc}", field=path, reason=exc.reason) from exc
    origin.done()
    st.done()
    site_cache: list[Site] = []
    if site_data is not None:
        site_cache.append(replay.observed_site(params, site_data, f"{where}.site.data"))
    if net is not None:
        from common.sitenet import scenario_net_site

        if site_cache:
            fail(f"{where}.site.net", "absent for an observed site", net)
        site_cache.append(scenario_net_site(net, base, params, st.data, f"{where}.site"))
        params = site_cache[0].params
        if not Path(net).is_absolute():
            data_files.append(net)  # a copy of the scenario (vrc launch's run folder) takes it along

    rsus = []
    for i, raw in enumerate(top.get("rsus", list, [])):
        t = _Table(raw, f"{where}.rsus[{i}]")
        rsus.append(RsuSpec(
            id=check_id(t.get("id", str), f"{t.where}.id"),
            x_m=t.get("x_m", float), y_m=t.get("y_m", float),
            heading_deg=t.get("heading_deg", float, lo=0.0, hi=360.0, unit="deg"),
            range_m=t.get("range_m", float, 60.0, lo=1.0, hi=1000.0, unit="m"),
            fov_deg=t.get("fov_deg", float, 120.0, lo=1.0, hi=360.0, unit="deg"),
            noise_sd_m=t.get("noise_sd_m", float, 0.1, lo=0.0, hi=10.0, unit="m"),
            miss_prob=t.get("miss_prob", float, 0.02, lo=0.0, hi=1.0),
            rate_hz=t.get("rate_hz", float, 10.0, lo=0.1, hi=100.0, unit="Hz"),
            replay=replay.detections_from(sidecar(t, "replay"), t.data["id"], f"{t.where}.replay")
            if "replay" in t.data else None,
        ))
        t.done()

    def site() -> Site:
        if not site_cache:
            site_cache.append(load_site(params))
        return site_cache[0]

    actors = []
    retimed: list[tuple] = []  # recorded actors retimed: (id, their data file, rate, offset)
    for i, raw in enumerate(top.get("actors", list, [])):
        t = _Table(raw, f"{where}.actors[{i}]")
        aid = check_id(t.get("id", str), f"{t.where}.id")
        cls = t.get("class", str, choices=OBJECT_CLASSES)
        fixed_yaw = None
        given = [k for k in ("pose", "path", "route", "track") if k in t.data]
        if len(given) != 1:
            fail(t.where, "one of pose, path or route (or a recorded track)",
                 reason="missing_field" if not given else "out_of_range", got=" and ".join(given) or "none")
        if "track" in t.data:
            recorded = sidecar(t, "track")
            trk = replay.track_from(recorded, aid, f"{t.where}.track")
            actors.append(replay.TrackActor(aid, cls, t.get("length_m", float, lo=0.1, hi=50.0, unit="m"),
                                            t.get("width_m", float, lo=0.1, hi=10.0, unit="m"), trk,
                                            rate=t.get("track_rate", float, 1.0, lo=0.01, hi=100.0),
                                            offset_s=t.get("track_offset_s", float, 0.0, unit="s")))
            if (actors[-1].rate, actors[-1].offset_s) != (1.0, 0.0):
                retimed.append((aid, recorded, actors[-1].rate, actors[-1].offset_s))
            t.done()
            continue
        if "pose" in t.data:
            pose = t.get("pose", list)
            if len(pose) != 3 or not all(is_number(v) for v in pose):
                fail(f"{t.where}.pose", "[x_m, y_m, heading_deg] numbers", pose, reason="wrong_type")
            path = Polyline([pose[:2]])
            fixed_yaw = heading_to_yaw(float(pose[2]))
        elif "path" in t.data:
            path = Polyline(_points(t.get("path", list), f"{t.where}.path"))
        else:
            routes = site().routes
            rid = t.get("route", Spec("str", choices=tuple(sorted(routes))))
            r = routes[rid]
            lane = t.get("lane", int, r.legal_lanes[0], lo=0, hi=params.lanes_per_approach - 1)
            path = Polyline(r.centreline(r.lane_centre_col(lane)))
        if isinstance(t.data.get("speed"), list):
            pts = _points(t.get("speed", list), f"{t.where}.speed")
            if np.any(np.diff(pts[:, 0]) <= 0) or np.any(pts[:, 1] < 0):
                fail(f"{t.where}.speed", "[t_s, v_mps] pairs whose times increase and speeds are >= 0",
                     t.data["speed"])
            prof = SpeedProfile(tuple(pts[:, 0]), tuple(pts[:, 1]))
        else:
            speed = t.get("speed", float, 0.0, lo=0.0, hi=100.0, unit="m/s")
            prof = SpeedProfile((0.0,), (speed,))
        actors.append(ActorSpec(
            id=aid, cls=cls,
            length_m=t.get("length_m", float, lo=0.1, hi=50.0, unit="m"),
            width_m=t.get("width_m", float, lo=0.1, hi=10.0, unit="m"),
            path=path, start_s_m=t.get("start_s_m", float, 0.0, lo=0.0, unit="m"), profile=prof, fixed_yaw=fixed_yaw,
        ))
        t.done("speed")

    icvs = []
    for i, raw in enumerate(top.get("icvs", list, [])):
        t = _Table(raw, f"{where}.icvs[{i}]")
        vid = check_id(t.get("id", str), f"{t.where}.id")
        trk = replay.track_from(sidecar(t, "track"), vid, f"{t.where}.track") if "track" in t.data else None
        loop = t.get("loop", str, "closed", choices=("open", "closed"))
        if loop == "open" and trk is None:
            fail(f"{t.where}.loop", '"closed" for an ICV without a recorded track', loop)
        icvs.append(IcvSpec(
            id=vid,
            approach=t.get("approach", str, choices=APPROACHES),
            maneuver=t.get("maneuver", str, choices=MANEUVERS),
            lane=t.get("lane", int, 0, lo=0, hi=params.lanes_per_approach - 1),
            start_distance_m=t.get("start_distance_m", float, 30.0, lo=0.0, hi=params.arm_length_m, unit="m"),
            speed_mps=t.get("speed_mps", float, 8.0, lo=0.0, hi=40.0, unit="m/s"),
            cruise_speed_mps=t.get("cruise_speed_mps", float, 8.0, lo=0.0, hi=40.0, unit="m/s"),
            length_m=t.get("length_m", float, 4.5, lo=1.0, hi=20.0, unit="m"),
            width_m=t.get("width_m", float, 1.8, lo=0.5, hi=4.0, unit="m"),
            track=trk, loop=loop,
            onboard=replay.detections_from(sidecar(t, "onboard"), vid, f"{t.where}.onboard")
            if "onboard" in t.data else None,
        ))
        t.done()
    import dataclasses

    for aid, recorded, rate, offset in retimed:  # the replayed views that saw the actor show it retimed too
        for units in (rsus, icvs):
            for i, u in enumerate(units):
                det = u.replay if units is rsus else u.onboard
                ids = recorded.get(f"track/{aid}/seen_by/{u.id}")
                if det is None or ids is None:
                    continue
                det = det.retimed(ids, rate, offset, int(duration * det.rate_hz) + 1)
                units[i] = dataclasses.replace(u, **{"replay" if units is rsus else "onboard": det})
    signals = []
    for i, raw in enumerate(top.get("signals", list, [])):
        t = _Table(raw, f"{where}.signals[{i}]")
        sid = check_id(t.get("id", str), f"{t.where}.id")
        rsu_id = t.get("rsu", Spec("str", choices=tuple(r.id for r in rsus) or ("(a roadside unit)",)),
                       rsus[0].id if rsus else ...)
        line = _points(t.get("stop_line", list), f"{t.where}.stop_line")
        if len(line) < 2:
            fail(f"{t.where}.stop_line", "at least 2 points", t.data["stop_line"])
        if "data" in t.data:  # recorded: signal/<id>/t and signal/<id>/state in the data file
            d = sidecar(t, "data")
            ts = replay.signal_states_from(d, sid, f"{t.where}.data")
        else:
            steps = t.get("states", list)
            if not steps or not all(isinstance(x, list) and len(x) == 2 and is_number(x[0]) for x in steps):
                fail(f"{t.where}.states", '[[t_s, "red" | "yellow" | "green" | "unknown"], ...]', steps)
            ts = ([float(x[0]) for x in steps], [x[1] for x in steps])
        from common.messages import SIGNAL_STATES

        if any(b <= a for a, b in zip(ts[0], ts[0][1:])) or any(x not in SIGNAL_STATES for x in ts[1]):
            fail(f"{t.where}.states", f"times that increase and states of {', '.join(SIGNAL_STATES)}",
                 list(zip(*ts)))
        signals.append(SignalSpec(sid, rsu_id, line, tuple(ts[0]), tuple(str(x) for x in ts[1])))
        t.done()
    ids = [x.id for x in rsus] + [x.id for x in actors] + [x.id for x in icvs]
    dup = {x for x in ids if ids.count(x) > 1}
    if dup:
        fail(f"{where}", "unique ids", got=f"duplicate id(s) {', '.join(sorted(dup))}")
    cloud = top.get("cloud", dict, {})
    vehicle = top.get("vehicle", dict, {})
    links = _links(top.get("links", dict, {}), f"{where}.links")
    world = None
    if top.get("world", str, "script", choices=("script", "sumo")) == "sumo":
        from common.world import parse_sumo

        if net is None:
            fail(f"{where}.site", 'a net or plain for world = "sumo"', got="neither net nor plain")
        net_path = Path(net) if base is None or Path(net).is_absolute() else base / net
        world = parse_sumo(top.get("sumo", dict, {}), f"{where}.sumo", net_path, seed, duration, base, data_files)
    top.done()
    return Scenario(name=name, duration_s=duration, seed=seed, signals=signals, site_params=params, rsus=rsus,
                    actors=actors,
                    icvs=icvs, cloud=dict(cloud), vehicle=dict(vehicle), links=links, data_files=data_files,
                    world=world, _site=site_cache[0] if site_cache else None)  # built once, for the actors' routes


_SHARED = ("name", "duration_s", "seed", "cloud", "vehicle", "links")  # a corridor's keys every site takes


def _parse_corridor(data: dict, where: str, base: Path | None) -> Scenario:
    """A corridor: ``[[sites]]``, each a ``[site]`` table of its own (``id``, ``origin``, the
    builder's keys) with its ``rsus`` and ``actors`` (in its frame; the corridor's actors are
    all of them in the first site's frame); its ``[[icvs]]`` drive through the sites their ``sites``
    list (every site, in order, by default). Each site is parsed as a single-site scenario
    of its own (the shared keys, its site and units, the ICVs that pass it: an ICV enters a
    site after its first at the end of its approach arm); the corridor's own fields are
    its first site's, with every unit and every ICV (as it starts, in its first site)."""
    import dataclasses

    from common.geo import LocalFrame
    from common.keys import check_id

    top = _Table(data, where)
    for k in _SHARED:
        top.used.add(k)
    raw_sites = top.get("sites", list)
    if not raw_sites or len(raw_sites) > 64:
        fail(f"{where}.sites", "a list of 1 to 64 site tables", raw_sites)
    ids = []
    for i, raw in enumerate(raw_sites):
        if not isinstance(raw, dict):
            fail(f"{where}.sites[{i}]", "a table", raw, reason="wrong_type")
        ids.append(check_id(raw.get("id"), f"{where}.sites[{i}].id"))
        if ids.count(ids[-1]) > 1:
            fail(f"{where}.sites[{i}].id", "unique site ids", got=f"duplicate id {ids[-1]}")
    raw_icvs = top.get("icvs", list, [])
    routes = []
    for i, raw in enumerate(raw_icvs):
        if not isinstance(raw, dict):
            fail(f"{where}.icvs[{i}]", "a table", raw, reason="wrong_type")
        seq = raw.get("sites", ids)
        if not isinstance(seq, list) or not seq or len(set(map(str, seq))) != len(seq) \
                or any(s not in ids for s in seq):
            fail(f"{where}.icvs[{i}].sites", f"a list of distinct site ids of {', '.join(ids)}", seq)
        routes.append(tuple(seq))
    shared = {k: data[k] for k in _SHARED if k in data}
    parts = []
    for i, (sid, raw) in enumerate(zip(ids, raw_sites)):
        site_t = {k: v for k, v in raw.items() if k not in ("rsus", "actors")}
        icvs = []
        for icv, seq in zip(raw_icvs, routes):
            if sid in seq:
                x = {k: v for k, v in icv.items() if k != "sites"}
                if seq[0] != sid:  # it enters at the end of its approach arm
                    arm = site_t.get("arm_length_m", 60.0)
                    x["start_distance_m"] = float(arm) if is_number(arm) else 0.0  # (a wrong arm fails below)
                icvs.append(x)
        parts.append(parse_scenario({**shared, "site": site_t, "rsus": raw.get("rsus", []), "icvs": icvs,
                                     "actors": raw.get("actors", [])}, where=f"{where}.sites[{i}]", base=base))
    top.done()
    every = ids + [x.id for p in parts for x in (*p.rsus, *p.actors)] + [v.get("id") for v in raw_icvs]
    dup = {x for x in every if every.count(x) > 1}
    if dup:
        fail(where, "unique ids (sites, roadside units, ICVs)", got=f"duplicate id(s) {', '.join(sorted(dup))}")
    by_id = dict(zip(ids, parts))
    icvs = [dataclasses.replace(by_id[seq[0]].icv(v["id"]), sites=seq) for v, seq in zip(raw_icvs, routes)]
    for p in parts:
        p.icvs = [dataclasses.replace(v, sites=seq) for v in p.icvs
                  for raw, seq in zip(raw_icvs, routes) if raw["id"] == v.id]
    first = parts[0]
    actors = []  # each site's scripted actors, in the first site's frame (the referee's)
    ref = LocalFrame(first.site_params.origin_lat_deg, first.site_params.origin_lon_deg)
    for i, p in enumerate(parts):
        frame = LocalFrame(p.site_params.origin_lat_deg, p.site_params.origin_lon_deg)
        for a in p.actors:
            if not isinstance(a, ActorSpec):
                fail(f"{where}.sites[{i}].actors", "scripted actors (pose, path or route)", a.id)
            xy = a.path.xy
            x, y = ref.to_local(*frame.to_wgs84(xy[:, 0], xy[:, 1]))
            actors.append(dataclasses.replace(a, path=Polyline(np.column_stack([x, y]))))
    return Scenario(name=first.name, duration_s=first.duration_s, seed=first.seed, site_params=first.site_params,
                    rsus=[r for p in parts for r in p.rsus], actors=actors, icvs=icvs, cloud=first.cloud,
                    vehicle=first.vehicle, links=first.links,
                    data_files=sorted({f for p in parts for f in p.data_files}), sites=parts, _site=first._site)


def _links(table: dict, where: str) -> dict:
    """``[links]``: "SENDER->RECEIVER" = "delay=... loss=... outage=..." (common.link syntax)."""
    from common.link import parse_link_spec

    out = {}
    for name, text in table.items():
        snd, arrow, rcv = str(name).partition("->")
        if not arrow or not snd or not rcv:
            fail(where, 'keys SENDER->RECEIVER, e.g. "veh->cloud"', name, reason="wrong_type")
        if not isinstance(text, str):
            fail(f"{where}.{name}", 'a link spec string like "delay=100ms loss=0.01"', text, reason="wrong_type")
        try:
            out[name] = parse_link_spec(text)
        except ConfigError as exc:
            raise ConfigError(f"{where}.{name}: {exc}", field=f"{where}.{name}", reason=exc.reason) from exc
    return out
