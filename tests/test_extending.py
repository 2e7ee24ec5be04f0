"""The worked examples of docs/extending.md, run for real: each test does what its section
tells a newcomer to do (registered inside the test, so the tree itself is unchanged) and checks
that the rest of the system picks the addition up without another edit."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from cloud_agent import baselines
from cloud_agent.baselines import BASELINES, astar, plan_with
from cloud_agent.planner import Lattice, Node, PlannerConfig
from common import keys, link
from common.errors import ConfigError
from common.link import DELAY_MODELS, DelayModel, LinkTable, parse_link_spec, resolve_links, sender_role
from common.messages import _HEADER, MAX_OBJECTS, MAX_STR, Message, f
from common.sitemap import SiteParams, build_site
from tests.test_baselines import assert_valid, brute_force, random_lattice


# --------------------------------------------------------------------------- a new planner baseline
def rowdp(lat: Lattice, cfg: PlannerConfig, stats: baselines.SearchStats | None = None) -> list[Node]:
    """docs/extending.md's example baseline: a row-by-row dynamic programme. The lattice is a DAG
    ordered by rows, so the cheapest path to each node of row r + 1 extends the cheapest path to one
    of its predecessors in row r; it ends on the cheapest node of the furthest row reached."""
    r0, c0 = lat.start
    best: dict[int, tuple[float, list[Node]]] = {c0: (float(lat.score[r0, c0]), [(r0, c0)])}
    for r in range(r0, lat.last_row):
        nxt: dict[int, tuple[float, list[Node]]] = {}
        for c, (cost, path) in best.items():
            for cc in lat.succ[r][c]:
                cand = cost + float(lat.score[r + 1, cc])
                if cc not in nxt or cand < nxt[cc][0]:
                    nxt[cc] = (cand, [*path, (r + 1, cc)])
        if not nxt:
            break
        if stats is not None:
            stats.expanded += len(best)
        best = nxt
    return min(best.values(), key=lambda cp: cp[0])[1]


def test_a_new_planner_baseline(monkeypatch, tmp_path):
    monkeypatch.setitem(BASELINES, "rowdp", rowdp)  # step 2 of the section: one entry in BASELINES

    # it is what tests/test_baselines.py checks every entry against: the brute-force optimum
    rng = np.random.default_rng(11)
    for k in range(40):
        lat, cfg = random_lattice(rng, cut_corners=bool(k % 2), prune=bool(k % 3))
        row, cost = brute_force(lat)
        nodes = BASELINES["rowdp"](lat, cfg)
        assert_valid(lat, nodes)
        assert nodes[-1][0] == row
        assert lat.cost(nodes) == pytest.approx(cost, abs=1e-9)

    # through the planner API on the built-in site's left turn, beside A*
    site = build_site(SiteParams("x1", 31.23, 121.47))
    route = site.route("W", "left")
    risk = np.zeros(site.n_anchors)
    risk[route.nodes[6:9, :2].ravel()] = 0.3  # some risk ahead in the inner lanes
    start = route.xy[1, 1]
    ours, ref = plan_with(BASELINES["rowdp"], route, risk, start), plan_with(astar, route, risk, start)
    assert ours.reaches_destination and ref.reaches_destination
    assert ours.cost == pytest.approx(ref.cost, abs=1e-9)
    assert len(ours.points) > 10 and np.isfinite(ours.points).all()

    # and the planner bench runs it without another edit
    from vrc.bench import planners as bench_planners

    out = tmp_path / "planners.json"
    assert bench_planners.main(["--frames", "2", "--repeat", "1", "--no-pin", "--out", str(out)]) == 0
    result = json.loads(out.read_text())["planners"]["rowdp"]
    assert result["label"] == "rowdp" and 0.0 <= result["success_rate"] <= 1.0


# --------------------------------------------------------------------------- a new impairment model
def exponential_ns(u: float, lo: int, hi: int) -> int:
    """docs/extending.md's example delay model, ``exponential(MIN,MEAN)``: MIN plus an exponential
    delay of mean MEAN - MIN, by inverse transform of the uniform ``u``."""
    return int(lo - (hi - lo) * math.log1p(-u))


def test_a_new_impairment_model(monkeypatch):
    # step 1 of the section: one entry in common.link.DELAY_MODELS
    monkeypatch.setitem(DELAY_MODELS, "exponential", DelayModel(2, exponential_ns, order="mean below its minimum"))

    spec = parse_link_spec("delay=exponential(20ms,60ms) loss=0.1")
    assert (spec.delay, spec.lo_ns, spec.hi_ns, spec.loss) == ("exponential", 20_000_000, 60_000_000, 0.1)
    assert parse_link_spec(spec.describe()) == spec  # the report's spec reads back
    with pytest.raises(ConfigError, match="exponential takes 2 duration"):
        parse_link_spec("delay=exponential(20ms)")
    with pytest.raises(ConfigError, match="mean below its minimum"):
        parse_link_spec("delay=exponential(60ms,20ms)")
    assert "exponential" in str(pytest.raises(ConfigError, parse_link_spec, "delay=pareto(1ms,2ms)").value)

    # its statistics: mean MEAN, sd MEAN - MIN, nothing below MIN
    ln = link.Link("veh->cloud", spec, seed=3)
    d = np.array([ln.draw_delay_ns() for _ in range(50_000)]) / 1e6
    assert d.min() >= 20.0
    assert d.mean() == pytest.approx(60.0, abs=1.0)
    assert d.std() == pytest.approx(40.0, abs=1.5)

    # a run's links take it from --link, and a receiver's link table applies it by sender role
    key = keys.veh_state("x1", "icv-1")
    name = f"{sender_role(key)}->cloud"
    links = resolve_links(None, links=[f"{name}: delay=exponential(20ms,60ms) loss=0.1"])
    table = LinkTable("cloud", links, seed=3)
    t, n, out = 0, 20_000, []
    for _ in range(n):
        t += 100_000_000  # 10 Hz
        out.append(table.deliveries(key, t))
    st = table.stats()[name]
    assert st["offered"] == n and st["delivered"] + st["dropped_loss"] == n
    assert st["dropped_loss"] / n == pytest.approx(0.1, abs=0.01)
    delivered = [ds[0] for ds in out if ds]
    assert all(b >= a for a, b in zip(delivered, delivered[1:], strict=False))  # FIFO by default
    # the quantiles of MIN + Exp(MEAN - MIN): p50 20 + 40 ln 2 = 47.7 ms, p90 20 + 40 ln 10 = 112.1 ms (FIFO
    # holds back only a message that would overtake the one 100 ms before it: rare here, and only upwards)
    assert 47.7 - 1.5 < st["delay_p50_ms"] < 47.7 + 2.5
    assert 112.1 - 4.0 < st["delay_p90_ms"] < 112.1 + 6.0


# --------------------------------------------------------------------------- a new role
def speedcam_role():
    """docs/extending.md's example role, as its three steps write it: a speed camera that watches
    every vehicle's state and counts the states above a speed limit (its core, its factory and its
    main in one module; its line in the roster; its name in the Health message's roles)."""
    from runtime.agentmain import agent_parser, guard, run_agent
    from runtime.core import Core
    from vrc import roster

    class SpeedCamCore(Core):
        role = "speedcam"
        subscribes = (keys.Topic("state"),)  # every vehicle's VehicleState
        publishes = ()  # what it finds goes out in its Health

        def __init__(self, scenario, agent_id: str, t0_ns: int, limit_mps: float = 6.0):
            self.agent_id, self.site, self.t0_ns = agent_id, scenario.site_id, t0_ns
            self.tick_period_ns = 1_000_000_000  # it acts on states; the tick only keeps its Health going
            self.limit_mps = limit_mps
            self.states: dict[str, int] = {}
            self.speeding: dict[str, int] = {}
            self.top_mps: dict[str, float] = {}

        def on_message(self, key, msg, now_ns):
            vid = keys.parse(key).id
            self.states[vid] = self.states.get(vid, 0) + 1
            self.top_mps[vid] = max(self.top_mps.get(vid, 0.0), msg.speed_mps)
            if msg.speed_mps > self.limit_mps:
                self.speeding[vid] = self.speeding.get(vid, 0) + 1
            return None

        def tick(self, now_ns):
            return []

        def health_counters(self):
            return {f"speeding:{vid}": n for vid, n in self.speeding.items()}

        def summary(self):
            return {"states": self.states, "speeding": self.speeding, "top_mps": self.top_mps}

    def make_core(sc, agent_id, t0_ns, seed, **_options):
        return SpeedCamCore(sc, agent_id, t0_ns)

    def main(argv=None):
        p = agent_parser("vrc speedcam", "Counts the vehicles' states above 6 m/s.", "camera id", default_id="speedcam")
        args = p.parse_args(argv)
        return guard(lambda: run_agent(args, lambda sc: make_core(sc, args.id, args.t0_ns, args.seed)))

    role = roster.Role("speedcam", lambda sc: ["speedcam"], "speedcam", "vrc.speedcam",
                       "count the vehicles' states above the speed limit", core=SpeedCamCore, make=make_core)
    return role, main


def test_a_new_role(monkeypatch, tmp_path):
    import msgpack

    from common import messages
    from common.errors import FieldError
    from common.scenario import load_scenario
    from vrc import cli, roster, secure
    from vrc.launch import Launch, build_parser
    from vrc.sim import run_virtual

    role, main = speedcam_role()
    monkeypatch.setitem(roster.ROLES, role.name, role)  # step 2: its line in the roster
    sc = load_scenario("occluded-pedestrian")
    site, vid = sc.site_id, sc.icvs[0].id

    # vrc sim starts it with the others and it receives every vehicle's state in virtual time
    res = run_virtual(sc, duration_s=8.0, record=True)
    cam = res.runners["speedcam/speedcam"].core
    sent = res.runners[f"veh/{vid}"].counts()["sent"][keys.veh_state(site, vid)]
    assert sent - 1 <= cam.states[vid] <= sent  # all of them (the last may still be on its way)
    assert cam.top_mps[vid] > cam.limit_mps and cam.speeding[vid] > 0
    healths = [p for _, k, p in res.published if k == keys.health(site, "speedcam", "speedcam")]
    last = msgpack.unpackb(healths[-1])
    assert last["role"] == "speedcam" and last["counters"][f"speeding:{vid}"] > 0
    # step 3 is what lets a receiver decode that Health: without it (this tree) the role is refused
    assert "speedcam" not in messages.ROLES
    with pytest.raises(FieldError, match="role"):
        messages.decode(healths[-1], expect=messages.Health)
    assert res.vehicle(vid)["collided"] is False  # and the rest of the run is as before

    # the router lets it do exactly that, and it has a credential of its own
    rules = secure.rules_for(secure.Principal("speedcam", "speedcam"), site)
    granted = {(m, r["flows"][0], k) for r in rules for m in r["messages"] for k in r["key_exprs"]}
    assert ("declare_subscriber", "ingress", keys.all_veh_states(site)) in granted
    assert ("put", "egress", keys.all_veh_states(site)) in granted
    assert ("put", "ingress", keys.health(site, "speedcam", "speedcam")) in granted
    assert not any(m == "put" and f == "ingress" and k != keys.health(site, "speedcam", "speedcam")
                   for m, f, k in granted)  # it publishes nothing else
    assert secure.Principal("speedcam", "speedcam") in secure.principals_of(sc)

    # vrc launch would start it (`vrc speedcam ...`, logs/speedcam-speedcam.log) and can fault it
    launch = Launch(build_parser().parse_args(["--out", str(tmp_path), "--fault", "kill:speedcam@5s"]))
    assert launch._agent_argv(role, "speedcam")[:3] == ["speedcam", "--id", "speedcam"]
    assert cli.commands()["speedcam"] == ("vrc.speedcam", role.help)
    with pytest.raises(SystemExit) as done:  # its command line: the flags every agent has
        main(["--help"])
    assert done.value.code == 0


# --------------------------------------------------------------------------- a new message
@dataclass(frozen=True, kw_only=True)
class SensorStatus(Message):
    """docs/extending.md's example message, as step 1 writes it in common/messages.py: a roadside
    unit's view of its own sensor, once a second (its range and field of view, a mode, how many
    objects it saw in the last second, the ids of the units it overlaps with, a note)."""

    SCHEMA: ClassVar[str] = "SensorStatus"
    range_m: float = f("float", lo=0.0, hi=1000.0)
    fov_deg: float = f("float", lo=0.0, hi=360.0)
    mode: str = f("enum", "ok", choices=("ok", "degraded", "blind"))
    seen: int = f("int", 0, lo=0, hi=MAX_OBJECTS)
    overlaps: list = f("list_str", [], max_len=16)
    note: str = f("str", "", max_len=MAX_STR)
    source: str = _HEADER["source"]()
    seq: int = _HEADER["seq"]()
    stamp_ns: int = _HEADER["stamp_ns"]()
    sent_ns: int = _HEADER["sent_ns"]()


@pytest.fixture
def sensor_message(monkeypatch):
    """SensorStatus added as docs/extending.md's steps 1 and 2 add it, undone afterwards: its entry
    in common.messages.SCHEMAS and its key kind's line in common.keys' tables (the reverse lookup
    _BY_SHAPE is derived from _LAYOUT when the module loads, so it is patched here too)."""
    from common.messages import SCHEMAS

    kind, chunks = "sensor", ("rsu", "<id>", "sensor")
    monkeypatch.setitem(SCHEMAS, SensorStatus.SCHEMA, SensorStatus)
    monkeypatch.setitem(keys._LAYOUT, kind, chunks)
    monkeypatch.setitem(keys._SENDER, kind, "rsu")
    monkeypatch.setitem(keys._SCHEMA, kind, SensorStatus)
    monkeypatch.setitem(keys._BY_SHAPE, (len(chunks), chunks[0], chunks[-1]), kind)
    keys.parse.cache_clear()
    yield SensorStatus
    keys.parse.cache_clear()  # forget the test's keys before the kind goes again


def test_a_new_message(sensor_message, tmp_path):
    import msgpack

    from common.clock import VirtualClock
    from common.config import check
    from common.errors import FieldError, SchemaError
    from common.messages import decode, encode
    from runtime.bus import VirtualBus
    from runtime.core import Core
    from runtime.recording import McapLog, json_schema, read_decoded
    from runtime.runner import AgentRunner, Simulator

    site, rsu = "x1", "rsu-1"
    key = keys.build("sensor", site, rsu)
    assert key == "vrc/x1/rsu/rsu-1/sensor"
    k = keys.parse(key)
    assert (k.kind, k.id, k.sender, k.schema) == ("sensor", rsu, "rsu", SensorStatus)
    assert keys.schema_for_key(key) is SensorStatus

    # the codec: a round trip, on its own and as what its key carries
    msg = SensorStatus(range_m=60.0, fov_deg=120.0, mode="degraded", seen=3, overlaps=["rsu-2"], source=rsu, seq=7,
                       stamp_ns=1_700_000_000_000_000_000)
    payload = encode(msg)
    assert msgpack.unpackb(payload)["schema"] == "SensorStatus"
    assert decode(payload) == msg and decode(payload, expect=keys.schema_for_key(key)) == msg

    # malformed payloads are refused with the reason tag and the field's path, in the validator's wording
    good = msgpack.unpackb(payload)

    def refused(reason: str, field: str, **change):
        body = {**good, **change}
        for name in [n for n, v in change.items() if v is None]:
            del body[name]
        with pytest.raises(FieldError) as err:
            decode(msgpack.packb(body), expect=SensorStatus)
        assert (err.value.reason, err.value.field) == (reason, field), str(err.value)
        assert str(err.value).startswith(f"{field}: expected ")
        return str(err.value)

    assert refused("out_of_range", "range_m", range_m=5000.0) == "range_m: expected a number in [0, 1000], got 5000.0"
    assert refused("not_finite", "fov_deg", fov_deg=float("nan")).endswith("got nan")
    assert refused("wrong_type", "seen", seen="3") == "seen: expected an integer in [0, 2000], got '3'"
    assert refused("out_of_range", "mode", mode="asleep").endswith("got 'asleep'")
    assert refused("missing_field", "range_m", range_m=None).endswith("got nothing (missing)")
    assert refused("oversize", "overlaps", overlaps=[f"rsu-{i}" for i in range(17)]) == \
        "overlaps: expected a list of strings of at most 16 items, got a list of 17 items"
    assert refused("wrong_type", "overlaps[0]", overlaps=[5]) == \
        "overlaps[0]: expected a string of at most 256 chars, got 5"
    with pytest.raises(SchemaError):  # on another message's key it is the wrong schema
        decode(payload, expect=keys.schema_for_key(keys.rsu_objects(site, rsu)))
    # the same spec checks a value outside a message, as a config check does
    with pytest.raises(ConfigError, match=r"^sensor\.range_m: expected a number in \[0, 1000\], got -1$"):
        check("sensor.range_m", dict(SensorStatus.__dataclass_fields__)["range_m"].metadata["spec"], -1)

    # step 3, the core that uses it: declares it and returns it from tick; the runner fills the header
    class StatusRsu(Core):
        role, site, agent_id, tick_period_ns = "rsu", "x1", "rsu-1", 1_000_000_000
        publishes = (keys.Topic("sensor", keys.SELF),)

        def tick(self, now_ns):
            return [(keys.build("sensor", self.site, self.agent_id), SensorStatus(range_m=60.0, fov_deg=120.0,
                                                                                  stamp_ns=now_ns))]

    class Cloud(Core):  # a receiver: declares what it reads and is handed it decoded
        role, site, agent_id, tick_period_ns = "cloud", "x1", "cloud", 100_000_000
        subscribes = (keys.Topic("sensor"),)

        def __init__(self):
            self.got = []

        def on_message(self, key, msg, now_ns):
            self.got.append((key, msg))

        def tick(self, now_ns):
            return []

    assert keys.exprs(StatusRsu.publishes, site, rsu) == [key]
    assert keys.exprs(Cloud.subscribes, site, "cloud") == ["vrc/x1/rsu/*/sensor"]
    start = 1_700_000_000 * 1_000_000_000
    clock, bus, cloud = VirtualClock(start), VirtualBus(), Cloud()
    runners = [AgentRunner(c, bus, clock, LinkTable(c.role, None, seed=1)) for c in (StatusRsu(), cloud)]
    Simulator(clock, runners).run_until(start + 3_500_000_000)
    assert [(k2, m.seq, m.source, m.range_m) for k2, m in cloud.got] == [(key, i, rsu, 60.0) for i in range(4)]
    runners[1].start()
    bus.publish(key, encode(SensorStatus(range_m=5000.0, fov_deg=120.0)))  # a faulty unit: counted, never handed on
    runners[1].step()
    runners[1].stop()
    assert dict(runners[1].rejected) == {"out_of_range": 1} and len(cloud.got) == 4

    # recorded as any message is: a channel per key, the JSON schema from the specs, read back decoded
    schema = json_schema(SensorStatus)
    assert schema["properties"]["range_m"] == {"type": "number", "minimum": 0.0, "maximum": 1000.0,
                                               "description": "[m]"}
    assert schema["properties"]["mode"]["enum"] == ["ok", "degraded", "blind"]
    assert "range_m" in schema["required"] and "mode" not in schema["required"]
    path = tmp_path / "sensor.mcap"
    log = McapLog(path)
    log.write(key, payload, log_time_ns=start)
    log.write(key, msgpack.packb({**good, "seen": -1}), log_time_ns=start + 1)
    log.close()
    (a, b) = list(read_decoded(path))
    assert (a.topic, a.schema_name, a.message, a.error) == (key, "SensorStatus", msg, None)
    assert b.message is None and (b.error.reason, b.error.field) == ("out_of_range", "seen")
