"""Reading bags back, tolerantly: a bag folder (metadata.yaml + MCAP files) or a single MCAP file.

Messages are read by scanning the files record by record, so a file cut short by a crash or a full disk still
gives every message before the damage; what could not be read is reported in `problems`, not raised.
`check` is the integrity report behind `mav-explore bag doctor`.
"""
from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import yaml
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import NonSeekingReader, SeekingReader

from mav_explore_bag.definitions import UnknownMessageType, import_message_type

MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type: str
    log_time_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    name: str
    type: str
    offered_qos_profiles: str
    count: int


class BagReader:
    def __init__(self, path: str | Path):
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"no bag at '{path}'")
        self.path = path
        self.metadata: dict | None = None
        self.problems: list[str] = []
        if path.is_dir():
            meta = path / "metadata.yaml"
            if meta.is_file():
                try:
                    self.metadata = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                except (yaml.YAMLError, KeyError, TypeError) as exc:
                    self.problems.append(f"metadata.yaml is unreadable: {exc}")
            else:
                self.problems.append("metadata.yaml is missing (the recorder did not finish: crashed or killed?)")
            listed = [path / p for p in self.metadata["relative_file_paths"]] if self.metadata else []
            self.files = listed or sorted(path.glob("*.mcap"))
        else:
            self.files = [path]
        if not self.files:
            raise FileNotFoundError(f"no MCAP files in '{path}'")

    def messages(self, topics: set[str] | None = None) -> Iterator[BagMessage]:
        """Every readable message in file order (which is recording order); damage ends a file's messages and
        is added to `problems`."""
        for file in self.files:
            if not file.is_file():
                self.problems.append(f"{file.name}: listed in metadata.yaml but missing")
                continue
            with open(file, "rb") as stream:
                good = 0  # where the last complete record (a chunk, say) that gave messages ended
                try:
                    reader = NonSeekingReader(stream, validate_crcs=True)
                    # log_time_order=False streams; True would read (and lose) the whole file before yielding.
                    for schema, channel, message in reader.iter_messages(log_time_order=False):
                        good = stream.tell()
                        if topics is not None and channel.topic not in topics:
                            continue
                        if schema is None or not schema.data:
                            self._note(f"{file.name}: topic '{channel.topic}' has no schema")
                        yield BagMessage(channel.topic, schema.name if schema else "", message.log_time,
                                         bytes(message.data))
                except Exception as exc:  # noqa: BLE001  (mcap, lz4 and zstd each raise their own kinds)
                    self._note(f"{file.name}: unreadable after byte {good} of {file.stat().st_size}: "
                               f"{describe_damage(exc)}")

    def _note(self, problem: str) -> None:
        if problem not in self.problems:
            self.problems.append(problem)

    def topics(self) -> dict[str, TopicInfo]:
        """Topics from metadata.yaml, or (without it) from a scan of the files."""
        if self.metadata:
            return {t["topic_metadata"]["name"]: TopicInfo(t["topic_metadata"]["name"], t["topic_metadata"]["type"],
                                                           t["topic_metadata"].get("offered_qos_profiles", ""),
                                                           int(t["message_count"]))
                    for t in self.metadata["topics_with_message_count"]}
        counts, types, qos = Counter(), {}, {}
        for file in self.files:
            for channel, schema_name in _channels(file):
                types[channel.topic] = schema_name
                qos[channel.topic] = channel.metadata.get("offered_qos_profiles", "")
        for message in self.messages():
            counts[message.topic] += 1
            types.setdefault(message.topic, message.type)
        return {name: TopicInfo(name, types[name], qos.get(name, ""), counts[name]) for name in types}


def describe_damage(exc: Exception) -> str:
    """What a reader's exception means for the bag, also when the exception itself says nothing."""
    if isinstance(exc, (EndOfFile, struct.error)):  # struct.error: a record's fields cut short
        return ("the file ends inside a record (truncated: the rest of the last chunk, the summary and the index "
                "are missing)")
    return f"{type(exc).__name__}: {exc}" if str(exc) else f"{type(exc).__name__} (a damaged record)"


def _channels(file: Path):
    """(channel, schema name) pairs of a file, read as far as the file allows."""
    found = {}
    with open(file, "rb") as stream:
        try:
            for schema, channel, _ in NonSeekingReader(stream).iter_messages(log_time_order=False):
                found[channel.topic] = (channel, schema.name if schema else "")
        except Exception:  # noqa: BLE001  (damage ends the scan; messages() reports it)
            pass
    return list(found.values())


def check(path: str | Path) -> tuple[bool, list[str], dict]:
    """Integrity of a bag: (ok, report lines, summary). Problems: missing metadata.yaml, a truncated file (no
    footer), a missing summary or index, a channel without schema, unreadable records, counts that disagree with
    metadata.yaml. Unknown message types are listed, not counted as problems."""
    reader = BagReader(path)
    report: list[str] = []
    problems = list(reader.problems)
    for file in reader.files:
        if not file.is_file():
            continue
        with open(file, "rb") as stream:
            head = stream.read(len(MAGIC))
            stream.seek(max(file.stat().st_size - len(MAGIC), 0))
            tail = stream.read()
            if head != MAGIC:
                problems.append(f"{file.name}: not an MCAP file (bad magic)")
                continue
            if tail != MAGIC:
                problems.append(f"{file.name}: truncated (no footer): the summary and index are missing")
                continue
            stream.seek(0)
            try:
                summary = SeekingReader(stream).get_summary()
            except (McapError, ValueError, EOFError) as exc:
                problems.append(f"{file.name}: summary unreadable: {exc}")
                continue
        if summary is None:
            problems.append(f"{file.name}: no summary section (missing index)")
            continue
        if not summary.chunk_indexes:
            problems.append(f"{file.name}: no chunk index (missing index)")
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None or not schema.data:
                problems.append(f"{file.name}: channel '{channel.topic}' has no schema (missing schema)")
    counts = Counter(m.topic for m in reader.messages())
    problems += [p for p in reader.problems if p not in problems]
    topics = reader.topics()
    for name, info in topics.items():
        if reader.metadata and counts[name] != info.count:
            problems.append(f"topic '{name}': {counts[name]} messages readable, metadata.yaml says {info.count}")
    unknown = []
    for info in topics.values():
        try:
            import_message_type(info.type)
        except UnknownMessageType:
            unknown.append(info.type)
    report += [f"problem: {p}" for p in problems]
    report += [f"note: message type '{t}' is not installed here (kept as raw CDR)" for t in sorted(set(unknown))]
    summary = {"files": [str(f) for f in reader.files], "messages_readable": sum(counts.values()),
               "topics": {n: {"type": t.type, "count": counts[n]} for n, t in topics.items()},
               "unknown_types": sorted(set(unknown))}
    return not problems, report, summary
