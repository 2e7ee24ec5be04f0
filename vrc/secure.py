"""The secure deployment profile: mutual TLS (or user/password over TLS) and router
access control by role, default deny.

Who may do what (``S`` = the site, the name is the certificate's CN or the user name).
The rules are written from each role's declaration in the roster (``vrc.roster``: a core's
``publishes``, ``subscribes``, ``watches`` and ``serves``), never spelled here, so a core
that starts receiving something new is allowed to receive it. Today that gives:

==============  =============================================  ==========================================
role (name)     may publish (put) / declare                    may receive
==============  =============================================  ==========================================
rsu <id>        ``vrc/S/rsu/<id>/objects``, Health, token      VehicleStates ``vrc/S/veh/*/state``
veh <id>        ``vrc/S/veh/<id>/state``, ``.../intent``,      the RiskMap ``vrc/S/cloud/risk`` and its
                its Health, its token                          own path ``vrc/S/veh/<id>/path``
cloud <id>      ``vrc/S/cloud/risk``, ``vrc/S/veh/*/path``,    detections, states, intents, roadside
                answers ``vrc/S/map``, its Health, its token   presence ``vrc/S/alive/rsu/*``
recorder <id>   nothing but its own Health and token           everything under ``vrc/S/**``, the map
referee <id>    nothing but its own Health and token           VehicleStates ``vrc/S/veh/*/state``
gateway <id>    ObjectLists ``vrc/S/rsu/*/objects`` (the       the units' CPMs ``vrc/S/rsu/*/cpm``,
                units' CPMs read back), Health, token          ObjectLists and VehicleStates (it bridges
                                                               them out to UDP)
launcher        answers ``vrc/S/run`` (t0, the start barrier)  Health ``vrc/S/health/*/*``, presence
                                                               ``vrc/S/alive/*/*`` (to supervise)
==============  =============================================  ==========================================

Every agent on the runner (rsu, cloud, veh, referee) may also ask ``vrc/S/run`` for t0. A
unit on ``--wire etsi`` (``Principal.wire``) publishes its CPMs ``vrc/S/rsu/<id>/cpm``
instead of ObjectLists (what its wrapper declares, :meth:`vrc.roster.Role.on_wire`). The
gateway may publish no VehicleState: a CAM that reaches it from outside cannot pose as one
of the site's vehicles under this profile.

Everything else is denied by the router, which drops a forbidden put without telling
the sender (docs/security.md). :func:`make_profile` writes the certificates (with
``deploy/secure/make-certs.sh``), the router's config and one client config per
agent into a folder; ``vrc launch --secure`` calls it for every run.
"""

from __future__ import annotations

import argparse
import json
import secrets
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from common import keys
from common.errors import ConfigError
from common.keys import check_id
from vrc import roster

SCRIPT = Path(__file__).resolve().parents[1] / "deploy" / "secure" / "make-certs.sh"
MODES = ("mtls", "usrpwd")

_PUT = ["put", "delete"]


@dataclass(frozen=True)
class Principal:
    role: str  # a role of the roster: rsu, cloud, veh, referee, recorder, launcher, gateway
    name: str  # certificate CN / user name = agent id
    wire: str | None = None  # the wire it runs on, where its role has one (rsu: "etsi")


def _rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict:
    return {"id": rid, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": key_exprs}


def rules_for(p: Principal, site: str) -> list[dict]:
    """The allow rules of one principal (ingress = what it sends, egress = what it gets),
    from its role's declaration in the roster."""
    try:
        role = roster.get(p.role).on_wire(p.wire)
    except ConfigError:
        raise ConfigError(f"no access rules for role {p.role!r}") from None

    def ke(topics) -> list[str]:
        return keys.exprs(list(topics), site, p.name, p.role)

    out: list[dict] = []
    pub = ke(role.publishes) + ([keys.health(site, p.role, p.name)] if role.reports else [])
    if pub:
        out.append(_rule("pub", _PUT, ["ingress"], pub))
    if role.reports:
        out.append(_rule("token", ["liveliness_token"], ["ingress"], [keys.alive(site, p.role, p.name)]))
    if sub := ke(role.subscribes):  # subscribing: the declaration in, the samples out
        out += [_rule("sub", ["declare_subscriber"], ["ingress"], sub),
                _rule("sub_data", ["put", "delete"], ["egress"], sub)]
    if watch := ke(role.watches):  # a liveliness subscriber with history
        out += [_rule("watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], watch),
                _rule("watch_data", ["liveliness_token", "reply"], ["egress"], watch)]
    if serve := ke(role.serves):  # a queryable: declared and answering, the queries out to it
        out += [_rule("serve", ["declare_queryable", "reply"], ["ingress"], serve),
                _rule("serve_q", ["query"], ["egress"], serve)]
    if ask := ke(role.queries):  # asking (the start barrier's t0, the recorder's map): the query in, replies out
        out += [_rule("query", ["query"], ["ingress"], ask), _rule("query_r", ["reply"], ["egress"], ask)]
    for i, r in enumerate(out):
        r["id"] = f"{p.role}.{p.name}.{r['id']}.{i}"
    return out


def access_control(principals: list[Principal], site: str, mode: str = "mtls") -> dict:
    """The router's ``access_control`` section: default deny, a policy per principal."""
    rules, subjects, policies = [], [], []
    for p in principals:
        rs = rules_for(p, site)
        rules += rs
        sid = f"subject.{p.role}.{p.name}"
        subjects.append({"id": sid, ("cert_common_names" if mode == "mtls" else "usernames"): [p.name]})
        policies.append({"id": f"policy.{p.role}.{p.name}", "rules": [r["id"] for r in rs], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def make_certs(folder: Path, names: list[str], host: str = "127.0.0.1") -> None:
    if shutil.which("openssl") is None:
        raise ConfigError("--secure needs openssl on the PATH to make the certificates")
    if not SCRIPT.exists():
        raise ConfigError(f"--secure: the certificate script {SCRIPT.name} is missing from deploy/secure")
    res = subprocess.run(["bash", str(SCRIPT), str(folder), host, *names], capture_output=True, text=True)
    if res.returncode != 0:
        raise ConfigError(f"making certificates failed: {res.stderr.strip() or res.stdout.strip()}")


def router_config(folder: Path, listen: str, principals: list[Principal], site: str, mode: str) -> dict:
    tls = {"root_ca_certificate": str(folder / "ca.pem"), "listen_certificate": str(folder / "router.pem"),
           "listen_private_key": str(folder / "router.key"), "enable_mtls": mode == "mtls"}
    conf = {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": tls}},
            "access_control": access_control(principals, site, mode)}
    if mode == "usrpwd":
        conf["transport"]["auth"] = {"usrpwd": {"dictionary_file": str(folder / "users.txt")}}
    return conf


def client_config(folder: Path, name: str, mode: str) -> dict:
    tls = {"root_ca_certificate": str(folder / "ca.pem"), "verify_name_on_connect": True}
    if mode == "mtls":
        tls.update(enable_mtls=True, connect_certificate=str(folder / f"{name}.pem"),
                   connect_private_key=str(folder / f"{name}.key"))
    conf: dict = {"transport": {"link": {"tls": tls}}}
    if mode == "usrpwd":
        password = (folder / "passwords" / name).read_text().strip()
        conf["transport"]["auth"] = {"usrpwd": {"user": name, "password": password}}
    return conf


def make_profile(folder: Path, site: str, principals: list[Principal], listen: str, mode: str = "mtls",
                 host: str = "127.0.0.1") -> dict[str, Path]:
    """Certificates and configs in ``folder``: ``router.json5`` and ``<name>.json5`` per
    principal (returned by name, plus ``"router"``). ``host`` is the router's address as
    the agents dial it (the SAN of its certificate)."""
    if mode not in MODES:
        raise ConfigError(f"secure mode {mode!r} is not one of {', '.join(MODES)}")
    for p in principals:
        check_id(p.name, f"{p.role} name")
    folder.mkdir(parents=True, exist_ok=True)
    make_certs(folder, [p.name for p in principals] if mode == "mtls" else [], host)
    if mode == "usrpwd":
        (folder / "passwords").mkdir(mode=0o700, exist_ok=True)
        lines = []
        for p in principals:
            pw = folder / "passwords" / p.name
            if not pw.exists():
                pw.write_text(secrets.token_urlsafe(18))
                pw.chmod(0o600)
            lines.append(f"{p.name}:{pw.read_text().strip()}")
        users = folder / "users.txt"
        users.write_text("\n".join(lines) + "\n")
        users.chmod(0o600)
    out = {"router": folder / "router.json5"}
    out["router"].write_text(json.dumps(router_config(folder, listen, principals, site, mode), indent=1))
    for p in principals:
        path = folder / f"{p.name}.json5"
        path.write_text(json.dumps(client_config(folder, p.name, mode), indent=1))
        out[p.name] = path
    return out


def principals_of(scenario, wire: str | None = None) -> list[Principal]:
    """Every principal of a run: each role of the roster, once per id (the agents, the
    referee, the recorder, the launcher, the gateway); ``wire``: the wire of the agents
    whose role has it (``vrc launch --wire etsi``: the roadside units')."""
    return [Principal(role.name, agent_id, wire if wire in role.wires else None)
            for role in roster.ROLES.values() for agent_id in role.ids(scenario)]


def main(argv: list[str] | None = None) -> int:
    """``python -m vrc.secure OUT``: the secure profile of a scenario, for agents on several hosts."""
    from common.scenario import load_scenario
    from runtime.agentmain import ArgParser, guard

    p = ArgParser(prog="python -m vrc.secure", description="Make the secure profile of a scenario: a CA, the "
                  "router's certificate and one per agent (CN = agent id), the router's config with access "
                  "control by role (default deny) and one client config per agent.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("out", help="folder for certificates and configs (keep ca.key and the router's files private)")
    p.add_argument("--scenario", default="occluded-pedestrian", help="scenario file or built-in name")
    p.add_argument("--host", default="127.0.0.1", help="the router's address as agents dial it (certificate SAN)")
    p.add_argument("--listen", default="tls/0.0.0.0:7447", help="the router's listen endpoint")
    p.add_argument("--mode", choices=MODES, default="mtls", help="client certificates, or user/password over TLS")
    p.add_argument("--wire", choices=("msgpack", "etsi"), default="msgpack",
                   help="etsi: the roadside units publish CPMs (vrc roadside --wire etsi), not ObjectLists")
    args = p.parse_args(argv)

    def body() -> int:
        sc = load_scenario(args.scenario)
        files = make_profile(Path(args.out), sc.site_id, principals_of(sc, args.wire), args.listen, args.mode,
                             args.host)
        print(f"router: vrc router --config {files.pop('router')}")
        for name, path in files.items():
            print(f"{name}: --zenoh-config {path} --connect tls/{args.host}:{args.listen.rsplit(':', 1)[-1]}")
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
