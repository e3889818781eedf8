"""The fault tests' ledger: what happened to each accepted job, read back from Redis.

Per job: its final status, how many times each stage committed (a stage's status turning
``succeeded`` in the job's event log) and whether each stage's output is stored.  A job done
exactly once has every stage committed once and every output present.
"""

from __future__ import annotations

import itertools
import json
from typing import Any, cast

from tests.integration.stack import Stack

STAGES = ("grounding", "keyframe", "inbetween")


def ledger(stack: Stack, job_ids: list[str], stages: tuple[str, ...] = STAGES) -> dict[str, Any]:
    """Per job: final status, commits per stage (from the event log) and whether outputs exist."""
    r = stack.redis()
    out: dict[str, Any] = {}
    for job in job_ids:
        entries = cast(list[tuple[bytes, dict[bytes, bytes]]], r.xrange(f"favor:job:{job}:events"))
        events = [json.loads(f[b"data"]) for _, f in entries]
        commits = {
            s: sum(
                1
                for a, b in itertools.pairwise(events)
                if a["stages"][s]["status"] != "succeeded" and b["stages"][s]["status"] == "succeeded"
            )
            for s in stages
        }
        outputs = {s: bool(r.exists(f"favor:job:{job}:out:{s}")) for s in stages}
        out[job] = {"status": events[-1]["status"] if events else None, "commits": commits, "outputs": outputs}
    r.close()
    return out


def assert_exactly_once(book: dict[str, Any]) -> None:
    bad = {
        j: e
        for j, e in book.items()
        if e["status"] != "succeeded" or set(e["commits"].values()) != {1} or not all(e["outputs"].values())
    }
    assert not bad, f"{len(bad)} jobs lost or done twice: {dict(list(bad.items())[:3])}"
