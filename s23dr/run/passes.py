"""Passes of one method over many scenes, as the evaluator and the threshold sweep make them:
``Probe`` spots a method that fails its first scenes all for one reason (missing weights, an
unregistered name) so that a table can say ``n/a (reason)`` instead of scoring zeros. Their
process pools are ``workers.parallel_map``'s.
"""
from __future__ import annotations


#: a method whose first this many scenes all fail with the same reason is reported unavailable
PROBE_SCENES = 3


class Unavailable(Exception):
    """A method that cannot run at all (unregistered, cannot be built, no weights)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


class Probe:
    """Spots a method that fails every scene for one reason (e.g. missing weights).

    ``add`` raises ``Unavailable`` once the first ``n`` scenes the method ran on all failed
    with the same reason; ``verdict`` says the same for a run that ended sooner. Only the
    method's own failures count (reasons that start with ``"METHOD: "``, as the runner
    writes them); rows that could not be decoded never reached the method and are ignored.
    """

    def __init__(self, method: str, n: int = PROBE_SCENES):
        self.prefix = f"{method}: "
        self.n = n
        self.ok = 0
        self.reasons: list[str] = []

    def add(self, failed: bool, reason: str | None) -> None:
        if failed and reason and not reason.startswith(self.prefix):
            return  # a row the method never saw
        if failed and reason:
            self.reasons.append(reason)
        else:
            self.ok += 1
        if self.ok == 0 and len(self.reasons) >= self.n:
            verdict = self.verdict()
            if verdict is not None:
                raise Unavailable(verdict)

    def verdict(self) -> str | None:
        if self.ok == 0 and self.reasons and len(set(self.reasons)) == 1:
            return self.reasons[0]
        return None
