"""An MCAP file of the viewer's channels (:mod:`econav.viewer.scene`): each channel with its own
schema, a message's log time its sim time and its publish time the wall clock when it was
written (the mcap library's writer: the Foxglove SDK's sets both to one time)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from econav.viewer.scene import ChannelSpec, Message


class McapSink:
    """Writes :data:`~econav.viewer.scene.Message` tuples to ``path``; not thread-safe (the
    recorder holds a lock round it)."""

    def __init__(self, path: Path, specs: list[ChannelSpec], library: str = "econav") -> None:
        from mcap.writer import Writer

        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file)
        self._writer.start(profile="", library=library)
        self._ids: dict[str, int] = {}
        schemas: dict[tuple[str, str, bytes], int] = {}  # one schema record for channels that share it
        for s in specs:
            ident = (s.schema_name, s.schema_encoding, s.schema)
            if ident not in schemas:
                schemas[ident] = self._writer.register_schema(*ident)
            self._ids[s.topic] = self._writer.register_channel(s.topic, s.encoding, schemas[ident])
        self.messages = 0
        self.log_span_ns: tuple[int, int] | None = None
        """(first, last) log time written [ns]."""

    def write(self, messages: list[Message], publish_ns: int | None = None) -> None:
        now = time.time_ns() if publish_ns is None else publish_ns
        for topic, log_ns, data in messages:
            self._writer.add_message(self._ids[topic], log_time=log_ns, data=data, publish_time=now)
            self.messages += 1
            if log_ns > 0:  # the world at time 0 is no part of the drive's span
                lo, hi = self.log_span_ns or (log_ns, log_ns)
                self.log_span_ns = (min(lo, log_ns), max(hi, log_ns))

    def metadata(self, name: str, data: dict[str, Any]) -> None:
        self._writer.add_metadata(name, {k: str(v) for k, v in data.items()})

    def close(self) -> None:
        self._writer.finish()  # type: ignore[no-untyped-call]  # mcap ships no annotation here
        self._file.close()
