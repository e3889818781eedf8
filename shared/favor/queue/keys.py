"""Every Redis key the queue layer uses, in one place."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Keys:
    """Key names under one prefix.

    Single-instance Redis is assumed: the Lua scripts derive the next stage's
    stream key from :attr:`stream_prefix`, which Redis Cluster would refuse.
    """

    prefix: str = "favor"

    def stream(self, stage: str) -> str:
        return f"{self.prefix}:stream:{stage}"

    @property
    def stream_prefix(self) -> str:
        return f"{self.prefix}:stream:"

    @property
    def dead_letter(self) -> str:
        return f"{self.prefix}:dead-letter"

    def group(self, stage: str) -> str:
        """The consumer group of the service that runs ``stage``."""
        return f"{stage}-svc"

    @property
    def job_prefix(self) -> str:
        """What a job's keys start with: ``job_prefix + job_id`` is its record, and its other keys
        add a suffix to that (the BEGIN_DELIVERED script derives them so from the job id)."""
        return f"{self.prefix}:job:"

    def job(self, job_id: str) -> str:
        return self.job_prefix + job_id

    def request(self, job_id: str) -> str:
        return f"{self.job(job_id)}:request"

    def payload(self, job_id: str) -> str:
        """A job's binary payload beside its request (a capture job's file), when its pipeline has one."""
        return f"{self.job(job_id)}:payload"

    def output(self, job_id: str, stage: str) -> str:
        return f"{self.job(job_id)}:out:{stage}"

    def events(self, job_id: str) -> str:
        return f"{self.job(job_id)}:events"

    def ended(self, job_id: str) -> str:
        """A stream holding one entry once the job has ended (written by the script that ends it)."""
        return f"{self.job(job_id)}:ended"

    def unused(self, job_id: str) -> str:
        """The key a script is given in the place of an optional key the call has none of (no
        Idempotency-Key, no rate limit, no payload): a name under the prefix (an ACL user limited
        to ``<prefix>:*`` may pass it, as it may not pass ``""``) that nothing writes."""
        return f"{self.job(job_id)}:-"

    def idempotency(self, scope: str, key: str) -> str:
        return f"{self.prefix}:idem:{scope}:{key}"

    def stage_metrics(self, stage: str) -> str:
        return f"{self.prefix}:metrics:stage:{stage}"

    def rate(self, client: str, window: int) -> str:
        return f"{self.prefix}:rate:{client}:{window}"
