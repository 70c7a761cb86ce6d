"""requirements/uv_sources.py: the package sources pip is configured with, as uv options."""

import subprocess
import sys
from pathlib import Path

from requirements.uv_sources import uv_options

SCRIPT = Path(__file__).parents[1] / "requirements" / "uv_sources.py"

# `pip config list` on this project's machine: an environment variable and pip.conf name the
# same find-links, pip.conf two extra indexes in one value; cert and timeouts are no source.
MACHINE_LISTING = """\
:env:.cert='/etc/ssl/certs/ca-certificates.crt'
:env:.default-timeout='180'
:env:.disable-pip-version-check='1'
:env:.find-links='/opt/wheels'
global.cert='/etc/ssl/certs/ca-certificates.crt'
global.constraint='/etc/xdg/pip/constraints.txt'
global.extra-index-url='file:///opt/pypi/simple file:///opt/pypi-more/simple'
global.find-links='/opt/wheels'
"""


def test_each_configured_source_becomes_one_uv_option_in_order() -> None:
    assert uv_options(MACHINE_LISTING) == [
        "--find-links", "/opt/wheels",
        "--extra-index-url", "file:///opt/pypi/simple",
        "--extra-index-url", "file:///opt/pypi-more/simple",
    ]  # fmt: skip


def test_an_index_url_replaces_pypi_and_other_scopes_and_keys_are_ignored() -> None:
    listing = (
        "global.index-url='https://mirror.example/simple'\n"
        "download.find-links='/ignored/for/installs'\n"
        "install.find-links='/srv/wheels\\n/srv/more'\n"
        "global.timeout='60'\n"
    )
    assert uv_options(listing) == [
        "--index-url", "https://mirror.example/simple",
        "--find-links", "/srv/wheels",
        "--find-links", "/srv/more",
    ]  # fmt: skip


def test_no_pip_configuration_gives_no_options() -> None:
    assert uv_options("") == []


def test_the_script_asks_the_given_pip() -> None:
    """Run as the Makefile runs it, on this environment's own pip."""
    pip = Path(sys.executable).with_name("pip")
    listing = subprocess.run([str(pip), "config", "list"], capture_output=True, text=True, check=True).stdout
    printed = subprocess.run([sys.executable, str(SCRIPT), str(pip)], capture_output=True, text=True, check=True).stdout
    assert printed.split() == uv_options(listing)
