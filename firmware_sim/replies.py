"""The controller's memory of what it answered (numbered lines, mk2spec.tagged): a line sent again
with the same number and body within the last REPLAY_WINDOW numbers gets the reply it was given,
and is not executed twice."""

from __future__ import annotations

from mk2spec.tagged import REPLAY_WINDOW


class ReplyLog:
    def __init__(self) -> None:
        self._replies: dict[int, tuple[bytes, tuple[str, ...]]] = {}  # number -> (body, reply lines)
        self._newest: int | None = None
        self.replays = 0  # lines answered from here (the host sent them again)
        self.reused = 0  # a number again with another body, within the window: a host that lost count

    def clear(self) -> None:
        self._replies.clear()
        self._newest = None

    def replay(self, seq: int, body: bytes) -> tuple[str, ...] | None:
        """The reply line `seq` was given, when this is that line again; else None (execute it)."""
        held = self._replies.get(seq)
        if held is None or self._newest is None or (self._newest - seq) & 0xFF >= REPLAY_WINDOW:
            return None
        if held[0] != body:
            self.reused += 1
            return None
        self.replays += 1
        return held[1]

    def remember(self, seq: int, body: bytes, lines: tuple[str, ...]) -> None:
        if self._newest is None or 0 < (seq - self._newest) & 0xFF < 128:
            self._newest = seq
        self._replies[seq] = (body, lines)
        for old in [k for k in self._replies if (self._newest - k) & 0xFF >= REPLAY_WINDOW]:
            del self._replies[old]
