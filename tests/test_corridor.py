"""A corridor of sites in virtual time: the scenario format ([[sites]]), one cloud per site,
the vehicle's handover from one site to the next, and a dead site's cloud."""

from __future__ import annotations

import copy
import functools
import tomllib

import pytest

from common import keys
from common.errors import ConfigError
from common.messages import Intention, VehicleState, decode
from common.scenario import load_scenario, parse_scenario, resolve
from vrc import roster
from vrc.sim import T0_NS, run_virtual


def corridor_table() -> dict:
    return tomllib.loads(resolve("corridor").read_text(encoding="utf-8"))


@functools.cache
def built_in_run():
    """The built-in corridor in virtual time, recorded: run once, read by every test that needs it
    unchanged (a run is deterministic: the same scenario and seed give the same messages). Those
    tests are one xdist group (:data:`READS_BUILT_IN_RUN`): a worker of their own each would run it
    again (7 s of CPU here)."""
    return run_virtual(load_scenario("corridor"), record=True)


READS_BUILT_IN_RUN = pytest.mark.xdist_group("corridor-built-in-run")


def test_corridor_scenario_has_three_sites_each_with_its_units():
    sc = load_scenario("corridor")
    assert [s.site_id for s in sc.sites] == ["x1", "x2", "x3"]
    assert [r.id for r in sc.sites[1].rsus] == ["x2-rsu-1", "x2-rsu-2"]
    assert sc.part("x2-rsu-1").site_id == "x2" and sc.part("x3").site_id == "x3"
    assert roster.get("cloud").ids(sc) == ["x1", "x2", "x3"]
    # the junctions are 200 m apart along the road, their arms meet half-way
    f1 = sc.sites[0]
    for k, s in enumerate(sc.sites):
        x, y = _local(f1, s)
        assert x == pytest.approx(200.0 * k, abs=0.05) and y == pytest.approx(0.0, abs=0.05)
        assert s.site_params.box_half_m + s.site_params.arm_length_m == pytest.approx(100.0)
    assert sc.icv("icv-1").sites == ("x1", "x2", "x3") and sc.icv("icv-2").sites == ("x3", "x2", "x1")
    # an ICV enters a site after its first at the end of its approach arm
    assert sc.sites[1].icv("icv-1").start_distance_m == 87.0
    # a single-site scenario has no sites and is its own part
    single = load_scenario("occluded-pedestrian")
    assert single.sites == [] and single.part("rsu-1") is single and roster.get("cloud").ids(single) == ["cloud"]


def _local(a, b):
    from common.geo import LocalFrame

    return LocalFrame(a.site_params.origin_lat_deg, a.site_params.origin_lon_deg).to_local(
        b.site_params.origin_lat_deg, b.site_params.origin_lon_deg)


@pytest.mark.parametrize("change, field", [
    (lambda d: d["icvs"][0].__setitem__("sites", ["x1", "x9"]), "icvs[0].sites"),
    (lambda d: d["icvs"][0].__setitem__("sites", ["x1", "x1"]), "icvs[0].sites"),
    (lambda d: d["sites"][1]["rsus"][0].__setitem__("id", "x1-rsu-1"), "duplicate"),
    (lambda d: d["sites"][2].__setitem__("id", "x1"), "duplicate"),
    (lambda d: d["sites"][1].__setitem__("arm_length_m", "long"), "sites[1].site.arm_length_m"),
    (lambda d: d.__setitem__("sites", []), "sites"),
    (lambda d: d.__setitem__("rsus", []), "rsus"),
])
def test_corridor_bad_input_names_the_field(change, field):
    d = copy.deepcopy(corridor_table())
    change(d)
    with pytest.raises(ConfigError) as e:
        parse_scenario(d, where="corridor")
    assert field in str(e.value)


def _states(res, vid):
    """Its states as sent (a corridor vehicle sends each to one or two sites: the first copy)."""
    seen, out = set(), []
    for _now, key, payload in res.published:
        k = keys.parse(key)
        if k and k.kind == "state" and k.id == vid:
            m = decode(payload)
            assert isinstance(m, VehicleState)
            if m.stamp_ns not in seen:
                seen.add(m.stamp_ns)
                out.append(m)
    return out


@READS_BUILT_IN_RUN
def test_icv_crosses_three_sites_cooperative_with_a_handover_per_boundary():
    res = built_in_run()
    for vid, order in (("icv-1", ["x1", "x2", "x3"]), ("icv-2", ["x3", "x2", "x1"])):
        v = res.vehicle(vid)
        assert not v["collided"]
        # cooperative once, before the scene starts, and never anything else after
        assert [m["mode"] for m in v["mode_timeline"]] == ["cooperative"] and v["mode_timeline"][0]["t_s"] < 0
        assert v["final_mode"] == "cooperative" and v["site"] == order[-1]
        hs = v["handovers"]
        assert [(h["from"], h["to"]) for h in hs] == list(zip(order, order[1:]))
        # the next site's path and RiskMap were in before each boundary: no gap in data
        assert all(h["mode"] == "cooperative" and h["had_path"] and h["had_risk"] and h["data_age_s"] <= 0.15
                   for h in hs)
        assert v["max_data_age_s"] <= 0.15  # the newest data never older than a cloud cycle and its transit
        # no stop at a site's edge: it keeps its cruise speed through both boundaries
        sts = [m for m in _states(res, vid) if (m.stamp_ns - T0_NS) / 1e9 >= 1.0]
        assert min(m.speed_mps for m in sts) > 9.5
        assert v["max_decel_mps2"] < 0.5
    # intentions name the site it is in and the next one, sent to both before the boundary
    intents = [(keys.parse(k).site, decode(p)) for _, k, p in res.published
               if keys.parse(k) and keys.parse(k).kind == "intent" and keys.parse(k).id == "icv-1"]
    assert all(isinstance(m, Intention) for _, m in intents)
    ahead = [(s, m) for s, m in intents if m.next_site == "x2"]
    assert {s for s, _ in ahead} == {"x1", "x2"} and all(m.site == "x1" for _, m in ahead)
    # each site's cloud planned for it, x2's before it arrived (t 14.4 s)
    x2 = [(now - T0_NS) / 1e9 for now, k, _ in res.published if k == keys.veh_path("x2", "icv-1")]
    assert x2 and min(x2) < 14.0 and max(x2) > 30.0
    # and x1's cloud stopped planning for it as it left (its last Intention there names x2 and x3)
    x1 = [(now - T0_NS) / 1e9 for now, k, _ in res.published if k == keys.veh_path("x1", "icv-1")]
    out_of_x1 = res.vehicle("icv-1")["handovers"][0]["t_s"]
    assert max(x1) <= out_of_x1 + 0.15 and len(x1) > 100


@READS_BUILT_IN_RUN
def test_a_pedestrian_in_the_second_site_seen_in_its_frame_and_judged_in_the_corridors():
    d = corridor_table()
    # crossing x2's east arm (x2's own frame) from 20 s on, as icv-1 comes (it reaches x = 30 m there at 27 s)
    d["sites"][1]["actors"] = [{"id": "ped-x2", "class": "pedestrian", "length_m": 0.6, "width_m": 0.6,
                                "path": [[30.0, -9.0], [30.0, 9.0]], "speed": [[0.0, 0.0], [20.0, 0.0], [20.5, 1.4]]}]
    sc = parse_scenario(d, where="corridor")
    assert sc.sites[1].actors[0].path.xy[0] == pytest.approx([30.0, -9.0])
    assert sc.actors[0].path.xy[0] == pytest.approx([230.0, -9.0], abs=0.01)  # the referee's: x1's frame
    res = run_virtual(sc)
    one = res.vehicle("icv-1")
    assert not one["collided"] and [m["mode"] for m in one["mode_timeline"]] == ["cooperative"]
    assert one["max_decel_mps2"] >= 1.0  # it slowed for the pedestrian (without it: below 0.5)
    assert 0.5 < one["min_gap_pedestrians_m"]["ped-x2"] < 10.0  # measured where both were: one frame
    # only x2's units see it: against the same run without it they detect more, x1's the same (x3's fewer:
    # icv-1 comes later)
    bare = built_in_run()

    def seen(r, site):
        return sum(r.runners[f"rsu/{site}-rsu-{k}"].core.summary()["detections"] for k in (1, 2))

    assert seen(res, "x2") > seen(bare, "x2") and seen(res, "x1") == seen(bare, "x1")


def test_a_dead_site_cloud_degrades_only_the_vehicles_in_that_site():
    d = corridor_table()
    # icv-3 stays in x3 (from its west edge, at 5 m/s, 20 m short of its east edge at the end)
    d["icvs"].append({"id": "icv-3", "sites": ["x3"], "approach": "W", "maneuver": "straight", "lane": 1,
                      "start_distance_m": 87.0, "speed_mps": 5.0, "cruise_speed_mps": 5.0})
    sc = parse_scenario(d, where="corridor")
    res = run_virtual(sc, kill_cloud_at_s=5.0, kill_cloud="x2", duration_s=36.0)
    three = res.vehicle("icv-3")
    assert [m["mode"] for m in three["mode_timeline"]] == ["cooperative"] and not three["collided"]
    cfg_degrade = 1.0
    for vid in ("icv-1", "icv-2"):
        v = res.vehicle(vid)
        [into] = v["handovers"]  # into x2, where it stops: it never reaches the third site
        assert into["to"] == "x2" and v["site"] == "x2"
        modes = v["mode_timeline"]
        # cooperative until it is in x2 (x2's cloud died at 5 s, while it was in another site)
        assert modes[0]["mode"] == "cooperative" and modes[0]["t_s"] < 0
        assert modes[1]["t_s"] > into["t_s"], modes  # nothing changed before it entered x2
        # then as a lost cloud: degraded once the last data (x1's or x3's) is older than degrade_after_s
        assert modes[1]["mode"] == "degraded" and modes[1]["t_s"] <= into["t_s"] + cfg_degrade + 0.05
        # and stopped safely, as without a cloud: minimal risk once the data is older than its horizon
        assert [m["mode"] for m in modes[1:]] == ["degraded", "minimal_risk"]
        assert v["final_speed_mps"] == 0.0 and not v["collided"]


def test_bench_scale_writes_figures_per_site(tmp_path, capsys):
    import json

    from vrc.bench import scale

    out = tmp_path / "scale.json"
    assert scale.main(["--sites", "1,2", "--duration", "2", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["sites"] for r in rows] == [1, 2] and rows[0]["site_cpu_ratio"] == 1.0
    assert set(rows[1]["per_site"]) == {"x1", "x2"} and all(r["all_cooperative"] for r in rows)
    assert all(v["cloud_rate_hz"] > 9.0 and v["bytes_per_s"] > 0 for r in rows for v in r["per_site"].values())
    assert scale.main(["--sites", "0"]) == 2 and "Error: --sites" in capsys.readouterr().err
    assert scale.main(["--sites", "1", "--duration", "1", "--live", "0", "--out", str(out)]) == 2
    assert "Error: --live" in capsys.readouterr().err
    assert tomllib.loads(scale.corridor_toml(3, 8.0)) == scale.corridor_table(3, 8.0)  # what --live launches


@pytest.mark.parametrize("argv, says", [
    (["occluded-pedestrian", "--hosts", "netns"], "--hosts netns is for a corridor"),
    (["corridor", "--hosts", "netns", "--site-latency", "fast"], "--site-latency 'fast'"),
    (["corridor", "--secure"], "a corridor runs without --secure"),
    (["corridor", "--fault", "kill:router-x9@3s"], "no target 'router-x9'"),
])
def test_launch_refuses_what_a_corridor_cannot_do(argv, says, tmp_path, capsys):
    from vrc import launch

    assert launch.main([*argv, "--out", str(tmp_path / "run")]) == 2
    assert says in capsys.readouterr().err


def test_site_hosts_addresses_are_a_link_per_site():
    from vrc.netns import SiteHosts, parse_ms

    h = SiteHosts(["x1", "x2", "x3"], tag="123")
    nets = {(h.backbone_addr(s), h.site_addr(s)) for s in h.sites}
    assert len(nets) == 3 and all(a.rsplit(".", 1)[0] == b.rsplit(".", 1)[0] for a, b in nets)
    assert h.prefix("x2") == ["ip", "netns", "exec", h.ns("x2")] and h.site_endpoint("x1").endswith(":7447")
    assert all(len(h._dev(s, side)) <= 15 for s in h.sites for side in "bs")
    assert parse_ms("5ms") == 5.0 and parse_ms("0") == 0.0


def test_deploy_writes_a_host_per_site_and_the_backbone(tmp_path, capsys):
    import subprocess

    import zenoh

    from vrc import deploy

    hosts = {"x1": "10.0.1.1", "x2": "10.0.2.1", "x3": "10.0.3.1"}
    argv = ["corridor", "-o", str(tmp_path), "--backbone", "10.0.0.1", *(f"--site={s}={h}" for s, h in hosts.items())]
    assert deploy.main(argv) == 0
    for s in hosts:  # each site's router links to the backbone, and zenoh takes the config as it is
        conf = zenoh.Config.from_json5((tmp_path / s / "router.json5").read_text())
        assert "tcp/10.0.0.1:7447" in conf.get_json("connect")
    zenoh.Config.from_json5((tmp_path / "backbone" / "router.json5").read_text())
    scripts = {h: (tmp_path / h / "run.sh").read_text() for h in [*hosts, "backbone"]}
    for h in scripts:
        assert subprocess.run(["sh", "-n", str(tmp_path / h / "run.sh")]).returncode == 0
        assert (tmp_path / h / "scenario.toml").exists()
    # every unit and cloud on its site's host, the vehicles, referee and recorder on the backbone
    assert "vrc cloud --id x2 " in scripts["x2"] and "vrc roadside --id x2-rsu-1 " in scripts["x2"]
    assert "x1-rsu" not in scripts["x2"] and "vrc vehicle" not in scripts["x2"]
    assert all(f"vrc vehicle --id {v} " in scripts["backbone"] for v in ("icv-1", "icv-2"))
    assert "vrc record" in scripts["backbone"] and "vrc cloud" not in scripts["backbone"]
    assert deploy.main(["corridor", "-o", str(tmp_path), "--backbone", "b", "--site", "x1=h"]) == 2
    assert "no host for x2, x3" in capsys.readouterr().err


@pytest.mark.parametrize("site, next_site, planned", [
    ("", "", True),  # a single site's vehicle: as before
    ("x2", "", True), ("x1", "x2", True),  # in it, or about to enter it
    ("x3", "", False), ("x3", "x1", False),  # it has left (its last word to x2 names another site)
])
def test_a_sites_cloud_plans_for_the_vehicles_that_name_it(site, next_site, planned):
    from cloud_agent.main import make_core
    from common.geo import LocalFrame
    from common.messages import PlannedPath

    sc = load_scenario("corridor")
    core = make_core(sc, "x2", T0_NS, 0)
    p = sc.sites[1].site_params
    lat, lon = LocalFrame(p.origin_lat_deg, p.origin_lon_deg).to_wgs84(-60.0, -1.75)
    now = T0_NS + 10**9
    core.on_message(keys.veh_state("x2", "icv-1"), VehicleState(
        lat_deg=float(lat), lon_deg=float(lon), heading_deg=90.0, speed_mps=10.0, source="icv-1", stamp_ns=now), now)
    core.on_message(keys.veh_intent("x2", "icv-1"), Intention(
        approach="W", maneuver="straight", site=site, next_site=next_site, source="icv-1", stamp_ns=now), now)
    paths = [m for _, m in core.tick(now + 10**7) if isinstance(m, PlannedPath)]
    assert bool(paths) == planned


# -- --site-latency: what crosses the backbone from one site to another -----------------
SITE_MS = 50


def _hand_over(core, links: dict, sends: list) -> dict[str, list[int]]:
    """``core`` behind its runner and its link table; each (at_ns, key, message) of ``sends``
    published at that instant. Returns, per key, the instants the core was handed it."""
    from common.clock import VirtualClock
    from common.link import LinkTable
    from runtime.bus import VirtualBus
    from runtime.runner import AgentRunner

    clock, bus = VirtualClock(sends[0][0]), VirtualBus()
    seen: dict[str, list[int]] = {}
    runner = AgentRunner(core, bus, clock, LinkTable(core.role, links, 0, T0_NS, crossed=core.crossed),
                         io_log=lambda d, key, _p, now: seen.setdefault(key, []).append(now) if d == "in" else None)
    runner.direct = True  # as the Simulator has it: a payload goes to the link as it is published
    runner.start()
    end = sends[-1][0] + 10**9
    queue = list(sends)
    while clock.now_ns() < end:
        while queue and queue[0][0] <= clock.now_ns():
            _, key, msg = queue.pop(0)
            bus.publish(key, msg.encode())
        runner.step()  # hands over what is due now
        nxt = min([runner.next_event_ns(), *(q[0] for q in queue[:1])])
        clock.advance_to(max(nxt, clock.now_ns() + 1))
    runner.stop()
    return seen


def _site_links(extra: str = "") -> dict:
    from common.link import merge_links

    return merge_links({}, [f"site->veh: delay={SITE_MS}ms", f"site->cloud: delay={SITE_MS}ms",
                            *([extra] if extra else [])], [])


def test_site_latency_delays_at_a_vehicle_only_what_another_site_sent():
    from common.messages import PlannedPath, pack_f32

    sc = load_scenario("corridor")
    veh = roster.get("veh").build(sc, "icv-1", T0_NS, 0)  # icv-1 starts in x1, x2 is its next site
    t = T0_NS + 10**9

    def path(site):
        return PlannedPath(vehicle_id="icv-1", points=pack_f32([[0.0, 0.0], [1.0, 0.0]]),
                           speed_limit_mps=pack_f32([5.0, 5.0]), source=site, stamp_ns=t)

    sends = [(t, keys.veh_path("x1", "icv-1"), path("x1")), (t, keys.veh_path("x2", "icv-1"), path("x2"))]
    seen = _hand_over(veh, _site_links(), sends)
    assert seen[keys.veh_path("x1", "icv-1")] == [t]  # its own site's: at once
    assert seen[keys.veh_path("x2", "icv-1")] == [t + SITE_MS * 10**6]  # over the backbone: 50 ms later
    # after the role's own link: cloud->veh 20 ms for both, the site link's 50 ms on top for x2's
    seen = _hand_over(roster.get("veh").build(sc, "icv-1", T0_NS, 0), _site_links("cloud->veh: delay=20ms"), sends)
    assert seen[keys.veh_path("x1", "icv-1")] == [t + 20 * 10**6]
    assert seen[keys.veh_path("x2", "icv-1")] == [t + (20 + SITE_MS) * 10**6]
    # without a site link nothing is delayed
    assert _hand_over(roster.get("veh").build(sc, "icv-1", T0_NS, 0), {}, sends) == {k: [t] for _, k, _ in sends}


def test_site_latency_delays_at_a_cloud_a_vehicle_in_another_site():
    from common.geo import LocalFrame

    sc = load_scenario("corridor")
    cloud = roster.get("cloud").build(sc, "x2", T0_NS, 0)
    p = sc.sites[1].site_params
    lat, lon = LocalFrame(p.origin_lat_deg, p.origin_lon_deg).to_wgs84(-60.0, -1.75)
    t = T0_NS + 10**9
    ms = 10**6

    def state(at):
        return VehicleState(lat_deg=float(lat), lon_deg=float(lon), heading_deg=90.0, speed_mps=10.0,
                            source="icv-1", stamp_ns=at)

    def intent(at, site, next_site):
        return Intention(approach="W", maneuver="straight", site=site, next_site=next_site, source="icv-1",
                         stamp_ns=at)

    st, it = keys.veh_state("x2", "icv-1"), keys.veh_intent("x2", "icv-1")
    seen = _hand_over(cloud, _site_links(), [
        (t, st, state(t)),  # before any Intention: in the first site of its route, x1
        (t + 10 * ms, it, intent(t + 10 * ms, "x1", "x2")),  # approaching from x1
        (t + 100 * ms, st, state(t + 100 * ms)),
        (t + 200 * ms, it, intent(t + 200 * ms, "x2", "x3")),  # handed over to x2 (still as from x1: the last word)
        (t + 400 * ms, st, state(t + 400 * ms)),  # in x2 now: no backbone
    ])
    d = SITE_MS * ms
    assert seen[st] == [t + d, t + 100 * ms + d, t + 400 * ms]
    assert seen[it] == [t + 10 * ms + d, t + 200 * ms + d]


def test_a_corridor_with_site_latency_hands_over_cooperative_and_counts_the_site_links():
    sc = load_scenario("corridor")
    res = run_virtual(sc, links=_site_links(), duration_s=16.0)
    for vid, sites in (("icv-1", ("x1", "x2")), ("icv-2", ("x3", "x2"))):
        v = res.vehicle(vid)
        assert [m["mode"] for m in v["mode_timeline"]] == ["cooperative"] and not v["collided"]
        [h] = v["handovers"]
        assert (h["from"], h["to"], h["had_path"], h["had_risk"]) == (*sites, True, True)
        link = res.runners[f"veh/{vid}"].counts()["links"]["site->veh"]
        assert link["offered"] > 100 and link["delay_p50_ms"] == link["delay_max_ms"] == SITE_MS
    # x2's cloud heard both vehicles over the backbone as they came; x1's heard icv-1 as it left
    clouds = {s: res.runners[f"cloud/{s}"].counts()["links"]["site->cloud"] for s in ("x1", "x2", "x3")}
    assert clouds["x2"]["offered"] > clouds["x1"]["offered"] > 0 and clouds["x3"]["offered"] > 0
    assert all(c["delay_p50_ms"] == SITE_MS for c in clouds.values())
    # the units: no site link (what they hear of an ICV stands for what they sense of it)
    assert "site->rsu" not in res.runners["rsu/x2-rsu-1"].counts()["links"]


def test_launch_site_latency_is_a_site_link_of_the_vehicles_and_clouds(tmp_path):
    from vrc import launch

    run = launch.Launch(launch.build_parser().parse_args(["corridor", "--site-latency", "50ms",
                                                          "--out", str(tmp_path / "run")]))
    assert {k: v.describe() for k, v in run.links.items()} == {
        "site->veh": "delay=fixed(50ms) loss=0", "site->cloud": "delay=fixed(50ms) loss=0"}
    for role, agent in (("veh", "icv-1"), ("cloud", "x2"), ("rsu", "x2-rsu-1")):  # every impaired agent is told
        argv = run._agent_argv(roster.get(role), agent)
        assert "site->veh: delay=50ms" in argv and "site->cloud: delay=50ms" in argv
    # a --link of its own replaces it; the report's header shows the site links like the others
    run = launch.Launch(launch.build_parser().parse_args(["corridor", "--site-latency", "50ms", "--link",
                                                          "site->veh: delay=80ms", "--out", str(tmp_path / "r")]))
    assert run.links["site->veh"].lo_ns == 80 * 10**6 and run.links["site->cloud"].lo_ns == 50 * 10**6
    s = {"run_folder": "r", "scenario": "corridor", "seed": 1, "duration_s": 1.0, "agents": {}, "vehicles": {},
         "links": {k: v.describe() for k, v in run.links.items()}, "faults": [], "ok": True, "failures": [],
         "mcap": {"path": None, "topics": {}, "messages": 0, "complete": False, "lost": {}}}
    assert "links: site->veh delay=fixed(80ms) loss=0; site->cloud delay=fixed(50ms)" in launch.render_report(s)


@pytest.mark.parametrize("text, fault", [
    ("kill:router@x2@8s", ("kill", "router", "x2", 8.0)),
    ("kill:cloud@x2@8s", ("kill", "cloud", "x2", 8.0)),
    ("stop:rsu@x1@4.5s", ("stop", "rsu", "x1", 4.5)),
    ("restart:router-x3@3s", ("restart", "router-x3", None, 3.0)),  # the older spelling stands
    ("kill:x2-rsu-1@x2@2", ("kill", "x2-rsu-1", "x2", 2.0)),
])
def test_fault_targets_of_a_site_parse(text, fault):
    from vrc.launch import parse_fault

    f = parse_fault(text)
    assert (f.action, f.target, f.site, f.at_s) == fault


def test_a_site_fault_hits_only_that_sites_processes(tmp_path):
    from vrc import launch

    run = launch.Launch(launch.build_parser().parse_args(
        ["corridor", "--fault", "stop:router@x2@8s", "--fault", "stop:rsu@x3@9s", "--out", str(tmp_path / "run")]))
    hit = []

    class Proc:  # a stand-in for the running process: what it was sent
        def __init__(self, name):
            self.name = name

        def poll(self):
            return None

        def send_signal(self, _sig):
            hit.append(self.name)

    for role, agent, site in (("router", "router", None), *(("router", f"router-{s}", s) for s in ("x1", "x2", "x3")),
                              ("cloud", "x2", "x2"), ("rsu", "x2-rsu-1", "x2"), ("rsu", "x3-rsu-1", "x3"),
                              ("rsu", "x3-rsu-2", "x3")):
        c = run._child(role, agent, [], site=site)
        c.proc = Proc(c.name)
    for f in run.faults:
        run._apply(f, f.at_s)
    assert hit == ["router/router-x2", "rsu/x3-rsu-1", "rsu/x3-rsu-2"]


@pytest.mark.parametrize("argv, says", [
    (["corridor", "--fault", "kill:router@x9@8s"], "--fault 'kill:router@x9@8s': no site 'x9' (have: x1, x2, x3)"),
    (["corridor", "--fault", "kill:veh@x2@8s"], "no target 'veh' in site x2"),
    (["corridor", "--fault", "kill:x1-rsu-1@x2@8s"], "no target 'x1-rsu-1' in site x2"),
    (["occluded-pedestrian", "--fault", "kill:cloud@site1@8s"], "no site 'site1' (have: none: not a corridor)"),
    (["corridor", "--fault", "kill:router@x2@@8s"], "expected ACTION:TARGET@TIME or ACTION:TARGET@SITE@TIME"),
    (["occluded-pedestrian", "--site-latency", "50ms"], "--site-latency is for a corridor"),
])
def test_launch_refuses_a_bad_site_fault_or_latency_in_one_line(argv, says, tmp_path, capsys):
    from vrc import launch

    assert launch.main([*argv, "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert says in err and err.startswith("Error: ") and err.count("\n") == 1
