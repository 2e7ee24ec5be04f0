"""Eclipse SUMO, driven step by step: the world agent's engine.

SUMO runs in this process through ``libsumo`` (the ``libsumo`` package: no server, no
socket, no child process to leave behind). Without it, or with ``VRC_SUMO_BINARY`` naming
a ``sumo`` binary, it runs as a child process over TraCI (``traci``, which
``eclipse-sumo`` ships), closed with the engine and killed if it does not stop.

Every SUMO vehicle and person, and every traffic light, is read each step through
subscriptions (one call for all): a vehicle's or person's position, angle and speed (its
class, length and width, which do not change, are read once, when it departs). A traffic
light is given per incoming lane it controls (:meth:`SumoEngine.signals`): the lane's stop
line and the state of its links (worked out once per state of the light).
Positions are the site frame's: the net's coordinates less the site's origin in them
(``NetSite.net_centre``). A SUMO vehicle's position is its front bumper; the truth has the
box centre.
"""

from __future__ import annotations

import atexit
import math
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from common.errors import ConfigError
from common.world import ICV_TYPE, SUMO_CLASS, SumoWorld, lane_signal_state

START_TIMEOUT_S = 20.0  # a SUMO over TraCI that has not answered by then has failed to start (VRC_SUMO_START_TIMEOUT_S)
_active: list = []  # the engines started in this process (libsumo runs one simulation at a time)


def _libsumo():
    """The libsumo module, or None when it is not installed (or not wanted)."""
    if os.environ.get("VRC_SUMO_BINARY"):
        return None
    try:
        import libsumo
    except ImportError:
        return None
    return libsumo


def sumo_binary() -> str:
    """The ``sumo`` binary for TraCI: ``VRC_SUMO_BINARY``, the eclipse-sumo package's, SUMO_HOME's or PATH's."""
    from common.sitenet import sumo_tool  # only for TraCI: the module reads nets (sumolib)

    found = os.environ.get("VRC_SUMO_BINARY") or sumo_tool("sumo")
    if found:
        return found
    raise ConfigError("SUMO not found: install eclipse-sumo and libsumo (pip install 'libsumo>=1.28')",
                      field="world", reason="missing_field")


def _first_error(text: str) -> str:
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    for ln in lines:
        if ln.lower().startswith("error"):
            return ln.split(":", 1)[1].strip() if ":" in ln else ln
    return lines[-1] if lines else "no output"


class SumoEngine:
    """One SUMO simulation of a :class:`SumoWorld`; ``centre`` is the site's origin in the
    net's coordinates."""

    def __init__(self, world: SumoWorld, centre: tuple[float, float] = (0.0, 0.0), seed: int | None = None):
        self.world = world
        self.cx, self.cy = centre
        self.backend = "libsumo"
        self.proc: subprocess.Popen | None = None
        self.sim = None
        self.icvs: dict[str, bool] = {}  # ICV id -> in SUMO now
        self.icv_failures = 0
        self._seen_veh: set[str] = set()
        self.persons_seen: set[str] = set()
        self._static: dict[str, tuple[str, float, float]] = {}  # vehicle or person id -> (class, length, width)
        self._lane_states: dict[tuple[str, tuple[int, ...]], str] = {}  # (light's state, links) -> the lane's
        self._keeps: dict[tuple[int, int], float] = {}  # (signal, phase) -> seconds the next phases keep its state
        self.time_s = 0.0
        self._dir = tempfile.mkdtemp(prefix="vrc-world-")
        routes = Path(self._dir) / "flows.rou.xml"
        routes.write_text(world.routes_xml(), encoding="utf-8")
        files = [str(routes)] + ([str(world.routes)] if world.routes is not None else [])
        self.args = ["-n", str(world.net), "-r", ",".join(files), "--step-length", f"{world.step_s:g}",
                     "--seed", str(world.seed if seed is None else seed), "--begin", "0",
                     "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
                     "--time-to-teleport", "-1", "--collision.action", "warn", "--collision.check-junctions", "true",
                     "--error-log", str(Path(self._dir) / "sumo.err")]
        if getattr(world, "additional", None) is not None:
            self.args += ["-a", str(world.additional)]
        for other in list(_active):  # libsumo holds one simulation per process: the newest wins
            other.close()
        self._start()
        _active.append(self)
        self.heads = self._signal_heads()

    def _signal_heads(self) -> list[tuple]:
        """The signals: one per vehicle lane into a traffic light, (id ``<tls>:<lane>``, the
        light, the lane's link indices, its stop line (2, 2) in the site frame: across the
        lane where it ends, and the light's phases as (duration, state)). Subscribes to
        every light's state, phase and next switch."""
        from traci import constants as tc

        sim, heads = self.sim, []
        for tls in sim.trafficlight.getIDList():
            lanes: dict[str, list[int]] = {}
            for i, links in enumerate(sim.trafficlight.getControlledLinks(tls)):
                for in_lane, _out, _via in links:
                    if not in_lane.startswith(":") and i not in lanes.setdefault(in_lane, []):
                        lanes[in_lane].append(i)  # a walking area's (a crossing's) links are not a lane's
            program = sim.trafficlight.getProgram(tls)
            phases = next(((tuple((float(ph.duration), ph.state) for ph in lg.phases))
                           for lg in sim.trafficlight.getAllProgramLogics(tls)
                           if lg.programID == program), ())
            for lane, idx in sorted(lanes.items()):
                if tuple(sim.lane.getAllowed(lane)) == ("pedestrian",):
                    continue
                (ax, ay), (bx, by) = sim.lane.getShape(lane)[-2:]
                d = math.hypot(bx - ax, by - ay) or 1.0
                nx, ny = -(by - ay) / d, (bx - ax) / d
                half = sim.lane.getWidth(lane) / 2
                line = ((bx - self.cx + nx * half, by - self.cy + ny * half),
                        (bx - self.cx - nx * half, by - self.cy - ny * half))
                heads.append((f"{tls}:{lane}", tls, tuple(idx), line, phases))
            self._set_program_time(tls, phases)
            sim.trafficlight.subscribe(tls, (tc.TL_RED_YELLOW_GREEN_STATE, tc.TL_CURRENT_PHASE, tc.TL_NEXT_SWITCH))
        return heads

    def _set_program_time(self, tls: str, phases: tuple) -> None:
        """Light ``tls`` at ``signal_time_s`` seconds into its cycle: the phase there, for
        what is left of it (the program goes on from there)."""
        cycle = sum(d for d, _ in phases)
        if not self.world.signal_time_s or cycle <= 0:
            return
        t, start = self.world.signal_time_s % cycle, 0.0
        for i, (dur, _state) in enumerate(phases):
            if t < start + dur:
                self.sim.trafficlight.setPhase(tls, i)
                self.sim.trafficlight.setPhaseDuration(tls, start + dur - t)
                return
            start += dur

    # -- start and stop -----------------------------------------------------------
    def _start(self) -> None:
        lib = _libsumo()
        if lib is not None:
            try:
                lib.start(["sumo", *self.args])
            except Exception as exc:  # libsumo raises its own exception types, with SUMO's message
                self._cleanup()
                raise ConfigError(f"SUMO failed to start: {self._error(exc)}", field="world") from exc
            self.sim = lib
            return
        self.backend = "traci"
        self._start_traci()

    def _start_traci(self) -> None:
        import traci

        exe = sumo_binary()
        port = _free_port()
        log = open(Path(self._dir) / "sumo.out", "wb")
        try:
            self.proc = subprocess.Popen([exe, *self.args, "--remote-port", str(port)], stdout=log,
                                         stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        except OSError as exc:
            log.close()
            self._cleanup()
            raise ConfigError(f"SUMO failed to start: {exe}: {exc.strerror}", field="world") from exc
        finally:
            log.close()
        label = f"vrc-world-{id(self)}"
        timeout = float(os.environ.get("VRC_SUMO_START_TIMEOUT_S") or START_TIMEOUT_S)
        try:
            for _ in range(max(1, int(timeout / 0.1))):
                if self.proc.poll() is not None:
                    raise RuntimeError(f"exit {self.proc.returncode}")
                try:
                    traci.init(port, numRetries=0, label=label, proc=self.proc)
                    break
                except Exception:
                    import time

                    time.sleep(0.1)  # the shell of the engine: waits for SUMO to listen
            else:
                raise RuntimeError(f"no answer in {timeout:g} s")
        except Exception as exc:
            self._kill()
            text = ""
            for name in ("sumo.err", "sumo.out"):
                try:
                    text += (Path(self._dir) / name).read_text(errors="replace")
                except OSError:
                    pass
            self._cleanup()
            first = " ".join(_first_error(text).split())
            raise ConfigError(f"SUMO failed to start ({exc}): {first}", field="world") from exc
        self.sim = traci.getConnection(label)

    def _error(self, exc: Exception) -> str:
        try:
            text = (Path(self._dir) / "sumo.err").read_text(errors="replace")
        except OSError:
            text = ""
        msg = _first_error(text) if text.strip() else (str(exc) or type(exc).__name__)
        return " ".join(msg.split())  # one line

    def _kill(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.kill()
        if self.proc is not None:
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass

    def _cleanup(self) -> None:
        shutil.rmtree(self._dir, ignore_errors=True)

    def close(self) -> None:
        """End the simulation (and its process, over TraCI); a second call does nothing."""
        if self in _active:
            _active.remove(self)
        sim, self.sim = self.sim, None
        if sim is not None:
            try:
                sim.close()
            except Exception:  # already closed, or the process is gone
                pass
        if self.proc is not None:
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self._kill()
        self._cleanup()

    # -- a step ---------------------------------------------------------------------
    def step_to(self, t_s: float) -> None:
        """Step SUMO until its time is ``t_s`` (one or more steps; none if it is there)."""
        if self.sim is None:
            raise ConfigError("SUMO is not running", field="world")
        if t_s > self.time_s + 1e-9:
            self.sim.simulationStep(t_s)
            self.time_s = t_s
            self._subscribe()

    def _subscribe(self) -> None:
        from traci import constants as tc

        sim, static = self.sim, self._static
        moving = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED)
        for vid in sim.simulation.getArrivedIDList():
            static.pop(vid, None)
        for vid in sim.simulation.getDepartedIDList():
            if vid not in self.icvs and vid not in self._seen_veh:
                self._seen_veh.add(vid)
                sim.vehicle.subscribe(vid, moving)
                static[vid] = self._vehicle_static(vid)
        for pid in sim.simulation.getArrivedPersonIDList():
            static.pop(pid, None)
        for pid in sim.simulation.getDepartedPersonIDList():
            if pid not in self.persons_seen:
                self.persons_seen.add(pid)
                sim.person.subscribe(pid, moving)
                static[pid] = self._person_static(pid)

    def _vehicle_static(self, vid: str) -> tuple[str, float, float]:
        """A SUMO vehicle's class (ours), length and width: read once, they do not change."""
        v = self.sim.vehicle
        return SUMO_CLASS.get(v.getVehicleClass(vid), "unknown"), float(v.getLength(vid)), float(v.getWidth(vid))

    def _person_static(self, pid: str) -> tuple[str, float, float]:
        """A SUMO person's class, length and width: read once."""
        return "pedestrian", float(self.sim.person.getLength(pid)), float(self.sim.person.getWidth(pid))

    def actors(self) -> list[tuple]:
        """Every SUMO vehicle (but the ICVs) and person now: (id, cls, x, y, yaw, speed,
        length, width) in the site frame, vehicles first, each sorted by id."""
        from traci import constants as tc

        pos, ang, spd = tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED
        cx, cy, icvs, static, sim = self.cx, self.cy, self.icvs, self._static, self.sim
        cos, sin, radians, pi, tau = math.cos, math.sin, math.radians, math.pi, 2 * math.pi
        out = []
        for vid, r in sorted(sim.vehicle.getAllSubscriptionResults().items()):
            if vid in icvs or pos not in r:
                continue
            known = static.get(vid)
            if known is None:  # subscribed elsewhere: read now
                known = static[vid] = self._vehicle_static(vid)
            cls, length, width = known
            yaw = radians(90.0 - float(r[ang]))
            fx, fy = r[pos]
            half = length / 2
            out.append((vid, cls, fx - cx - cos(yaw) * half, fy - cy - sin(yaw) * half, (yaw + pi) % tau - pi,
                        max(0.0, float(r[spd])), length, width))
        for pid, r in sorted(sim.person.getAllSubscriptionResults().items()):
            if pos not in r:
                continue
            known = static.get(pid)
            if known is None:
                known = static[pid] = self._person_static(pid)
            px, py = r[pos]
            out.append((pid, "pedestrian", px - cx, py - cy, (radians(90.0 - float(r[ang])) + pi) % tau - pi,
                        max(0.0, float(r[spd])), known[1], known[2]))
        return out

    def signals(self) -> list[tuple]:
        """Every signal now: (id, state, stop line (2, 2) in the site frame, seconds the
        state lasts on by the light's program, -1 if not known or for ever)."""
        from traci import constants as tc

        res = self.sim.trafficlight.getAllSubscriptionResults()
        keeps = self._keeps
        out = []
        for n, (sid, tls, idx, line, phases) in enumerate(self.heads):
            r = res.get(tls)
            if not r:
                out.append((sid, "unknown", line, -1.0))
                continue
            state = self._lane_state(r[tc.TL_RED_YELLOW_GREEN_STATE], idx)
            phase = int(r[tc.TL_CURRENT_PHASE])
            if phases and 0 <= phase < len(phases) and self._lane_state(phases[phase][1], idx) == state:
                keep = keeps.get((n, phase))
                if keep is None:
                    keep = keeps[(n, phase)] = _keeps(phases, phase, idx)
                # -1: the same state all through the program
                remain = -1.0 if keep < 0 else max(0.0, float(r[tc.TL_NEXT_SWITCH]) - self.time_s) + keep
            else:
                remain = -1.0  # the light is not on its program (switched by hand): not known
            out.append((sid, state, line, remain))
        return out

    def _lane_state(self, light: str, idx: tuple[int, ...]) -> str:
        """:func:`lane_signal_state`, kept per (light's state, links)."""
        state = self._lane_states.get((light, idx))
        if state is None:
            if len(self._lane_states) > 4096:  # a light switched by hand through many states
                self._lane_states.clear()
            state = self._lane_states[(light, idx)] = lane_signal_state(light, idx)
        return state

    # -- the ICVs -------------------------------------------------------------------
    def move_icv(self, vid: str, x: float, y: float, yaw: float, speed: float, length: float, width: float) -> bool:
        """Put ICV ``vid`` at the site pose (x, y, yaw: its box centre) for the next step, as a
        SUMO vehicle others follow and yield to; False if SUMO has no lane near it (it is
        out of SUMO until it is near one again)."""
        sim = self.sim
        fx = x + self.cx + math.cos(yaw) * length / 2  # SUMO places the front bumper
        fy = y + self.cy + math.sin(yaw) * length / 2
        angle = (90.0 - math.degrees(yaw)) % 360.0
        try:
            if not self.icvs.get(vid):
                edge, _pos, _lane = sim.simulation.convertRoad(fx, fy)
                if vid in sim.vehicle.getIDList():
                    sim.vehicle.remove(vid)
                route = f"{vid}-route-{self.icv_failures}-{int(self.time_s * 1000)}"
                sim.route.add(route, [edge])
                sim.vehicle.add(vid, route, typeID=ICV_TYPE, depart="now", departSpeed=f"{speed:.2f}")
                sim.vehicle.setLength(vid, length)
                sim.vehicle.setWidth(vid, width)
                sim.vehicle.setSpeedMode(vid, 0)
                sim.vehicle.setLaneChangeMode(vid, 0)
                self.icvs[vid] = True
            sim.vehicle.moveToXY(vid, "", -1, fx, fy, angle=angle, keepRoute=2)
            sim.vehicle.setPreviousSpeed(vid, speed)
            return True
        except Exception:  # no lane near it, or SUMO removed it (it left the net): out for now
            self.icv_failures += 1
            self.icvs[vid] = False
            try:
                if vid in sim.vehicle.getIDList():
                    sim.vehicle.remove(vid)
            except Exception:
                pass
            return False


def _keeps(phases: tuple, phase: int, idx: tuple[int, ...]) -> float:
    """Seconds the phases after ``phase`` keep the state ``phase`` gives links ``idx``; -1
    if every phase of the program keeps it (it never changes)."""
    state, keep = lane_signal_state(phases[phase][1], idx), 0.0
    for k in range(1, len(phases)):
        dur, st = phases[(phase + k) % len(phases)]
        if lane_signal_state(st, idx) != state:
            return keep
        keep += dur
    return -1.0


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@atexit.register
def _close_all() -> None:
    for e in list(_active):
        e.close()

