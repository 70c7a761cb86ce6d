"""Atomic outputs: a killed writer leaves the target untouched, and the next writer of the same
target removes that writer's temporary leftovers (but never a live writer's)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

from schemas.atomic import atomic_path

ROOT = Path(__file__).resolve().parents[1]
_WRITER = """
import sys, time
from pathlib import Path
from schemas.atomic import atomic_path
with atomic_path(Path(sys.argv[1])) as tmp:
    tmp.mkdir()
    (tmp / "part.bin").write_bytes(b"half")
    print("writing", flush=True)
    time.sleep(120)
"""


def _writer(target: Path) -> subprocess.Popen:
    process = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(target)], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    assert process.stdout is not None and process.stdout.readline().strip() == "writing"
    return process


def _leftovers(target: Path) -> list[Path]:
    return sorted(target.parent.glob(f".{target.name}.*.tmp"))


def test_a_killed_writers_leftovers_are_removed_by_the_next_and_a_live_ones_kept(tmp_path):
    target = tmp_path / "dataset"
    with atomic_path(target) as tmp:
        tmp.mkdir()
        (tmp / "done.txt").write_text("complete")
    killed = _writer(target)
    killed.send_signal(signal.SIGKILL)
    killed.wait()
    assert (target / "done.txt").read_text() == "complete", "a killed run leaves the target as it was"
    (stale,) = _leftovers(target)
    live = _writer(target)
    try:
        with atomic_path(target) as tmp:
            tmp.mkdir()
            (tmp / "done.txt").write_text("again")
        remaining = _leftovers(target)
        assert stale not in remaining and len(remaining) == 1, "the live writer's temporary path stays"
    finally:
        live.kill()
        live.wait()
    assert (target / "done.txt").read_text() == "again"
