"""Writing rosbag2-compatible bags: a folder of MCAP files (profile `ros2`, `ros2msg` schemas, `cdr` messages,
`offered_qos_profiles` channel metadata) and the `metadata.yaml` that `ros2 bag` reads beside them.

Messages arrive already serialized (CDR) and are written as they are. Files are chunked and indexed; each full
chunk goes to disk at once, so a crash loses at most the chunk being filled. A file is closed and the next one
started when it passes `max_bytes` or `max_seconds`.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

from mav_explore_bag.definitions import complete_definition

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
METADATA_VERSION = 9  # rosbag2 of ROS 2 Jazzy


class BagWriteError(OSError):
    """Writing failed (a full disk, say); what was written before is readable."""


@dataclass
class TopicRecord:
    name: str
    type: str
    offered_qos_profiles: str
    count: int = 0


@dataclass
class FileRecord:
    path: str
    start_ns: int = 0
    end_ns: int = 0
    count: int = 0
    size: int = field(default=0, repr=False)


class BagWriter:
    def __init__(self, folder: Path, max_bytes: int = 0, max_seconds: float = 0.0, chunk_size: int = 1 << 20,
                 compression: str = "zstd"):
        if compression not in COMPRESSION:
            raise ValueError(f"unknown compression '{compression}' ({', '.join(COMPRESSION)})")
        self.folder = Path(folder)
        if self.folder.exists() and any(self.folder.iterdir()):
            raise FileExistsError(f"bag folder '{self.folder}' exists and is not empty")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.max_bytes, self.max_seconds = int(max_bytes), float(max_seconds)
        self.chunk_size, self.compression = int(chunk_size), COMPRESSION[compression]
        self.topics: dict[str, TopicRecord] = {}
        self.files: list[FileRecord] = []
        self._schemas: dict[str, bytes] = {}
        self._writer: Writer | None = None
        self._stream = None
        self._channels: dict[str, int] = {}
        self._opened_at = 0.0
        self.closed = False

    # ------------------------------------------------------------------------------------------------ topics
    def add_topic(self, name: str, type_name: str, offered_qos_profiles: str) -> None:
        """Register a topic; raises UnknownMessageType when its definition is not installed here."""
        if name in self.topics:
            return
        if type_name not in self._schemas:
            self._schemas[type_name] = complete_definition(type_name).encode()
        self.topics[name] = TopicRecord(name, type_name, offered_qos_profiles)
        if self._writer is not None:
            self._register(self.topics[name])

    def _register(self, topic: TopicRecord) -> None:
        schema = self._writer.register_schema(topic.type, "ros2msg", self._schemas[topic.type])
        self._channels[topic.name] = self._writer.register_channel(
            topic.name, "cdr", schema, {"offered_qos_profiles": topic.offered_qos_profiles})

    # ------------------------------------------------------------------------------------------------- files
    def _open(self, first_ns: int) -> None:
        record = FileRecord(f"{self.folder.name}_{len(self.files)}.mcap", start_ns=first_ns, end_ns=first_ns)
        self._stream = open(self.folder / record.path, "wb")
        self._writer = Writer(self._stream, chunk_size=self.chunk_size, compression=self.compression)
        self._writer.start(profile="ros2", library="mav_explore")
        self._channels = {}
        for topic in self.topics.values():
            self._register(topic)
        self.files.append(record)
        self._opened_at = time.monotonic()

    def _finish_file(self) -> None:
        if self._writer is None:
            return
        writer, stream, self._writer, self._stream = self._writer, self._stream, None, None
        try:
            writer.finish()
        finally:
            stream.close()
        self.files[-1].size = (self.folder / self.files[-1].path).stat().st_size

    def _due_for_split(self) -> bool:
        if self.max_bytes and self._stream.tell() >= self.max_bytes:
            return True
        return bool(self.max_seconds) and time.monotonic() - self._opened_at >= self.max_seconds

    # ---------------------------------------------------------------------------------------------- messages
    def write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        if self.closed:
            raise BagWriteError(f"bag '{self.folder}' is closed")
        try:
            if self._writer is None:
                self._open(log_time_ns)
            elif self._due_for_split():
                self._finish_file()
                self.write_metadata()
                self._open(log_time_ns)
            written = self._stream.tell()
            self._writer.add_message(self._channels[topic], log_time_ns, data, log_time_ns,
                                     self.topics[topic].count)
            if self._stream.tell() != written:
                self._stream.flush()  # a chunk was completed: put it on disk now, so a crash loses at most one
        except OSError as exc:
            raise BagWriteError(f"writing bag '{self.folder}' failed: {exc}") from exc
        self.topics[topic].count += 1
        current = self.files[-1]
        current.count += 1
        current.end_ns = max(current.end_ns, log_time_ns)

    def close(self) -> None:
        """Finish the open file (summary and index) and write metadata.yaml; safe to call twice."""
        if self.closed:
            return
        self.closed = True
        try:
            self._finish_file()
        except OSError as exc:
            self.write_metadata()
            raise BagWriteError(f"finishing bag '{self.folder}' failed: {exc}") from exc
        self.write_metadata()

    # ---------------------------------------------------------------------------------------------- metadata
    def write_metadata(self) -> None:
        start = min((f.start_ns for f in self.files), default=0)
        end = max((f.end_ns for f in self.files), default=0)
        info = {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": end - start},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": sum(t.count for t in self.topics.values()),
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.offered_qos_profiles, "type_description_hash": ""},
                 "message_count": t.count} for t in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f.path for f in self.files],
            "files": [{"path": f.path, "starting_time": {"nanoseconds_since_epoch": f.start_ns},
                       "duration": {"nanoseconds": f.end_ns - f.start_ns}, "message_count": f.count}
                      for f in self.files],
            "custom_data": {},
            "ros_distro": "jazzy",
        }
        text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)
        temporary = self.folder / "metadata.yaml.tmp"
        temporary.write_text(text)
        temporary.replace(self.folder / "metadata.yaml")
