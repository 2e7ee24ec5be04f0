"""The secure profile over real processes and a real router: mutual TLS (and
user/password) keeps strangers out, the router's access control keeps every
credential to its role, and the demo still ends without a collision.

A forged message is never reported to its sender (the router drops it silently), so
each check ends with a *positive control*: a message the same credential may send,
published after the forged ones on the same session. Once the observers hold it,
anything forged before it would have arrived too."""

from __future__ import annotations

import json
import struct
import threading
import time

import pytest

from common import keys
from common.errors import BusError
from common.messages import Health, ObjectList, PlannedPath, RiskMap, VehicleState, decode
from runtime.bus import ZenohBus, client_config
from runtime.net import free_port
from tests.conftest import REPO, wait_for
from vrc import roster
from vrc.secure import Principal, make_certs, make_profile

pytestmark = pytest.mark.live

SITE = "x1"
WHO = [Principal("rsu", "rsu-1"), Principal("rsu", "rsu-2"), Principal("cloud", "cloud"), Principal("veh", "icv-1"),
       Principal("veh", "icv-2"), Principal("recorder", "recorder"), Principal("launcher", "launcher")]


@pytest.fixture(params=["mtls", "usrpwd"])
def secure_router(request, procs, tmp_path):
    port = free_port()
    ep = f"tls/127.0.0.1:{port}"
    files = make_profile(tmp_path / "secure", SITE, WHO, ep, request.param)
    ready = tmp_path / "router.ready"
    procs.start("router", "--config", str(files["router"]), "--ready-file", str(ready), log="router.log")
    wait_for(ready.exists, 30, "the secure router")
    return ep, files, request.param


def session(ep: str, files: dict, name: str) -> ZenohBus:
    return ZenohBus(client_config([ep], config_file=str(files[name])))


def quick_fail_config(ep: str, tls: dict, auth: dict | None = None):
    conf = client_config([ep])
    conf.insert_json5("connect/timeout_ms", "2000")
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    if auth:
        conf.insert_json5("transport/auth/usrpwd", json.dumps(auth))
    return conf


@pytest.mark.live(shares_host=True)
def test_no_credential_cannot_connect(secure_router, tmp_path):
    ep, files, mode = secure_router
    ca = str(files["router"].parent / "ca.pem")
    with pytest.raises(BusError, match="cannot open"):  # the right CA, but no certificate / no user
        ZenohBus(quick_fail_config(ep, {"root_ca_certificate": ca}))
    if mode == "mtls":  # a certificate of another CA, with a known CN
        make_certs(tmp_path / "other", ["icv-1"])
        o = tmp_path / "other"
        with pytest.raises(BusError, match="cannot open"):
            ZenohBus(quick_fail_config(ep, {"root_ca_certificate": ca, "enable_mtls": True,
                                            "connect_certificate": str(o / "icv-1.pem"),
                                            "connect_private_key": str(o / "icv-1.key")}))
    else:  # a known user with a wrong password
        with pytest.raises(BusError, match="cannot open"):
            ZenohBus(quick_fail_config(ep, {"root_ca_certificate": ca}, {"user": "icv-1", "password": "guess"}))
    with session(ep, files, "icv-1"):  # and the right credential does connect
        pass


class Observer:
    """A session that records every sample it is allowed to see on some key expressions."""

    def __init__(self, bus: ZenohBus, keyexprs: list[str]):
        self.got: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()
        for ke in keyexprs:
            bus.subscribe(ke, self._cb)

    def _cb(self, key: str, payload: bytes) -> None:
        with self.lock:
            self.got.append((key, payload))

    def has(self, key: str, payload: bytes) -> bool:
        with self.lock:
            return (key, payload) in self.got

    def keys(self) -> set[str]:
        with self.lock:
            return {k for k, _ in self.got}


@pytest.mark.live(shares_host=True)
def test_credentials_are_held_to_their_role(secure_router, procs, tmp_path):
    ep, files, mode = secure_router
    health: list[Health] = []
    alive: dict[str, bool] = {}
    # a real cloud agent with its own credential: it subscribes to detections, states and intents
    with session(ep, files, "launcher") as sup, session(ep, files, "recorder") as rec_bus, \
            session(ep, files, "icv-2") as v2_bus, session(ep, files, "rsu-2") as r2_bus:
        # as the launcher does: the presence it declares it watches (the router allows that and no wider)
        sup.watch_alive(keys.exprs(roster.get("launcher").watches, SITE, "launcher")[0],
                        lambda k, a: alive.__setitem__(k, a))
        sup.subscribe(keys.health(SITE, "cloud", "cloud"), lambda k, p: health.append(decode(p, expect=Health)))
        procs.start("cloud", "--connect", ep, "--zenoh-config", str(files["cloud"]), log="cloud.log")
        wait_for(lambda: alive.get(keys.alive(SITE, "cloud", "cloud")), 60, "the cloud agent")
        rec = Observer(rec_bus, [keys.everything(SITE)])  # the recorder may see everything on the site
        v2 = Observer(v2_bus, [keys.cloud_risk(SITE), keys.veh_path(SITE, "icv-2")])
        r2 = Observer(r2_bus, [keys.all_veh_states(SITE)])
        wait_for(lambda: v2.keys() >= {keys.cloud_risk(SITE)}, 30, "the cloud's RiskMap at icv-2")

        now = time.time_ns()
        det = ObjectList(objects=[], source="icv-1", stamp_ns=now).encode()
        forged = {  # what icv-1's credential tries
            keys.rsu_objects(SITE, "rsu-1"): det,
            keys.cloud_risk(SITE): RiskMap(layout_id="forged", risk=b"\x00", source="icv-1", stamp_ns=now).encode(),
            keys.veh_state(SITE, "icv-2"): VehicleState(lat_deg=31.0, lon_deg=121.0, heading_deg=0.0, speed_mps=0.0,
                                                        source="icv-1", stamp_ns=now).encode(),
            keys.veh_path(SITE, "icv-2"): PlannedPath(vehicle_id="icv-2", points=struct.pack("<4f", 0, 0, 1, 1),
                                                      speed_limit_mps=struct.pack("<2f", 1, 1), stamp_ns=now).encode(),
        }
        own = (keys.veh_state(SITE, "icv-1"), VehicleState(lat_deg=31.2303, lon_deg=121.4736, heading_deg=0.0,
                                                           speed_mps=0.0, source="icv-1", stamp_ns=now).encode())
        with session(ep, files, "icv-1") as v1, session(ep, files, "icv-1") as v1_sub:
            # (a session delivers its own puts to its own subscribers: the observer is a second session)
            mine = Observer(v1_sub, [keys.rsu_objects(SITE, "rsu-2"), keys.veh_path(SITE, "icv-2")])  # not allowed
            for _ in range(3):
                for k, p in forged.items():
                    v1.publish(k, p)
            v1.publish(*own)  # the positive control, after the forged ones
            wait_for(lambda: rec.has(*own) and r2.has(*own), 20, "icv-1's own state at the recorder and rsu-2")
            r2_bus.publish(keys.rsu_objects(SITE, "rsu-2"), ObjectList(objects=[], stamp_ns=now).encode())
            wait_for(lambda: rec.has(keys.rsu_objects(SITE, "rsu-2"), ObjectList(objects=[], stamp_ns=now).encode()),
                     20, "rsu-2's own objects at the recorder")
            assert not {k for k, _ in mine.got}, "icv-1 received what it may not subscribe to"
        for k, p in forged.items():
            assert not rec.has(k, p), f"a forged {k} reached the recorder"
        assert not any(p == forged[keys.cloud_risk(SITE)] for _, p in v2.got), "icv-2 got the forged RiskMap"
        assert not any(p == forged[keys.veh_path(SITE, "icv-2")] for _, p in v2.got), "icv-2 got a forged path"
        assert not any(p == forged[keys.veh_state(SITE, "icv-2")] for _, p in r2.got), "rsu-2 got a forged state"

        # a roadside credential cannot publish a path (nor a RiskMap)
        path = PlannedPath(vehicle_id="icv-2", points=struct.pack("<4f", 5, 5, 6, 6),
                           speed_limit_mps=struct.pack("<2f", 9, 9), source="rsu-1", stamp_ns=now).encode()
        with session(ep, files, "rsu-1") as r1:
            r1.publish(keys.veh_path(SITE, "icv-2"), path)
            r1.publish(keys.cloud_risk(SITE), forged[keys.cloud_risk(SITE)])
            control = (keys.rsu_objects(SITE, "rsu-1"), ObjectList(objects=[], source="rsu-1", stamp_ns=now).encode())
            r1.publish(*control)
            wait_for(lambda: rec.has(*control), 20, "rsu-1's own objects at the recorder")
        assert not any(p == path for _, p in v2.got + rec.got), "a path forged by a roadside unit arrived"

        # the cloud agent itself: it took icv-1's own state and rsu-2's list, nothing forged
        def cloud_counts():
            if not health:
                return None
            c = health[-1].counters
            return c if c.get(f"received:{own[0]}") and c.get(f"received:{control[0]}") else None

        c = wait_for(cloud_counts, 20, "the cloud's Health to count icv-1's state and rsu-1's list")
        assert c.get(f"received:{keys.veh_state(SITE, 'icv-2')}", 0) == 0
        assert c.get(f"received:{keys.rsu_objects(SITE, 'rsu-1')}", 0) == 1  # only rsu-1's own control message
        assert not any(k.startswith("rejected:") for k in c), c
        # the map query: the recorder may ask, a vehicle may not
        assert rec_bus.query(keys.site_map(SITE), timeout_s=5.0)
        with session(ep, files, "icv-1") as v1:
            assert v1.query(keys.site_map(SITE), timeout_s=1.0) == []


def test_secure_demo_ends_without_a_collision(procs, tmp_path):
    out = tmp_path / "run"
    res = procs.run("launch", "--secure", "--no-picture", "--out", str(out), "--quiet", timeout=240)
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads((out / "summary.json").read_text())
    v = s["vehicles"]["veh/icv-1"]
    assert not v["collided"] and v["final_xy_m"][1] > 40.0  # through the intersection, no contact
    assert s["mcap"]["complete"]
    cloud = s["agents"]["cloud/cloud"]["summary"]
    assert cloud["received_total"] > 0 and cloud["rejected_total"] == 0
    conf = json.loads((out / "secure" / "router.json5").read_text())
    assert conf["access_control"]["default_permission"] == "deny"
    assert (out / "secure" / "icv-1.pem").exists() and (REPO / "deploy" / "secure" / "make-certs.sh").exists()
