"""Capture upload benchmark: ``POST /captures`` to 202 and the ingest worker's hand-off, by file size.

    PYTHONPATH=.:shared .venv/bin/python bench/bench_captures.py [--sizes 1,16,64] [--rounds 3]

Runs the real stack through scripts/localrun.py (own Redis on a free port, loopback only) with the
fake stages of tests/integration/fake_stages.py, so it measures the services' handling of the bytes
(multipart parsing, the CREATE with the payload, the worker's read of it, the output's storage),
not the fit.  Per size (MiB): the POST's wall time to its 202, the time from the POST to the job's
end (the fake stage reads the bytes and fits nothing), the gateway's and Redis's resident
memory after the uploads, and Redis's ``used_memory`` while a capture is queued and after it ended
(the payload is dropped with the job's end).  Prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from tests.integration.fake_stages import FAKE_CAPTURE
from tests.integration.stack import Stack, wait_for


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1,16,63", help="file sizes in MiB (the default limit is 64 MiB per body)")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    sizes = [float(s) for s in args.sizes.split(",")]
    stack = Stack(Path(tempfile.mkdtemp(prefix="bench-captures-")))
    stack.up()
    out: dict[str, Any] = {"rounds": args.rounds, "load_before": os.getloadavg()[0], "sizes": {}}
    r = stack.redis()
    try:
        with stack.client(timeout=120) as c:
            for mib in sizes:
                data = FAKE_CAPTURE + b" frames=30\n" + os.urandom(int(mib * 1024 * 1024) - 32)
                post_s, done_s, queued_mem = [], [], []
                for _ in range(args.rounds):
                    t0 = time.perf_counter()
                    resp = c.post("/captures", files={"file": ("bench.c3d", data, "application/octet-stream")})
                    post_s.append(time.perf_counter() - t0)
                    if resp.status_code != 202:
                        raise SystemExit(f"POST refused: {resp.status_code} {resp.text[:300]}")
                    cid = resp.json()["capture_id"]
                    queued_mem.append(r.info("memory")["used_memory"] / 2**20)

                    def ended(cid: str = cid) -> bool:
                        return c.get(f"/captures/{cid}").json()["status"] in ("succeeded", "failed")

                    wait_for(ended, 120, "capture to end", poll=0.02)
                    done_s.append(time.perf_counter() - t0)
                    if c.get(f"/captures/{cid}").json()["status"] != "succeeded":
                        raise SystemExit(f"capture {cid} failed")
                out["sizes"][f"{mib:g} MiB"] = {
                    "post_202_ms_median": round(1000 * statistics.median(post_s), 1),
                    "post_to_done_ms_median": round(1000 * statistics.median(done_s), 1),
                    "redis_used_mb_while_queued_max": round(max(queued_mem), 1),
                    "redis_used_mb_after": round(r.info("memory")["used_memory"] / 2**20, 1),
                    "gateway_rss_mb": round(_rss_mb(stack.pid("gateway")), 1),
                    "upload_mib_per_s": round(mib / statistics.median(post_s), 1),
                }
                print(json.dumps({f"{mib:g} MiB": out["sizes"][f"{mib:g} MiB"]}), flush=True)
    finally:
        r.close()
        stack.down()
    out["load_after"] = os.getloadavg()[0]
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
