"""A scenario's world: who moves the actors that are not ICVs.

``world = "script"`` (the default): the scenario's ``[[actors]]`` follow their scripted
paths and speed profiles (:meth:`common.scenario.Scenario.truth`). ``world = "sumo"``:
Eclipse SUMO moves them; the world agent (``world_agent``) runs it and publishes what it
has as the ground truth. This module is the pure part: the ``[sumo]`` table of a scenario
checked against the net, and the SUMO routes file its flows make. See docs/sumo.md.

```toml
world = "sumo"
[site]
plain = "sumo-crossing"   # plain XML <stem>.nod.xml, .edg.xml, .con.xml: netconvert makes the net
[sumo]
step_s = 0.1              # SUMO's step; the world steps it on the time grid
signal_time_s = 82.0      # optional: where the traffic lights' programs are at t0 (s into their cycle)
routes = "extra.rou.xml"  # optional: a SUMO routes file of the user's (relative to the scenario)
additional = "x.add.xml"  # optional: a SUMO additional file (bus stops, detectors, ...)
[[sumo.flows]]            # vehicles: from one edge to another, so many an hour (random arrivals)
id = "W-E"
from = "W_in"
to = "E_out"
per_hour = 300
type = "car"              # car, truck or bus
[[sumo.walks]]            # pedestrians: a walk from one edge to another, so many an hour
id = "p-S"
from = "W_out"
to = "S_in"
per_hour = 60
[[sumo.persons]]          # one pedestrian: leaves at depart_s (the safety experiment times one so)
id = "ped-1"
from = "E_out"
to = "E_in"
depart_s = 2.0
depart_pos_m = 1.0
```
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

from common.config import Spec, build, check, check_keys, fail, spec_field
from common.errors import ConfigError

WORLDS = ("script", "sumo")
VEHICLE_TYPES = {  # type -> (SUMO vClass, length, width, max speed [m/s], our object class)
    "car": ("passenger", 4.5, 1.8, 13.9, "car"),
    "truck": ("truck", 10.0, 2.5, 11.1, "truck"),
    "bus": ("bus", 12.0, 2.5, 11.1, "bus"),
}
SUMO_CLASS = {"passenger": "car", "truck": "truck", "trailer": "truck", "delivery": "truck", "bus": "bus",
              "coach": "bus", "bicycle": "cyclist", "pedestrian": "pedestrian", "motorcycle": "car",
              "moped": "cyclist", "evehicle": "car", "taxi": "car", "private": "car"}
ICV_TYPE = "vrc_icv"  # the SUMO vehicle type of the ICVs the world moves
FLOW_END_S = 3600.0  # the flows' and walks' end in SUMO (the run ends before)
# a SUMO link's signal (one letter of a light's state) as a SignalInfo state: G g green (with
# or without priority), y yellow, r red, s stop then go (red for a planner), u red-yellow
# (red: not yet), o O off (not known)
LINK_STATE = {"G": "green", "g": "green", "y": "yellow", "Y": "yellow", "r": "red", "s": "red", "u": "red"}


def lane_signal_state(state: str, links: tuple[int, ...]) -> str:
    """The state of a lane whose links are ``links`` of a light's ``state`` string: the
    most restrictive of them (red over yellow over unknown over green), so a lane whose
    straight link is red stops a left turn too (a stop line is the lane's)."""
    got = {LINK_STATE.get(state[i], "unknown") if 0 <= i < len(state) else "unknown" for i in links}
    for s in ("red", "yellow", "unknown"):
        if s in got:
            return s
    return "green" if got else "unknown"


@dataclass(frozen=True, kw_only=True)
class Flow:
    """Vehicles from edge ``from_edge`` to ``to_edge``, ``per_hour`` of them (random arrivals)."""

    id: str = spec_field("str", max_len=64)
    from_edge: str = spec_field("str", max_len=256)
    to_edge: str = spec_field("str", max_len=256)
    per_hour: float = spec_field("float", lo=0.0, hi=3600.0, unit="1/h")
    type: str = spec_field("enum", "car", choices=tuple(VEHICLE_TYPES))
    begin_s: float = spec_field("float", 0.0, lo=0.0, unit="s")


@dataclass(frozen=True, kw_only=True)
class Walk:
    """Pedestrians walking from edge ``from_edge`` to ``to_edge``, ``per_hour`` of them."""

    id: str = spec_field("str", max_len=64)
    from_edge: str = spec_field("str", max_len=256)
    to_edge: str = spec_field("str", max_len=256)
    per_hour: float = spec_field("float", lo=0.0, hi=3600.0, unit="1/h")
    begin_s: float = spec_field("float", 0.0, lo=0.0, unit="s")
    depart_pos_m: float = spec_field("float", 0.0, lo=0.0, unit="m")  # where on ``from_edge`` they start


@dataclass(frozen=True, kw_only=True)
class Person:
    """One pedestrian walking from edge ``from_edge`` to ``to_edge``, leaving at ``depart_s``
    from ``depart_pos_m`` along ``from_edge``, at up to ``speed_mps``."""

    id: str = spec_field("str", max_len=64)
    from_edge: str = spec_field("str", max_len=256)
    to_edge: str = spec_field("str", max_len=256)
    depart_s: float = spec_field("float", 0.0, lo=0.0, unit="s")
    depart_pos_m: float = spec_field("float", 0.0, lo=0.0, unit="m")
    speed_mps: float = spec_field("float", 1.39, lo=0.1, hi=10.0, unit="m/s")


@dataclass(frozen=True)
class SumoWorld:
    """What the world agent needs to run SUMO: the net, the traffic, its step and seed."""

    net: Path
    step_s: float
    seed: int
    end_s: float
    flows: tuple[Flow, ...] = ()
    walks: tuple[Walk, ...] = ()
    routes: Path | None = None  # a SUMO routes file of the user's
    persons: tuple[Person, ...] = ()
    additional: Path | None = None  # a SUMO additional file of the user's (bus stops, ...)
    signal_time_s: float = 0.0  # the traffic lights' program time at t0 (seconds into their cycle)

    def routes_xml(self) -> str:
        """The SUMO routes file of the flows and walks (vehicle types first). The flows run
        for an hour (or the run's length, if longer) whatever the run's length, so a shorter
        run is the start of a longer one (SUMO's arrivals depend on a flow's end). Not a day:
        SUMO builds every walker of a person flow when it loads, and a day of them took 0.4 s
        of CPU at every start of sumo-crossing (an hour: 0.02 s)."""
        end = max(self.end_s, FLOW_END_S)
        out = ["<routes>"]
        for name, (vclass, length, width, vmax, _cls) in VEHICLE_TYPES.items():
            out.append(f'    <vType id="{name}" vClass="{vclass}" length="{length}" width="{width}" '
                       f'maxSpeed="{vmax}" sigma="0.5"/>')
        out.append(f'    <vType id="{ICV_TYPE}" vClass="passenger" length="4.5" width="1.8" maxSpeed="40"/>')
        out.append('    <vType id="walker" vClass="pedestrian" length="0.5" width="0.5"/>')
        for fl in self.flows:
            if fl.per_hour <= 0:
                continue
            out.append(f'    <flow id={quoteattr(fl.id)} type="{fl.type}" from={quoteattr(fl.from_edge)} '
                       f'to={quoteattr(fl.to_edge)} begin="{fl.begin_s:g}" end="{end:g}" '
                       f'probability="{fl.per_hour / 3600.0:.6f}" departLane="best" departSpeed="max"/>')
        for w in self.walks:
            if w.per_hour <= 0:
                continue
            out.append(f'    <personFlow id={quoteattr(w.id)} type="walker" begin="{w.begin_s:g}" '
                       f'end="{end:g}" probability="{w.per_hour / 3600.0:.6f}" departPos="{w.depart_pos_m:g}">')
            out.append(f'        <walk from={quoteattr(w.from_edge)} to={quoteattr(w.to_edge)}/>')
            out.append('    </personFlow>')
        for p in self.persons:  # each its own walker type, for its speed
            out.append(f'    <vType id={quoteattr("walker-" + p.id)} vClass="pedestrian" length="0.5" width="0.5" '
                       f'maxSpeed="{p.speed_mps:g}"/>')
            out.append(f'    <person id={quoteattr(p.id)} type={quoteattr("walker-" + p.id)} depart="{p.depart_s:g}" '
                       f'departPos="{p.depart_pos_m:g}">')
            out.append(f'        <walk from={quoteattr(p.from_edge)} to={quoteattr(p.to_edge)}/>')
            out.append('    </person>')
        out.append("</routes>")
        return "\n".join(out) + "\n"


def net_edges(net: Path) -> set[str]:
    """The ids of the net's edges (internal ones too)."""
    try:
        return {el.get("id", "") for _ev, el in ET.iterparse(net) if el.tag == "edge"}
    except (ET.ParseError, OSError) as exc:
        raise ConfigError(f"net {net.name}: not a readable SUMO net: {exc}", field="site.net") from exc


def parse_sumo(table: dict, where: str, net: Path, seed: int, end_s: float, base: Path | None,
               data_files: list[str]) -> SumoWorld:
    """The ``[sumo]`` table of a scenario (``where`` names it in errors), checked against the
    net's edges: a flow or walk on an edge the net lacks is an error naming it."""
    if not isinstance(table, dict):
        fail(where, "a table", table, reason="wrong_type")
    check_keys(where, table, {"step_s", "routes", "additional", "flows", "walks", "persons", "signal_time_s"})
    step = check(f"{where}.step_s", Spec("float", lo=0.01, hi=1.0, unit="s"), table.get("step_s", 0.1))
    if abs(round(0.1 / step) * step - 0.1) > 1e-9:
        fail(f"{where}.step_s", "a step that divides the 0.1 s time grid (0.1, 0.05, 0.025, ...)", step)
    signal_time = check(f"{where}.signal_time_s", Spec("float", lo=0.0, hi=86400.0, unit="s"),
                        float(table["signal_time_s"]) if isinstance(table.get("signal_time_s"), int)
                        else table.get("signal_time_s", 0.0))
    edges = net_edges(net)
    items: dict[str, list] = {"flows": [], "walks": [], "persons": []}
    for kind, cls in (("flows", Flow), ("walks", Walk), ("persons", Person)):
        raw = check(f"{where}.{kind}", Spec("list"), table.get(kind, []))
        for i, entry in enumerate(raw):
            w = f"{where}.{kind}[{i}]"
            if not isinstance(entry, dict):
                fail(w, "a table", entry, reason="wrong_type")
            known = ({"id", "from", "to", "depart_s", "depart_pos_m", "speed_mps"} if cls is Person else
                     {"id", "from", "to", "per_hour", "begin_s"} | ({"type"} if cls is Flow else {"depart_pos_m"}))
            check_keys(w, entry, known)
            data = {("from_edge" if k == "from" else "to_edge" if k == "to" else k): v for k, v in entry.items()}
            if isinstance(data.get("per_hour"), int):
                data["per_hour"] = float(data["per_hour"])
            for k in ("begin_s", "depart_pos_m", "depart_s", "speed_mps"):
                if isinstance(data.get(k), int):
                    data[k] = float(data[k])
            item = build(cls, data, w)
            for key, edge in (("from", item.from_edge), ("to", item.to_edge)):
                if edge not in edges:
                    shown = ", ".join(sorted(e for e in edges if not e.startswith(":"))[:12])
                    fail(f"{w}.{key}", f"an edge of the net (has: {shown})", edge, reason="out_of_range")
            items[kind].append(item)
    ids = [x.id for x in items["flows"] + items["walks"] + items["persons"]]
    dup = sorted({x for x in ids if ids.count(x) > 1})
    if dup:
        fail(where, "unique flow and walk ids", got=f"duplicate id(s) {', '.join(dup)}")
    files: dict[str, Path | None] = {"routes": None, "additional": None}
    for key in files:
        if key not in table:
            continue
        name = check(f"{where}.{key}", Spec("str", max_len=1024), table[key])
        files[key] = Path(name) if base is None or Path(name).is_absolute() else base / name
        if not files[key].is_file():
            fail(f"{where}.{key}", f"a SUMO {key} file that exists", name, reason="missing_field")
        if not Path(name).is_absolute() and name not in data_files:
            data_files.append(name)
    routes = files["routes"]
    return SumoWorld(net=net, step_s=float(step), seed=seed, end_s=end_s, flows=tuple(items["flows"]),
                     walks=tuple(items["walks"]), routes=routes, signal_time_s=float(signal_time),
                     persons=tuple(items["persons"]), additional=files["additional"])
