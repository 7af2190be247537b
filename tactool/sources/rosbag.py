"""ROS1 bags and ROS2 bags (a folder with metadata.yaml, or a bare .db3 storage file) through rosbags.

Beyond what AnyReader does by itself:
- types a bag does not define (Humble .db3, old "pkg/Type" names) come from rosbags' bundled stores plus
  tactool's franka_msgs (see typestore.py);
- when metadata.yaml's QoS profiles differ from the storage file's, rosbags matches no connection and yields
  nothing; the storage's own connections are used instead, and every read is checked against the advertised
  per-topic counts, so a silent shortfall of any other cause becomes an error;
- a .db3 with an un-checkpointed write-ahead log (recorder killed) is read from a checkpointed temporary copy,
  because rosbags opens databases immutable and would miss the log's messages.
"""

from __future__ import annotations

import contextlib
import heapq
import shutil
import sqlite3
from collections.abc import Iterable, Iterator
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.rosbag1.reader import Header as BagHeader
from rosbags.rosbag1.reader import ReaderError, RecordType
from rosbags.typesys import Stores, get_typestore

from tactool.decode.registry import normalize_msgtype
from tactool.errors import SourceError
from tactool.sources.base import Message, TopicInfo
from tactool.sources.mcap import mcap_topic_stats
from tactool.sources.typestore import Ros, ensure_types
from tactool.sources.util import describe

_HINTS = {
    "not indexed": "the bag has no index (recording not closed cleanly, or truncated); rosbags cannot "
                   "reindex: run `rosbag reindex` on it (ROS1) and try again",
    "index looks damaged": "the bag index is damaged; try `rosbag reindex` on it (ROS1)",
    "hash mismatch": "a message definition stored in the bag does not match its checksum (empty or edited "
                     "definition)",
}


def _explain(err: BaseException) -> str:
    text = describe(err)
    for key, hint in _HINTS.items():
        if key in text:
            return f"{hint} ({text})"
    return text


def _wal(db: Path) -> Path:
    return db.with_name(db.name + "-wal")


class RosbagSource:
    def __init__(self, path: Path, fmt: str) -> None:
        self.path = path
        self.format = fmt
        self.notes: list[str] = []
        self._reader: AnyReader | None = None
        self._tmp: TemporaryDirectory[str] | None = None
        self._conns: list[Connection] = []
        self._missing: dict[str, str] = {}  # topic -> why it cannot be deserialised
        self._topics: dict[str, TopicInfo] = {}

    def __enter__(self) -> RosbagSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self._reader is not None:
            reader, self._reader = self._reader, None
            with contextlib.suppress(Exception):  # closing a half-open reader must not mask the real error
                reader.close()
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def open(self) -> None:
        if self._reader is not None:
            return
        if self.format == "rosbag1" and self.path.suffix != ".bag":
            raise SourceError(self.path, "a ROS1 bag must have the .bag extension to be read (rosbags decides "
                              "the version by it); rename or link it")
        try:
            read_path = self._replay_wal()
            # An empty default store: types missing from the bag are added per type below instead.
            reader = AnyReader([read_path], default_typestore=get_typestore(Stores.EMPTY))
            reader.open()
        except SourceError:
            raise
        except Exception as err:  # rosbags raises its own errors, OSError, apsw, struct, ...
            self.close()
            cut = _bag_cut(self.path) if self.format == "rosbag1" else None
            raise SourceError(self.path, f"cannot open {self.format} log: {cut or _explain(err)}") from err
        self._reader = reader
        try:
            ros: Ros = "ros2" if reader.is2 else "ros1"
            missing = ensure_types(reader.typestore, {c.msgtype for c in reader.connections}, ros)
            self._missing = {c.topic: missing[c.msgtype] for c in reader.connections if c.msgtype in missing}
            self._conns = self._readable_connections(reader)
            self._topics = self._topic_infos(reader, read_path)
        except Exception as err:
            self.close()
            raise SourceError(self.path, f"cannot read {self.format} log: {_explain(err)}") from err

    def _replay_wal(self) -> Path:
        dbs = [self.path] if self.path.is_file() else sorted(self.path.glob("*.db3"))
        if not any(_wal(db).is_file() and _wal(db).stat().st_size > 0 for db in dbs):
            for db in dbs:
                _check_sqlite_size(db)
            return self.path
        self._tmp = TemporaryDirectory(prefix="tactool-wal-")
        root = Path(self._tmp.name)
        files = [*dbs, *(_wal(db) for db in dbs)] if self.path.is_file() else list(self.path.iterdir())
        for f in files:
            if f.is_file() and not f.name.endswith("-shm"):
                shutil.copyfile(f, root / f.name)
        for db in dbs:
            con = sqlite3.connect(root / db.name)
            try:
                con.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            finally:
                con.close()
        self.notes.append("replayed an un-checkpointed write-ahead log (-wal) from a temporary copy")
        return root / self.path.name if self.path.is_file() else root

    def _raw_messages(self, reader: AnyReader, conns: list[Connection]) -> Iterator[tuple[Connection, int, Any]]:
        """rosbags reads a split bag's storage files one after another; merge them so that messages come in
        log-time order even where the files overlap in time."""
        bag = reader.readers[0]
        storages = getattr(getattr(bag, "storage", None), "storages", None) if reader.is2 else None
        if not storages or len(storages) < 2 or getattr(bag, "compression_mode", None) == "message":
            return reader.messages(connections=conns)
        wanted = {(c.topic, c.msgtype) for c in conns}
        gens = []
        for st in storages:
            own = [c for c in st.connections if (c.topic, c.msgtype) in wanted]
            if own:
                gens.append(st.messages(own))
        return heapq.merge(*gens, key=lambda item: item[1])

    def _readable_connections(self, reader: AnyReader) -> list[Connection]:
        """Connections to ask rosbags for; with the storage's QoS where metadata.yaml's differs."""
        conns = list(reader.connections)
        storages = getattr(getattr(reader.readers[0], "storage", None), "storages", None) if reader.is2 else None
        if not storages:
            return conns
        out: list[Connection] = []
        for conn in conns:
            own = [s for st in storages for s in st.connections
                   if s.topic == conn.topic and s.msgtype == conn.msgtype]
            exts: list[Any] = []
            for s in own:
                if s.ext != conn.ext and s.ext not in exts:
                    exts.append(s.ext)
            if exts and conn.msgcount and not any(s.ext == conn.ext for s in own):
                self.notes.append(f"{conn.topic}: metadata.yaml QoS differs from the storage file's; "
                                  "read with the storage's")
            out.append(conn)
            out.extend(conn._replace(ext=e) for e in exts)
        return out

    def _topic_infos(self, reader: AnyReader, read_path: Path) -> dict[str, TopicInfo]:
        times = self._times(reader, read_path)
        infos: dict[str, TopicInfo] = {}
        for conn in reader.connections:
            prev = infos.get(conn.topic)
            first, last = times.get(conn.topic, (None, None))
            infos[conn.topic] = TopicInfo(
                name=conn.topic,
                msgtype=prev.msgtype if prev else normalize_msgtype(conn.msgtype),
                count=(prev.count if prev else 0) + conn.msgcount,
                start_ns=first, end_ns=last,
            )
        return dict(sorted(infos.items()))

    def _times(self, reader: AnyReader, read_path: Path) -> dict[str, tuple[int | None, int | None]]:
        """Per-topic first/last log time, from indexes or a tiny query; never by reading messages."""
        spans: dict[str, list[int]] = {}

        def add(topic: str, *ts: int | None) -> None:
            spans.setdefault(topic, []).extend(t for t in ts if t is not None)

        if not reader.is2:
            for conn in reader.connections:
                index = getattr(conn.owner, "indexes", {}).get(conn.id) or []
                if index:
                    add(conn.topic, index[0].time, index[-1].time)
        else:
            files = [read_path] if read_path.is_file() else self._storage_files(read_path)
            for f in files:
                if f.suffix == ".db3":
                    for topic, first, last in _sqlite_spans(f):
                        add(topic, first, last)
                elif f.suffix == ".mcap":
                    for topic, (_, first_t, last_t) in mcap_topic_stats(f).items():
                        add(topic, first_t, last_t)
        return {k: (min(v), max(v)) if v else (None, None) for k, v in spans.items()}

    def _storage_files(self, folder: Path) -> list[Path]:
        try:
            meta = yaml.safe_load((folder / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
            return [folder / Path(p).name for p in meta["relative_file_paths"]]
        except Exception:  # times are optional; the reader has validated metadata.yaml
            return []

    def topics(self) -> list[TopicInfo]:
        self.open()
        return list(self._topics.values())

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[Message]:
        self.open()
        reader = self._reader
        assert reader is not None
        wanted = set(self._topics) if topics is None else set(topics)
        if unknown := sorted(wanted - set(self._topics)):
            raise SourceError(self.path, f"no such topic(s) {', '.join(unknown)}; the log has "
                              f"{', '.join(self._topics) or 'none'}")
        for topic in sorted(wanted):
            if topic in self._missing and self._topics[topic].count:
                raise SourceError(self.path, self._missing[topic], topic=topic)
        conns = [c for c in self._conns if c.topic in wanted]
        counts = dict.fromkeys(wanted, 0)
        if conns:  # rosbags reads everything for an empty list
            deser = reader.typestore.deserialize_cdr if reader.is2 else reader.typestore.deserialize_ros1
            it = self._raw_messages(reader, conns)
            last_t: int | None = None
            while True:
                try:
                    conn, t, raw = next(it)
                except StopIteration:
                    break
                except Exception as err:  # damaged chunk, bad compression, sqlite error, ...
                    raise SourceError(self.path, f"damaged data after {sum(counts.values())} messages: "
                                      f"{_explain(err)}", time_ns=last_t) from err
                topic, idx, last_t = conn.topic, counts[conn.topic], t
                msgtype = normalize_msgtype(conn.msgtype)
                try:
                    msg = deser(raw, msgtype)
                except Exception as err:
                    raise SourceError(self.path, f"cannot deserialise {msgtype}: {describe(err)}", topic=topic,
                                      index=idx, time_ns=t) from err
                counts[topic] = idx + 1
                yield Message(topic=topic, msgtype=msgtype, index=idx, log_time_ns=t, msg=msg)
        for topic in sorted(wanted):
            if counts[topic] != self._topics[topic].count:
                raise SourceError(self.path, f"read {counts[topic]} messages but the bag advertises "
                                  f"{self._topics[topic].count}: metadata and storage disagree (QoS profile "
                                  "or topic metadata mismatch, or a damaged storage file)", topic=topic)


def _bag_cut(bag: Path) -> str | None:
    """Why a ROS1 bag that rosbags cannot open looks truncated, when its header says so: the index is written
    last, at the offset the bag header gives (rosbags only says "index looks damaged")."""
    try:
        size = bag.stat().st_size
        with bag.open("rb") as f:
            f.seek(len(b"#ROSBAG V2.0\n"))
            index_pos = BagHeader.read(f, RecordType.BAGHEADER).get_uint64("index_pos")
    except (OSError, ReaderError):
        return None
    if index_pos <= size:
        return None
    return (f"the bag index is damaged or missing: the bag header puts it at byte {index_pos}, past the end of "
            f"the file ({size} bytes): the file is truncated, or its header damaged")


def _check_sqlite_size(db: Path) -> None:
    """SQLite only notices a truncated file when a query touches a missing page; its header says the size."""
    with db.open("rb") as f:
        head = f.read(100)
    if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
        return  # rosbags reports what is wrong with it
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(head[28:32], "big")
    valid = head[92:96] == head[24:28]  # the in-header size is only kept by SQLite >= 3.7.0 writers
    size = db.stat().st_size
    if valid and pages and size < page * pages:
        raise SourceError(db, f"truncated database: {size} bytes, its header says {page * pages}")


def _sqlite_spans(db: Path) -> list[tuple[str, int, int]]:
    try:
        con = sqlite3.connect(f"{db.resolve().as_uri()}?immutable=1", uri=True)
        try:
            rows = con.execute("SELECT topics.name, MIN(messages.timestamp), MAX(messages.timestamp) FROM "
                               "messages JOIN topics ON topics.id = messages.topic_id GROUP BY topics.name")
            return [(str(a), int(b), int(c)) for a, b, c in rows]
        finally:
            con.close()
    except (sqlite3.Error, ValueError, TypeError):
        return []
