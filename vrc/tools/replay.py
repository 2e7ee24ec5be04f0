"""``vrc replay FILE``: publish a recording onto zenoh with its recorded timing.

Every selected message goes out on its topic (the key it was recorded from) at
``t_start + (log_time - first_log_time) / rate``, each scheduled against the same
start instant, so lateness never accumulates (no drift); the replay measures its
own schedule error (actual publish time minus schedule) and reports p50/p99/max.

Selection: ``--topics`` / ``--exclude`` key expressions (repeatable), ``--start`` /
``--end`` as offsets from the file's first message (``12``, ``12s``, ``500ms``) or as
absolute UTC ns. ``--loop`` plays it again (forever, or N times with ``--loop N``).
``--restamp`` shifts every ``*_ns`` time in the messages (header, validity, input
stamps) by the same amount, so a message is as old when replayed as it was when
recorded and live staleness checks pass. In an interactive terminal: a progress
line, space to pause and resume, ``s`` to step one message while paused, ``q`` to
quit. Ctrl-C or SIGTERM stop it cleanly; it always ends with the counts.

``--verify cloud`` does not publish: see :mod:`vrc.tools.verify`.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import msgpack
import numpy as np
import zenoh

from common.errors import ConfigError
from common.link import parse_duration_ns
from common.stats import percentile
from runtime.agentmain import DEFAULT_CONNECT, ArgParser, guard, setup_logging
from runtime.recording import LoggedMessage, file_summary, read_messages

ABSOLUTE_NS = 10**15  # a --start/--end at least this large is a UTC time [ns], smaller an offset
_MAP_TIMES = ("input_stamps", "input_recv_ns")


# --------------------------------------------------------------------------- selection
def parse_when(text: str, what: str) -> tuple[str, int]:
    """('offset', ns) or ('abs', ns) from '12', '12.5s', '500ms' or a UTC ns integer."""
    t = text.strip()
    if t.isdigit() and int(t) >= ABSOLUTE_NS:
        return "abs", int(t)
    ns = parse_duration_ns(t, default_unit="s", what=what)
    if ns < 0:
        raise ConfigError(f"{what} {text!r} must not be negative")
    return "offset", ns


class TopicFilter:
    """Topics selected by key expressions: in one of ``topics`` (all when empty) and in none of ``exclude``."""

    def __init__(self, topics: list[str] | None = None, exclude: list[str] | None = None):
        self.topics = [self._ke(t, "--topics") for t in topics or []]
        self.exclude = [self._ke(t, "--exclude") for t in exclude or []]
        self._cache: dict[str, bool] = {}

    @staticmethod
    def _ke(text: str, what: str) -> zenoh.KeyExpr:
        try:
            return zenoh.KeyExpr(text)
        except Exception as exc:
            raise ConfigError(f"{what} {text!r} is not a valid key expression") from exc

    def __call__(self, topic: str) -> bool:
        hit = self._cache.get(topic)
        if hit is None:
            try:
                ke = zenoh.KeyExpr(topic)
                hit = (not self.topics or any(p.intersects(ke) for p in self.topics)) and not any(
                    p.intersects(ke) for p in self.exclude)
            except Exception:  # a topic that is no key expression can only be selected by "all"
                hit = not self.topics
            self._cache[topic] = hit
        return hit


@dataclass(frozen=True)
class Window:
    start_ns: int | None = None  # absolute log times [UTC ns], inclusive
    end_ns: int | None = None

    def __contains__(self, t_ns: int) -> bool:
        return (self.start_ns is None or t_ns >= self.start_ns) and (self.end_ns is None or t_ns <= self.end_ns)


def window_for(path: str, start: str | None, end: str | None) -> Window:
    first = None

    def resolve(text: str | None, what: str) -> int | None:
        nonlocal first
        if text is None:
            return None
        kind, ns = parse_when(text, what)
        if kind == "abs":
            return ns
        if first is None:
            first = file_summary(path)["start_ns"]
            if first is None:
                first = next(iter(read_messages(path)), None)
                first = first.log_time_ns if first is not None else 0
        return first + ns

    w = Window(resolve(start, "--start"), resolve(end, "--end"))
    if w.start_ns is not None and w.end_ns is not None and w.end_ns < w.start_ns:
        raise ConfigError(f"--end {end!r} is before --start {start!r}")
    return w


def topic_list(path: str) -> list[str]:
    """Every topic of the file (from its summary, else by reading it)."""
    from runtime.recording import topic_counts

    return sorted(topic_counts(path))


def selected(path: str, topics: TopicFilter, window: Window) -> Iterator[LoggedMessage]:
    for m in read_messages(path):
        if window.end_ns is not None and m.log_time_ns > window.end_ns:
            return
        if m.log_time_ns in window and topics(m.topic):
            yield m


def restamp(payload: bytes, shift_ns: int) -> bytes:
    """The payload with every time of ours shifted by ``shift_ns``: top-level ``*_ns``
    integers (``stamp_ns``, ``sent_ns``, ``valid_until_ns``, ...) and the values of
    ``input_stamps`` / ``input_recv_ns``. A payload that is not a msgpack map is returned as is."""
    try:
        d = msgpack.unpackb(payload, raw=False, strict_map_key=False)
    except Exception:
        return payload
    if not isinstance(d, dict):
        return payload

    def shift(v):
        return v + shift_ns if isinstance(v, int) and not isinstance(v, bool) and v > 0 else v

    for k, v in list(d.items()):
        if isinstance(k, str) and k.endswith("_ns"):
            d[k] = shift(v)
        elif k in _MAP_TIMES and isinstance(v, dict):
            d[k] = {kk: shift(vv) for kk, vv in v.items()}
    return msgpack.packb(d, use_bin_type=True)


# --------------------------------------------------------------------------- player
@dataclass
class PlayStats:
    published: dict[str, int] = field(default_factory=dict)
    errors_ns: list[int] = field(default_factory=list)  # actual - scheduled, per message
    loops: int = 0
    wall_s: float = 0.0
    interrupted: bool = False

    def summary(self) -> dict:
        out = {"published": dict(sorted(self.published.items())), "messages": sum(self.published.values()),
               "topics": len(self.published), "loops": self.loops, "wall_s": round(self.wall_s, 3),
               "interrupted": self.interrupted}
        if self.errors_ns:
            e = np.asarray(self.errors_ns, dtype=np.float64) / 1e6
            tenth = max(1, len(e) // 10)
            out["schedule_error_ms"] = {"p50": round(percentile(e, 50), 3),
                                        "p99": round(percentile(e, 99), 3), "max": round(float(e.max()), 3),
                                        "drift": round(float(e[-tenth:].mean() - e[:tenth].mean()), 3)}
        return out


class Player:
    """Plays a message stream onto ``publish(key, payload)`` on a schedule.

    ``now_ns`` is a monotonic clock [ns] and ``sleep(seconds)`` sleeps (by default
    on the stop event, so it returns early when stopped); both are parameters so a
    test can drive it. ``wall_ns`` gives the
    UTC time used for ``restamp``.
    """

    def __init__(self, publish: Callable[[str, bytes], None], *, rate: float = 1.0, do_restamp: bool = False,
                 now_ns: Callable[[], int] = time.monotonic_ns, wall_ns: Callable[[], int] = time.time_ns,
                 stop: threading.Event | None = None, on_progress: Callable[[int, int, int], None] | None = None,
                 sleep: Callable[[float], None] | None = None):
        if not (rate > 0 and np.isfinite(rate)):
            raise ConfigError(f"--rate must be a positive number, got {rate!r}")
        self.publish = publish
        self.rate = rate
        self.do_restamp = do_restamp
        self.now_ns = now_ns
        self.wall_ns = wall_ns
        self.stop = stop or threading.Event()
        self.paused = threading.Event()
        self.step_once = threading.Event()
        self.on_progress = on_progress
        self.sleep = sleep or self.stop.wait
        self.stats = PlayStats()
        self.base_ns: int | None = None  # the schedule's origin [monotonic ns] (pauses move it)

    def _wait_until(self, target_ns: int) -> bool:
        """Sleep until ``target_ns``: True when it is reached, False when paused or stopped first."""
        while not self.stop.is_set():
            if self.paused.is_set():
                return False
            d = target_ns - self.now_ns()
            if d <= 0:
                return True
            self.sleep(min(d / 1e9, 0.05))
        return False

    def play(self, messages: Iterator[LoggedMessage]) -> None:
        """One pass over ``messages``."""
        base = first = None
        shift = 0
        for m in messages:
            if self.stop.is_set():
                break
            if base is None:
                first, base = m.log_time_ns, self.now_ns()
                shift = self.wall_ns() - m.log_time_ns
                self.base_ns = base
            target = base + int((m.log_time_ns - first) / self.rate)
            while not self.stop.is_set():
                if self.paused.is_set():  # takes effect at once, also while waiting for this message
                    held = self.now_ns()
                    while self.paused.is_set() and not self.stop.is_set() and not self.step_once.is_set():
                        self.sleep(0.05)
                    stepped = self.step_once.is_set()
                    self.step_once.clear()
                    base += self.now_ns() - held  # the pause does not count
                    target = base + int((m.log_time_ns - first) / self.rate)
                    if stepped and self.paused.is_set():  # a step: this message now, the schedule moves along
                        base -= max(0, target - self.now_ns())
                        target = min(target, self.now_ns())
                        break
                    continue
                if self._wait_until(target):
                    break
            self.base_ns = base
            if self.stop.is_set():
                break
            payload = restamp(m.payload, shift) if self.do_restamp else m.payload
            self.publish(m.topic, payload)
            self.stats.errors_ns.append(self.now_ns() - target)
            self.stats.published[m.topic] = self.stats.published.get(m.topic, 0) + 1
            if self.on_progress is not None:
                self.on_progress(m.log_time_ns - first, sum(self.stats.published.values()), 0)
        self.stats.loops += 1


# --------------------------------------------------------------------------- terminal
class Terminal:
    """Keys (space pause, s step, q quit) and a progress line, only on a real terminal."""

    def __init__(self, player: Player, total_ns: int | None, enabled: bool):
        self.player, self.total_ns, self.enabled = player, total_ns, enabled
        self._old = None
        self._last = 0.0
        self._state = (0, 0)

    def __enter__(self) -> Terminal:
        if self.enabled and sys.stdin.isatty():
            import termios
            import tty

            fd = sys.stdin.fileno()
            self._old = termios.tcgetattr(fd)
            tty.setcbreak(fd)
            threading.Thread(target=self._keys, daemon=True).start()
        return self

    def _keys(self) -> None:
        while not self.player.stop.is_set():
            ch = os.read(sys.stdin.fileno(), 1)
            if not ch or ch in (b"q", b"Q"):
                self.player.stop.set()
            elif ch == b" ":
                if self.player.paused.is_set():
                    self.player.paused.clear()
                else:
                    self.player.paused.set()
                self._draw(force=True)
            elif ch in (b"s", b"S") and self.player.paused.is_set():
                self.player.step_once.set()

    def progress(self, played_ns: int, n: int, _unused: int) -> None:
        self._state = (played_ns, n)
        self._draw(force=self.player.paused.is_set())  # while paused every step shows

    def _draw(self, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now - self._last < 0.2:
            return
        self._last = now
        played_ns, n = self._state
        total = self.total_ns or 0
        frac = min(1.0, played_ns / total) if total > 0 else 0.0
        bar = "#" * int(frac * 30)
        state = "paused (space: resume, s: step)" if self.player.paused.is_set() else "space: pause, q: quit"
        sys.stderr.write(f"\r[{bar:<30}] {played_ns / 1e9:7.1f}/{total / 1e9:.1f} s {n:>7} msgs  {state}   ")
        sys.stderr.flush()

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            import termios

            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, self._old)
        if self.enabled:
            sys.stderr.write("\n")


def _wait_matching(pubs, timeout_s: float, stop: threading.Event) -> bool:
    """Wait until every publisher has a matching subscriber (or ``timeout_s`` passes)."""
    deadline = time.monotonic() + max(0.0, timeout_s)
    pending = list(pubs)
    while pending and not stop.is_set():
        pending = [p for p in pending if not p.matching_status.matching]
        if not pending or time.monotonic() >= deadline:
            break
        stop.wait(0.01)
    return not pending


def render(summary: dict) -> str:
    lines = [f"published {summary['messages']} messages on {summary['topics']} topics in {summary['wall_s']:.2f} s"
             f" ({summary['loops']} pass{'es' if summary['loops'] != 1 else ''})"
             + ("; interrupted" if summary["interrupted"] else "")]
    for topic, n in summary["published"].items():
        lines.append(f"  {topic:<40}{n:>8}")
    se = summary.get("schedule_error_ms")
    if se:
        lines.append(f"schedule error: p50 {se['p50']:.3f} ms, p99 {se['p99']:.3f} ms, max {se['max']:.3f} ms, "
                     f"drift (last tenth - first tenth) {se['drift']:.3f} ms")
    return "\n".join(lines)


def build_parser() -> ArgParser:
    p = ArgParser(prog="vrc replay", description="Publish an MCAP recording onto zenoh with its recorded timing "
                  "(or, with --verify cloud, re-run the cloud core on its I/O log and compare).",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("file", help="the MCAP file (a recording, or an agent's --log-io file for --verify)")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh router to connect to (repeatable; default {DEFAULT_CONNECT})")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (2 = twice as fast)")
    p.add_argument("--loop", nargs="?", type=int, const=0, default=1, metavar="N",
                   help="play N times (without N: until stopped)")
    p.add_argument("--topics", action="append", default=[], metavar="KEYEXPR",
                   help="only topics in this key expression (repeatable)")
    p.add_argument("--exclude", action="append", default=[], metavar="KEYEXPR",
                   help="no topics in this key expression (repeatable)")
    p.add_argument("--start", default=None, metavar="T", help="from this offset (12s, 500ms) or UTC ns")
    p.add_argument("--end", default=None, metavar="T", help="up to this offset (12s, 500ms) or UTC ns")
    p.add_argument("--restamp", action="store_true",
                   help="shift every *_ns time in the messages to now, keeping each message's age")
    p.add_argument("--wait-subscribers", type=float, default=2.0, metavar="S",
                   help="before the first message, wait up to S seconds until every topic has a subscriber")
    p.add_argument("--no-keys", action="store_true", help="no keyboard control or progress line even on a terminal")
    p.add_argument("--json", action="store_true", help="print the final counts as JSON")
    p.add_argument("--verify", choices=["cloud"], default=None,
                   help="instead of publishing: feed the cloud core its recorded inputs (FILE is its --log-io "
                        "file) in virtual time and compare every RiskMap and PlannedPath")
    p.add_argument("--scenario", default=None, metavar="FILE|NAME",
                   help="with --verify: build the core from this scenario instead of the one in the I/O log")
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def body() -> int:
        setup_logging(args.log_level)
        if args.verify:
            from vrc.tools.verify import main_verify

            return main_verify(args)
        from runtime.bus import ZenohBus, client_config, stdout_for_data_only

        if args.json:
            stdout_for_data_only()  # the counts alone on stdout, zenoh's log lines on stderr
        if args.loop < 0:
            raise ConfigError(f"--loop {args.loop} must be >= 0")
        if not (args.rate > 0 and np.isfinite(args.rate)):
            raise ConfigError(f"--rate must be a positive number, got {args.rate!r}")
        topics = TopicFilter(args.topics, args.exclude)
        window = window_for(args.file, args.start, args.end)
        fs = file_summary(args.file)
        total = None
        if fs["start_ns"] is not None:
            lo = window.start_ns if window.start_ns is not None else fs["start_ns"]
            hi = window.end_ns if window.end_ns is not None else fs["end_ns"]
            total = max(0, int((min(hi, fs["end_ns"]) - max(lo, fs["start_ns"])) / args.rate))
        stop = threading.Event()
        handlers = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            with ZenohBus(client_config(args.connect or [DEFAULT_CONNECT])) as bus:
                # every publisher declared before the clock starts: a first declaration costs milliseconds
                pubs = {t: bus.session.declare_publisher(t) for t in topic_list(args.file) if topics(t)}
                player = Player(lambda key, payload: pubs[key].put(payload), rate=args.rate,
                                do_restamp=args.restamp, stop=stop)
                interactive = not args.no_keys and sys.stderr.isatty()
                term = Terminal(player, total, interactive)
                player.on_progress = term.progress
                _wait_matching(pubs.values(), args.wait_subscribers, stop)
                t0 = time.monotonic()
                with term:
                    n = 0
                    while not stop.is_set() and (args.loop == 0 or n < args.loop):
                        player.play(selected(args.file, topics, window))
                        n += 1
                player.stats.wall_s = time.monotonic() - t0
                player.stats.interrupted = stop.is_set()
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
        summary = player.stats.summary()
        try:
            print(json.dumps(summary, indent=2) if args.json else render(summary))
        except BrokenPipeError:  # piped into head: the counts were not wanted in full
            sys.stderr.close()
        return 130 if summary["interrupted"] and args.loop != 0 else 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
