"""quadsitl: one command for the processes and tools of the project.

  quadsitl sim [...]        the simulator process (same as python -m sitl)
"""
from __future__ import annotations

import sys

USAGE = """usage: quadsitl COMMAND [ARGS...]

commands:
  sim        the simulated quadcopter as a MAVLink process (python -m sitl; see quadsitl sim --help)

Each command has its own --help.
"""


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE, end="")
        return 0
    command, rest = argv[0], argv[1:]
    if command == "sim":
        from sitl.__main__ import main as sim_main
        return sim_main(rest)
    print(f"quadsitl: unknown command {command!r}\n\n{USAGE}", file=sys.stderr, end="")
    return 2


if __name__ == "__main__":
    sys.exit(main())
