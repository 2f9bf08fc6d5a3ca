"""`executive log recover LOG [--out FILE]`: an indexed copy of a flight log that a kill cut short.

A killed run's MCAP log has no summary, index or footer, so only a stream reader reads it (the mcap
library's `make_reader` raises on it). Recovery streams out every complete record and writes them to a
new, finished file: chunk indexes, summary and statistics, which Foxglove and the mcap tools open.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Header, Message, Schema
from mcap.writer import CompressionType, Writer

from executive.flightlog import log_is_complete, mcap_records


@dataclass(frozen=True)
class Recovered:
    out: Path
    messages: int
    steps: int
    was_complete: bool


def recover_log(log: Path, out: Path) -> Recovered:
    """Copy every readable schema, channel and message of `log` into a finished MCAP file at `out`."""
    if out.resolve() == log.resolve():
        raise ValueError(f"{out}: the recovered copy must not overwrite the log it is read from")
    try:
        complete = log_is_complete(log)
        with open(log, "rb") as source:
            records = mcap_records(source)
            header = next(records, None)
            if not isinstance(header, Header):
                raise ValueError(f"{log}: not an MCAP flight log")
            with open(out, "wb") as sink:
                messages, steps = _copy(records, header, sink, {"from": str(log), "was_complete": str(complete)})
    except OSError as exc:
        raise ValueError(f"{exc.filename or log}: {exc.strerror or exc}") from None
    return Recovered(out, messages, steps, complete)


def _copy(records, header: Header, sink, provenance: dict[str, str]) -> tuple[int, int]:
    """Write the records to a new MCAP file (ids renumbered, summary repeats skipped); (messages, steps)."""
    writer = Writer(sink, compression=CompressionType.ZSTD)
    writer.start(profile=header.profile, library=header.library)
    schemas: dict[int, int] = {0: 0}
    channels: dict[int, int] = {}
    steps_channel = None
    messages = steps = 0
    for r in records:
        if isinstance(r, Schema) and r.id not in schemas:
            schemas[r.id] = writer.register_schema(r.name, r.encoding, r.data)
        elif isinstance(r, Channel) and r.id not in channels:
            channels[r.id] = writer.register_channel(r.topic, r.message_encoding, schemas.get(r.schema_id, 0),
                                                     r.metadata)
            steps_channel = r.id if r.topic == "/executive/step" else steps_channel
        elif isinstance(r, Message) and r.channel_id in channels:
            writer.add_message(channels[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
            messages += 1
            steps += r.channel_id == steps_channel
    writer.add_metadata("executive.recovered", {**provenance, "steps": str(steps)})
    writer.finish()
    return messages, steps


def _cmd_recover(args: argparse.Namespace) -> int:
    log = Path(args.log)
    out = Path(args.out) if args.out else log.with_name(f"{log.stem}.recovered.mcap")
    result = recover_log(log, out)
    state = "was complete" if result.was_complete else f"was cut by a kill after step {result.steps}"
    print(f"wrote {result.out}: {result.messages} messages, {result.steps} steps, indexed ({log} {state})")
    return 0


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The `log` command and its `recover` sub-command."""
    p = sub.add_parser("log", help="flight log tools")
    tools = p.add_subparsers(dest="log_command", required=True)
    r = tools.add_parser("recover", help="write an indexed copy of a log cut by a kill, for standard MCAP tools")
    r.add_argument("log")
    r.add_argument("--out", help="the copy (default LOG's name with .recovered.mcap)")
    r.set_defaults(func=_cmd_recover)
