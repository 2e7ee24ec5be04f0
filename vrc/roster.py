"""The roster: every role of the system, listed once.

A role has one name everywhere: in its keys, its Health, its liveliness token, the
router's access rules, ``vrc sim``'s runners, ``vrc launch``'s children, faults and
the run folder's files (``logs/<role>-<id>.log``, ``agents/<role>-<id>.json``,
``io/<role>-<id>.mcap``). The names are those of the key space:

=========  ===============  ====================================================
role       command          what it is
=========  ===============  ====================================================
world      vrc world        runs the world (SUMO or a playback), publishes its truth
rsu        vrc roadside     a roadside unit (one per ``[[rsus]]`` of the scenario)
cloud      vrc cloud        the cloud agent of the site
veh        vrc vehicle      an intelligent connected vehicle (one per ``[[icvs]]``)
referee    vrc referee      scores every vehicle against the truth
recorder   vrc record       records the site's traffic to MCAP (``vrc launch``)
foxglove   vrc foxglove     serves the site to Foxglove over WebSocket (``vrc launch --foxglove``)
gateway    vrc gateway      ETSI CPM/CAM over UDP <-> our messages (``vrc launch --wire etsi``)
launcher   vrc launch       starts and supervises the rest, hands out t0
=========  ===============  ====================================================

What a role sends and receives is declared once, as :class:`common.keys.Topic` values:
by its core (class attributes ``publishes``, ``subscribes`` and, optionally, ``watches``
and ``serves``), or here for the recorder and the launcher, which have none. ``vrc sim``
and ``vrc launch`` start the agent roles from this list (in its order), the launcher's
fault targets are its roles and their ids, and :mod:`vrc.secure` writes the router's
access rules from the declarations, so a core that subscribes to something new is allowed
to receive it without another edit. An agent on another wire (``vrc roadside --wire etsi``)
publishes what that wire's wrapper declares instead (:meth:`Role.on_wire`).

This module imports no core until one is asked for (``vrc``'s start-up stays light).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from common.errors import ConfigError
from common.keys import EVERYTHING, Topic


def _load(ref):
    """``"package.module:name"`` -> the object (imported now); an object stands for itself."""
    if not isinstance(ref, str):
        return ref
    module, _, name = ref.partition(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class Role:
    """One role. ``core`` and ``make`` are ``"module:name"`` references (or the objects):
    the core's class (whose declarations are read) and its factory ``make(scenario,
    agent_id, t0_ns, seed, **options) -> core`` (options a factory does not know are
    ignored, e.g. ``vehicle``: overrides of the ``[vehicle]`` table, ``cycle``: the
    cloud's cycle)."""

    name: str
    ids: Callable  # scenario -> the ids of this role's agents, in start order
    command: str  # `vrc COMMAND` runs one of them
    main: str  # the module whose main(argv) is behind the command
    help: str  # one line for `vrc --help`
    core: str | type | None = None
    make: str | Callable | None = None
    impaired: bool = True  # its receive links are impaired (the referee judges: it sees every state as sent)
    agent: bool = True  # a core on the runner: sim and launch start it; it asks the launcher for t0
    reports: bool = True  # it publishes its Health and declares its liveliness token
    own: dict = field(default_factory=dict)  # the declarations of a role without a core
    wires: dict = field(default_factory=dict)  # wire -> the class wrapping the core on it ("module:name")
    wire: str | None = None  # the wire of this view of the role (on_wire)

    def core_class(self) -> type | None:
        return None if self.core is None else _load(self.core)

    def on_wire(self, wire: str | None) -> Role:
        """The role as its agents run on ``wire``: the wire's wrapper class (``wires``) publishes
        some kinds in another form (its ``instead``: kind -> Topic; a unit on ``--wire etsi``
        sends CPMs instead of ObjectLists), the rest of the declaration stays. A wire the role
        does not have changes nothing."""
        return replace(self, wire=wire) if wire in self.wires else self

    def _declared(self, what: str) -> tuple:
        cls = self.core_class()
        return tuple(getattr(cls, what, ()) if cls is not None else self.own.get(what, ()))

    @property
    def publishes(self) -> tuple[Topic, ...]:
        if self.wire is None:
            return self._declared("publishes")
        instead = getattr(_load(self.wires[self.wire]), "instead", {})
        return tuple(instead.get(t.kind, t) for t in self._declared("publishes"))

    @property
    def subscribes(self) -> tuple[Topic, ...]:
        return self._declared("subscribes")

    @property
    def watches(self) -> tuple[Topic, ...]:
        return self._declared("watches")

    @property
    def serves(self) -> tuple[Topic, ...]:
        return self._declared("serves")  # a dict's keys: Topic -> the core's method that answers it

    @property
    def queries(self) -> tuple[Topic, ...]:
        """What it asks (every agent asks the launcher for t0: the start barrier)."""
        return self._declared("queries") + ((Topic("run"),) if self.agent else ())

    def build(self, scenario, agent_id: str, t0_ns: int, seed: int, **options):
        """A core of this role for one agent."""
        if self.make is None:
            raise ConfigError(f"role {self.name!r} has no core")
        return _load(self.make)(scenario, agent_id, t0_ns, seed, **options)


def _rsu_ids(sc) -> list[str]:
    return [r.id for r in sc.rsus]


def _veh_ids(sc) -> list[str]:
    return [v.id for v in sc.icvs]


def _cloud_ids(sc) -> list[str]:
    """One cloud, or on a corridor one per site, named as its site."""
    return [s.site_id for s in getattr(sc, "sites", ())] or ["cloud"]


ROLES: dict[str, Role] = {}


def register(role: Role) -> Role:
    """Add a role (a name already taken is an error). The order of registration is the
    order in which sim and launch start the agents."""
    if role.name in ROLES:
        raise ConfigError(f"role {role.name!r} is already in the roster")
    ROLES[role.name] = role
    return role


def unregister(name: str) -> None:
    ROLES.pop(name, None)


def _world_ids(sc) -> list[str]:
    """The world: a SUMO scenario's always; a scripted one's when it has actors and something
    senses them (a unit or a vehicle that does not replay recorded detections)."""
    if getattr(sc, "world", None) is not None:
        return ["world"]
    actors = bool(sc.actors) or any(p.actors for p in getattr(sc, "sites", ()))
    senses = any(r.replay is None for r in sc.rsus) or any(v.onboard is None and v.loop != "open" for v in sc.icvs)
    return ["world"] if actors and senses else []


register(Role("world", _world_ids, "world",
              "world_agent.main", "run the world (a SUMO simulation or a scripted playback), publish its ground truth",
              core="world_agent.core:WorldCore", make="world_agent.main:make_core", impaired=False))
register(Role("rsu", _rsu_ids, "roadside", "roadside_agent.main", "run one roadside unit",
              core="roadside_agent.core:RoadsideCore", make="roadside_agent.main:make_core",
              wires={"etsi": "gateway.etsi.wire:EtsiWireCore"}))
register(Role("cloud", _cloud_ids, "cloud", "cloud_agent.main", "run the cloud agent",
              core="cloud_agent.core:CloudCore", make="cloud_agent.main:make_core"))
register(Role("veh", _veh_ids, "vehicle", "vehicle_agent.main", "run one vehicle",
              core="vehicle_agent.core:VehicleCore", make="vehicle_agent.main:make_core"))
register(Role("referee", lambda sc: ["referee"], "referee", "vrc.referee",
              "score every vehicle against the scenario's truth: collisions, smallest gaps",
              core="vrc.referee:RefereeCore", make="vrc.referee:make_core", impaired=False))
register(Role("recorder", lambda sc: ["recorder"], "record", "vrc.tools.record",
              "record key expressions to an MCAP file",
              agent=False, own={"subscribes": (EVERYTHING,), "queries": (Topic("map"),)}))
register(Role("launcher", lambda sc: ["launcher"], "launch", "vrc.launch",
              "run a scenario as separate processes, recorded to MCAP", agent=False, reports=False,
              own={"subscribes": (Topic("health"),), "watches": (Topic("alive"),), "serves": (Topic("run"),)}))
register(Role("foxglove", lambda sc: ["foxglove"], "foxglove", "vrc.interop.live",
              "serve a live site to Foxglove over WebSocket (vrc launch --foxglove starts it)", agent=False,
              own={"subscribes": (Topic("objects"), Topic("state"), Topic("path"), Topic("risk"), Topic("health")),
                   "queries": (Topic("map"),)}))
# the site's ETSI gateway (vrc launch --wire etsi starts it): the units' CPMs out to UDP and back in as their
# ObjectLists; it may read what it bridges out (objects, CPMs, states) but speaks for no vehicle (a CAM from
# outside cannot pose as one of the site's vehicles)
register(Role("gateway", lambda sc: ["etsi"], "gateway", "gateway.main",
              "bridge ETSI CPM/CAM datagrams (UDP) and the site's messages (vrc launch --wire etsi starts one)",
              agent=False, own={"publishes": (Topic("objects"),),
                                "subscribes": (Topic("cpm"), Topic("objects"), Topic("state"))}))


def get(name: str) -> Role:
    try:
        return ROLES[name]
    except KeyError:
        raise ConfigError(f"no role {name!r} in the roster (have: {', '.join(ROLES)})") from None


def agents() -> list[Role]:
    """The roles sim and launch start, in order."""
    return [r for r in ROLES.values() if r.agent]


def unit(role: str, agent_id: str) -> str:
    """How one agent is named in a run: ``rsu/rsu-1`` (its runner, child and summary entry)."""
    return f"{role}/{agent_id}"


def file_stem(role: str, agent_id: str) -> str:
    """Its files in a run folder: ``rsu-rsu-1`` (``.log``, ``.json``, ``.mcap``)."""
    return f"{role}-{agent_id}"
