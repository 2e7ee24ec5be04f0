"""vrc.roster lists every role once; sim, launch, the fault targets and the router's access
rules all come from it, and access control is written from what each core declares."""

from __future__ import annotations

import pytest
import zenoh

from common import keys, messages
from common.errors import ConfigError
from common.scenario import load_scenario
from vrc import roster
from vrc.launch import Launch, build_parser
from vrc.secure import Principal, principals_of, rules_for
from vrc.sim import run_virtual


@pytest.fixture(scope="module")
def sc():
    return load_scenario("occluded-pedestrian")


def allowed(rules: list[dict], message: str, flow: str, keyexpr: str) -> bool:
    """The router's verdict on ``keyexpr``: some rule of the principal allows that message
    and flow on a key expression that includes it (a narrower rule denies a wider declaration)."""
    want = zenoh.KeyExpr(keyexpr)
    return any(message in r["messages"] and flow in r["flows"] and any(zenoh.KeyExpr(k).includes(want)
                                                                       for k in r["key_exprs"]) for r in rules)


def test_one_name_per_role():
    assert list(roster.ROLES) == ["world", "rsu", "cloud", "veh", "referee", "recorder", "launcher", "foxglove",
                                  "gateway"]
    assert [r.name for r in roster.agents()] == ["world", "rsu", "cloud", "veh", "referee"]
    for role in roster.ROLES.values():
        assert role.name in messages.ROLES, f"{role.name}: its Health would not decode (common.messages.ROLES)"
        if role.core is not None:
            assert role.core_class().role == role.name
    assert roster.unit("rsu", "rsu-1") == "rsu/rsu-1" and roster.file_stem("rsu", "rsu-1") == "rsu-rsu-1"
    with pytest.raises(ConfigError, match="no role 'roadside'"):
        roster.get("roadside")
    with pytest.raises(ConfigError, match="already"):
        roster.register(roster.get("rsu"))


def test_every_agent_is_allowed_what_its_core_does(sc):
    """What each core subscribes to, watches and answers, and every key it published in a
    virtual run, is allowed by the rules vrc.secure writes for it."""
    res = run_virtual(sc, duration_s=3.0)
    seen = set()
    for name, runner in res.runners.items():
        core = runner.core
        rules = rules_for(Principal(core.role, core.agent_id), sc.site_id)
        for ke in core.subscriptions():
            assert allowed(rules, "declare_subscriber", "ingress", ke), (name, ke)
            assert allowed(rules, "put", "egress", ke), (name, ke)
        if core.alive_watch:
            assert allowed(rules, "declare_liveliness_subscriber", "ingress", core.alive_watch), name
        for ke in keys.queryables(core):
            assert allowed(rules, "declare_queryable", "ingress", ke), (name, ke)
        assert allowed(rules, "liveliness_token", "ingress", keys.alive(sc.site_id, core.role, core.agent_id))
        assert allowed(rules, "query", "ingress", keys.run(sc.site_id)), name  # the start barrier
        for key in runner.counts()["sent"]:
            assert allowed(rules, "put", "ingress", key), (name, key)
            seen.add(keys.parse(key).kind)
        # and nothing another agent of the same role owns
        other = "someone-else"
        for t in roster.get(core.role).publishes:
            if t.of == keys.SELF:
                assert not allowed(rules, "put", "ingress", t.expr(sc.site_id, other)), (name, t)
    assert seen == {"truth", "objects", "state", "intent", "risk", "path", "health"}  # the world's truth too


def test_a_core_that_subscribes_to_more_is_allowed_it(sc, monkeypatch):
    """Access control follows the declaration: nothing to re-spell in vrc.secure."""
    from roadside_agent.core import RoadsideCore

    p = Principal("rsu", "rsu-1")
    assert not allowed(rules_for(p, sc.site_id), "put", "egress", keys.cloud_risk(sc.site_id))
    monkeypatch.setattr(RoadsideCore, "subscribes", RoadsideCore.subscribes + (keys.Topic("risk"),))
    core = roster.get("rsu").build(sc, "rsu-1", 0, 0)
    assert keys.cloud_risk(sc.site_id) in core.subscriptions()
    assert allowed(rules_for(p, sc.site_id), "put", "egress", keys.cloud_risk(sc.site_id))


def test_the_recorder_and_the_launcher(sc):
    site = sc.site_id
    rec = rules_for(Principal("recorder", "recorder"), site)
    assert allowed(rec, "put", "egress", keys.everything(site))
    assert allowed(rec, "query", "ingress", keys.site_map(site))
    assert not allowed(rec, "put", "ingress", keys.cloud_risk(site))
    lau = rules_for(Principal("launcher", "launcher"), site)
    watch = keys.exprs(roster.get("launcher").watches, site, "launcher")[0]
    assert allowed(lau, "declare_liveliness_subscriber", "ingress", watch)
    assert allowed(lau, "declare_subscriber", "ingress", keys.health(site, "recorder", "recorder"))
    assert allowed(lau, "declare_queryable", "ingress", keys.run(site))
    assert not allowed(lau, "put", "ingress", keys.health(site, "launcher", "launcher"))  # it reports nothing
    assert [(p.role, p.name) for p in principals_of(sc)] == (
        [("world", "world")] + [("rsu", r.id) for r in sc.rsus] + [("cloud", "cloud")]
        + [("veh", v.id) for v in sc.icvs] + [("referee", "referee"), ("recorder", "recorder"),
                                               ("launcher", "launcher"), ("foxglove", "foxglove"), ("gateway", "etsi")])
    fox = rules_for(Principal("foxglove", "foxglove"), site)  # the live server: the site's messages and the map
    for key in (keys.cloud_risk(site), keys.veh_state(site, "icv-1"), keys.veh_path(site, "icv-1"),
                keys.rsu_objects(site, "rsu-1"), keys.health(site, "cloud", "cloud")):
        assert allowed(fox, "put", "egress", key)
    assert allowed(fox, "query", "ingress", keys.site_map(site))
    assert allowed(fox, "put", "ingress", keys.health(site, "foxglove", "foxglove"))
    assert not allowed(fox, "put", "ingress", keys.cloud_risk(site))
    with pytest.raises(ConfigError, match="no access rules for role 'roadside'"):
        rules_for(Principal("roadside", "rsu-1"), site)


def test_launch_names_each_unit_once_and_takes_roles_as_fault_targets(sc, tmp_path):
    args = build_parser().parse_args(["--out", str(tmp_path), "--log-io", "--fault", "kill:referee@2s",
                                      "--fault", "stop:veh@1s", "--fault", "kill:rsu-2@1s"])
    launch = Launch(args)
    role = roster.get("rsu")
    argv = launch._agent_argv(role, "rsu-1")
    assert argv[0] == "roadside"  # the command a user types
    child = launch._child(role.name, "rsu-1", argv)
    assert child.name == "rsu/rsu-1"
    assert child.log_path == tmp_path / "logs" / "rsu-rsu-1.log"
    assert argv[argv.index("--log-io") + 1] == str(tmp_path / "io" / "rsu-rsu-1.mcap")
    assert child.summary_path(1) == tmp_path / "agents" / "rsu-rsu-1.json"
    with pytest.raises(ConfigError, match=r"no target 'roadside' \(have: .*referee.*rsu-1.*veh"):
        Launch(build_parser().parse_args(["--out", str(tmp_path), "--fault", "kill:roadside@1s"]))


def test_a_unit_on_the_etsi_wire_and_the_gateway(sc, tmp_path):
    """--wire etsi: a unit may put its CPMs and no longer ObjectLists; the gateway may put the
    units' ObjectLists and read their CPMs, but may speak for no vehicle; vrc launch starts the
    units on that wire."""
    from gateway.etsi.wire import EtsiWireCore

    site = sc.site_id
    assert [p.wire for p in principals_of(sc, "etsi") if p.role == "rsu"] == ["etsi"] * len(sc.rsus)
    assert {p.wire for p in principals_of(sc, "etsi") if p.role != "rsu"} == {None}
    unit = rules_for(Principal("rsu", "rsu-1", "etsi"), site)
    assert allowed(unit, "put", "ingress", keys.rsu_cpm(site, "rsu-1"))
    assert not allowed(unit, "put", "ingress", keys.rsu_objects(site, "rsu-1"))
    assert not allowed(unit, "put", "ingress", keys.rsu_cpm(site, "rsu-2"))
    core = roster.get("rsu").build(sc, "rsu-1", 0, 0, wire="etsi")
    assert isinstance(core, EtsiWireCore)
    for ke in core.subscriptions():  # what the wrapped core receives is still allowed
        assert allowed(unit, "declare_subscriber", "ingress", ke) and allowed(unit, "put", "egress", ke)
    assert roster.get("rsu").on_wire("msgpack") is roster.get("rsu")
    assert roster.get("cloud").on_wire("etsi") is roster.get("cloud")
    gw = rules_for(Principal("gateway", "etsi"), site)
    for r in sc.rsus:
        assert allowed(gw, "put", "ingress", keys.rsu_objects(site, r.id))
        assert allowed(gw, "declare_subscriber", "ingress", keys.all_rsu_cpms(site))
    assert allowed(gw, "put", "egress", keys.rsu_cpm(site, "rsu-1"))
    assert allowed(gw, "put", "ingress", keys.health(site, "gateway", "etsi"))
    assert allowed(gw, "liveliness_token", "ingress", keys.alive(site, "gateway", "etsi"))
    assert not allowed(gw, "put", "ingress", keys.veh_state(site, "icv-1"))
    assert not allowed(gw, "put", "ingress", keys.cloud_risk(site))
    assert not allowed(gw, "query", "ingress", keys.run(site))  # no t0: it only bridges
    launch = Launch(build_parser().parse_args(["--out", str(tmp_path), "--wire", "etsi"]))
    argv = launch._agent_argv(roster.get("rsu"), "rsu-1")
    assert argv[argv.index("--wire") + 1] == "etsi"
    assert "--wire" not in launch._agent_argv(roster.get("cloud"), "cloud")
    assert "--wire" not in Launch(build_parser().parse_args(["--out", str(tmp_path)]))._agent_argv(
        roster.get("rsu"), "rsu-1")
