"""The key-expression layout. Every key the system uses is built here, and every key
it receives is read here (:func:`parse`); no other module spells a key.

| kind      | key                                   | message      | sent by   |
| --------- | ------------------------------------- | ------------ | --------- |
| `objects` | vrc/<site>/rsu/<rsu_id>/objects       | ObjectList   | rsu       |
| `cpm`     | vrc/<site>/rsu/<rsu_id>/cpm           | EtsiPdu      | rsu       |
| `state`   | vrc/<site>/veh/<veh_id>/state         | VehicleState | veh       |
| `intent`  | vrc/<site>/veh/<veh_id>/intent        | Intention    | veh       |
| `path`    | vrc/<site>/veh/<veh_id>/path          | PlannedPath  | cloud     |
| `risk`    | vrc/<site>/cloud/risk                 | RiskMap      | cloud     |
| `map`     | vrc/<site>/map (queryable)            | SiteMap      | cloud     |
| `health`  | vrc/<site>/health/<role>/<id>         | Health       | <role>    |
| `alive`   | vrc/<site>/alive/<role>/<id> (token)  | presence     | <role>    |
| `run`     | vrc/<site>/run (queryable)            | t0 (JSON)    | launcher  |
| `truth`   | vrc/<site>/world/truth                | WorldTruth   | world     |
| `signal`  | vrc/<site>/rsu/<rsu_id>/signal        | SignalState  | rsu       |

``truth`` exists only in simulation: the world agent's ground truth (a SUMO world), which
roadside units sense from and the referee measures against.

A role declares what it sends and receives as :class:`Topic` values (a kind and whose
keys: its own, ``SELF``, or anyone's, ``ANY``); :meth:`Topic.expr` turns one into the
key expression of one agent, so the cores' subscriptions, the router's access rules and
the launcher's watches are all spelled from the same declaration.
"""

from __future__ import annotations

import functools
import re
from collections.abc import Callable
from dataclasses import dataclass

from common.errors import ConfigError
from common.messages import (
    EtsiPdu,
    Health,
    Intention,
    ObjectList,
    PlannedPath,
    RiskMap,
    SignalState,
    SiteMap,
    VehicleState,
    WorldTruth,
)

ROOT = "vrc"
ANY = "*"  # any id (or role) in this chunk
SELF = "$self"  # in a declaration: the declaring agent's own id ('$' is never in an id)
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")

# kind -> the chunks after the site; "<id>" and "<role>" are filled in
_LAYOUT: dict[str, tuple[str, ...]] = {
    "objects": ("rsu", "<id>", "objects"),
    "cpm": ("rsu", "<id>", "cpm"),  # a unit on --wire etsi: its detections as CPMs
    "signal": ("rsu", "<id>", "signal"),  # the states of the traffic signals a unit serves
    "state": ("veh", "<id>", "state"),
    "intent": ("veh", "<id>", "intent"),
    "path": ("veh", "<id>", "path"),
    "risk": ("cloud", "risk"),
    "map": ("map",),
    "health": ("health", "<role>", "<id>"),
    "alive": ("alive", "<role>", "<id>"),
    "run": ("run",),
    "truth": ("world", "truth"),  # simulation only: the world agent's ground truth
}
KINDS = tuple(_LAYOUT)
# who sends on a kind (None: the key's own role chunk)
_SENDER = {"objects": "rsu", "cpm": "rsu", "state": "veh", "intent": "veh", "path": "cloud", "risk": "cloud",
           "map": "cloud", "health": None, "alive": None, "run": "launcher", "truth": "world",
           "signal": "rsu"}
_SCHEMA: dict[str, type] = {"objects": ObjectList, "cpm": EtsiPdu, "state": VehicleState, "intent": Intention,
                            "path": PlannedPath, "risk": RiskMap, "map": SiteMap, "health": Health,
                            "truth": WorldTruth, "signal": SignalState}
# kinds whose first chunk is the role
_FIXED_ROLE = ("objects", "cpm", "state", "intent", "path", "risk", "truth", "signal")
_BY_SHAPE = {(len(chunks), chunks[0], chunks[-1] if chunks[-1][0] != "<" else None): kind
             for kind, chunks in _LAYOUT.items()}


def check_id(value: str, what: str) -> str:
    """Ids become key chunks: no '/', '*', '$', '#', '?' or spaces."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ConfigError(f"{what} {value!r} is not a valid id (letters, digits, '_', '.', '-'; at most 64)")
    return value


def build(kind: str, site: str, agent_id: str = ANY, role: str = ANY) -> str:
    """The key (or, with ``ANY`` chunks, the key expression) of one kind. ``agent_id`` is the
    id chunk of kinds that have one, ``role`` the role chunk of ``health`` and ``alive``."""
    try:
        chunks = _LAYOUT[kind]
    except KeyError:
        raise ConfigError(f"no key kind {kind!r} (have: {', '.join(KINDS)})") from None
    fill = {"<id>": agent_id, "<role>": role}
    return "/".join((ROOT, site, *(fill.get(c, c) for c in chunks)))


def everything(site: str = ANY) -> str:
    """Every key of a site (or, by default, of every site)."""
    return f"{ROOT}/{site}/**"


@dataclass(frozen=True)
class Key:
    """A key read back: its site, kind, role chunk and id chunk ("" where the kind has none)."""

    site: str
    kind: str
    role: str
    id: str

    @property
    def sender(self) -> str:
        """The role that publishes on this key (a path is the cloud's, for one vehicle)."""
        return _SENDER[self.kind] or self.role

    @property
    def schema(self) -> type | None:
        """The message class the key carries (None for presence and the start barrier)."""
        return _SCHEMA.get(self.kind)


@functools.lru_cache(maxsize=4096)  # an agent sees a few dozen keys, again and again
def parse(key: str) -> Key | None:
    """The parts of one of our keys, or None if ``key`` does not have our layout."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    rest = parts[2:]
    kind = _BY_SHAPE.get((len(rest), rest[0], rest[-1])) or _BY_SHAPE.get((len(rest), rest[0], None))
    if kind is None:
        return None
    chunks = _LAYOUT[kind]
    if any(c[0] != "<" and c != r for c, r in zip(chunks, rest, strict=True)):
        return None
    got = {c: r for c, r in zip(chunks, rest, strict=True) if c[0] == "<"}
    role = got.get("<role>", chunks[0] if kind in _FIXED_ROLE else "")
    return Key(parts[1], kind, role, got.get("<id>", ""))


def schema_for_key(key: str) -> type | None:
    """The message class a concrete key carries (None if the key is not ours)."""
    k = parse(key)
    return None if k is None else k.schema


def id_from_key(key: str) -> str:
    """The agent id chunk of rsu/veh/health/alive keys (``vrc/s/rsu/<id>/objects`` -> id; else "")."""
    k = parse(key)
    return "" if k is None else k.id


def sender_role(key: str) -> str:
    """Which role sends on a key: rsu, veh or cloud (health keys: their role chunk); "other"
    for a key that is not a message of ours (presence, the start barrier, a foreign key)."""
    k = parse(key)
    return "other" if k is None or k.kind in ("alive", "run") else k.sender


@dataclass(frozen=True)
class Topic:
    """One line of a role's declaration: a kind of key and whose (``SELF``: the declaring
    agent's own id; ``ANY``: every agent's). ``role`` is the role chunk of health and alive."""

    kind: str
    of: str = ANY
    role: str = ANY

    def __post_init__(self) -> None:
        if self.kind not in _LAYOUT and self.kind != "all":
            raise ConfigError(f"no key kind {self.kind!r} (have: {', '.join(KINDS)}, all)")

    def expr(self, site: str, agent_id: str, role: str | None = None) -> str:
        """The key expression of this topic for agent ``agent_id`` (of ``role``) at ``site``."""
        if self.kind == "all":
            return everything(site)
        who = agent_id if self.of == SELF else self.of
        chunk = (role or ANY) if self.role == SELF else self.role
        return build(self.kind, site, who, chunk)


EVERYTHING = Topic("all")  # every key of the site (the recorder)


def exprs(topics: tuple[Topic, ...] | list[Topic], site: str, agent_id: str, role: str | None = None) -> list[str]:
    """The key expressions of some topics for one agent."""
    return [t.expr(site, agent_id, role) for t in topics]


def queryables(core) -> dict[str, Callable]:
    """What a core answers, for its runner: key expression -> the method that answers it,
    from the core's ``serves`` declaration (Topic -> that method's name)."""
    serves = getattr(core, "serves", None) or {}
    return {t.expr(core.site, core.agent_id, core.role): getattr(core, name) for t, name in serves.items()}


# -- the builders by name (what the cores and tools call) --------------------------------
def rsu_objects(site: str, rsu_id: str) -> str:
    return build("objects", site, rsu_id)


def rsu_cpm(site: str, rsu_id: str) -> str:
    return build("cpm", site, rsu_id)


def all_rsu_cpms(site: str) -> str:
    return build("cpm", site)


def veh_state(site: str, veh_id: str) -> str:
    return build("state", site, veh_id)


def veh_intent(site: str, veh_id: str) -> str:
    return build("intent", site, veh_id)


def veh_path(site: str, veh_id: str) -> str:
    return build("path", site, veh_id)


def cloud_risk(site: str) -> str:
    return build("risk", site)


def site_map(site: str) -> str:
    return build("map", site)


def health(site: str, role: str, agent_id: str) -> str:
    return build("health", site, agent_id, role)


def alive(site: str, role: str, agent_id: str) -> str:
    return build("alive", site, agent_id, role)


def run(site: str) -> str:
    """The launcher's start barrier: it answers the run's t0 here once every agent is ready."""
    return build("run", site)


def rsu_signal(site: str, rsu_id: str) -> str:
    return build("signal", site, rsu_id)


def all_rsu_objects(site: str) -> str:
    return build("objects", site)


def all_veh_states(site: str) -> str:
    return build("state", site)


def all_veh_intents(site: str) -> str:
    return build("intent", site)


def all_veh_paths(site: str) -> str:
    return build("path", site)


def world_truth(site: str) -> str:
    """The world agent's ground truth (simulation only)."""
    return build("truth", site)


def all_alive(site: str) -> str:
    return f"{ROOT}/{site}/alive/**"
