"""reindex: rebuild a bag directory's ``metadata.yaml`` from its MCAP file.

Named after ``ros2 bag reindex``. Topics, types, counts, times, offered QoS and type hashes
come from the MCAP file; custom_data from its ``rosbag2`` record (finished bags) or from
servo_sim's ``servo_sim.custom_data`` record (written at creation, so it survives a kill).

A file that was never finished (writer killed) has no summary or index, which some readers
(the ``mcap`` and ``rosbags`` Python libraries) need. With ``repair=True`` (the default) such
a file is rewritten, atomically, into a finished MCAP holding every readable record (the
only bytes dropped are those of the partly written record at the cut). Pure module: no rclpy.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, Optional, Union

from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter

from servo_sim.bag.metadata import (build_metadata, METADATA_FILE, read_metadata_file,
                                    serialized_metadata, write_metadata_file)
from servo_sim.bag.reader import BagReader, find_mcap_file
from servo_sim.bag.writer import CUSTOM_DATA_RECORD, LIBRARY, RESERVE_FILE, ROSBAG2_RECORD
from servo_sim.errors import BagError

__all__ = ['reindex']


def _custom_data(reader: BagReader, bag_dir: Path) -> Optional[Dict[str, str]]:
    """Return the custom_data to keep: rosbag2 record, old metadata.yaml, initial record."""
    stored = reader.rosbag2_metadata
    if stored is not None and 'custom_data' in stored:
        return {str(k): str(v) for k, v in (stored['custom_data'] or {}).items()}
    if (bag_dir / METADATA_FILE).is_file():
        try:
            old = read_metadata_file(bag_dir)
            if 'custom_data' in old:
                return {str(k): str(v) for k, v in (old['custom_data'] or {}).items()}
        except BagError:
            pass
    return reader.metadata_records.get(CUSTOM_DATA_RECORD)


def _rewrite(reader: BagReader, info: Dict[str, Any]) -> None:
    """Rewrite ``reader``'s file as a finished MCAP (same schemas, channels, records)."""
    path = reader.path
    tmp = path.with_name(f'.{path.name}.reindex.tmp')
    try:
        with open(tmp, 'wb') as out:
            writer = McapWriter(out, compression=CompressionType.ZSTD,
                                index_types=IndexType.ALL)
            writer.start(profile=reader.profile or 'ros2', library=reader.library or LIBRARY)
            schema_ids = {}
            for old_id, schema in sorted(reader.mcap_schemas.items()):
                schema_ids[old_id] = writer.register_schema(schema.name, schema.encoding,
                                                            schema.data)
            channel_ids = {}
            for old_id, channel in sorted(reader.mcap_channels.items()):
                channel_ids[old_id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[channel.schema_id],
                    dict(channel.metadata))
            for record in reader.mcap_metadata:
                if record.name != ROSBAG2_RECORD:
                    writer.add_metadata(record.name, dict(record.metadata))
            topic_ids = {c.topic: channel_ids[cid] for cid, c in reader.mcap_channels.items()}
            seq: Dict[int, int] = {}
            for msg in reader.messages():
                cid = topic_ids[msg.topic]
                seq[cid] = seq.get(cid, 0) + 1
                writer.add_message(cid, msg.log_time_ns, msg.data, msg.log_time_ns, seq[cid])
            writer.add_metadata(ROSBAG2_RECORD, {'serialized_metadata': serialized_metadata(info)})
            writer.finish()
            out.flush()
            os.fsync(out.fileno())
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise BagError(f'{path}: cannot rewrite: {err.strerror or err}') from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def reindex(bag_dir: Union[str, Path], *, repair: bool = True) -> Dict[str, Any]:
    """Rebuild ``bag_dir/metadata.yaml`` from the bag's .mcap file; return the metadata.

    With ``repair``, an unfinished .mcap (killed writer) is first rewritten as a finished
    one; a finished one is read through (every chunk's CRC checked). Raises BagError (one
    line, naming the file) if there is no readable bag.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise BagError(f'{bag_dir}: not a bag directory')
    _, mcap_path = find_mcap_file(bag_dir)
    with BagReader(mcap_path) as reader:
        topics = list(reader.topics.values())
        info = build_metadata(file_name=mcap_path.name, topics=topics,
                              start_ns=reader.start_time_ns, end_ns=reader.end_time_ns,
                              custom_data=_custom_data(reader, bag_dir), strict_qos=False)
        if repair and not reader.complete:
            _rewrite(reader, info)
        else:  # every chunk read once: a corrupt one is refused, not indexed
            for _ in reader.messages():
                pass
    write_metadata_file(bag_dir, info)
    # the space a killed writer held for ending its bag (BagWriter's reserve)
    (bag_dir / RESERVE_FILE).unlink(missing_ok=True)
    return info
