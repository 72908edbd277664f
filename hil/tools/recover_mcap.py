#!/usr/bin/env python3
"""Read a hilbench MCAP recording that may have been cut short, with the Python reader.

Usage: recover_mcap.py FILE.mcap [--json] [--out RECOVERED.mcap] [--require-unfinished]

A run killed outright (SIGKILL, SIGHUP, a power loss) leaves its recording as
`.<name>.<pid>.partial` beside the target, without summary or footer, so indexed readers
refuse it. This reads FILE record by record with the `mcap` package's StreamReader
(pip install mcap), independently of the Rust reader, and reports what is in it up to the
last complete chunk: complete chunks, messages per topic, the log-time range, and how the
file ends. A chunk counts only when all of its bytes are there and its CRC matches; a chunk
that was being written when the process died is reported, not read.

Every message must be JSON with a `timestamp`, and sequence numbers must count up by one
per channel from 1 (a gap means lost data in the middle, not just at the end).

--json                  print one JSON object on stdout (the report; human text to stderr)
--out FILE              write what was read as a finished, indexed MCAP file
--require-unfinished    fail if FILE was finished (for crash tests)

Exits 0 when the file reads cleanly up to its end or up to a cut, 1 when a record in it is
damaged or a check fails, 2 on usage or import errors.
"""

import argparse
import json
import struct
import sys
from collections import Counter

try:
    from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk
except ImportError:  # pragma: no cover - depends on the environment
    print("error: the `mcap` package is missing; run `pip install mcap`", file=sys.stderr)
    sys.exit(2)


# The length a seeking MCAP writer puts in a chunk header until the chunk is finished.
PLACEHOLDER_LENGTH = 2**64 - 1


class Cut(Exception):
    """The input ended inside a record."""


class ExactReader:
    """A file wrapper whose reads return exactly what was asked for or raise.

    The `mcap` stream reader takes a short read inside a record as data (a truncated chunk
    would come back with fewer bytes); here a short read raises Cut, and a read at the very
    end raises EndOfFile as the reader expects. `offset` counts the bytes consumed.
    """

    def __init__(self, f):
        self._f = f
        self.offset = 0

    def read(self, n=-1):
        data = self._f.read(n)
        if n is not None and n >= 0 and 0 < len(data) < n:
            self.offset += len(data)
            raise Cut(f"{len(data)} of {n} bytes")
        self.offset += len(data)
        return data


def scan(path, out_path=None):
    report = {
        "file": path,
        "finished": False,
        "chunks": 0,
        "messages": 0,
        "per_topic": {},
        "start_time_ns": None,
        "end_time_ns": None,
        "chunk_max_span_ns": 0,
        "readable_bytes": 0,
        "tail": None,
        "metadata": [],
        "failures": [],
    }
    schemas, channels, metadata, messages = {}, {}, [], []
    counts = Counter()
    last_seq = {}

    def fail(msg):
        report["failures"].append(msg)

    def take(rec):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                fail(f"message on unknown channel {rec.channel_id}")
                return
            counts[ch.topic] += 1
            want = last_seq.get(rec.channel_id, 0) + 1
            if rec.sequence != want:
                fail(f"{ch.topic}: sequence {rec.sequence} where {want} was due")
            last_seq[rec.channel_id] = rec.sequence
            try:
                value = json.loads(rec.data)
            except (ValueError, UnicodeDecodeError) as e:
                fail(f"{ch.topic} seq {rec.sequence}: payload is not JSON: {e}")
            else:
                if not isinstance(value, dict) or "timestamp" not in value:
                    fail(f"{ch.topic} seq {rec.sequence}: payload lacks a timestamp")
            t = rec.log_time
            if report["start_time_ns"] is None or t < report["start_time_ns"]:
                report["start_time_ns"] = t
            if report["end_time_ns"] is None or t > report["end_time_ns"]:
                report["end_time_ns"] = t
            report["messages"] += 1
            if out_path:
                messages.append(rec)

    with open(path, "rb") as f:
        src = ExactReader(f)
        reader = StreamReader(src, emit_chunks=True, validate_crcs=False)
        records = reader.records
        while True:
            start = src.offset
            try:
                rec = next(records)
            except StopIteration:
                report["finished"] = True
                report["tail"] = "finished"
                report["readable_bytes"] = src.offset
                break
            except EndOfFile:
                report["tail"] = "ends between records, not finished"
                break
            except Cut as e:
                report["tail"] = f"record at byte {start} cut short ({e})"
                break
            except RecordLengthLimitExceeded as e:
                f.seek(start)
                prefix = f.read(9)
                length = struct.unpack("<Q", prefix[1:9])[0] if len(prefix) == 9 else None
                if length == PLACEHOLDER_LENGTH:
                    # What a writer that seeks back to fill in chunk lengths leaves (hilbench
                    # before it finished chunks in memory): the chunk being written.
                    report["tail"] = (
                        f"record at byte {start} is an unfinished chunk (its length is still"
                        " the writer's placeholder)"
                    )
                else:
                    report["tail"] = f"damaged record at byte {start}: {e}"
                    fail(report["tail"])
                break
            except Exception as e:  # a record that is all there but unreadable
                report["tail"] = f"damaged record at byte {start}: {type(e).__name__}: {e}"
                fail(report["tail"])
                break
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)
                except Exception as e:
                    report["tail"] = f"damaged chunk at byte {start}: {type(e).__name__}: {e}"
                    fail(report["tail"])
                    break
                if any(isinstance(r, Message) for r in inner):
                    report["chunks"] += 1
                    span = rec.message_end_time - rec.message_start_time
                    report["chunk_max_span_ns"] = max(report["chunk_max_span_ns"], span)
                for r in inner:
                    take(r)
            elif isinstance(rec, Metadata):
                metadata.append(rec)
                report["metadata"].append(rec.name)
            elif isinstance(rec, Header):
                report["header"] = {"profile": rec.profile, "library": rec.library}
            elif isinstance(rec, DataEnd):
                # The rest is the summary; a finished file reads on to its footer.
                pass
            elif isinstance(rec, Footer):
                pass
            else:
                take(rec)
            report["readable_bytes"] = src.offset

    report["per_topic"] = dict(sorted(counts.items()))
    if out_path:
        write_recovered(out_path, report, schemas, channels, metadata, messages)
    return report


def write_recovered(out_path, report, schemas, channels, metadata, messages):
    from mcap.writer import CompressionType, Writer

    with open(out_path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        header = report.get("header", {})
        w.start(profile=header.get("profile", ""), library=header.get("library", ""))
        schema_ids = {}
        for sid, s in sorted(schemas.items()):
            schema_ids[sid] = w.register_schema(s.name, s.encoding, s.data)
        channel_ids = {}
        for cid, c in sorted(channels.items()):
            channel_ids[cid] = w.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata
            )
        for m in metadata:
            w.add_metadata(m.name, m.metadata)
        for m in messages:
            w.add_message(
                channel_ids[m.channel_id],
                log_time=m.log_time,
                data=m.data,
                publish_time=m.publish_time,
                sequence=m.sequence,
            )
        w.add_metadata(
            "hilbench_recovery",
            {
                "source": report["file"],
                "readable_bytes": str(report["readable_bytes"]),
                "chunks": str(report["chunks"]),
                "messages": str(report["messages"]),
                "tail": report["tail"] or "",
            },
        )
        w.finish()


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--json", action="store_true", help="print the report as JSON on stdout")
    ap.add_argument("--out", metavar="FILE", help="write what was read as a finished MCAP")
    ap.add_argument("--require-unfinished", action="store_true",
                    help="fail if the file was finished")
    args = ap.parse_args()
    try:
        report = scan(args.file, args.out)
    except (OSError, McapError) as e:
        print(f"FAIL: cannot read {args.file}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    if args.require_unfinished and report["finished"]:
        report["failures"].append("the file was finished; expected a cut-short recording")
    if "hilbench" not in report["metadata"]:
        report["failures"].append("no 'hilbench' metadata record")
    human = sys.stderr if args.json else sys.stdout
    print(f"{args.file}: {report['tail']}", file=human)
    print(f"  complete chunks: {report['chunks']}, messages: {report['messages']}", file=human)
    if report["end_time_ns"] is not None:
        print(
            f"  log time {report['start_time_ns'] / 1e9:.3f} .. {report['end_time_ns'] / 1e9:.3f} s,"
            f" longest chunk {report['chunk_max_span_ns'] / 1e9:.3f} s",
            file=human,
        )
    for topic, n in report["per_topic"].items():
        print(f"  {topic:<20} {n:>10}", file=human)
    if args.json:
        print(json.dumps(report))
    if report["failures"]:
        for msg in report["failures"]:
            print(f"FAIL: {msg}", file=sys.stderr)
        return 1
    print("OK", file=human)
    return 0


if __name__ == "__main__":
    sys.exit(main())
