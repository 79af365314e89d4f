"""Structured logs: every line carries the vehicle id and the flight id.

``key=value`` text for people, or one JSON object per line (``--log-json``)
for machines. The context travels in a ``contextvars`` variable so library
code logs plainly and still gets the ids.
"""

from __future__ import annotations

import contextvars
import json
import logging
import sys
import time

_context: contextvars.ContextVar[dict[str, str] | None] = contextvars.ContextVar("tombo_log_context", default=None)

_STANDARD = set(logging.LogRecord("", 0, "", 0, "", None, None).__dict__) | {"message", "asctime"}


def get(key: str) -> str | None:
    """One id of the current log context (e.g. flight_id), None when unset."""
    return (_context.get() or {}).get(key)


def set_context(**ids: str) -> None:
    """Set ids (vehicle_id, flight_id, ...) that every later log line of this task carries."""
    _context.set({**(_context.get() or {}), **{k: str(v) for k, v in ids.items()}})


class _ContextFilter(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        for key, value in (_context.get() or {}).items():
            if not hasattr(record, key):
                setattr(record, key, value)
        return True


class KeyValueFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        t = time.strftime("%H:%M:%S", time.localtime(record.created)) + f".{int(record.msecs):03d}"
        extras = {k: v for k, v in record.__dict__.items() if k not in _STANDARD and not k.startswith("_")}
        tail = " ".join(f"{k}={v}" for k, v in sorted(extras.items()))
        line = f"{t} {record.levelname:<7} {record.name}: {record.getMessage()}"
        if tail:
            line += f"  [{tail}]"
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        doc = {
            "t": record.created,
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        doc.update({k: v for k, v in record.__dict__.items() if k not in _STANDARD and not k.startswith("_")})
        if record.exc_info:
            doc["exc"] = self.formatException(record.exc_info)
        return json.dumps(doc, default=str)


def setup(level: str = "INFO", json_lines: bool = False) -> None:
    """Logs go to stderr, so stdout stays clean for JSON output and summaries."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if json_lines else KeyValueFormatter())
    handler.addFilter(_ContextFilter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
