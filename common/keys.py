"""The key-expression layout. Every key the system uses is built here.

| key                                   | message      |
| ------------------------------------- | ------------ |
| vrc/<site>/rsu/<rsu_id>/objects       | ObjectList   |
| vrc/<site>/veh/<veh_id>/state         | VehicleState |
| vrc/<site>/veh/<veh_id>/intent        | Intention    |
| vrc/<site>/cloud/risk                 | RiskMap      |
| vrc/<site>/veh/<veh_id>/path          | PlannedPath  |
| vrc/<site>/map (queryable)            | SiteMap      |
| vrc/<site>/health/<role>/<id>         | Health       |
| vrc/<site>/alive/<role>/<id> (token)  | presence     |
| vrc/<site>/run (queryable)            | t0 (JSON)    |
"""

from __future__ import annotations

import re

from common.errors import ConfigError
from common.messages import Health, Intention, ObjectList, PlannedPath, RiskMap, SiteMap, VehicleState

ROOT = "vrc"
_ID = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


def check_id(value: str, what: str) -> str:
    """Ids become key chunks: no '/', '*', '$', '#', '?' or spaces."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ConfigError(f"{what} {value!r} is not a valid id (letters, digits, '_', '.', '-'; at most 64)")
    return value


def rsu_objects(site: str, rsu_id: str) -> str:
    return f"{ROOT}/{site}/rsu/{rsu_id}/objects"


def veh_state(site: str, veh_id: str) -> str:
    return f"{ROOT}/{site}/veh/{veh_id}/state"


def veh_intent(site: str, veh_id: str) -> str:
    return f"{ROOT}/{site}/veh/{veh_id}/intent"


def veh_path(site: str, veh_id: str) -> str:
    return f"{ROOT}/{site}/veh/{veh_id}/path"


def cloud_risk(site: str) -> str:
    return f"{ROOT}/{site}/cloud/risk"


def site_map(site: str) -> str:
    return f"{ROOT}/{site}/map"


def health(site: str, role: str, agent_id: str) -> str:
    return f"{ROOT}/{site}/health/{role}/{agent_id}"


def alive(site: str, role: str, agent_id: str) -> str:
    return f"{ROOT}/{site}/alive/{role}/{agent_id}"


def run(site: str) -> str:
    """The launcher's start barrier: it answers the run's t0 here once every agent is ready."""
    return f"{ROOT}/{site}/run"


def all_rsu_objects(site: str) -> str:
    return f"{ROOT}/{site}/rsu/*/objects"


def all_veh_states(site: str) -> str:
    return f"{ROOT}/{site}/veh/*/state"


def all_veh_intents(site: str) -> str:
    return f"{ROOT}/{site}/veh/*/intent"


def all_alive(site: str) -> str:
    return f"{ROOT}/{site}/alive/**"


def everything(site: str = "*") -> str:
    return f"{ROOT}/{site}/**"


def schema_for_key(key: str) -> type | None:
    """The message class a concrete key carries (None if the key is not ours)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        return None
    rest = parts[2:]
    if len(rest) == 3 and rest[0] == "rsu" and rest[2] == "objects":
        return ObjectList
    if len(rest) == 3 and rest[0] == "veh":
        return {"state": VehicleState, "intent": Intention, "path": PlannedPath}.get(rest[2])
    if rest == ["cloud", "risk"]:
        return RiskMap
    if rest == ["map"]:
        return SiteMap
    if len(rest) == 3 and rest[0] == "health":
        return Health
    return None


def id_from_key(key: str) -> str:
    """The agent id chunk of rsu/veh/health keys (``vrc/s/rsu/<id>/objects`` -> id)."""
    parts = key.split("/")
    if len(parts) >= 4 and parts[2] in ("rsu", "veh"):
        return parts[3]
    if len(parts) >= 5 and parts[2] in ("health", "alive"):
        return parts[4]
    return ""

