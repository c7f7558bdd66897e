"""Repeated log lines collapsed, in every process of the fleet: the first of a kind goes out, its
repeats within a window (10 s) are held back and counted, and the next one out after the window says
how many were held. A loaded machine once made one exploration print the same warning 6,160 times
(#21); a reader needs the first line and the count, not the flood.

Lines of one kind are those of one logger, level and message as formatted, so that a template's
different messages ("agent 0 joined", "agent 1 joined") all go out; the flood's lines are one message
repeated. What is still held back when the process exits is written then.
"""

from __future__ import annotations

import atexit
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass

WINDOW_S = 10.0
_DECIDED = "_collapse_repeats"  # a record's attribute: the decision, for a record that meets the filter again
_KEEP = 1024  # kinds remembered before those with nothing held back are forgotten


@dataclass
class _Kind:
    """One kind of line: when the last one went out, and the repeats held back since (the latest kept)."""

    out_at: float
    held: int = 0
    last: logging.LogRecord | None = None


def _note(record: logging.LogRecord, held: int, span: float) -> None:
    """Add to `record`'s message how many lines like it were held back in the `span` s before it."""
    record.msg = f"{record.getMessage()} (… {held} more in the last {span:.0f} s)"
    record.args = ()


class CollapseRepeats(logging.Filter):
    """A handler's filter: lets a line through unless one like it went out less than `window` s before
    it (by the records' `created` times); the first let through after that carries the count."""

    def __init__(self, window: float = WINDOW_S) -> None:
        super().__init__()
        self.window = window
        self._kinds: dict[tuple[str, int, str], _Kind] = {}
        self._lock = threading.Lock()  # handlers filter outside their own lock

    def filter(self, record: logging.LogRecord) -> bool:
        decided = getattr(record, _DECIDED, None)
        if decided is not None:  # a record met twice (one filter on two handlers) is decided once
            return bool(decided)
        try:
            key = (record.name, record.levelno, record.getMessage())
        except Exception:  # a malformed call: let the handler report it, as it would without the filter
            return True
        with self._lock:
            kind = self._kinds.get(key)
            out = kind is None or record.created - kind.out_at >= self.window
            if kind is not None and not out:
                kind.held, kind.last = kind.held + 1, record
            else:
                if kind is not None and kind.held:
                    _note(record, kind.held, record.created - kind.out_at)
                self._kinds[key] = _Kind(record.created)
                if len(self._kinds) > _KEEP:
                    self._forget(record.created)
        setattr(record, _DECIDED, out)
        return out

    def _forget(self, now: float) -> None:
        """Drop the kinds whose window has ended with nothing held back (they would go out anyway)."""
        for key in [k for k, v in self._kinds.items() if not v.held and now - v.out_at >= self.window]:
            del self._kinds[key]

    def held_back(self) -> list[logging.LogRecord]:
        """The latest of each kind's held-back lines, each saying how many others were held back with it;
        the counts start again. For the end of the process, when no next line will carry them."""
        out = []
        with self._lock:
            for kind in self._kinds.values():
                if kind.held and kind.last is not None:
                    if kind.held > 1:
                        _note(kind.last, kind.held - 1, kind.last.created - kind.out_at)
                    setattr(kind.last, _DECIDED, True)
                    out.append(kind.last)
                    kind.out_at, kind.held, kind.last = kind.last.created, 0, None
        return sorted(out, key=lambda r: r.created)

    def flush(self, handlers: Sequence[logging.Handler]) -> None:
        """Write the held-back lines to `handlers`."""
        for record in self.held_back():
            for handler in handlers:
                handler.handle(record)


def collapse_repeats(window: float = WINDOW_S) -> CollapseRepeats:
    """Collapse repeats on the root logger's handlers (call it once logging is configured); what is
    held back at exit is written before logging shuts down (atexit runs the last registered first)."""
    repeats = CollapseRepeats(window)
    handlers = list(logging.getLogger().handlers)
    for handler in handlers:
        handler.addFilter(repeats)
    atexit.register(repeats.flush, handlers)
    return repeats
