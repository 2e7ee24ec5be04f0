"""A router asked to stop stops: its session's close is waited on for a bounded time
(vrc/router.py close_within), then the process leaves anyway, saying so."""

from __future__ import annotations

import subprocess
import sys
import time

from tests.conftest import REPO

HANGING = """
import time
from vrc.router import close_within
class Session:
    def close(self):
        time.sleep(60)
close_within(Session(), 0.5)
print("not reached")
"""

QUICK = """
from vrc.router import close_within
class Session:
    closed = False
    def close(self):
        Session.closed = True
close_within(Session(), 5.0)
print("closed", Session.closed)
"""


def test_a_close_that_hangs_does_not_keep_the_router():
    t = time.monotonic()
    res = subprocess.run([sys.executable, "-c", HANGING], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert res.returncode == 0, res.stderr
    assert time.monotonic() - t < 20  # far below the hanging close's 60 s
    assert "not reached" not in res.stdout
    assert "closing the session took over 0.5 s" in res.stderr


def test_a_quick_close_returns_normally():
    res = subprocess.run([sys.executable, "-c", QUICK], capture_output=True, text=True, timeout=30, cwd=REPO)
    assert res.returncode == 0 and res.stdout.strip() == "closed True", res.stdout + res.stderr
