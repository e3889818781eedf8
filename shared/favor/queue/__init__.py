"""The Redis Streams layer between the gateway and the stage workers (docs/contracts.md#services).

One stream per stage (``<prefix>:stream:<stage>``), one consumer group per
service, one consumer per replica.  Every state change of a job — create,
start of a stage attempt, commit, failure, dead-letter — is one Lua script, so
the job record, the stage output, the next stage's stream entry, the
acknowledgement and the job's event log change together or not at all.

This package imports redis; the science in the rest of :mod:`favor` does not.
"""

from favor.queue.config import QueueConfig
from favor.queue.keys import Keys
from favor.queue.store import CreateResult
from favor.queue.worker import StageWorker

__all__ = ["CreateResult", "Keys", "QueueConfig", "StageWorker"]
