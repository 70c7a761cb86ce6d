"""Print the `uv pip install` options for the package sources pip is configured with.

uv reads no pip configuration (pip.conf, PIP_* variables), and the Makefile installs every
environment with uv. This hands uv pip's index, extra indexes and find-links, so both install
from the same places: on a machine whose pip is pointed at a local wheel mirror, that mirror.
Standard library only: it runs before any environment is installed.

Usage: python uv_sources.py PIP  (PIP: the pip executable whose configuration counts)
"""

import ast
import subprocess
import sys

OPTIONS = {"index-url": "--index-url", "extra-index-url": "--extra-index-url", "find-links": "--find-links"}
SCOPES = (":env:", "global", "install")


def uv_options(pip_config_listing: str) -> list[str]:
    """The uv options for `pip config list`'s lines (``scope.key='value'``), in their order.

    A value may hold several whitespace-separated locations; each is passed once."""
    options: list[str] = []
    seen: set[tuple[str, str]] = set()
    for line in pip_config_listing.splitlines():
        name, _, quoted = line.partition("=")
        scope, _, key = name.rpartition(".")
        if scope not in SCOPES or key not in OPTIONS or not quoted:
            continue
        for location in str(ast.literal_eval(quoted)).split():
            if (key, location) not in seen:
                seen.add((key, location))
                options += [OPTIONS[key], location]
    return options


def main(pip: str) -> None:
    listing = subprocess.run([pip, "config", "list"], capture_output=True, text=True, check=True).stdout
    print(" ".join(uv_options(listing)))


if __name__ == "__main__":
    main(sys.argv[1])
