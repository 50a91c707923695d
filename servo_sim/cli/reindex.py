"""``reindex BAG_DIR``: rebuild a bag's metadata.yaml from its .mcap (like ros2 bag reindex).

An unfinished .mcap (the recorder was killed) is first rewritten as a finished, indexed one
(``--no-repair`` leaves it as it is). Prints one summary line and exits 0; on failure prints
a one-line reason to stderr and exits 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional

from servo_sim.bag.reindex import reindex
from servo_sim.errors import ServoSimError


def main(argv: Optional[List[str]] = None) -> int:
    """Run the reindex command line; return the exit status."""
    parser = argparse.ArgumentParser(
        prog='reindex', description='Rebuild BAG_DIR/metadata.yaml from the bag\'s .mcap file.')
    parser.add_argument('bag_dir', metavar='BAG_DIR', help='rosbag2 bag directory')
    parser.add_argument('--no-repair', action='store_true',
                        help='do not rewrite an unfinished .mcap as a finished one')
    args = parser.parse_args(argv)
    try:
        info = reindex(args.bag_dir, repair=not args.no_repair)
    except ServoSimError as err:
        print(f'reindex: error: {err}', file=sys.stderr)
        return 1
    except OSError as err:
        print(f'reindex: error: {args.bag_dir}: {err.strerror or err}', file=sys.stderr)
        return 1
    topics = info['topics_with_message_count']
    print(f'reindexed {args.bag_dir}: {info["message_count"]} messages on {len(topics)} topics, '
          f'{info["duration"]["nanoseconds"] / 1e9:.3f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
