"""Job records, requests and stage outputs in Redis: the script arguments and the reply parsers.

The gateway's store (``gateway/store.py``, over ``redis.asyncio``), the workers
(:mod:`favor.queue.worker`) and the tests' synchronous store
(``tests/integration/job_store.py``) build their script arguments and parse replies with the
helpers here, so they cannot drift apart.
"""

from __future__ import annotations

import hashlib
import json
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any, Literal

from pydantic_core import to_json

from favor.errors import PROBLEM_BASE
from favor.queue.config import QueueConfig
from favor.queue.keys import Keys
from favor.schemas.api import JobStatus, StageStatus

STAGE_BUCKETS_S = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0)
"""Upper bounds (seconds) of the per-stage latency histogram the commit script fills."""


@dataclass(frozen=True)
class CreateResult:
    """``created``: a new job; ``existing``: the Idempotency-Key's earlier job; ``conflict``:
    the key was used with a different body (its job id is ``job_id``); ``limited``: the caller is
    over its rate limit, nothing was created (``job_id`` is empty)."""

    outcome: Literal["created", "existing", "conflict", "limited"]
    job_id: str


@dataclass(frozen=True)
class RateArgs:
    """A request's place in its caller's fixed-window rate counter, for the scripts that count it
    (CREATE, RESULT, STATUS, EVENTS): ``key`` ``""`` when rate limiting is off; ``window`` (minutes
    since the epoch) and ``caller`` say whose window it is."""

    key: str
    limit: int
    window: int = 0
    caller: str = ""


NO_RATE = RateArgs("", 0)


def now_iso() -> str:
    return datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def new_job_id() -> str:
    return uuid.uuid4().hex


def canonical_json(obj: Any) -> str:
    """Sorted keys, no spaces: the form a request is stored in and fingerprinted by."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False)


def fingerprint_of(canon: str) -> str:
    """SHA-256 of a request body's canonical JSON (:func:`canonical_json`: key order and spacing
    do not matter), the fingerprint an Idempotency-Key is checked against."""
    return hashlib.sha256(canon.encode()).hexdigest()


MOTION_SCHEMA = "favor.motion/v1"
_MOTION_HEAD = b'{"motion":'


def encode_output(output: Any) -> tuple[bytes, str]:
    """A stage output as stored JSON, and where a motion document sits inside it.

    The library's last stage answers ``{"motion": <favor.motion/v1>, ...}``; its motion member is
    written first, so ``GET /jobs/{id}/motion`` serves ``blob[start:end]`` (the span, as
    ``"start:end"``) without parsing and re-encoding megabytes of JSON.  The span is ``""`` when
    the output holds no such member (a bare motion document is served as it is).  pydantic-core's
    encoder: several times faster than :mod:`json` on large float arrays; non-finite floats become
    ``null`` (JSON has no NaN).
    """
    motion = output.get("motion") if isinstance(output, dict) else None
    if not (isinstance(motion, dict) and motion.get("schema") == MOTION_SCHEMA):
        return _to_json(output), ""
    doc = _to_json(motion)
    rest = _to_json({k: v for k, v in output.items() if k != "motion"})
    end = len(_MOTION_HEAD) + len(doc)
    tail = b"}" if rest == b"{}" else b"," + rest[1:]
    return b"".join((_MOTION_HEAD, doc, tail)), f"{len(_MOTION_HEAD)}:{end}"


def _to_json(obj: Any) -> bytes:
    return to_json(obj, inf_nan_mode="null")


def motion_slice(blob: bytes, span: str | None) -> bytes | None:
    """The motion document in a stored output with its span (see :func:`encode_output`): the
    output itself when it is one, the span's bytes when it has one; ``None`` when neither says."""
    if blob.startswith(b'{"schema":"' + MOTION_SCHEMA.encode() + b'"'):
        return blob
    if span:
        start, _, end = span.partition(":")
        return blob[int(start) : int(end)]
    return None


def bucket_label(seconds: float) -> str:
    for le in STAGE_BUCKETS_S:
        if seconds <= le:
            return repr(le)
    return "+Inf"


def dead_letter_problem(stage: str, max_deliveries: int) -> dict[str, Any]:
    return {
        "type": PROBLEM_BASE + "stage-failed",
        "title": "Stage failed",
        "status": 500,
        "detail": f"the {stage} stage failed {max_deliveries} times in a row (crashed or raised); "
        "the job was moved to the dead-letter stream",
        "stage": stage,
    }


def _s(v: Any) -> str:
    return v.decode() if isinstance(v, bytes) else str(v)


def status_from_hash(raw: Mapping[Any, Any]) -> JobStatus | None:
    """A job hash (bytes or str keys) as the API's :class:`JobStatus`; ``None`` when empty."""
    if not raw:
        return None
    # inline decoding: this runs on every status and motion request, once per hash field
    m = {
        (k.decode() if type(k) is bytes else str(k)): (v.decode() if type(v) is bytes else str(v))
        for k, v in raw.items()
    }
    stages = {}
    for s in filter(None, m.get("stages", "").split(",")):
        stages[s] = StageStatus(
            status=m.get(f"{s}.status", "pending"),
            started_at=m.get(f"{s}.started_at"),
            finished_at=m.get(f"{s}.finished_at"),
            attempts=int(m.get(f"{s}.attempts", "0")),
        )
    return JobStatus(
        job_id=m["job_id"],
        status=m["status"],
        stage=m.get("stage") or None,
        stages=stages,
        error=json.loads(m["error"]) if m.get("error") else None,
        created_at=m["created_at"],
    )


def histogram_from_hash(raw: Mapping[Any, Any]) -> tuple[list[tuple[str, float]], float, float]:
    """Cumulative ``(le, count)`` buckets, count and sum from a stage-metrics hash.  The count is
    the buckets' total (the ``+Inf`` bucket): COMMIT no longer keeps a ``count`` field of its own,
    and one left by older workers counts the same commits as their buckets."""
    m = {_s(k): _s(v) for k, v in raw.items()}
    running = 0.0
    buckets = []
    for le in [*map(repr, STAGE_BUCKETS_S), "+Inf"]:
        running += float(m.get(f"b:{le}", 0))
        buckets.append((le, running))
    return buckets, running, float(m.get("sum", 0.0))


def create_args(
    keys: Keys,
    cfg: QueueConfig,
    job_id: str,
    request_json: str,
    stages: Sequence[str],
    fp: str,
    idempotency: str | None,
    rate: RateArgs | None = None,
    pipeline: str = "rearrange",
    payload: bytes | None = None,
) -> tuple[list[str], list[Any]]:
    """The CREATE script's keys and arguments; ``rate`` counts the request against the caller's
    limit in the same script (``None``: not counted).  ``pipeline`` is stored in the job record;
    ``payload`` (a capture file) is stored at :meth:`Keys.payload` with the job's TTL, only when
    the job is created (not on an idempotent replay)."""
    if not stages:
        raise ValueError("a job needs at least one stage")
    rate = rate or NO_RATE
    unused = keys.unused(job_id)
    k = [
        keys.job(job_id),
        keys.request(job_id),
        keys.stream(stages[0]),
        keys.events(job_id),
        idempotency or unused,
        rate.key or unused,
        keys.payload(job_id) if payload is not None else unused,
    ]
    a = [
        job_id,
        now_iso(),
        ",".join(stages),
        request_json,
        fp,
        cfg.job_ttl_s,
        cfg.events_maxlen,
        rate.limit,
        pipeline,
        payload if payload is not None else b"",
    ]
    return k, a


def stream_stats(info_groups: list[dict[Any, Any]]) -> tuple[int, int]:
    """(lag, pending) summed over a stream's groups, from XINFO GROUPS."""
    lag = pending = 0
    for g in info_groups:
        g = {_s(k): v for k, v in g.items()}
        lag += int(g.get("lag") or 0)
        pending += int(g.get("pending") or 0)
    return lag, pending
