"""Where a learner's batches come from: the buffers in turn, the next request always in flight."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from pabal.messages import Batch, BatchReply, BatchRequest
from pabal.transport.base import Channel, Transport


class BatchSource:
    """Asks buffer after buffer for batches of `batch_size`; refuses (and counts) any reply of
    another size. The next request goes out before a batch is used, so its reply travels
    while the learner computes."""

    def __init__(
        self,
        transport: Transport,
        *,
        first_buffer: int,
        num_buffers: int,
        batch_size: int,
    ) -> None:
        self.transport = transport
        self.num_buffers = num_buffers
        self.batch_size = batch_size
        self.rejected = 0
        self._next_buffer = first_buffer % num_buffers
        self._pending: Callable[[], BatchReply | None] | None = None

    def resize(self, batch_size: int) -> None:
        """Ask for batches of this size from the next request on."""
        self.batch_size = batch_size
        self._pending = None

    def fetch(self) -> Batch[np.ndarray] | None:
        """A batch from the buffers in turn (None if none had one of the right shape)."""
        batch = None
        for _ in range(self.num_buffers):
            pending, self._pending = self._pending or self._ask_next_buffer(), None
            reply = pending()
            if reply is None or reply.batch is None:
                continue
            if self._fits(reply.batch):
                batch = reply.batch
                break
            self.rejected += 1
        self._pending = self._ask_next_buffer()
        return batch

    def _ask_next_buffer(self) -> Callable[[], BatchReply | None]:
        index = self._next_buffer
        self._next_buffer = (index + 1) % self.num_buffers
        return self.transport.request(Channel.BATCH, index, BatchRequest(self.batch_size))

    def _fits(self, batch: Batch[np.ndarray]) -> bool:
        """The size asked for (the transport delivers only batches of the run's shapes)."""
        return len(batch.reward) == self.batch_size
