"""WGS84 <-> the site's local east/north metres, through pyproj.

The local frame is a transverse Mercator projection centred on the site origin with
scale 1 (east = x, north = y, metres). Over a 1 km site its distortion is below
1e-8 relative, and the round trip is exact to well under a millimetre.
Headings: on the wire, degrees clockwise from north; locally, yaw in radians
counter-clockwise from east. pyproj is imported with the first frame's transformers, not
with this module.
"""

from __future__ import annotations

import functools
import logging
import math
import threading

import numpy as np

from common.errors import ConfigError

log = logging.getLogger(__name__)


class LocalFrame:
    """Converts between WGS84 (lat, lon degrees) and site metres (x east, y north)."""

    def __init__(self, lat0_deg: float, lon0_deg: float, *, lazy: bool = False):
        """``lazy``: the transformers are made at the first conversion (or :meth:`warm`), not
        here: in a fresh interpreter pyproj's import with them is a third of an agent's start,
        which an agent whose first conversion comes after t0 makes in a thread of its own
        (:meth:`warm_in_background`)."""
        if not (-85.0 <= lat0_deg <= 85.0 and -180.0 <= lon0_deg <= 180.0):
            raise ConfigError(f"site origin ({lat0_deg}, {lon0_deg}) is not a valid WGS84 position")
        self.lat0_deg = float(lat0_deg)
        self.lon0_deg = float(lon0_deg)
        if not lazy:
            self.warm()

    def __getattr__(self, name):
        # called only for what the instance lacks: a lazy frame's transformers, at its first conversion
        if name in ("_fwd", "_inv", "_recent") and "lon0_deg" in self.__dict__:
            self.warm()
            return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def warm(self) -> None:
        """Make the transformers now (else the first conversion does)."""
        if "_fwd" not in self.__dict__:
            self._fwd, self._inv, self._recent = _transformers(self.lat0_deg, self.lon0_deg)

    def warm_in_background(self) -> threading.Thread:
        """:meth:`warm` in a daemon thread of its own, for an agent's process: it gets ready
        without waiting for pyproj, which is in well before t0 (a launch gives its agents
        seconds from ready to t0). A failure there is raised again by the first conversion."""

        def run():
            try:
                self.warm()
            except Exception as exc:  # the first conversion raises it again, in the agent's own thread
                log.debug("could not make the local frame's transformers ahead: %s", exc)

        t = threading.Thread(target=run, name="vrc-geo-warm", daemon=True)
        t.start()
        return t

    def to_local(self, lat_deg, lon_deg):
        """(lat, lon) degrees -> (x, y) metres; scalars or arrays. A position given as
        two floats that this process converted a moment ago (every receiver of one
        VehicleState does) is answered from memory, the same values."""
        if type(lat_deg) is float and type(lon_deg) is float and lat_deg and lon_deg:  # (0.0 == -0.0 as keys)
            key = (lat_deg, lon_deg)
            hit = self._recent.get(key)
            if hit is None:
                hit = self._fwd.transform(lon_deg, lat_deg)
                if len(self._recent) >= _RECENT_SIZE:
                    self._recent.pop(next(iter(self._recent), None), None)
                self._recent[key] = hit
            return hit
        x, y = self._fwd.transform(lon_deg, lat_deg)
        return x, y

    def to_wgs84(self, x_m, y_m):
        """(x, y) metres -> (lat, lon) degrees; scalars or arrays."""
        lon, lat = self._inv.transform(x_m, y_m)
        return lat, lon


_RECENT_SIZE = 64


@functools.lru_cache(maxsize=16)
def _transformers(lat0_deg: float, lon0_deg: float) -> tuple:
    """The forward and inverse transformers of the frame at an origin, made once per
    process (every agent of a virtual-time run shares them), and the recent scalar
    conversions to the local frame. A pyproj Transformer is safe to share between
    threads: it keeps a PROJ object per thread.

    They are built from their PROJ pipelines, the very ones ``Transformer.from_crs``
    chooses between EPSG:4326 and this tmerc (degrees to radians, then the projection;
    and back), so the results are the same floats; ``from_crs`` would search PROJ's
    database for them, about 20 ms per transformer on a fast machine, at every
    agent's start."""
    from pyproj import Transformer  # here, not at the top: see LocalFrame.__getattr__

    tmerc = f"proj=tmerc lat_0={lat0_deg!r} lon_0={lon0_deg!r} k=1 x_0=0 y_0=0 ellps=WGS84"
    forward = f"proj=pipeline step proj=unitconvert xy_in=deg xy_out=rad step {tmerc}"
    inverse = f"proj=pipeline step inv {tmerc} step proj=unitconvert xy_in=rad xy_out=deg"
    return Transformer.from_pipeline(forward), Transformer.from_pipeline(inverse), {}


def heading_to_yaw(heading_deg: float) -> float:
    """Compass heading (deg, clockwise from north) -> yaw (rad, CCW from east)."""
    return math.radians(90.0 - heading_deg)


def yaw_to_heading(yaw_rad: float) -> float:
    """Yaw (rad, CCW from east) -> compass heading in [0, 360)."""
    h = (90.0 - math.degrees(yaw_rad)) % 360.0
    return 0.0 if h >= 360.0 else h


def wrap_angle(a):
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
