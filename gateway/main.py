"""``vrc gateway KIND``: a gateway between the testbed's zenoh messages and another wire."""

from __future__ import annotations

import sys

GATEWAYS = {"etsi": ("gateway.etsi.main", "ETSI ITS CPM/CAM (UPER) over UDP <-> ObjectList/VehicleState on zenoh")}


def usage() -> str:
    rows = "\n".join(f"  {name:<8}{help_}" for name, (_, help_) in GATEWAYS.items())
    return f"usage: vrc gateway KIND [ARGS]  (vrc gateway KIND --help for its flags)\n\nkinds:\n{rows}\n"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(usage(), end="")
        return 0 if argv else 2
    if argv[0] not in GATEWAYS:
        print(f"Error: vrc gateway: unknown kind {argv[0]!r} (have: {', '.join(GATEWAYS)})", file=sys.stderr)
        return 2
    import importlib

    return importlib.import_module(GATEWAYS[argv[0]][0]).main(argv[1:])


if __name__ == "__main__":
    sys.exit(main())
