"""Test-session hooks: the terminal summary says why tests were skipped (whatever ``-r`` says).

The page tests skip without Debian's ``chromium`` (README "Set-up"); a suite that passes with them
skipped must say so, so each skip reason is listed once, with how many tests it skipped.

The sized auto gains ffsm keeps on disk (ffsm.scenario.sized_store) go to a folder of the session's own
(``FFSM_SIZED_DIR``, seen by the commands the tests start too): a test that watches a sizing happen sees it
happen, whatever an earlier session stored.
"""

from __future__ import annotations

import os
import tempfile
from collections import Counter

os.environ["FFSM_SIZED_DIR"] = tempfile.mkdtemp(prefix="ffsm-sized-")


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    reasons: Counter = Counter()
    for report in terminalreporter.stats.get("skipped", []):
        longrepr = report.longrepr
        reason = longrepr[2] if isinstance(longrepr, tuple) and len(longrepr) == 3 else str(longrepr)
        reasons[reason.removeprefix("Skipped: ")] += 1
    if reasons:
        terminalreporter.section("why tests were skipped")
        for reason, n in reasons.most_common():
            terminalreporter.line(f"{n} skipped: {reason}")


def pytest_sessionfinish(session, exitstatus):
    import shutil

    shutil.rmtree(os.environ["FFSM_SIZED_DIR"], ignore_errors=True)
