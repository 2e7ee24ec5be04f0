"""``vrc launch --hosts netns``: each site of a corridor on a host of its own, a Linux network
namespace joined to the launcher's (the backbone's) by a veth pair. The site's router and
its agents run inside its namespace (``ip netns exec``) and reach the backbone only over
that link; what else runs (the backbone router, the vehicles, the referee, the recorder)
stays in the launcher's namespace. Needs root and iproute2 (``ip``); a one-line error
without. The links add no delay of their own: ``--site-latency`` is our link layer's, at
the receiving agents (``common.link``, the site links), the same with either ``--hosts``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from dataclasses import dataclass, field

from common.errors import ConfigError

SITE_PORT = 7447  # a namespace has its own ports: every site router listens on the same one


@dataclass
class SiteHosts:
    """The namespaces of some sites."""

    sites: list[str]
    tag: str = field(default_factory=lambda: str(os.getpid() % 100000))
    made: list[str] = field(default_factory=list)

    def ns(self, site: str) -> str:
        return f"vrc{self.tag}-{self.sites.index(site)}"

    def _dev(self, site: str, side: str) -> str:
        return f"v{side}{self.tag}n{self.sites.index(site)}"  # at most 15 characters (a Linux name)

    def _net(self, site: str) -> str:
        k = self.sites.index(site)
        return f"10.{234 + (int(self.tag) % 16)}.{k // 64}.{(k % 64) * 4}"  # a /30 per site

    def backbone_addr(self, site: str) -> str:
        """The backbone's end of the site's link."""
        a, b, c, d = self._net(site).split(".")
        return f"{a}.{b}.{c}.{int(d) + 1}"

    def site_addr(self, site: str) -> str:
        a, b, c, d = self._net(site).split(".")
        return f"{a}.{b}.{c}.{int(d) + 2}"

    def site_endpoint(self, site: str) -> str:
        return f"tcp/{self.site_addr(site)}:{SITE_PORT}"

    def netns_path(self, site: str) -> str:
        """The file of the site's namespace (what a fork enters with setns, as ``ip netns exec`` does)."""
        return f"/run/netns/{self.ns(site)}"

    def prefix(self, site: str) -> list[str]:
        """What runs a command inside the site's namespace."""
        return ["ip", "netns", "exec", self.ns(site)]

    def create(self) -> None:
        if os.geteuid() != 0 or shutil.which("ip") is None:
            raise ConfigError("--hosts netns needs root and iproute2 (ip)")
        try:
            for s in self.sites:
                ns, here, there = self.ns(s), self._dev(s, "b"), self._dev(s, "s")
                _ip("netns", "add", ns)
                self.made.append(ns)
                _ip("link", "add", here, "type", "veth", "peer", "name", there)
                _ip("link", "set", there, "netns", ns)
                _ip("addr", "add", f"{self.backbone_addr(s)}/30", "dev", here)
                _ip("link", "set", here, "up")
                _ip("-n", ns, "addr", "add", f"{self.site_addr(s)}/30", "dev", there)
                _ip("-n", ns, "link", "set", there, "up")
                _ip("-n", ns, "link", "set", "lo", "up")
        except subprocess.CalledProcessError as exc:
            self.close()
            why = exc.stderr.decode().strip().replace("\n", " ")
            raise ConfigError(f"--hosts netns: {' '.join(exc.cmd)}: {why}") from None

    def close(self) -> None:
        """Remove the namespaces (their veth pairs go with them)."""
        for ns in self.made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)
        self.made.clear()


def _ip(*args: str) -> None:
    _run(["ip", *args])


def _run(cmd: list[str]) -> None:
    subprocess.run(cmd, check=True, capture_output=True, timeout=20)


def parse_ms(text: str) -> float:
    """``vrc launch --site-latency``: "5ms" or "0" -> milliseconds."""
    t = str(text).strip()
    try:
        v = float(t[:-2]) if t.endswith("ms") else float(t) if float(t) == 0 else None
    except ValueError:
        v = None
    if v is None or not 0 <= v <= 10000:
        raise ConfigError(f"--site-latency {text!r}: expected milliseconds like '5ms' (0 to 10000)")
    return v
