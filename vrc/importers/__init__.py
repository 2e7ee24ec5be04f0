"""``vrc import``: real recorded data as scenarios.

    vrc import v2x-seq-tfd DIR --scene ID -o scene.toml [--loop open|closed]

Formats: ``v2x-seq-tfd`` (:mod:`vrc.importers.v2x_seq`, the cooperative part of
DAIR-V2X-Seq's trajectory forecasting dataset). docs/real-data.md has the details.
"""

from __future__ import annotations

import argparse
import sys

FORMATS = {"v2x-seq-tfd": "V2X-Seq-TFD (DAIR-V2X-Seq trajectory forecasting, cooperative-vehicle-infrastructure)"}


def main(argv: list[str] | None = None) -> int:
    from runtime.agentmain import ArgParser, guard

    p = ArgParser(prog="vrc import", description="Turn one scene of a recorded dataset into a scenario (TOML and a "
                  "data file beside it) that vrc sim and vrc launch run like any other.",
                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("format", choices=tuple(FORMATS), help="the dataset's format")
    p.add_argument("dir", metavar="DIR", help="the dataset folder (holding cooperative-vehicle-infrastructure/)")
    p.add_argument("--scene", required=True, metavar="ID", help="the scene id, e.g. 1001")
    p.add_argument("-o", "--out", required=True, metavar="FILE.toml", help="the scenario to write (its data file "
                   "is written beside it, same name, .npz)")
    p.add_argument("--loop", choices=("open", "closed"), default="open",
                   help="open: the ego stays on its recorded trajectory; closed: it drives on the cloud's paths")
    p.add_argument("--utm-zone", default="50N", help="the UTM zone of the dataset's x, y (Beijing: 50N)")
    p.add_argument("--place", default=None, metavar="LAT,LON",
                   help="put the intersection's centre at this WGS84 point (the dataset's grid is offset, so the "
                        "recorded one is not the real place; e.g. 39.79,116.51 for Beijing's Yizhuang)")
    p.add_argument("--site-scenes", type=int, default=50, metavar="N",
                   help="at most this many scenes of the same intersection make the observed drivable area")
    p.add_argument("--site-radius", type=float, default=80.0, metavar="M",
                   help="anchors within this many metres of the intersection centre")
    p.add_argument("--hdmap", default=None, metavar="JSON", help="an HD map in the dataset's format; when not given, "
                   "DIR/maps/hdmap<intersection>.json is read if it is there")
    args = p.parse_args(argv)

    def body() -> int:
        from common.errors import ConfigError
        from vrc.importers.v2x_seq import import_scene

        if args.site_scenes < 1:
            raise ConfigError(f"--site-scenes: expected at least 1, got {args.site_scenes}")
        if not 10.0 <= args.site_radius <= 500.0:
            raise ConfigError(f"--site-radius: expected 10 to 500 m, got {args.site_radius:g}")
        place = None
        if args.place is not None:
            try:
                place = tuple(float(v) for v in args.place.split(","))
            except ValueError:
                place = ()
            if len(place) != 2 or not (-80.0 <= place[0] <= 84.0 and -180.0 <= place[1] <= 180.0):
                raise ConfigError(f"--place: expected LAT,LON in degrees (UTM's -80 to 84 N), got {args.place!r}")
        rep = import_scene(args.dir, args.scene, args.out, loop=args.loop, utm_zone=args.utm_zone,
                           max_site_scenes=args.site_scenes, site_radius_m=args.site_radius, hdmap=args.hdmap,
                           place=place)
        print("\n".join(rep.lines()))
        return 0

    return guard(body)


if __name__ == "__main__":
    sys.exit(main())
