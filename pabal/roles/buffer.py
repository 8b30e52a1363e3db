"""Buffer: stores transitions from actors and serves sampled batches to learners."""

from __future__ import annotations

import numpy as np

from pabal.messages import UNLIMITED_CREDIT, Batch, BatchReply, BatchRequest, TransitionChunk
from pabal.replay import ReplayBuffer
from pabal.transport.base import Channel, Subscription, Transport


class SampleToInsertRatio:
    """Keeps samples near `samples_per_insert` x inserts, within +- `tolerance` (as Reverb does).

    Counting starts once `min_size` transitions are in, so there is no burst of updates when
    sampling begins; None as the ratio only enforces the minimum size.
    """

    def __init__(self, samples_per_insert: float | None, min_size: int, tolerance: float) -> None:
        self.samples_per_insert = samples_per_insert
        self.min_size = min_size
        self.tolerance = tolerance

    def _surplus(self, inserted: int, sampled: int) -> float:
        """Samples still owed to the inserts so far (negative: sampling ran ahead)."""
        assert self.samples_per_insert is not None
        return self.samples_per_insert * (inserted - self.min_size) - sampled

    def can_sample(self, inserted: int, sampled: int, n: int) -> bool:
        if inserted < self.min_size:
            return False
        if self.samples_per_insert is None:
            return True
        return self._surplus(inserted, sampled + n) >= -self.tolerance

    def insert_credit(self, inserted: int, sampled: int) -> int:
        """Inserts that keep the surplus within the tolerance (the minimum size first)."""
        if self.samples_per_insert is None:
            return UNLIMITED_CREDIT
        room = (self.tolerance - self._surplus(inserted, sampled)) / self.samples_per_insert
        return max(int(room), 0)


class BufferRole:
    """One replay shard. Actors publish to it; learners request batches from it. The transport
    delivers only chunks and requests of the run's sizes (`TransitionChunk.fault`,
    `BatchRequest.fault`)."""

    def __init__(
        self,
        index: int,
        replay: ReplayBuffer,
        limiter: SampleToInsertRatio,
        transport: Transport,
        seed: int,
    ) -> None:
        self.index = index
        self.replay = replay
        self.limiter = limiter
        self.transport = transport
        self.rng = np.random.default_rng(seed)
        self.sampled = 0
        self.refused = 0
        self._inbox: Subscription[TransitionChunk] = transport.subscribe(Channel.TRANSITIONS, index)
        transport.serve(Channel.BATCH, index, self._answer)

    def step(self) -> bool:
        """Insert whatever actors have sent."""
        chunks = self._inbox.drain()
        for chunk in chunks:
            self.replay.add(chunk)
        return bool(chunks)

    def sample(self, batch_size: int) -> Batch[np.ndarray] | None:
        """A uniform batch, or None while the buffer is too empty or the ratio says wait."""
        self.step()
        if not self.limiter.can_sample(self.replay.inserted, self.sampled, batch_size):
            self.refused += 1
            return None
        self.sampled += batch_size
        return self.replay.sample(batch_size, self.rng)

    def _answer(self, request: BatchRequest) -> BatchReply:
        return BatchReply(batch=self.sample(request.batch_size))

    def insert_credit(self) -> int:
        """Transitions this shard takes now; 0 when learners are behind the ratio."""
        return self.limiter.insert_credit(self.replay.inserted, self.sampled)
