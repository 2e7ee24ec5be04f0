"""common.keys builds every key and parses it back; no other module spells or splits one."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from common import keys
from common.errors import ConfigError
from common.messages import Health, Intention, ObjectList, PlannedPath, RiskMap, SignalState, SiteMap, VehicleState

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("common", "runtime", "roadside_agent", "cloud_agent", "vehicle_agent", "vrc", "gateway")
KEYS_MODULE = REPO / "common" / "keys.py"


@pytest.mark.parametrize("key,kind,role,ident,schema,sender", [
    (keys.rsu_objects("x1", "rsu-1"), "objects", "rsu", "rsu-1", ObjectList, "rsu"),
    (keys.rsu_signal("x1", "rsu-1"), "signal", "rsu", "rsu-1", SignalState, "rsu"),
    (keys.veh_state("x1", "icv-1"), "state", "veh", "icv-1", VehicleState, "veh"),
    (keys.veh_intent("x1", "icv-1"), "intent", "veh", "icv-1", Intention, "veh"),
    (keys.veh_path("x1", "icv-1"), "path", "veh", "icv-1", PlannedPath, "cloud"),
    (keys.cloud_risk("x1"), "risk", "cloud", "", RiskMap, "cloud"),
    (keys.site_map("x1"), "map", "", "", SiteMap, "cloud"),
    (keys.health("x1", "referee", "referee"), "health", "referee", "referee", Health, "referee"),
    (keys.alive("x1", "rsu", "rsu-2"), "alive", "rsu", "rsu-2", None, "rsu"),
    (keys.run("x1"), "run", "", "", None, "launcher"),
])
def test_every_key_parses_back(key, kind, role, ident, schema, sender):
    k = keys.parse(key)
    assert (k.site, k.kind, k.role, k.id) == ("x1", kind, role, ident)
    assert k.schema is schema and keys.schema_for_key(key) is schema and k.sender == sender
    assert keys.id_from_key(key) == ident
    assert keys.build(kind, "x1", ident or keys.ANY, role or keys.ANY) == key or kind in ("risk", "map", "run")


def test_the_wire_layout_is_unchanged():
    """The keys are on the wire and in the golden recordings: their spelling must not move."""
    assert keys.rsu_objects("x1", "rsu-1") == "vrc/x1/rsu/rsu-1/objects"
    assert keys.rsu_signal("x1", "rsu-1") == "vrc/x1/rsu/rsu-1/signal"
    assert keys.veh_state("x1", "a") == "vrc/x1/veh/a/state"
    assert keys.veh_intent("x1", "a") == "vrc/x1/veh/a/intent"
    assert keys.veh_path("x1", "a") == "vrc/x1/veh/a/path"
    assert keys.cloud_risk("x1") == "vrc/x1/cloud/risk"
    assert keys.site_map("x1") == "vrc/x1/map"
    assert keys.health("x1", "rsu", "r") == "vrc/x1/health/rsu/r"
    assert keys.alive("x1", "rsu", "r") == "vrc/x1/alive/rsu/r"
    assert keys.run("x1") == "vrc/x1/run"
    assert keys.all_veh_states("x1") == "vrc/x1/veh/*/state"
    assert keys.everything() == "vrc/*/**" and keys.everything("x1") == "vrc/x1/**"


@pytest.mark.parametrize("key", ["", "vrc", "vrc/x1", "other/x1/rsu/a/objects", "vrc/x1/rsu/a/fix",
                                 "vrc/x1/rsu/a/objects/more", "vrc/x1/veh/a", "vrc/x1/cloud/plan",
                                 "vrc/x1/health/rsu", "vrc/x1/map/x", "vrc/x1/objects"])
def test_a_foreign_key_is_none(key):
    assert keys.parse(key) is None and keys.schema_for_key(key) is None
    assert keys.id_from_key(key) == "" and keys.sender_role(key) == "other"


def test_topics_spell_one_agents_expressions():
    assert keys.Topic("path", keys.SELF).expr("x1", "icv-1") == "vrc/x1/veh/icv-1/path"
    assert keys.Topic("path").expr("x1", "icv-1") == "vrc/x1/veh/*/path"
    assert keys.Topic("alive", role="rsu").expr("x1", "cloud") == "vrc/x1/alive/rsu/*"
    assert keys.Topic("health", keys.SELF, keys.SELF).expr("x1", "r", "rsu") == keys.health("x1", "rsu", "r")
    assert keys.EVERYTHING.expr("x1", "recorder") == "vrc/x1/**"
    with pytest.raises(ConfigError, match="no key kind"):
        keys.Topic("objcts")


# --------------------------------------------------------------------------- no key outside keys.py
_KEYISH = re.compile(r"^vrc/|/(rsu|veh)/[^/]+/(objects|state|intent|path)\b|/cloud/risk|/(health|alive)/|/(map|run)$")


def _template(node: ast.AST) -> str | None:
    """The literal text of an f-string ('{}' for each value), of a string constant, or of a
    '+' of strings; None for anything else."""
    if isinstance(node, ast.JoinedStr):
        return "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        left, right = _template(node.left), _template(node.right)
        if left is None and right is None:
            return None
        return (left if left is not None else "{}") + (right if right is not None else "{}")
    return None


def key_spellings(source: str) -> list[tuple[int, str]]:
    """(line, text) of every place in ``source`` that builds or splits a key by hand:
    an f-string or a '+' that looks like a key, a string constant that is one (``vrc/...``),
    or a ``.split("/")`` of something called a key or topic."""
    tree = ast.parse(source)
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
                  and n.body and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    found, inside = [], set()
    for node in ast.walk(tree):
        if id(node) in docstrings or id(node) in inside:
            continue
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "split" \
                and node.args and isinstance(node.args[0], ast.Constant) and node.args[0].value == "/":
            if re.search(r"key|topic", ast.unparse(node.func.value), re.I):
                found.append((node.lineno, ast.unparse(node)))
            continue
        if isinstance(node, (ast.JoinedStr, ast.BinOp)):
            text = _template(node)
            if text is not None:
                inside.update(id(n) for n in ast.walk(node))
                if " " not in text and _KEYISH.search(text):
                    found.append((node.lineno, text))
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            if re.match(r"^vrc/\S*$", node.value):
                found.append((node.lineno, node.value))
    return sorted(found)


def test_the_scan_finds_a_key_spelled_by_hand():
    src = '''
def f(site, vid, key, m):
    """vrc/<site>/veh/<id>/state is fine in a docstring."""
    a = f"vrc/{site}/veh/{vid}/state"
    b = f"{ROOT}/{site}/cloud/risk"
    c = "vrc/" + site + "/map"
    d = "vrc/**"
    e = key.split("/")[3]
    g = m.topic.split("/")
    h = f"/veh/{vid}/state"
    ok = (f"/rsu/{vid}/fix", "/risk", f"logs/{vid}.log", "text with vrc/<site>/run in it", path.split("/"))
'''
    assert [line for line, _ in key_spellings(src)] == [4, 5, 6, 7, 8, 9, 10]


def test_no_module_spells_a_key_outside_common_keys():
    offenders = []
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            if path == KEYS_MODULE:
                continue
            for line, text in key_spellings(path.read_text()):
                offenders.append(f"{path.relative_to(REPO)}:{line}: {text}")
    assert not offenders, "keys are built and parsed in common/keys.py only:\n" + "\n".join(offenders)
