"""Structured logging: one line per event with time, level, service and key=value fields."""

from __future__ import annotations

import json
import logging
import sys
from typing import Any


class _LineFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        fields: dict[str, Any] = getattr(record, "fields", {})
        extra = "".join(f" {key}={json.dumps(value, default=str)}" for key, value in fields.items())
        line = (
            f"{self.formatTime(record, '%Y-%m-%dT%H:%M:%S')}.{int(record.msecs):03d} "
            f"{record.levelname.lower()} {record.name} {record.getMessage()}{extra}"
        )
        if record.exc_info:
            line += " traceback=" + json.dumps(self.formatException(record.exc_info))
        return line


class EventLogger:
    """A logger for one service: ``log.info("event", key=value, ...)`` writes one line."""

    def __init__(self, service: str, level: str = "info") -> None:
        self._logger = logging.getLogger(service)
        self._logger.setLevel(level.upper())
        self._logger.propagate = False
        if not self._logger.handlers:
            handler = logging.StreamHandler(sys.stderr)
            handler.setFormatter(_LineFormatter())
            self._logger.addHandler(handler)

    def _log(self, level: int, event: str, exc_info: bool, fields: dict[str, Any]) -> None:
        self._logger.log(level, event, exc_info=exc_info, extra={"fields": fields})

    def debug(self, event: str, **fields: Any) -> None:
        """Log a debug event."""
        self._log(logging.DEBUG, event, False, fields)

    def info(self, event: str, **fields: Any) -> None:
        """Log an info event."""
        self._log(logging.INFO, event, False, fields)

    def warning(self, event: str, **fields: Any) -> None:
        """Log a warning event."""
        self._log(logging.WARNING, event, False, fields)

    def error(self, event: str, exc_info: bool = False, **fields: Any) -> None:
        """Log an error event (with the current exception's traceback if ``exc_info``)."""
        self._log(logging.ERROR, event, exc_info, fields)
